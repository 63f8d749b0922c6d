"""train: lerobot's ACT on each split question's train list, normalised with that split's train-only statistics.

One checkpoint per question (``models/act/<split>/``), so each held-out manifest is evaluated by a policy that
never saw it. Targets are authority-aware (``train.targets``, see ``demogate.training_targets``): only the sent
actions of the configured authority states are imitated, and rows whose observations are pad, missing or stale
are never inputs. Every checkpoint records the release version, split and query hash it was trained on, so
evaluate can refuse a checkpoint from another release.
"""

from __future__ import annotations

import json
from pathlib import Path

from pydantic import Field

from demogate.errors import InputError
from demogate.io import read_model, sha256_file, write_model
from demogate.policy import ACTTrainConfig, train_act
from demogate.release_stats import read_split_stats, stats_arrays, stats_path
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
from schemas.metrics import SplitTrainMetrics, TrainMetrics
from schemas.release import ReleaseManifest
from schemas.split import SplitManifest

RELEASE = Path("data/release")
SPLITS = Path("data/splits")
GATE_E = Path("reports/gates/gate_e.json")
OUT = Path("models/act")
METRICS = Path("metrics/train.json")
PLOTS = Path("plots/train_loss")
TRAINED_ON = "demogate_trained_on.json"


class TrainConfig(ACTTrainConfig):
    splits: list[str] = Field(min_length=1, description="split questions to train a checkpoint for")


class TrainParams(StrictModel):
    train: TrainConfig


def checkpoint_dir(models: Path, split: str) -> Path:
    return models / split


def release_split(manifest: ReleaseManifest, name: str) -> SplitManifest:
    """The split manifest ``name``, refused unless it is the one frozen in the release, with its statistics."""
    split_file = SPLITS / f"{name}.json"
    if name not in manifest.splits:
        raise InputError(RELEASE / "manifest.json", f"the release has no split {name!r} (has {sorted(manifest.splits)})",
                         field="splits")
    if not split_file.is_file():
        raise InputError(split_file, f"split {name!r} not found", field="splits")
    split = read_model(split_file, SplitManifest)
    if manifest.split_query_hash(name) != split.query_hash:
        raise InputError(split_file, "split query hash differs from the one frozen in the release manifest",
                         field="query_hash")
    return split


def verify_stats_file(manifest: ReleaseManifest, name: str) -> None:
    """The train-only statistics must be byte for byte the file the manifest hashed."""
    frozen = manifest.splits[name]
    path = RELEASE / frozen.train_stats_file
    if not path.is_file():
        raise InputError(path, f"no train-only statistics for split {name!r}", field="train_stats_file")
    actual = sha256_file(path)
    if frozen.train_stats_sha256 != actual:
        raise InputError(path, f"statistics sha256 {actual[:12]} differs from the release manifest's "
                               f"{str(frozen.train_stats_sha256)[:12]}", field="train_stats_sha256")


def train_split(manifest: ReleaseManifest, name: str, split: SplitManifest, cfg: TrainConfig, out_dir: Path,
                step_offset: int, total_steps: int):
    """``split`` has passed :func:`release_split` and its statistics :func:`verify_stats_file`."""
    by_uuid = {e.episode_uuid: e.lerobot_index for e in manifest.episodes}
    indices = sorted(by_uuid[u] for u in split.train)
    dataset_root = RELEASE / manifest.dataset_dir
    # Fitted by convert on exactly this manifest's train list; refused if it drifted from the manifest.
    stats = stats_arrays(read_split_stats(dataset_root, name, split, by_uuid))
    act_cfg = ACTTrainConfig(**cfg.model_dump(exclude={"splits"}))
    result = train_act(dataset_root, manifest.repo_id, indices, act_cfg, out_dir,
                       progress=lambda step, loss: progress("train", step_offset + step, total_steps,
                                                            f"{name} loss {loss:.4f}"),
                       stats=stats)
    (out_dir / TRAINED_ON).write_text(json.dumps({
        "release_version": manifest.version, "repo_id": manifest.repo_id, "split": name,
        "split_query_hash": split.query_hash, "train_episodes": split.train,
        "stats": str(stats_path(name)), "stats_sha256": manifest.splits[name].train_stats_sha256,
        "config": cfg.model_dump(mode="json", exclude={"splits"})}, indent=2) + "\n")
    return result


def train(params: TrainParams, models: Path, plots: Path) -> TrainMetrics:
    cfg = params.train
    manifest = read_model(RELEASE / "manifest.json", ReleaseManifest)
    if not read_model(GATE_E, GateReport).passed:
        raise InputError(GATE_E, "release candidate did not pass gate E", field="passed")
    splits = {}
    for name in cfg.splits:  # every refusal before the first step, so a bad split costs no training time
        splits[name] = release_split(manifest, name)
        verify_stats_file(manifest, name)
    plots.mkdir(parents=True, exist_ok=True)
    by_split = {}
    for i, name in enumerate(cfg.splits):
        result = train_split(manifest, name, splits[name], cfg, checkpoint_dir(models, name), i * cfg.steps,
                             len(cfg.splits) * cfg.steps)
        rows = result.rows
        by_split[name] = SplitTrainMetrics(
            final_loss=result.final_loss, steps_per_s=result.steps_per_s, train_episodes=result.n_train_episodes,
            train_frames=result.n_train_frames, sample_rows=rows.get("sample_rows", result.n_train_frames),
            target_rows=rows.get("target_rows", result.n_train_frames),
            target_excluded=rows.get("target_excluded", {}), sample_excluded=rows.get("sample_excluded", {}))
        (plots / f"{name}.csv").write_text(
            "step,loss\n" + "".join(f"{s},{v:.6f}\n" for s, v in enumerate(result.losses)))
    return TrainMetrics(release_version=manifest.version, steps=cfg.steps, splits=by_split)


def main() -> None:
    params = load_params(TrainParams)
    with atomic_outputs(OUT, METRICS, PLOTS) as (out, metrics, plots):
        upstream = read_not_applicable(RELEASE)
        if upstream is not None:  # no release to train on: no checkpoint, no loss curve, and the reason
            record = write_not_applicable(out, "train", upstream.reason, cause="convert")
            metrics.write_text(record.model_dump_json(indent=2) + "\n")
            plots.mkdir(parents=True, exist_ok=True)
            return
        write_model(metrics, train(params, out, plots))


if __name__ == "__main__":
    run_stage("train", main)
