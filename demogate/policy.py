"""Train and run LeRobot's ACT policy on a demogate LeRobotDataset, on the CPU, fully offline.

This mirrors ``lerobot/scripts/lerobot_train.py`` (0.6.1) without accelerate, Hub pushes or wandb:
policy features come from ``dataset_to_policy_features``, normalisation lives in the pre/post
processor pipelines from ``make_pre_post_processors`` (the policy itself holds no stats), and frames
are drawn with LeRobot's ``EpisodeAwareSampler``.
"""

from __future__ import annotations

import json
import logging
import random
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from demogate.lerobot_io import ACTION_KEY, IMAGE_PREFIX, STATE_KEY, load_dataset, read_columns
from demogate.training_targets import AUTHORITY_KEY, MaskedTargets, TargetSelection, mask_key, training_rows

log = logging.getLogger(__name__)

TRAIN_MANIFEST = "demogate_train.json"


class ACTTrainConfig(BaseModel):
    """ACT hyper-parameters; field names match ``conf/train`` (minus the stage's own keys)."""

    model_config = ConfigDict(extra="forbid")

    steps: int = Field(ge=1)
    batch_size: int = Field(default=8, ge=1)
    lr: float = Field(default=1e-4, gt=0)
    # None -> same as lr. LeRobot's ACT preset gives the backbone its own rate; we expose it for that.
    lr_backbone: float | None = Field(default=None, gt=0)
    weight_decay: float = Field(default=1e-4, ge=0)
    grad_clip_norm: float = Field(default=10.0, gt=0)
    chunk_size: int = Field(default=10, ge=1)
    n_action_steps: int = Field(default=10, ge=1)
    dim_model: int = Field(default=256, ge=8)
    n_encoder_layers: int = Field(default=4, ge=1)
    n_decoder_layers: int = Field(default=1, ge=1)
    n_heads: int = Field(default=8, ge=1)
    dim_feedforward: int = Field(default=3200, ge=8)
    vision_backbone: str = "resnet18"
    # Camera names ("front") or full keys ("observation.images.front"); None -> every camera.
    image_keys: list[str] | None = None
    use_vae: bool = True
    latent_dim: int = Field(default=32, ge=1)
    n_vae_encoder_layers: int = Field(default=4, ge=1)
    kl_weight: float = Field(default=10.0, ge=0)
    dropout: float = Field(default=0.1, ge=0, lt=1)
    seed: int = 0
    num_workers: int = Field(default=0, ge=0)
    log_every: int = Field(default=10, ge=1)
    device: str = "cpu"
    # None: every row is a target and a sample (a dataset without demogate's authority and mask columns).
    targets: TargetSelection | None = None


@dataclass
class TrainResult:
    losses: list[float]
    l1_losses: list[float]
    steps: int
    steps_per_s: float  # excludes step 0 (first video open, allocator warm-up) when steps > 1
    wall_s: float
    data_s_mean: float  # time waiting on the DataLoader per step
    update_s_mean: float  # forward + backward + optimiser step
    final_loss: float
    n_train_episodes: int
    n_train_frames: int
    stats_source: dict[str, str] = field(default_factory=dict)  # feature -> "override" | "meta"
    rows: dict[str, Any] = field(default_factory=dict)  # TrainingRows.summary(): what targets/samples were masked

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class LoadedPolicy:
    policy: Any  # ACTPolicy
    preprocessor: Any
    postprocessor: Any

    @property
    def input_keys(self) -> list[str]:
        return list(self.policy.config.input_features)

    @property
    def image_keys(self) -> list[str]:
        return list(self.policy.config.image_features)


def _seed_everything(seed: int) -> None:
    import torch

    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def _resolve_image_keys(requested: list[str] | None, available: list[str]) -> list[str]:
    if requested is None:
        return list(available)
    keys = [k if k.startswith(IMAGE_PREFIX) else IMAGE_PREFIX + k for k in requested]
    if unknown := [k for k in keys if k not in available]:
        raise ValueError(f"image keys {unknown} not in the dataset (has {available})")
    if not keys:
        # ACT.validate_features needs an image or observation.environment_state.
        raise ValueError("ACT needs at least one camera")
    return keys


def _policy_stats(
    meta_stats: dict[str, dict] | None, override: dict[str, dict] | None, keys: Sequence[str]
) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, str]]:
    # The normaliser silently skips a key without stats (identity), so every used key is checked here.
    chosen: dict[str, dict[str, np.ndarray]] = {}
    source: dict[str, str] = {}
    for key in keys:
        if override is not None and key in override:
            raw, source[key] = override[key], "override"
        elif meta_stats is not None and key in meta_stats:
            raw, source[key] = meta_stats[key], "meta"
        else:
            raise ValueError(f"no normalisation stats for {key!r}")
        stats = {k: np.asarray(v, dtype=np.float32) for k, v in raw.items() if k != "count"}
        for needed in ("mean", "std"):
            if needed not in stats:
                raise ValueError(f"stats for {key!r} lack {needed!r}")
        chosen[key] = stats
    return chosen, source


