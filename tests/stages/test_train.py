import json

from demogate.io import read_model
from schemas.metrics import TrainMetrics


def test_checkpoint_records_release_and_train_only_stats(tiny_project):
    metrics = read_model(tiny_project / "metrics/train.json", TrainMetrics)
    assert metrics.steps == 2 and metrics.final_loss > 0
    trained = json.loads((tiny_project / "models/act/demogate_trained_on.json").read_text())
    split = json.loads((tiny_project / "data/splits/split_in_domain.json").read_text())
    assert trained["release_version"] == metrics.release_version
    assert trained["train_episodes"] == split["train"]
    assert (tiny_project / "models/act/config.json").is_file()
    lines = (tiny_project / "plots/train_loss.csv").read_text().splitlines()
    assert lines[0] == "step,loss" and len(lines) == 3
