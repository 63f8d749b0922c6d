"""The audit checks: pure functions of an ``AuditDataset`` (and the robot model's limits) to findings.

A check that needs something the dataset does not hold raises ``CheckNotApplicable`` with the reason; the
runner lists it as skipped. Thresholds are module constants so a report can quote them.
"""

from __future__ import annotations

import hashlib
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from demogate.audit.dataset import (
    CAMERA_DTYPES,
    DTYPE_KINDS,
    INFO,
    LEROBOT_V3,
    STATS,
    TASKS,
    AuditDataset,
    Episode,
    feature_width,
)
from demogate.audit.findings import CheckNotApplicable, Finding, Severity

STATE = "observation.state"
ACTION = "action"
# Set by a loader whose state is not joint positions (e.g. end-effector poses), so no joint-limit check runs.
STATE_KIND_KEY = "demogate.state_kind"

# A timestamp step is a gap when it spans more than this many periods; below it, it is jitter.
GAP_PERIODS = 1.5
# Mean deviation of the steps from their mean, as a fraction of the period, above which timing is irregular.
JITTER_FRACTION = 0.1
# Mean regular step vs 1/fps: a relative mismatch above this means the declared fps is wrong.
PERIOD_TOLERANCE = 0.02
# Neighbouring steps on each side that set the local velocity a gap step is compared with.
LOCAL_STEPS = 4
# A gap is classified only when its extra motion ((k - 1) velocities) exceeds this many times the scatter.
GAP_SEPARATION = 3.0
# An episode's longest run of identical rows, as a fraction of its frames, above which it is frozen.
FROZEN_FRACTION = 0.5
MIN_FRAMES_FOR_MOTION = 8
# Fraction of all frames at a dimension's extreme value above which it looks clipped.
SATURATED_FRACTION = 0.2
# A step is a spike when it exceeds this many times both its neighbours' median step and the episode's
# typical moving step: the SPIKE_SCALE_QUANTILE of its steps. A teleoperated joint moves in bursts between
# rests, so the median step is a resting one; the upper quartile is the joint's own speed when it moves
# (clean releases peak at 3.9x it, a one-frame teleport at 150x, the SO-100 action wrap-around at 10x).
SPIKE_FACTOR = 8.0
SPIKE_SCALE_QUANTILE = 0.75
# With a robot model, a joint step is a spike only when it is also beyond what the joint can move in the
# step's time: this many times its velocity limit. Teleoperated joints accelerating from rest step far above
# their median step, well within physics (clean releases peak at 0.7x the limit); a teleport does not.
VELOCITY_LIMIT_SLACK = 1.5
# Action-vs-state response: a correlation below -this is a sign flip; a channel whose unexplained variance
# against another state dimension is under this fraction of that against its own is a permutation.
SIGN_FLIP_CORRELATION = 0.5
PERMUTATION_RESIDUAL_RATIO = 0.25
MAX_RESPONSE_LAG = 5
# Action vs state spread per channel: beyond this factor either way the two are not in the same units.
SCALE_RATIO = 5.0
# Slack around the robot model's joint limits (rad), so a joint resting on its stop is not a finding.
JOINT_LIMIT_MARGIN = 0.05
# stats.json vs recomputed statistics: allowed difference as a fraction of the feature's range.
STATS_TOLERANCE = 1e-3
# LeRobot's writer takes the variance as mean(x^2) - mean(x)^2 in float32, running over batches: a
# constant column gets a std of ~sqrt(ulps * x^2), not 0. Allowed variance difference as a fraction of
# mean(x^2) (clean releases reach 1e-5, about 80 float32 ulps).
VARIANCE_ROUNDING = 2e-5
# Slack (m) around the robot model's gripper opening, so a gripper at its end stop is not a finding.
GRIPPER_RANGE_MARGIN = 0.005
# Dimension names that mark a gripper (or its fingers' opening), whose command is an open/close target.
GRIPPER_NAME_PARTS = ("gripper", "finger", "width")
# Feature names that mark a mask or flag column: False almost everywhere in clean data, by design.
FLAG_NAME_PARTS = ("mask", "_is_pad", "flag")


@dataclass(frozen=True)
class RobotLimits:
    """The robot model's joint position limits (rad), base to tip, as the simulator's MJCF declares them."""

    name: str
    joint_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    max_velocity: np.ndarray  # rad/s
    gripper_max_width: float | None = None  # m, the fingers' full opening


@dataclass(frozen=True)
class AuditContext:
    robot: RobotLimits | None = None


CheckFn = Callable[[AuditDataset, AuditContext], list[Finding]]


def _need_info(ds: AuditDataset) -> None:
    if ds.info is None:
        raise CheckNotApplicable(f"{INFO} could not be read")


def _need_lerobot(ds: AuditDataset) -> None:
    _need_info(ds)
    if ds.format != LEROBOT_V3:
        raise CheckNotApplicable(f"a {ds.format} source has no LeRobot metadata (meta/, index columns, mp4 files)")


def _need_episodes(ds: AuditDataset) -> None:
    _need_info(ds)
    if not ds.episodes:
        raise CheckNotApplicable("no episode rows could be read from data/")


