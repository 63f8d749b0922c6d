import json

from demogate.io import read_model
from schemas.metrics import EvalMetrics
from tests.helpers import run_stage, snapshot


def test_offline_metrics_per_question_each_from_its_own_checkpoint(tiny_project):
    metrics = read_model(tiny_project / "metrics/evaluate.json", EvalMetrics)
    detail = json.loads((tiny_project / "reports/evaluate.json").read_text())
    assert set(metrics.offline) == {"split_in_domain", "split_new_object", "split_new_operator", "split_new_epoch"}
    for name, m in metrics.offline.items():
        split = json.loads((tiny_project / f"data/splits/{name}.json").read_text())
        assert m.test_episodes == len(split["test"]) and m.frames > 0
        assert m.position_l1_mm > 0 and m.rotation_l1_deg >= 0 and m.gripper_l1 >= 0
        assert detail[name]["checkpoint"] == f"models/act/{name}"


def _refused(project, *fragments):
    outputs = [project / "metrics/evaluate.json", project / "reports/evaluate.json"]
    before = snapshot(outputs)
    proc = run_stage(project, "evaluate", check=False)
    assert proc.returncode == 2, proc.stderr[-2000:]
    for fragment in fragments:
        assert fragment in proc.stderr, proc.stderr[-2000:]
    assert snapshot(outputs) == before


def test_checkpoint_from_another_release_is_refused(project_copy):
    path = project_copy / "models/act/split_new_object/demogate_trained_on.json"
    trained = json.loads(path.read_text())
    trained["release_version"] = "0.9.0"
    path.write_text(json.dumps(trained))
    _refused(project_copy, "release_version", "0.9.0", "split_new_object")


def test_checkpoint_of_another_question_is_refused(project_copy):
    import shutil

    target = project_copy / "models/act/split_new_operator"
    shutil.rmtree(target)
    shutil.copytree(project_copy / "models/act/split_in_domain", target)  # trained on other episodes
    _refused(project_copy, "split_new_operator/demogate_trained_on.json: split")


def test_missing_split_is_refused(project_copy):
    (project_copy / "data/splits/split_in_domain.json").unlink()
    _refused(project_copy, "split_in_domain")
