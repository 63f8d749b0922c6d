import json

from tests.helpers import run_stage, snapshot


def test_gate_e_rejects_a_release_whose_trace_to_raw_is_broken(project_copy):
    path = project_copy / "data/release/manifest.json"
    manifest = json.loads(path.read_text())
    name = next(iter(manifest["episodes"][0]["raw_hashes"]))
    manifest["episodes"][0]["raw_hashes"][name] = "0" * 64
    path.write_text(json.dumps(manifest))
    proc = run_stage(project_copy, "gate_e", check=False)
    assert proc.returncode == 1 and "trace_to_raw" in proc.stderr
    report = json.loads((project_copy / "reports/gates/gate_e.json").read_text())
    assert not report["passed"]
    before = snapshot([project_copy / "models"])
    proc = run_stage(project_copy, "train", check=False)
    assert proc.returncode == 2 and "gate E" in proc.stderr
    assert snapshot([project_copy / "models"]) == before