def _cycle(loader) -> Iterator[dict]:
    # itertools.cycle would replay cached batches; re-iterating advances the sampler's epoch.
    while True:
        yield from loader


def train_act(
    dataset_root: str | Path,
    repo_id: str,
    train_episode_indices: list[int],
    cfg: ACTTrainConfig,
    out_dir: str | Path,
    progress: Callable[[int, float], None] | None = None,
    stats: dict[str, dict] | None = None,
) -> TrainResult:
    """Train ACT on ``train_episode_indices`` and save policy + processors to ``out_dir``.

    ``stats`` (feature -> {"mean", "std", ...}) overrides ``meta/stats.json`` key by key, e.g. with
    :func:`demogate.lerobot_io.subset_stats` over the train episodes; keys it lacks fall back to the
    dataset's stats and ``TrainResult.stats_source`` says which was used. ``progress(step, loss)`` is
    called every ``cfg.log_every`` steps and on the last step.
    """
    import torch
    from lerobot.datasets import EpisodeAwareSampler
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.utils.feature_utils import dataset_to_policy_features

    if not train_episode_indices:
        raise ValueError("train_act needs at least one training episode")
    if cfg.n_action_steps > cfg.chunk_size:
        raise ValueError(f"n_action_steps ({cfg.n_action_steps}) > chunk_size ({cfg.chunk_size})")
    if cfg.dim_model % cfg.n_heads:
        raise ValueError(f"dim_model ({cfg.dim_model}) must be divisible by n_heads ({cfg.n_heads})")
    out_dir = Path(out_dir)
    train_eps = sorted({int(i) for i in train_episode_indices})

    probe = load_dataset(dataset_root, repo_id)
    meta = probe.meta
    if bad := [i for i in train_eps if not 0 <= i < meta.total_episodes]:
        raise ValueError(f"train episodes {bad} out of range (dataset has {meta.total_episodes})")
    policy_features = dataset_to_policy_features(meta.features)
    cameras = [k for k in policy_features if k.startswith(IMAGE_PREFIX)]
    image_keys = _resolve_image_keys(cfg.image_keys, cameras)
    input_features = {k: policy_features[k] for k in [STATE_KEY, *image_keys] if k in policy_features}
    output_features = {ACTION_KEY: policy_features[ACTION_KEY]}
    norm_stats, stats_source = _policy_stats(meta.stats, stats, [*input_features, *output_features])

    _seed_everything(cfg.seed)
    act_cfg = ACTConfig(
        input_features=input_features,
        output_features=output_features,
        device=cfg.device,
        push_to_hub=False,
        chunk_size=cfg.chunk_size,
        n_action_steps=cfg.n_action_steps,
        vision_backbone=cfg.vision_backbone,
        # Nothing may be downloaded at run time; torchvision would fetch ImageNet weights otherwise.
        pretrained_backbone_weights=None,
        dim_model=cfg.dim_model,
        n_heads=cfg.n_heads,
        dim_feedforward=cfg.dim_feedforward,
        n_encoder_layers=cfg.n_encoder_layers,
        n_decoder_layers=cfg.n_decoder_layers,
        use_vae=cfg.use_vae,
        latent_dim=cfg.latent_dim,
        n_vae_encoder_layers=cfg.n_vae_encoder_layers,
        kl_weight=cfg.kl_weight,
        dropout=cfg.dropout,
        optimizer_lr=cfg.lr,
        optimizer_lr_backbone=cfg.lr_backbone or cfg.lr,
        optimizer_weight_decay=cfg.weight_decay,
    )
    policy = ACTPolicy(act_cfg)
    policy.to(act_cfg.device)
    preprocessor, postprocessor = make_pre_post_processors(act_cfg, dataset_stats=norm_stats)

    # ACT's loss reads batch["action"] as (B, chunk, A) plus "action_is_pad" for windows past the end.
    delta_timestamps = {ACTION_KEY: [i / meta.fps for i in act_cfg.action_delta_indices]}
    dataset = load_dataset(dataset_root, repo_id, delta_timestamps=delta_timestamps, episodes=train_eps)
    rows_summary: dict[str, Any] = {}
    if cfg.targets is None:
        sampler = EpisodeAwareSampler(
            meta.episodes["dataset_from_index"],
            meta.episodes["dataset_to_index"],
            episode_indices_to_use=dataset.episodes,
            shuffle=True,
            seed=cfg.seed,
            absolute_to_relative_idx=dataset.absolute_to_relative_idx,
        )
    else:
        dataset, sampler, rows_summary = _authority_aware(dataset, probe, cfg, act_cfg.chunk_size)
    loader = torch.utils.data.DataLoader(
        dataset,
        batch_size=cfg.batch_size,
        sampler=sampler,
        num_workers=cfg.num_workers,
        drop_last=False,
        generator=torch.Generator().manual_seed(cfg.seed),
        persistent_workers=cfg.num_workers > 0,
    )
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=cfg.lr, weight_decay=cfg.weight_decay)

    losses: list[float] = []
    l1_losses: list[float] = []
    data_s: list[float] = []
    update_s: list[float] = []
    batches = _cycle(loader)
    policy.train()
    t_start = time.perf_counter()
    t_after_first = t_start
    for step in range(cfg.steps):
        t0 = time.perf_counter()
        batch = preprocessor(next(batches))
        t1 = time.perf_counter()
        loss, loss_dict = policy.forward(batch)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.grad_clip_norm)
        optimizer.step()
        t2 = time.perf_counter()
        losses.append(float(loss.item()))
        l1_losses.append(float(loss_dict["l1_loss"]))
        data_s.append(t1 - t0)
        update_s.append(t2 - t1)
        if step == 0:
            t_after_first = t2
        if not np.isfinite(losses[-1]):
            raise FloatingPointError(f"ACT loss became {losses[-1]} at step {step}")
        if (step + 1) % cfg.log_every == 0 or step + 1 == cfg.steps:
            log.info("step %d/%d loss %.4f (l1 %.4f)", step + 1, cfg.steps, losses[-1], l1_losses[-1])
            if progress is not None:
                progress(step + 1, losses[-1])
    t_end = time.perf_counter()
    wall = t_end - t_start
    steps_per_s = (cfg.steps - 1) / (t_end - t_after_first) if cfg.steps > 1 else 1.0 / wall

    out_dir.mkdir(parents=True, exist_ok=True)
    policy.save_pretrained(out_dir)
    preprocessor.save_pretrained(out_dir)
    postprocessor.save_pretrained(out_dir)
    manifest = {
        "repo_id": repo_id,
        "train_episode_indices": train_eps,
        "config": cfg.model_dump(),
        "image_keys": image_keys,
        "stats_source": stats_source,
        "rows": rows_summary,
    }
    (out_dir / TRAIN_MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")

    return TrainResult(
        losses=losses,
        l1_losses=l1_losses,
        steps=cfg.steps,
        steps_per_s=float(steps_per_s),
        wall_s=float(wall),
        data_s_mean=float(np.mean(data_s)),
        update_s_mean=float(np.mean(update_s)),
        final_loss=losses[-1],
        n_train_episodes=len(train_eps),
        n_train_frames=len(dataset),
        stats_source=stats_source,
        rows=rows_summary,
    )


def release_rows(full, selection: TargetSelection, positions: np.ndarray | None = None):
    """:func:`training_rows` over a demogate release: ``full`` is the dataset with every episode, and the
    result is indexed by the absolute ``index`` column (or by ``positions`` into it, for a subset)."""
    authority, masks = _release_columns(full, selection)
    at = slice(None) if positions is None else positions
    return training_rows(authority[at], {s: m[at] for s, m in masks.items()}, selection=selection)


def _release_columns(full, selection: TargetSelection) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The authority codes and the selection's stream masks of every row, ordered by the absolute ``index``."""
    streams = [selection.action_stream, *selection.observation_streams]
    if missing := [k for k in [AUTHORITY_KEY, *map(mask_key, streams)] if k not in full.meta.features]:
        raise ValueError(f"train.targets needs release columns {missing}, which the dataset lacks")
    cols = read_columns(full, ["index", AUTHORITY_KEY, *map(mask_key, streams)])
    at = np.argsort(cols["index"].reshape(-1))
    return cols[AUTHORITY_KEY][at], {s: cols[mask_key(s)][at] for s in streams}


def _authority_aware(dataset, full, cfg: ACTTrainConfig, chunk_size: int):
    """Wrap ``dataset`` so non-target actions are padded, and sample only rows with real observations.

    ``full`` is the same release with every episode, so a chunk's absolute row index can be looked up.
    """
    import torch

    authority, masks = _release_columns(full, cfg.targets)  # read once, judged for every row and the train view
    every_row = training_rows(authority, masks, selection=cfg.targets)
    train_index = read_columns(dataset, ["index"])["index"].reshape(-1)  # in the train view's own order
    allowed = np.flatnonzero(every_row.sample[train_index])
    if len(allowed) == 0:
        raise ValueError("train.targets leaves no training sample: every row is masked")
    train_rows = training_rows(authority[train_index], {s: m[train_index] for s, m in masks.items()},
                               selection=cfg.targets)  # what this checkpoint saw
    sampler = torch.utils.data.SubsetRandomSampler(allowed.tolist(),
                                                   generator=torch.Generator().manual_seed(cfg.seed))
    return MaskedTargets(dataset, every_row.target, chunk_size), sampler, train_rows.summary()


def load_policy(out_dir: str | Path, device: str | None = None) -> LoadedPolicy:
    """Load an ACT policy and its pre/post processors saved by :func:`train_act`."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors

    out_dir = Path(out_dir)
    if not (out_dir / "config.json").is_file():
        # A missing local dir would otherwise be taken as a Hub repo id and trigger a download attempt.
        raise ValueError(f"{out_dir}: no saved policy (config.json missing)")
    config = PreTrainedConfig.from_pretrained(str(out_dir))
    kwargs: dict[str, Any] = {}
    if device is not None:
        config.device = device
        kwargs["preprocessor_overrides"] = {"device_processor": {"device": device}}
    # LeRobot loads with strict=False by default, which would accept a checkpoint with missing weights.
    policy = ACTPolicy.from_pretrained(str(out_dir), config=config, strict=True)
    preprocessor, postprocessor = make_pre_post_processors(config, pretrained_path=str(out_dir), **kwargs)
    policy.eval()
    return LoadedPolicy(policy=policy, preprocessor=preprocessor, postprocessor=postprocessor)


def predict_actions(
    policy_dir: str | Path,
    dataset_root: str | Path,
    repo_id: str,
    episode_indices: Sequence[int],
    *,
    mode: Literal["chunk_first", "select_action"] = "chunk_first",
    batch_size: int = 32,
    max_frames_per_episode: int | None = None,
    targets: TargetSelection | None = None,
) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Run the policy offline on recorded frames: ``{episode_index: (pred (F, A), target (F, A))}``.

    ``mode="chunk_first"`` (default): every frame's prediction is the first action of the chunk
    predicted from that frame's own observation, so the error measures one-step imitation on the
    held-out data and frames can be batched. ``mode="select_action"`` replays the deployed behaviour:
    ``policy.reset()`` per episode, then ``select_action`` frame by frame, which re-plans only every
    ``n_action_steps`` frames and executes the queued chunk open-loop in between.
    ``target`` is the recorded (sent) action, un-normalised, in the dataset's units. With ``targets``, only
    rows that selection would train on are scored (a policy proposal or a stale observation is no test of
    imitation); ``max_frames_per_episode`` then counts those rows.
    """
    import torch

    if targets is not None and mode == "select_action":
        raise ValueError("select_action replays consecutive frames; it cannot skip the rows targets masks")
    loaded = load_policy(policy_dir)
    policy, pre, post = loaded.policy, loaded.preprocessor, loaded.postprocessor
    obs_keys = loaded.input_keys
    episodes = sorted({int(i) for i in episode_indices})
    if not episodes:
        return {}
    dataset = load_dataset(dataset_root, repo_id, episodes=episodes)
    view = read_columns(dataset, ["episode_index", "index"])
    ep_col = view["episode_index"].reshape(-1)
    if targets is not None:
        scored = release_rows(load_dataset(dataset_root, repo_id), targets).sample[view["index"].reshape(-1)]
    else:
        scored = np.ones(len(ep_col), bool)
    results: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    with torch.no_grad():
        for ep in episodes:
            rows = np.flatnonzero((ep_col == ep) & scored)
            if max_frames_per_episode is not None:
                rows = rows[:max_frames_per_episode]
            if len(rows) == 0:  # nothing in this episode is a target: it scores nothing, rather than zero
                continue
            subset = torch.utils.data.Subset(dataset, rows.tolist())
            preds: list[np.ndarray] = []
            targets: list[np.ndarray] = []
            if mode == "chunk_first":
                loader = torch.utils.data.DataLoader(subset, batch_size=batch_size, shuffle=False)
                for batch in loader:
                    obs = pre({k: batch[k] for k in obs_keys})
                    first = policy.predict_action_chunk(obs)[:, 0]
                    preds.append(post(first).cpu().numpy())
                    targets.append(batch[ACTION_KEY].numpy())
            elif mode == "select_action":
                policy.reset()
                for i in range(len(subset)):
                    item = subset[i]
                    obs = pre({k: item[k] for k in obs_keys})  # pre adds the batch dimension
                    action = post(policy.select_action(obs))
                    preds.append(action.cpu().numpy().reshape(1, -1))
                    targets.append(item[ACTION_KEY].numpy().reshape(1, -1))
            else:
                raise ValueError(f"unknown mode {mode!r}")
            results[ep] = (
                np.concatenate(preds).astype(np.float32),
                np.concatenate(targets).astype(np.float32),
            )
    return results
