import json

from demogate.io import read_model
from schemas.metrics import EvalMetrics
from tests.helpers import run_stage, snapshot


def test_offline_metrics_per_split(tiny_project):
    metrics = read_model(tiny_project / "metrics/evaluate.json", EvalMetrics)
    m = metrics.offline["split_in_domain"]
    assert m.test_episodes >= 1 and m.frames > 0
    assert m.position_l1_mm > 0 and m.rotation_l1_deg >= 0 and m.gripper_l1 >= 0


def test_checkpoint_from_another_release_is_refused(project_copy):
    path = project_copy / "models/act/demogate_trained_on.json"
    trained = json.loads(path.read_text())
    trained["release_version"] = "0.9.0"
    path.write_text(json.dumps(trained))
    before = snapshot([project_copy / "metrics/evaluate.json"])
    proc = run_stage(project_copy, "evaluate", check=False)
    assert proc.returncode == 2
    assert "release_version" in proc.stderr and "0.9.0" in proc.stderr
    assert snapshot([project_copy / "metrics/evaluate.json"]) == before


def test_missing_split_is_refused(project_copy):
    (project_copy / "data/splits/split_in_domain.json").unlink()
    proc = run_stage(project_copy, "evaluate", check=False)
    assert proc.returncode == 2 and "split_in_domain" in proc.stderr
