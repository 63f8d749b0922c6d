import json

import yaml

from demogate.io import read_model
from schemas.metrics import TrainMetrics
from tests.helpers import run_stage, snapshot


def test_one_checkpoint_per_question_records_release_and_train_only_stats(tiny_project):
    metrics = read_model(tiny_project / "metrics/train.json", TrainMetrics)
    params = yaml.safe_load((tiny_project / "params.yaml").read_text())
    assert list(metrics.splits) == params["train"]["splits"] == list(params["split"]["splits"])
    manifest = json.loads((tiny_project / "data/release/manifest.json").read_text())
    for name, m in metrics.splits.items():
        trained = json.loads((tiny_project / f"models/act/{name}/demogate_trained_on.json").read_text())
        split = json.loads((tiny_project / f"data/splits/{name}.json").read_text())
        assert trained["release_version"] == metrics.release_version == manifest["version"]
        assert trained["split"] == name and trained["split_query_hash"] == split["query_hash"]
        assert trained["train_episodes"] == split["train"]
        assert trained["stats_sha256"] == manifest["splits"][name]["train_stats_sha256"]
        assert trained["config"]["targets"]["authority"] == ["HUMAN_DEMO", "HUMAN_CORRECTION"]
        assert (tiny_project / f"models/act/{name}/config.json").is_file()
        assert m.final_loss > 0 and m.train_episodes == len(split["train"])
        # The tiny run is all human demonstration: every action is a target.
        assert m.target_rows == m.train_frames and m.target_excluded == {}
        lines = (tiny_project / f"plots/train_loss/{name}.csv").read_text().splitlines()
        assert lines[0] == "step,loss" and len(lines) == metrics.steps + 1


def _refused(project, *fragments):
    before = snapshot([project / "models/act", project / "metrics/train.json", project / "plots/train_loss"])
    proc = run_stage(project, "train", check=False)
    assert proc.returncode == 2, proc.stderr[-2000:]
    for fragment in fragments:
        assert fragment in proc.stderr, proc.stderr[-2000:]
    assert snapshot([project / "models/act", project / "metrics/train.json", project / "plots/train_loss"]) == before


def test_statistics_that_differ_from_the_manifest_are_refused(project_copy):
    manifest = json.loads((project_copy / "data/release/manifest.json").read_text())
    stats = project_copy / "data/release" / manifest["splits"]["split_in_domain"]["train_stats_file"]
    record = json.loads(stats.read_text())
    record["stats"]["action"]["mean"][0] += 0.5
    stats.write_text(json.dumps(record))
    _refused(project_copy, str(stats.relative_to(project_copy)), "train_stats_sha256")


def test_a_split_the_release_lacks_is_refused_before_training(project_copy):
    path = project_copy / "params.yaml"
    params = yaml.safe_load(path.read_text())
    params["train"]["splits"].append("split_new_scene")  # the tiny collection has one scene
    path.write_text(yaml.safe_dump(params))
    _refused(project_copy, "split_new_scene", "splits")
