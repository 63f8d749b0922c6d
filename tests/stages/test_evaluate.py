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


def test_closed_loop_trials_per_condition_with_the_failure_taxonomy(tiny_project):
    import yaml

    params = yaml.safe_load((tiny_project / "params.yaml").read_text())["evaluate"]["closed_loop"]
    metrics = read_model(tiny_project / "metrics/evaluate.json", EvalMetrics)
    trials = json.loads((tiny_project / "reports/evaluate.json").read_text())["closed_loop_trials"]
    closed = metrics.closed_loop
    assert closed is not None and closed.execution == "blocking" and closed.max_duration_s == params["max_duration_s"]
    assert set(closed.conditions) == set(params["conditions"])
    for name, c in closed.conditions.items():
        mine = [t for t in trials if t["condition"] == name]
        assert c.trials == len(mine) == params["conditions"][name]["trials"]
        assert c.policy_split == params["conditions"][name]["policy_split"]
        failed = sum(c.failures.values())
        assert failed + c.success_unassisted + c.success_assisted == c.trials
        assert all(t["proposals"] > 0 and (t["failure"] is None) == t["success"] for t in mine)
    split = json.loads((tiny_project / "data/splits/split_new_object.json").read_text())
    manifest = json.loads((tiny_project / "data/release/manifest.json").read_text())
    held_out = {e["object_instance"] for e in manifest["episodes"] if e["episode_uuid"] in split["test"]}
    assert set(closed.conditions["held_out_object"].object_instances) == held_out
    # Layouts are new: no trial reuses a capture seed.
    capture = yaml.safe_load((tiny_project / "params.yaml").read_text())["capture"]
    recorded = len(list((tiny_project / "data/capture_truth").glob("*.json")))
    capture_seeds = {capture["seed"] * 1000 + k for k in range(recorded)}  # stages/capture_sim.plan_episodes
    assert recorded and not capture_seeds & {t["seed"] for t in trials}


def test_a_condition_whose_checkpoint_is_not_evaluated_is_refused(project_copy):
    import yaml

    path = project_copy / "params.yaml"
    params = yaml.safe_load(path.read_text())
    params["evaluate"]["splits"] = ["split_in_domain"]
    path.write_text(yaml.safe_dump(params))
    _refused(project_copy, "evaluate.closed_loop.conditions.held_out_object.policy_split", "split_new_object")