def _median_of_sorted(ordered: np.ndarray) -> np.ndarray:
    """np.median along the last axis of rows already sorted along it (no NaN), the same floats."""
    n = ordered.shape[-1]
    if n % 2:
        return ordered[..., n // 2]
    return (ordered[..., n // 2 - 1] + ordered[..., n // 2]) / 2


def _quantile_of_sorted(ordered: np.ndarray, q: float) -> np.ndarray:
    """np.quantile(values, q, axis=-1) (its default linear method) of rows already sorted along the last axis,
    the same floats: the two order statistics around q * (n - 1) and numpy's own interpolation between them.
    Taken from a sort the caller needed anyway, without np.quantile's partition and per-call overhead."""
    n = ordered.shape[-1]
    virtual = q * (n - 1)
    below = int(np.floor(virtual))
    above = min(below + 1, n - 1)
    a, b, t = ordered[..., below], ordered[..., above], virtual - below
    # numpy's _lerp: from the nearer end, so t = 1 gives b exactly.
    return b - (b - a) * (1 - t) if t >= 0.5 else a + (b - a) * t


def finite_median(values: np.ndarray, axis: int = -1) -> np.ndarray:
    """np.median of values without NaN (the same floats), without the NaN check in np.median that imports
    numpy.ma (~17 ms, a quarter of an audit's own time)."""
    ordered = np.moveaxis(np.sort(values, axis=axis), axis, -1)
    if ordered.shape[-1] == 0:
        return np.full(ordered.shape[:-1], np.nan)
    return _median_of_sorted(ordered)


def _feature_episodes(ds: AuditDataset, key: str) -> list[Episode]:
    return [ep for _, ep in sorted(ds.episodes.items()) if key in ep.features]


def _dimension_names(feature: dict) -> list[str] | None:
    """A feature's per-dimension names: a list, or LeRobot v2's ``{"motors": [...]}`` with one list."""
    names = feature.get("names")
    if isinstance(names, dict) and len(names) == 1:
        names = next(iter(names.values()))
    if isinstance(names, list) and len(names) == feature_width(feature) and all(isinstance(n, str) for n in names):
        return names
    return None


@dataclass(frozen=True)
class DimensionRoles:
    """Which dimensions of an arm feature are joints and which the gripper; other dimensions are neither.

    ``joints`` lists dimensions in the robot model's joint order when there is a model, so ``joints[j]``
    holds the model's joint j.
    """

    joints: list[int]
    gripper: list[int]


def dimension_roles(ds: AuditDataset, key: str, robot: RobotLimits | None) -> DimensionRoles:
    """Joints: dimensions named like the model's joints, else the first ``dof`` that are not a gripper.

    Gripper: a name holding "gripper", "finger" or "width", or without names, the dimensions beyond the
    model's joints. Without a model, every dimension not named as a gripper counts as a joint.
    """
    feature = ds.features.get(key) or {}
    width = feature_width(feature)
    names = _dimension_names(feature)
    if names is None:
        dof = len(robot.joint_names) if robot else width
        return DimensionRoles(joints=list(range(min(dof, width))), gripper=list(range(dof, width)))
    lowered = [n.lower() for n in names]
    gripper = [i for i, n in enumerate(lowered) if any(p in n for p in GRIPPER_NAME_PARTS)]
    others = [i for i in range(width) if i not in gripper]
    if robot is None:
        return DimensionRoles(joints=others, gripper=gripper)
    by_name = {n: i for i, n in enumerate(lowered)}
    named = [by_name.get(j.lower()) for j in robot.joint_names]
    if all(i is not None for i in named):
        return DimensionRoles(joints=named, gripper=gripper)
    # Names of another convention (e.g. "panda_joint1"): the model's joints are the first non-gripper dims.
    return DimensionRoles(joints=others[:len(robot.joint_names)], gripper=gripper)


def _gripper_dims(ds: AuditDataset, key: str, robot: RobotLimits | None) -> list[int]:
    """Gripper dimensions of any feature: by position only in the arm's state and action, else by name."""
    if key in (STATE, ACTION):
        return dimension_roles(ds, key, robot).gripper
    names = _dimension_names(ds.features.get(key) or {}) or []
    return [i for i, n in enumerate(names) if any(p in n.lower() for p in GRIPPER_NAME_PARTS)]


def is_flag_feature(key: str, feature: dict) -> bool:
    """Boolean masks, ``*_is_pad`` and flag columns: all False in clean data is their normal state."""
    name = key.lower()
    return feature.get("dtype") == "bool" or any(p in name for p in FLAG_NAME_PARTS)


def is_code_feature(feature: dict) -> bool:
    """Integer columns (mode codes, indices): constant over an episode by design, not a stalled sensor."""
    return str(feature.get("dtype", "")).startswith(("int", "uint"))


def is_policy_feature(key: str) -> bool:
    """Observations and actions are what a policy reads and imitates; other columns are bookkeeping."""
    return key == ACTION or key.startswith("observation.")


# ------------------------------------------------------------------------------------------------ structure


def check_schema(ds: AuditDataset, ctx: AuditContext) -> list[Finding]:
    """Data files vs info.json features: missing or undeclared columns, dtype and width."""
    _need_info(ds)
    _need_lerobot(ds)
    if not ds.data_schemas:
        raise CheckNotApplicable("no data file could be read")
    findings = []
    declared = {k: f for k, f in ds.features.items() if isinstance(f, dict) and f.get("dtype") != "video"}
    for file, schema in ds.data_schemas.items():
        names = set(schema.names)
        for key, feature in declared.items():
            if key not in names:
                findings.append(Finding("schema.column_missing", Severity.ERROR,
                                        "feature declared in meta/info.json has no column", file=file, feature=key))
                continue
            arrow_type = schema.field(key).type
            value_type, width = arrow_type, 1
            if hasattr(arrow_type, "value_type"):
                value_type = arrow_type.value_type
                width = getattr(arrow_type, "list_size", None)
            dtype = str(feature.get("dtype"))
            kind = np.dtype(value_type.to_pandas_dtype()).kind if hasattr(value_type, "to_pandas_dtype") else "O"
            if dtype in DTYPE_KINDS and kind not in DTYPE_KINDS[dtype]:
                findings.append(Finding("schema.dtype", Severity.ERROR, f"column holds {value_type}, info.json "
                                        f"says {dtype}", file=file, feature=key,
                                        evidence={"stored": str(value_type), "declared": dtype}))
            expected = feature_width(feature)
            if width is not None and dtype not in CAMERA_DTYPES and width != expected:
                findings.append(Finding("schema.shape", Severity.ERROR, f"width {width}, info.json shape "
                                        f"{feature.get('shape')} says {expected}", file=file, feature=key,
                                        evidence={"stored": width, "declared": expected}))
        for extra in sorted(names - set(ds.features)):
            findings.append(Finding("schema.undeclared_column", Severity.WARNING,
                                    "column not declared in meta/info.json features", file=file, feature=extra))
    return findings


def check_episode_ledger(ds: AuditDataset, ctx: AuditContext) -> list[Finding]:
    """meta/episodes and info.json totals vs the rows actually in data/."""
    _need_episodes(ds)
    _need_lerobot(ds)
    if not ds.episode_meta:
        raise CheckNotApplicable("meta/episodes could not be read")
    findings = []
    info = ds.info or {}
    for ep, meta in sorted(ds.episode_meta.items()):
        rows = ds.episodes.get(ep)
        if rows is None:
            findings.append(Finding("episodes.ledger", Severity.ERROR, "episode listed in meta/episodes has no "
                                    "rows in data/", file=meta["_file"], episode=ep, feature="episode_index"))
            continue
        if meta.get("length") is not None and int(meta["length"]) != rows.length:
            findings.append(Finding("episodes.ledger", Severity.ERROR, f"{rows.length} rows in {rows.data_file}, "
                                    f"meta/episodes says length {meta['length']}", file=meta["_file"], episode=ep,
                                    feature="length", evidence={"rows": rows.length, "length": int(meta["length"])}))
        lo, hi = meta.get("dataset_from_index"), meta.get("dataset_to_index")
        if rows.global_index is not None and lo is not None and hi is not None and rows.length and (
                int(rows.global_index.min()) != int(lo) or int(rows.global_index.max()) + 1 != int(hi)):
            findings.append(Finding("episodes.ledger", Severity.ERROR, f"index spans {int(rows.global_index.min())}"
                                    f"..{int(rows.global_index.max()) + 1}, meta/episodes says {lo}..{hi}",
                                    file=meta["_file"], episode=ep, feature="dataset_from_index"))
        if rows.length == 0:
            findings.append(Finding("episodes.empty", Severity.ERROR, "episode has no frames", file=meta["_file"],
                                    episode=ep))
    for ep in sorted(set(ds.episodes) - set(ds.episode_meta)):
        findings.append(Finding("episodes.ledger", Severity.ERROR, "rows of an episode absent from meta/episodes",
                                file=ds.episodes[ep].data_file, episode=ep, feature="episode_index"))
    total_rows = sum(e.length for e in ds.episodes.values())
    for key, actual in (("total_episodes", len(ds.episode_meta)), ("total_frames", total_rows)):
        declared = info.get(key)
        if isinstance(declared, int) and declared != actual:
            findings.append(Finding("episodes.ledger", Severity.ERROR, f"info.json says {declared}, the dataset "
                                    f"holds {actual}", file=INFO, feature=key,
                                    evidence={"declared": declared, "actual": actual}))
    template = info.get("data_path")
    if template:
        referenced = set()
        for meta in ds.episode_meta.values():
            try:
                referenced.add(template.format(chunk_index=int(meta["data/chunk_index"]),
                                               file_index=int(meta["data/file_index"])))
            except (KeyError, TypeError, ValueError):
                pass
        for file in sorted(set(ds.data_files) - referenced):
            findings.append(Finding("structure.orphan_data_file", Severity.WARNING, "data file referenced by no "
                                    "episode in meta/episodes", file=file))
        for file in sorted(referenced - set(ds.data_files)):
            findings.append(Finding("structure.data_missing", Severity.ERROR, "data file referenced by "
                                    "meta/episodes does not exist", file=file))
    return findings


def check_index_contiguity(ds: AuditDataset, ctx: AuditContext) -> list[Finding]:
    """frame_index is 0..n-1 in every episode; the global index runs on without gaps or repeats."""
    _need_episodes(ds)
    _need_lerobot(ds)
    findings = []
    for ep, rows in sorted(ds.episodes.items()):
        if rows.frame_index is None:
            findings.append(Finding("index.frame_index", Severity.ERROR, "no frame_index column",
                                    file=rows.data_file, episode=ep, feature="frame_index"))
        else:
            bad = np.flatnonzero(rows.frame_index != np.arange(len(rows.frame_index)))
            if len(bad):
                findings.append(Finding("index.frame_index", Severity.ERROR, f"frame_index is not 0..{rows.length - 1}"
                                        f" (first break at row {bad[0]}: {int(rows.frame_index[bad[0]])})",
                                        file=rows.data_file, episode=ep, feature="frame_index",
                                        evidence={"rows_off": len(bad), "first_row": int(bad[0])}))
        if rows.global_index is not None and len(rows.global_index) > 1:
            steps = np.diff(rows.global_index)
            bad = np.flatnonzero(steps != 1)
            if len(bad):
                findings.append(Finding("index.global_index", Severity.ERROR, f"index steps by "
                                        f"{int(steps[bad[0]])} at row {bad[0] + 1}", file=rows.data_file, episode=ep,
                                        feature="index", evidence={"breaks": len(bad)}))
    return findings


# ------------------------------------------------------------------------------------------------ time


def _motion_feature(ds: AuditDataset) -> str | None:
    """The feature whose steps tell how far the robot moved between rows: the state, else the action."""
    numeric = ds.numeric_features()
    return next((k for k in (STATE, ACTION) if k in numeric), None)


def _unit_steps(values: np.ndarray) -> np.ndarray | None:
    """Steps per dimension in units of that dimension's median |step|, so mm, degrees and a gripper register
    weigh alike; dimensions that mostly hold still (median |step| 0) are left out."""
    steps = np.diff(values, axis=0)
    scale = finite_median(np.abs(steps), axis=0)
    keep = scale > 0
    return steps[:, keep] / scale[keep] if keep.any() else None


def classify_gap(steps: np.ndarray, i: int, periods: float, gaps: set[int]) -> tuple[str, float]:
    """("drop" | "clock_jump" | "unclear", motion across step ``i`` in periods of the local velocity).

    The local velocity is the mean of the neighbouring steps (other gaps left out). A drop of k periods moves
    the robot ~k velocities across the gap, a clock jump ~one. When (k - 1) velocities are not clearly above
    the neighbours' scatter (the robot is nearly still, or noisy), the two cannot be told apart.
    """
    before = [j for j in range(max(0, i - LOCAL_STEPS), i) if j not in gaps]
    after = [j for j in range(i + 1, min(len(steps), i + LOCAL_STEPS + 1)) if j not in gaps]
    if len(before) < 2 or len(after) < 2:  # a one-sided velocity is biased wherever the robot speeds up
        return "unclear", float("nan")
    near = steps[before + after]
    velocity = near.mean(axis=0)
    speed = float(np.linalg.norm(velocity))
    scatter = float(np.sqrt(np.mean(np.sum((near - velocity) ** 2, axis=1))))
    moved = float(steps[i] @ velocity / speed ** 2) if speed > 0 else float("nan")
    if speed == 0 or (periods - 1) * speed < GAP_SEPARATION * scatter:
        return "unclear", moved
    one = np.linalg.norm(steps[i] - velocity)
    many = np.linalg.norm(steps[i] - periods * velocity)
    return ("drop" if many < one else "clock_jump"), moved


def check_timestamps(ds: AuditDataset, ctx: AuditContext) -> list[Finding]:
    """Monotonic timestamps, period vs fps, and each gap told apart: a drop or a clock jump.

    A drop loses frames, so the robot moved k periods' worth across a k-period gap; a clock jump only
    moves the timestamps, so the motion across it is one period's worth.
    """
    _need_episodes(ds)
    fps = ds.fps
    if fps is None:
        raise CheckNotApplicable("info.json fps is missing or invalid")
    period = 1.0 / fps
    motion_key = _motion_feature(ds)
    findings = []
    for ep, rows in sorted(ds.episodes.items()):
        t = rows.timestamp
        if t is None:
            findings.append(Finding("time.missing", Severity.ERROR, "no timestamp column", file=rows.data_file,
                                    episode=ep, feature="timestamp"))
            continue
        if len(t) < 2:
            continue
        dt = np.diff(t)
        where = dict(file=rows.data_file, episode=ep, feature="timestamp")
        if abs(t[0]) > 0.5 * period:
            findings.append(Finding("time.start_offset", Severity.WARNING, f"first timestamp {t[0]:.4f} s, LeRobot "
                                    "episodes start at 0", evidence={"t0_s": float(t[0])}, **where))
        backwards = np.flatnonzero(dt <= 0)
        if len(backwards):
            findings.append(Finding("time.non_monotonic", Severity.ERROR, f"{len(backwards)} timestamp step(s) not "
                                    f"increasing (first at frame {backwards[0] + 1}: {dt[backwards[0]]:+.4f} s)",
                                    evidence={"frames": (backwards + 1).tolist()[:20]}, **where))
        regular = dt[(dt > 0) & (dt < GAP_PERIODS * period)]
        if len(regular) >= 3:
            # The mean of the regular steps is the clock's rate; a median would pick one mode of jittery steps.
            mean = float(np.mean(regular))
            if abs(mean - period) > PERIOD_TOLERANCE * period:
                findings.append(Finding("time.period", Severity.ERROR, f"mean step {mean * 1e3:.2f} ms, "
                                        f"info.json fps {fps:g} means {period * 1e3:.2f} ms",
                                        evidence={"mean_step_s": mean, "period_s": period}, **where))
            # Around the mean step, so a wrong fps is one finding (period), not two.
            jitter = float(np.mean(np.abs(regular - mean)))
            if jitter > JITTER_FRACTION * period:
                findings.append(Finding("time.jitter", Severity.WARNING, f"steps vary by {jitter * 1e3:.2f} ms on "
                                        "average around their mean", evidence={"mean_jitter_s": jitter},
                                        **where))
        gaps = np.flatnonzero(dt >= GAP_PERIODS * period)
        if not len(gaps):
            drift = float(np.max(np.abs((t - t[0]) - np.arange(len(t)) * period)))
            if not len(backwards) and drift > 0.5 * period and not any(
                    f.check == "time.period" and f.episode == ep for f in findings):
                findings.append(Finding("time.drift", Severity.WARNING, f"timestamps drift {drift * 1e3:.1f} ms off "
                                        "the 1/fps grid by the end: video frames looked up by timestamp go astray",
                                        evidence={"max_drift_s": drift}, **where))
            continue
        motion = rows.features.get(motion_key) if motion_key else None
        steps = _unit_steps(motion) if motion is not None and np.all(np.isfinite(motion)) else None
        drops, jumps, unclassified = [], [], []
        for i in gaps.tolist():
            periods = float(dt[i] / period)
            entry = {"frame": i + 1, "gap_periods": round(periods, 2)}
            if steps is None:
                unclassified.append(entry)
                continue
            kind, moved = classify_gap(steps, i, periods, set(gaps.tolist()))
            entry["motion_periods"] = round(moved, 2) if np.isfinite(moved) else None
            {"drop": drops, "clock_jump": jumps, "unclear": unclassified}[kind].append(entry)
        if drops:
            lost = int(sum(round(d["gap_periods"]) - 1 for d in drops))
            findings.append(Finding("time.dropped_frames", Severity.ERROR, f"{len(drops)} gap(s), ~{lost} frame(s) "
                                    f"lost: the motion across each gap matches its length (first at frame "
                                    f"{drops[0]['frame']})", evidence={"gaps": drops, "motion_feature": motion_key},
                                    **where))
        if jumps:
            findings.append(Finding("time.clock_jump", Severity.ERROR, f"{len(jumps)} timestamp jump(s) with only "
                                    f"one period's motion: the clock moved, no frame was lost (first at frame "
                                    f"{jumps[0]['frame']})", evidence={"jumps": jumps, "motion_feature": motion_key},
                                    **where))
        if unclassified:
            findings.append(Finding("time.gap", Severity.ERROR, f"{len(unclassified)} timestamp gap(s) where the "
                                    "motion cannot tell a drop from a clock jump (robot nearly still, or no motion "
                                    f"feature; first at frame {unclassified[0]['frame']})",
                                    evidence={"gaps": unclassified, "motion_feature": motion_key},
                                    **where))
    return findings


# ------------------------------------------------------------------------------------------------ values


def check_finite(ds: AuditDataset, ctx: AuditContext) -> list[Finding]:
    """NaN or Inf in any numeric feature."""
    _need_episodes(ds)
    findings = []
    for ep, rows in sorted(ds.episodes.items()):
        for key, values in rows.features.items():
            bad = ~np.isfinite(values)
            if bad.any():
                frames = np.flatnonzero(bad.any(axis=1))
                findings.append(Finding("values.non_finite", Severity.ERROR, f"{int(np.isnan(values).sum())} NaN, "
                                        f"{int(np.isinf(values).sum())} Inf in {len(frames)} frame(s) (first frame "
                                        f"{frames[0]})", file=rows.data_file, episode=ep, feature=key,
                                        evidence={"frames": frames.tolist()[:20],
                                                  "dims": np.flatnonzero(bad.any(axis=0)).tolist()}))
    return findings


def _dimensions_as_rows(blocks: list[np.ndarray]) -> np.ndarray:
    """Row blocks of (frames, dims) joined as one contiguous (dims, frames) array.

    numpy reduces along a contiguous axis many times faster than down the columns of a narrow row-major
    array (a mean over 14k rows of 8 columns: 20 us against 9 ms).
    """
    return np.ascontiguousarray(np.concatenate(blocks).T)


def _longest_constant_run(values: np.ndarray) -> int:
    if not len(values):
        return 0
    same = np.all(values[1:] == values[:-1], axis=1)
    # Runs of repeated rows, from where the "same as the previous row" flag switches on and off.
    edges = np.diff(np.concatenate(([0], same.view(np.int8), [0])))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return int((ends - starts).max()) + 1 if len(starts) else 1


def _watched_for_stalls(ds: AuditDataset, key: str) -> bool:
    """Masks, flags and integer codes hold one value for long stretches by design: only measurements count."""
    feature = ds.features.get(key) or {}
    return not (is_flag_feature(key, feature) or is_code_feature(feature))


def check_frozen(ds: AuditDataset, ctx: AuditContext) -> list[Finding]:
    """A feature repeating the same row for most of an episode (a stalled publisher), and dead dimensions.

    Masks, flags and integer codes are not looked at. On observations and actions a stall is a warning; on
    other columns (diagnostics that may well be constant, like a bound or a zero correction) only a note.
    """
    _need_episodes(ds)
    findings = []
    for ep, rows in sorted(ds.episodes.items()):
        for key, values in rows.features.items():
            if len(values) < MIN_FRAMES_FOR_MOTION or not _watched_for_stalls(ds, key):
                continue
            run = _longest_constant_run(values)
            if run >= FROZEN_FRACTION * len(values):
                findings.append(Finding("values.frozen", Severity.WARNING if is_policy_feature(key) else
                                        Severity.INFO, f"the same value for {run} of {len(values)} frames",
                                        file=rows.data_file, episode=ep, feature=key,
                                        evidence={"longest_run": run, "frames": len(values)}))
    for key in ds.numeric_features():
        episodes = _feature_episodes(ds, key)
        if len(episodes) < 2 or not _watched_for_stalls(ds, key):
            continue
        values = _dimensions_as_rows([e.features[key] for e in episodes])
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN dimension is dead either way
            highest, lowest = np.nanmax(values, axis=1), np.nanmin(values, axis=1)
            dead = np.flatnonzero(highest == lowest)
            at_bound = np.maximum((values == highest[:, None]).mean(1), (values == lowest[:, None]).mean(1))
        # A gripper resting on its end stop is what a gripper does: only the other live dimensions count.
        bounded = set(_gripper_dims(ds, key, ctx.robot))
        live = [int(j) for j in np.setdiff1d(np.arange(len(values)), dead) if int(j) not in bounded]
        pinned = [j for j in live if at_bound[j] >= SATURATED_FRACTION]
        if pinned:
            # A note, not a warning: holding a waypoint or an end stop looks the same without limits.
            findings.append(Finding("values.saturated", Severity.INFO, f"dimension(s) {pinned} sit on their "
                                    f"extreme value in >= {SATURATED_FRACTION:.0%} of frames (clipped?)", feature=key,
                                    evidence={"dims": pinned,
                                              "fraction": [round(float(at_bound[j]), 3) for j in pinned]}))
        if len(dead):
            findings.append(Finding("values.dead_dimension", Severity.WARNING if is_policy_feature(key) else
                                    Severity.INFO, f"dimension(s) {dead.tolist()} hold one constant value in "
                                    "every episode", feature=key, evidence={"dims": dead.tolist()}))
    return findings


# Compare-exchange pairs that sort 8 values (Batcher's odd-even merge sort).
SORT_8 = ((0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (1, 2), (5, 6), (0, 4), (3, 7), (1, 5),
          (2, 6), (1, 4), (3, 6), (2, 4), (3, 5), (3, 4))


def _neighbour_median(steps: np.ndarray) -> np.ndarray:
    """Per dimension (row) and step, the median of the LOCAL_STEPS steps on each side (the step itself left
    out), the episode's first and last steps repeated beyond its ends.

    The 8 neighbours are 8 shifted views, put in order by a sorting network of elementwise min/max: the same
    values as np.median over sliding windows, bit for bit, at a sixth of the cost (its partition dominated
    the whole check).
    """
    n = steps.shape[1]
    padded = np.concatenate([np.repeat(steps[:, :1], LOCAL_STEPS, axis=1), steps,
                             np.repeat(steps[:, -1:], LOCAL_STEPS, axis=1)], axis=1)
    sides = [padded[:, k:k + n] for k in range(2 * LOCAL_STEPS + 1) if k != LOCAL_STEPS]
    assert len(sides) == 8, "the sorting network is written for 4 steps on each side"
    for i, j in SORT_8:
        sides[i], sides[j] = np.minimum(sides[i], sides[j]), np.maximum(sides[i], sides[j])
    return (sides[3] + sides[4]) / 2


def _velocity_step_limits(ds: AuditDataset, roles: DimensionRoles, robot: RobotLimits | None) -> np.ndarray | None:
    """Per joint dimension (in ``roles.joints`` order), the largest step one period allows, with slack."""
    fps = ds.fps
    if robot is None or not fps or len(roles.joints) != len(robot.joint_names):
        return None
    return VELOCITY_LIMIT_SLACK * robot.max_velocity / fps


def check_spikes(ds: AuditDataset, ctx: AuditContext) -> list[Finding]:
    """Teleports and velocity spikes in the joints: a step far beyond its neighbours' and the episode's
    typical step (gaps excluded) and, with a robot model, beyond what the joint's velocity limit allows.

    Gripper dimensions are left out: an open/close command, and the fingers following it, step by design.
    """
    _need_episodes(ds)
    fps = ds.fps
    findings = []
    for key in (k for k in (STATE, ACTION) if k in ds.numeric_features()):
        roles = dimension_roles(ds, key, ctx.robot)
        if not roles.joints:
            continue
        physical = _velocity_step_limits(ds, roles, ctx.robot)
        for rows in _feature_episodes(ds, key):
            values = rows.features[key][:, roles.joints]
            if len(values) < MIN_FRAMES_FOR_MOTION or not np.all(np.isfinite(values)):
                continue
            # Dimensions as rows (channel-major): medians and quantiles run along contiguous memory.
            steps = np.abs(np.diff(np.ascontiguousarray(values.T), axis=1))
            if rows.timestamp is not None and fps and len(rows.timestamp) == len(values):
                # Speed per period, so a genuine drop's long step is not called a spike.
                steps = steps / np.clip(np.diff(rows.timestamp) * fps, 1.0, None)
            ordered = np.sort(steps, axis=1)  # the median and the quantile from one sort
            median = _median_of_sorted(ordered)
            # Against the neighbouring steps too: a robot that moves faster for a while is not spiking.
            limit = SPIKE_FACTOR * np.maximum(_neighbour_median(steps),
                                              _quantile_of_sorted(ordered, SPIKE_SCALE_QUANTILE)[:, None])
            if physical is not None:
                # Far above the typical step but within what the joint can do is a fast move, not a defect.
                limit = np.maximum(limit, physical[:, None])
            # Dimensions that mostly hold still step legitimately when they do move: only moving ones count.
            moving = median > 0
            spiking = (steps > limit) & moving[:, None]
            frames = np.flatnonzero(spiking.any(axis=0))
            if len(frames):
                dims = [roles.joints[j] for j in np.flatnonzero(spiking.any(axis=1))]
                worst = float((steps[spiking] / limit[spiking]).max())
                beyond = f"{SPIKE_FACTOR:g}x the dimension's typical step" + (
                    f" and {VELOCITY_LIMIT_SLACK:g}x {ctx.robot.name}'s joint velocity limit" if physical is not None
                    else "")
                findings.append(Finding("motion.spike", Severity.ERROR, f"{len(frames)} step(s) beyond {beyond} in "
                                        f"dim(s) {dims}; first into frame {frames[0] + 1}", file=rows.data_file,
                                        episode=rows.index, feature=key,
                                        evidence={"frames": (frames + 1).tolist()[:20], "dims": dims,
                                                  "worst_step_over_limit": round(worst, 2)}))
    return findings


def _median3(values: np.ndarray) -> np.ndarray:
    """Running median of three samples along each row (channels as rows): a one-frame teleport must not
    decide how channels correlate."""
    padded = np.concatenate([values[:, :1], values, values[:, -1:]], axis=1)
    before, here, after = padded[:, :-2], padded[:, 1:-1], padded[:, 2:]
    # The middle of three, as np.median picks it, without its partition (the costliest step of the check).
    return np.maximum(np.minimum(before, here), np.minimum(np.maximum(before, here), after))


def _standardised(x: np.ndarray) -> np.ndarray:
    """Each row of x centred and scaled to unit standard deviation (+1e-12, so a constant row stays 0)."""
    mean = np.add.reduce(x, axis=1) / x.shape[1]
    centred = x - mean[:, None]
    std = np.sqrt(np.add.reduce(centred * centred, axis=1) / x.shape[1])
    return centred / (std[:, None] + 1e-12)


def _best_lag_correlation(action: np.ndarray, state: np.ndarray) -> np.ndarray | None:
    """corr(action_i[t], state_k[t + lag]) at the lag (action leading) where the channels line up best.

    Channels are rows (channel-major, so every reduction runs along contiguous memory). Levels, not steps:
    LeRobot arm actions are absolute joint targets, and steps would amplify the noise. Samples where the
    action repeats its previous one (a frozen publisher) say nothing about the pairing.
    """
    action, state = _median3(action), _median3(state)
    live = np.flatnonzero(np.r_[True, np.any(np.diff(action, axis=1) != 0, axis=0)])
    frames = state.shape[1]
    best, best_score = None, -np.inf
    a, a_frames = None, -1
    for lag in range(0, MAX_RESPONSE_LAG + 1):
        t = live[live + lag < frames]
        if len(t) < 2 * MIN_FRAMES_FOR_MOTION:
            break
        if len(t) != a_frames:  # the action samples change only when a lag pushes live ones past the end
            # np.take, not action[:, t]: an index array on the last axis gives a column-major copy, whose
            # row reductions run several times slower (np.compress likewise for masks below).
            a, a_frames = _standardised(np.take(action, t, axis=1)), len(t)
        s = _standardised(np.take(state, t + lag, axis=1))
        corr = a @ s.T / len(t)
        # Best match per action channel, whichever state dimension and sign: lines up permuted or flipped
        # channels as well as correct ones.
        score = float(np.sum(np.max(np.abs(corr), axis=1)))
        if score > best_score:
            best, best_score = corr, score
    return best


def check_action_state(ds: AuditDataset, ctx: AuditContext) -> list[Finding]:
    """Each action channel should drive its own state dimension the same way round.

    Sign flip: the channel's strongest response is its own state dimension, moving against it.
    Permutation: an action channel follows another state dimension much better than its own.
    """
    _need_episodes(ds)
    feats = ds.features
    if STATE not in feats or ACTION not in feats:
        raise CheckNotApplicable(f"needs both {STATE!r} and {ACTION!r}")
    if feature_width(feats[STATE]) != feature_width(feats[ACTION]):
        raise CheckNotApplicable(f"{STATE} and {ACTION} differ in width: no channel-to-channel pairing")
    names_s, names_a = feats[STATE].get("names"), feats[ACTION].get("names")
    if isinstance(names_s, list) and isinstance(names_a, list) and names_s != names_a:
        raise CheckNotApplicable(f"{STATE} and {ACTION} name different channels")
    # Joints only: a gripper's state (an opening) answers its command (an open/close target) in other units
    # and the other way round, by design.
    joints = dimension_roles(ds, STATE, ctx.robot).joints
    if not joints:
        raise CheckNotApplicable(f"{STATE} has no joint dimensions")
    findings = []
    for rows in _feature_episodes(ds, STATE):
        action, state = rows.features.get(ACTION), rows.features[STATE]
        if action is None or len(state) < 2 * MIN_FRAMES_FOR_MOTION:
            continue
        # Channel-major copies: numpy reduces a contiguous row many times faster than a narrow column.
        action, state = np.ascontiguousarray(action[:, joints].T), np.ascontiguousarray(state[:, joints].T)
        if not (np.all(np.isfinite(action)) and np.all(np.isfinite(state))):
            continue
        corr = _best_lag_correlation(action, state)
        if corr is None:
            continue
        moving = (np.std(np.diff(action, axis=1), axis=1) > 0) & (np.std(np.diff(state, axis=1), axis=1) > 0)
        own = np.diag(corr)
        where = dict(file=rows.data_file, episode=rows.index, feature=ACTION)
        swapped, flipped = {}, []
        for i in np.flatnonzero(moving).tolist():
            k = int(np.argmax(np.abs(corr[i])))
            if k == i and own[i] < -SIGN_FLIP_CORRELATION:
                flipped.append(i)
            elif k != i and abs(corr[i, k]) > SIGN_FLIP_CORRELATION and \
                    1 - corr[i, k] ** 2 < PERMUTATION_RESIDUAL_RATIO * (1 - own[i] ** 2):
                swapped[i] = k
        # Over the rows where the action changes: a frozen stretch says nothing about its units.
        live = np.r_[True, np.any(np.diff(action, axis=1) != 0, axis=0)]
        live_action, live_state = np.compress(live, action, axis=1), np.compress(live, state, axis=1)
        scale = np.std(live_action, axis=1) / (np.std(live_state, axis=1) + 1e-12)
        mismatched = [int(i) for i in np.flatnonzero(moving & ((scale > SCALE_RATIO) | (scale < 1 / SCALE_RATIO)))]
        # Columns of the joint subset are reported as the feature's own dimensions.
        if mismatched:
            dims = [joints[i] for i in mismatched]
            findings.append(Finding("action.scale_mismatch", Severity.ERROR, f"action dim(s) {dims} move on "
                                    "another scale than their state (units differ?)",
                                    evidence={"dims": dims,
                                              "std_ratio": [round(float(scale[i]), 3) for i in mismatched]}, **where))
        if swapped:
            pairs = {joints[i]: joints[k] for i, k in swapped.items()}
            findings.append(Finding("action.permuted", Severity.ERROR, "action channel(s) follow another state "
                                    f"dimension: {', '.join(f'{i}->{k}' for i, k in pairs.items())}",
                                    evidence={"action_to_state": {str(i): k for i, k in pairs.items()},
                                              "correlation": {str(joints[i]): round(float(corr[i, k]), 3)
                                                              for i, k in swapped.items()}}, **where))
        if flipped:
            dims = [joints[i] for i in flipped]
            findings.append(Finding("action.sign_flip", Severity.ERROR, f"action dim(s) {dims} anti-correlated "
                                    "with their own state response",
                                    evidence={"dims": dims,
                                              "correlation": [round(float(own[i]), 3) for i in flipped]}, **where))
    return findings


def check_joint_units(ds: AuditDataset, ctx: AuditContext) -> list[Finding]:
    """State joints against the robot model's limits: degrees stored for radians, a flipped sign, or overrun;
    the gripper's opening against the model's full opening (millimetres for metres, or a command stored)."""
    _need_episodes(ds)
    robot = ctx.robot
    if robot is None:
        raise CheckNotApplicable("no robot model: pass --robot panda|ur5e (info.json robot_type is not one)")
    if (ds.info or {}).get(STATE_KIND_KEY, "joint_positions") != "joint_positions":
        raise CheckNotApplicable(f"{STATE} holds {ds.info[STATE_KIND_KEY]}, not joint positions")
    roles = dimension_roles(ds, STATE, robot) if STATE in ds.features else DimensionRoles([], [])
    if len(roles.joints) < len(robot.joint_names):
        raise CheckNotApplicable(f"{STATE} is narrower than {robot.name}'s {len(robot.joint_names)} joints")
    lo, hi = robot.lower - JOINT_LIMIT_MARGIN, robot.upper + JOINT_LIMIT_MARGIN

    def inside(v: np.ndarray) -> np.ndarray:
        joints = np.ascontiguousarray(v.T)  # per-joint extremes along contiguous rows: several times faster
        return (joints.min(1) >= lo) & (joints.max(1) <= hi)

    findings = []
    for rows in _feature_episodes(ds, STATE):
        where = dict(file=rows.data_file, episode=rows.index, feature=STATE)
        findings += _gripper_range(rows.features[STATE][:, roles.gripper], roles.gripper, robot, where)
        q = rows.features[STATE][:, roles.joints]
        q = q[np.all(np.isfinite(q), axis=1)]
        if not len(q):
            continue
        out = ~inside(q)
        if not out.any():
            continue
        # Read as degrees only what no revolute joint reaches in radians: twice the joint's own reach.
        too_large = np.abs(q).max(0) > 2 * np.maximum(np.abs(robot.lower), np.abs(robot.upper))
        as_radians, negated = inside(np.deg2rad(q)) & too_large, inside(-q)
        # j counts the model's joints; evidence names the feature's dimension holding joint j.
        degrees = [int(j) for j in np.flatnonzero(out & as_radians)]
        flipped = [int(j) for j in np.flatnonzero(out & ~as_radians & negated)]
        overrun = [int(j) for j in np.flatnonzero(out & ~as_radians & ~negated)]
        span = {str(roles.joints[j]): [round(float(q[:, j].min()), 4), round(float(q[:, j].max()), 4)]
                for j in np.flatnonzero(out)}
        limits = {str(roles.joints[j]): [round(float(robot.lower[j]), 4), round(float(robot.upper[j]), 4)]
                  for j in np.flatnonzero(out)}
        for check, joints, why in (("units.degrees_for_radians", degrees, "in rad but inside them read as degrees"),
                                   ("units.sign_flip", flipped, "but inside them negated"),
                                   ("units.outside_joint_limits", overrun, "")):
            if joints:
                findings.append(Finding(check, Severity.ERROR, f"joint(s) {[robot.joint_names[j] for j in joints]} "
                                        f"outside {robot.name}'s limits" + (f" {why}" if why else ""),
                                        evidence={"dims": [roles.joints[j] for j in joints], "range": span,
                                                  "limits_rad": limits}, **where))
    return findings


def _gripper_range(width: np.ndarray, dims: list[int], robot: RobotLimits, where: dict) -> list[Finding]:
    """A gripper state is an opening between 0 and the model's full opening (m); outside it, it is in other
    units (mm) or holds something else (a command)."""
    if robot.gripper_max_width is None or not dims:
        return []
    width = width[np.all(np.isfinite(width), axis=1)]
    if not len(width):
        return []
    lo, hi = -GRIPPER_RANGE_MARGIN, robot.gripper_max_width + GRIPPER_RANGE_MARGIN
    out = [dims[i] for i in np.flatnonzero((width.min(0) < lo) | (width.max(0) > hi))]
    if not out:
        return []
    return [Finding("units.gripper_range", Severity.ERROR, f"gripper dim(s) {out} span "
                    f"{float(width.min()):.4g}..{float(width.max()):.4g}, {robot.name}'s gripper opens "
                    f"0..{robot.gripper_max_width:g} m (units differ?)",
                    evidence={"dims": out, "range": [float(width.min()), float(width.max())],
                              "max_width_m": robot.gripper_max_width}, **where)]


# ------------------------------------------------------------------------------------------------ stats / splits


def _moments(episodes: list[Episode], key: str, skip_nan: bool = False) -> dict[str, np.ndarray] | None:
    """mean/std/min/max over the episodes' rows; ``skip_nan``: over the known values of each dimension."""
    values = [e.features[key] for e in episodes if key in e.features and len(e.features[key])]
    if not values:
        return None
    v = _dimensions_as_rows(values)
    if not skip_nan:
        return {"mean": v.mean(1), "std": v.std(1), "min": v.min(1), "max": v.max(1)}
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN dimension has NaN moments either way
        return {"mean": np.nanmean(v, 1), "std": np.nanstd(v, 1), "min": np.nanmin(v, 1), "max": np.nanmax(v, 1)}


def _stats_match(stored: dict, computed: dict[str, np.ndarray]) -> bool | None:
    """Whether stored mean/std/min/max equal ``computed`` within STATS_TOLERANCE of the range (and the std
    within the writer's float32 rounding of the variance); None: unusable."""
    span = np.abs(computed["max"] - computed["min"])
    mean_square = computed["mean"].reshape(-1) ** 2 + computed["std"].reshape(-1) ** 2
    for stat in ("mean", "std", "min", "max"):
        if stat not in stored:
            return None
        try:
            s = np.asarray(stored[stat], dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            return None
        c = computed[stat].reshape(-1)
        if s.shape != c.shape:
            return False
        with np.errstate(invalid="ignore"):
            close = (np.abs(s - c) <= STATS_TOLERANCE * span + 1e-6) | (np.isnan(s) & np.isnan(c))
            if stat == "std":
                close |= np.abs(s ** 2 - c ** 2) <= VARIANCE_ROUNDING * mean_square
        if not np.all(close):
            return False
    return True


def _stats_of(stored: dict, episodes: list[Episode], key: str) -> bool | None:
    """Whether ``stored`` are these episodes' statistics, NaN counted (as LeRobot's writer does: NaN
    statistics) or NaN left out (a writer fitting only the known values)."""
    computed = _moments(episodes, key)
    if computed is None:
        return None
    match = _stats_match(stored, computed)
    if match is False and any(np.isnan(e.features[key]).any() for e in episodes if key in e.features):
        match = _stats_match(stored, _moments(episodes, key, skip_nan=True))
    return match


def check_stats(ds: AuditDataset, ctx: AuditContext) -> list[Finding]:
    """stats.json vs statistics recomputed over all episodes and over the declared train split.

    Normalisation statistics that match all episodes while held-out episodes exist were computed over
    the held-out split too: the test set leaked into training.
    """
    _need_episodes(ds)
    _need_lerobot(ds)
    if ds.stats is None:
        return [Finding("stats.missing", Severity.WARNING, "no usable meta/stats.json: a policy has no "
                        "normalisation statistics", file=STATS)]
    if not isinstance(ds.stats, dict):
        return [Finding("stats.missing", Severity.ERROR, "meta/stats.json is not an object", file=STATS)]
    findings = []
    all_eps = [e for _, e in sorted(ds.episodes.items())]
    train_ids = set(ds.splits().get("train", ds.episodes))
    train_eps = [e for e in all_eps if e.index in train_ids]
    held_out = len(train_eps) < len(all_eps)
    leaked, stale = [], []
    for key in ds.numeric_features():
        stored = ds.stats.get(key)
        if stored is None:
            findings.append(Finding("stats.feature_missing", Severity.WARNING, "feature has no entry in stats.json",
                                    file=STATS, feature=key))
            continue
        if not any(key in e.features and len(e.features[key]) for e in all_eps):
            continue
        findings += _quantile_order(stored, key)
        match_all = _stats_of(stored, all_eps, key)
        match_train = _stats_of(stored, train_eps, key) if train_eps else None
        if match_all is None:
            findings.append(Finding("stats.feature_missing", Severity.WARNING, "stats.json entry lacks "
                                    "mean/std/min/max", file=STATS, feature=key))
        elif held_out and match_all and not match_train:
            leaked.append(key)
        elif not (match_train if held_out else match_all):
            stale.append(key)
    if leaked:
        held = sorted(set(ds.episodes) - train_ids)
        findings.append(Finding("stats.heldout_leak", Severity.ERROR, f"stats.json of {leaked} match all episodes "
                                f"including the {len(held)} outside the train split, not the train split alone",
                                file=STATS, feature=leaked[0], evidence={"features": leaked, "held_out": held[:50],
                                                                         "splits": sorted(ds.splits())}))
    if stale:
        findings.append(Finding("stats.stale", Severity.ERROR, f"stats.json of {stale} match neither the train "
                                "split nor all episodes", file=STATS, feature=stale[0], evidence={"features": stale}))
    return findings


def _quantile_order(stored: dict, key: str) -> list[Finding]:
    order = [k for k in ("min", "q01", "q10", "q50", "q90", "q99", "max") if k in stored]
    if len(order) < 3:
        return []
    try:
        q = np.stack([np.asarray(stored[k], dtype=np.float64).reshape(-1) for k in order])
    except (TypeError, ValueError):
        return [Finding("stats.quantile_order", Severity.ERROR, "quantiles of unequal shape", file=STATS, feature=key)]
    bad = np.flatnonzero(np.any(np.diff(q, axis=0) < -1e-6, axis=0))
    if len(bad):
        return [Finding("stats.quantile_order", Severity.ERROR, f"{'<='.join(order)} violated in dim(s) "
                        f"{bad.tolist()}", file=STATS, feature=key, evidence={"dims": bad.tolist()})]
    return []


def check_episode_stats(ds: AuditDataset, ctx: AuditContext) -> list[Finding]:
    """Per-episode stats in meta/episodes vs that episode's rows (stale after an edit of the data)."""
    _need_episodes(ds)
    _need_lerobot(ds)
    if not ds.episode_meta:
        raise CheckNotApplicable("meta/episodes could not be read")
    if not any(k.startswith("stats/") for m in ds.episode_meta.values() for k in m):
        raise CheckNotApplicable("meta/episodes holds no per-episode stats")
    findings = []
    for ep, meta in sorted(ds.episode_meta.items()):
        rows = ds.episodes.get(ep)
        if rows is None:
            continue
        stale = []
        for key, values in rows.features.items():
            stored = {s: meta.get(f"stats/{key}/{s}") for s in ("mean", "std", "min", "max")}
            if any(v is None for v in stored.values()) or not len(values):
                continue
            if _stats_of(stored, [rows], key) is False:
                stale.append(key)
        if stale:
            findings.append(Finding("stats.episode_stale", Severity.WARNING, f"meta/episodes stats of {stale} do not "
                                    "match the episode's rows", file=meta["_file"], episode=ep, feature=stale[0],
                                    evidence={"features": stale}))
    return findings


def episode_content_hash(rows: Episode) -> str:
    """Digest of an episode's measurements (not its bookkeeping), so a copy under another index matches."""
    digest = hashlib.blake2b(digest_size=16)
    for key in sorted(rows.features):
        digest.update(key.encode())
        digest.update(np.ascontiguousarray(rows.features[key]).tobytes())
    return digest.hexdigest()


def check_duplicates(ds: AuditDataset, ctx: AuditContext) -> list[Finding]:
    """Episodes with identical content; one in two declared splits (or a copy across splits) leaks the test set."""
    _need_episodes(ds)
    splits = ds.splits()
    membership: dict[int, list[str]] = {}
    for name, eps in splits.items():
        for ep in eps:
            membership.setdefault(ep, []).append(name)
    findings = []
    for ep, names in sorted(membership.items()):
        if len(names) > 1:
            findings.append(Finding("splits.overlap", Severity.ERROR, f"episode declared in splits {names}",
                                    file=INFO, episode=ep, feature="splits", evidence={"splits": names}))
    groups: dict[str, list[int]] = {}
    for ep, rows in sorted(ds.episodes.items()):
        if rows.length:
            groups.setdefault(episode_content_hash(rows), []).append(ep)
    for digest, eps in groups.items():
        if len(eps) < 2:
            continue
        split_of = {ep: tuple(membership.get(ep, ["(none)"])) for ep in eps}
        across = len(set(split_of.values())) > 1
        findings.append(Finding("splits.duplicate_across" if across else "episodes.duplicate",
                                Severity.ERROR if across else Severity.WARNING,
                                f"episodes {eps} hold identical data" + (
                                    f" in different splits {sorted(set(s for v in split_of.values() for s in v))}"
                                    if across else ""), file=ds.episodes[eps[-1]].data_file, episode=eps[-1],
                                evidence={"episodes": eps, "content_hash": digest,
                                          "splits": {str(k): list(v) for k, v in split_of.items()}}))
    return findings


# ------------------------------------------------------------------------------------------------ video / tasks


def check_videos(ds: AuditDataset, ctx: AuditContext) -> list[Finding]:
    """Per episode: decoded frames of each camera within its from/to window vs its parquet rows.

    Where the data file is unreadable, the episode's length in meta/episodes stands in for its rows, so a
    truncated mp4 is still found.
    """
    _need_info(ds)
    _need_lerobot(ds)
    if not ds.camera_keys("video"):
        raise CheckNotApplicable("no video features declared")
    if not ds.segments:
        raise CheckNotApplicable("no episode video locations in meta/episodes")
    fps = ds.fps or 0.0
    tolerance = 0.5 / fps if fps else 1e-3
    findings = []
    for file, video in sorted(ds.videos.items()):
        key = next(s.key for s in ds.segments if s.file == file)
        if video.error:
            findings.append(Finding("video.undecodable", Severity.ERROR, video.error, file=file, feature=key,
                                    evidence={"frames_decoded": len(video.frame_times)}))
        declared = ds.features.get(key, {})
        names, shape = declared.get("names") or [], declared.get("shape") or []
        if video.size and len(shape) == 3 and {"height", "width"} <= set(names):
            expected = (int(shape[names.index("height")]), int(shape[names.index("width")]))
            if tuple(video.size) != expected:
                findings.append(Finding("video.resolution", Severity.ERROR, f"{video.size[1]}x{video.size[0]}, "
                                        f"info.json says {expected[1]}x{expected[0]}", file=file, feature=key))
        if video.fps and fps and abs(video.fps - fps) > 0.01 * fps:
            findings.append(Finding("video.fps", Severity.WARNING, f"stream rate {video.fps:g} fps, info.json "
                                    f"says {fps:g}", file=file, feature=key))
    for seg in ds.segments:
        video, rows = ds.videos.get(seg.file), ds.episodes.get(seg.episode)
        length = rows.length if rows is not None else ds.episode_meta.get(seg.episode, {}).get("length")
        if video is None or length is None:
            continue
        length = int(length)
        counted = "parquet rows" if rows is not None else "frames by meta/episodes length"
        t = video.frame_times
        count = int(np.count_nonzero((t >= seg.t_from - tolerance) & (t < seg.t_to - tolerance)))
        where = dict(file=seg.file, episode=seg.episode, feature=seg.key)
        if fps and abs(seg.t_from * fps - round(seg.t_from * fps)) > 0.1:
            findings.append(Finding("video.off_grid", Severity.WARNING, f"episode starts at {seg.t_from:.4f} s in "
                                    "the file, off the 1/fps grid: frames looked up by timestamp are ambiguous",
                                    **where))
        if count != length:
            findings.append(Finding("video.frame_count", Severity.ERROR, f"{count} video frame(s) in "
                                    f"[{seg.t_from:.3f}, {seg.t_to:.3f}) s, {length} {counted}",
                                    evidence={"video_frames": count, "parquet_rows": length}, **where))
        elif fps and abs((seg.t_to - seg.t_from) - length / fps) > tolerance:
            findings.append(Finding("video.window", Severity.WARNING, f"window {seg.t_to - seg.t_from:.3f} s, "
                                    f"{length} rows at {fps:g} fps last {length / fps:.3f} s", **where))
    return findings


def check_tasks(ds: AuditDataset, ctx: AuditContext) -> list[Finding]:
    """Every task_index row and every episode's task names resolve in meta/tasks.parquet."""
    _need_episodes(ds)
    _need_lerobot(ds)
    if ds.tasks is None:
        raise CheckNotApplicable(f"{TASKS} could not be read")
    findings = []
    known = set(ds.tasks)
    texts = set(ds.tasks.values())
    for ep, rows in sorted(ds.episodes.items()):
        if rows.task_index is None:
            continue
        unknown = sorted(set(np.unique(rows.task_index).astype(int).tolist()) - known)
        if unknown:
            findings.append(Finding("tasks.unknown_index", Severity.ERROR, f"task_index {unknown} not in {TASKS}",
                                    file=rows.data_file, episode=ep, feature="task_index",
                                    evidence={"unknown": unknown, "known": sorted(known)}))
    for ep, meta in sorted(ds.episode_meta.items()):
        missing = [t for t in (meta.get("tasks") or []) if t not in texts]
        if missing:
            findings.append(Finding("tasks.unknown_text", Severity.ERROR, f"tasks {missing} not in {TASKS}",
                                    file=meta["_file"], episode=ep, feature="tasks"))
    total = (ds.info or {}).get("total_tasks")
    if isinstance(total, int) and total != len(ds.tasks):
        findings.append(Finding("tasks.count", Severity.ERROR, f"info.json says {total} tasks, {TASKS} holds "
                                f"{len(ds.tasks)}", file=INFO, feature="total_tasks"))
    return findings


def check_episode_lengths(ds: AuditDataset, ctx: AuditContext) -> list[Finding]:
    """Episodes far shorter or longer than the rest (a recording cut off or left running)."""
    _need_episodes(ds)
    lengths = np.array([e.length for _, e in sorted(ds.episodes.items())], float)
    if len(lengths) < 5:
        raise CheckNotApplicable("fewer than 5 episodes: no length distribution")
    median = float(finite_median(lengths))
    sigma = 1.4826 * float(finite_median(np.abs(lengths - median)))
    findings = []
    for (ep, rows), n in zip(sorted(ds.episodes.items()), lengths):
        # Both: far out of the spread (which is 0 when most episodes share one length) and off by 2x.
        if abs(n - median) > 5 * sigma and (n < 0.5 * median or n > 2 * median):
            findings.append(Finding("episodes.length_outlier", Severity.WARNING, f"{int(n)} frames, median "
                                    f"{median:g}", file=rows.data_file, episode=ep,
                                    evidence={"frames": int(n), "median": median}))
    return findings


CHECKS: dict[str, CheckFn] = {
    "schema": check_schema,
    "episode_ledger": check_episode_ledger,
    "index_contiguity": check_index_contiguity,
    "timestamps": check_timestamps,
    "finite": check_finite,
    "frozen": check_frozen,
    "spikes": check_spikes,
    "action_state": check_action_state,
    "joint_units": check_joint_units,
    "stats": check_stats,
    "episode_stats": check_episode_stats,
    "duplicates": check_duplicates,
    "videos": check_videos,
    "tasks": check_tasks,
    "episode_lengths": check_episode_lengths,
}
