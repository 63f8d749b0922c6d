"""train: lerobot's ACT on the release's train split, normalised with train-only statistics.

The checkpoint records the release version and split it was trained on, so
evaluate can refuse a checkpoint from another release.
"""

from __future__ import annotations

import json
from pathlib import Path

from demogate.errors import InputError
from demogate.io import read_model, write_json, write_model
from demogate.release_stats import read_split_stats, stats_arrays, stats_path
from demogate.policy import ACTTrainConfig, train_act
from demogate.stage import (
    atomic_outputs,
    load_params,
    progress,
    read_not_applicable,
    run_stage,
    write_not_applicable,
)
from schemas.common import StrictModel
from schemas.gates import GateReport
from schemas.metrics import TrainMetrics
from schemas.release import ReleaseManifest
from schemas.split import SplitManifest

RELEASE = Path("data/release")
SPLITS = Path("data/splits")
GATE_E = Path("reports/gates/gate_e.json")
OUT = Path("models/act")
METRICS = Path("metrics/train.json")
PLOT = Path("plots/train_loss.csv")
TRAINED_ON = "demogate_trained_on.json"


class TrainConfig(ACTTrainConfig):
    split: str


class TrainParams(StrictModel):
    train: TrainConfig


def train(params: TrainParams, out_dir: Path):
    cfg = params.train
    manifest = read_model(RELEASE / "manifest.json", ReleaseManifest)
    if not read_model(GATE_E, GateReport).passed:
        raise InputError(GATE_E, "release candidate did not pass gate E", field="passed")
    split_file = SPLITS / f"{cfg.split}.json"
    if not split_file.is_file():
        raise InputError(split_file, f"split {cfg.split!r} not found", field="train.split")
    split = read_model(split_file, SplitManifest)
    if manifest.split_query_hash(cfg.split) != split.query_hash:
        raise InputError(split_file, "split query hash differs from the one frozen in the release manifest",
                         field="query_hash")
    by_uuid = {e.episode_uuid: e.lerobot_index for e in manifest.episodes}
    indices = sorted(by_uuid[u] for u in split.train)
    dataset_root = RELEASE / manifest.dataset_dir
    # Fitted by convert on exactly this manifest's train list; refused if it drifted from the manifest.
    split_stats = read_split_stats(dataset_root, cfg.split, split, by_uuid)
    stats = stats_arrays(split_stats)
    act_cfg = ACTTrainConfig(**cfg.model_dump(exclude={"split"}))
    result = train_act(dataset_root, manifest.repo_id, indices, act_cfg, out_dir,
                       progress=lambda step, loss: progress("train", step, cfg.steps, f"loss {loss:.4f}"),
                       stats=stats)
    (out_dir / TRAINED_ON).write_text(json.dumps({
        "release_version": manifest.version, "repo_id": manifest.repo_id, "split": cfg.split,
        "split_query_hash": split.query_hash, "train_episodes": split.train,
        "stats": str(stats_path(cfg.split)), "config": cfg.model_dump()}, indent=2) + "\n")
    return manifest, result


def main() -> None:
    params = load_params(TrainParams)
    with atomic_outputs(OUT, METRICS, PLOT) as (out, metrics, plot):
        upstream = read_not_applicable(RELEASE)
        if upstream is not None:  # no release to train on: an empty loss curve and the reason, no checkpoint
            record = write_not_applicable(out, "train", upstream.reason, cause="convert")
            metrics.write_text(record.model_dump_json(indent=2) + "\n")
            plot.write_text("step,loss\n")
            return
        manifest, result = train(params, out)
        write_model(metrics, TrainMetrics(release_version=manifest.version, steps=result.steps,
                                          final_loss=result.final_loss, steps_per_s=result.steps_per_s,
                                          train_episodes=result.n_train_episodes))
        plot.write_text("step,loss\n" + "".join(f"{i},{v:.6f}\n" for i, v in enumerate(result.losses)))


if __name__ == "__main__":
    run_stage("train", main)
