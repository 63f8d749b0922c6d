"""The release manifest of seed 000 section 7.3, one pure function per section.

Every figure is measured from the release's inputs: raw episode records (authority, safety, outcome,
evaluation, reset), raw action tables (projection, saturation), align's stream health, the calibration
registry, split manifests and gate reports. Where an input cannot supply a figure (an imported source
that recorded no authority stream, an episode no evaluator ran on) the figure is ``None`` or the episode
is listed as unknown, with the reason: a count of zero always means "measured, none".
"""

from __future__ import annotations

import hashlib
from collections import Counter
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from demogate.io import column_array, read_table, sha256_file
from schemas.aligned import AlignedEpisode
from schemas.calibration import CalibrationRegistry
from schemas.common import AuthorityState, SafetyEventKind
from schemas.gates import GateReport
from schemas.raw import EpisodeRecord
from schemas.release import (
    CALIBRATION_EPOCH_TABLE_FILE,
    TRAIN_STATS_DIR,
    AuthoritySummary,
    CalibrationManifest,
    CodeCount,
    Distribution,
    FeatureEntry,
    FeatureRange,
    GateEpisode,
    GateSummary,
    OutcomeSummary,
    ProjectionSummary,
    RecorderEntry,
    ReleaseCalibrationEpoch,
    ReleaseSplit,
    ResetSummary,
    SaturationSummary,
    StreamSummary,
)
from schemas.split import SplitManifest

CALIBRATION_CATEGORIES = ("robot", "teleoperator", "camera", "hand_eye")
# Segments that mean a person took over from (or corrected) the owner the episode started with.
ASSISTED_STATES = frozenset({AuthorityState.INTERVENTION_REQUESTED, AuthorityState.HUMAN_RECOVERY,
                             AuthorityState.HUMAN_CORRECTION, AuthorityState.RETURN_PENDING})
SOURCE_DIRS = ("stages", "schemas", "demogate")


# ---------------------------------------------------------------------------------------------------
# Observation/action dictionary: units, frames, shapes and ranges
# ---------------------------------------------------------------------------------------------------


class RangeAccumulator:
    """Running per-component min/max of every feature written: memory does not grow with the release."""

    def __init__(self) -> None:
        self._min: dict[str, np.ndarray] = {}
        self._max: dict[str, np.ndarray] = {}

    def update(self, key: str, values: np.ndarray, image: bool = False) -> None:
        values = np.asarray(values)
        if values.dtype == bool:
            values = values.astype(np.int8)
        # Rows are frames; an image (F, H, W, C) reduces to one range per channel.
        flat = values.reshape(-1, values.shape[-1]) if image else values.reshape(len(values), -1)
        if flat.dtype.kind == "f":
            flat = np.where(np.isfinite(flat), flat, np.nan)
            if not np.isfinite(flat).any():
                return
            lo, hi = np.nanmin(flat, axis=0), np.nanmax(flat, axis=0)
        else:
            lo, hi = flat.min(axis=0), flat.max(axis=0)
        self._widen(key, lo.astype(np.float64), hi.astype(np.float64))

    def merge(self, other: RangeAccumulator) -> None:
        """Take in the ranges ``other`` measured (e.g. over another shard's frames); min and max are exact, so
        the result does not depend on how the frames were split or in which order the parts are merged."""
        for key, lo in other._min.items():
            self._widen(key, lo, other._max[key])

    def _widen(self, key: str, lo: np.ndarray, hi: np.ndarray) -> None:
        if key in self._min:
            lo, hi = np.fmin(self._min[key], lo), np.fmax(self._max[key], hi)
        self._min[key], self._max[key] = lo, hi

    def measured(self, key: str) -> tuple[list[float] | None, list[float] | None]:
        if key not in self._min:
            return None, None
        return [float(v) for v in self._min[key]], [float(v) for v in self._max[key]]


def _declared(record: EpisodeRecord, stream: str, column: str) -> tuple[float, float] | None:
    try:
        return record.stream(stream).columns[column].range
    except KeyError:
        return None


def feature_limits(record: EpisodeRecord, features: dict[str, dict], joint_limits: np.ndarray | None,
                   joint_limit_source: str, n_epoch_entries: int, n_episodes: int
                   ) -> dict[str, tuple[list[float] | None, list[float] | None, str]]:
    """Declared or physical limit of each feature, per component: (min, max, source)."""
    n = len(record.joint_names)

    def joints_plus(stream: str, column: str):
        grip = _declared(record, stream, column)
        if joint_limits is None or grip is None:
            missing = "robot model joint limits" if joint_limits is None else f"declared range of {stream}.{column}"
            return None, None, f"unknown: no {missing} ({joint_limit_source})"
        return ([*map(float, joint_limits[:, 0]), float(grip[0])], [*map(float, joint_limits[:, 1]), float(grip[1])],
                f"{joint_limit_source} + declared range of {stream}.{column}")

    def declared(stream: str, column: str, width: int):
        rng = _declared(record, stream, column)
        if rng is None:
            return None, None, f"{stream}.{column} declares no range"
        return [float(rng[0])] * width, [float(rng[1])] * width, f"declared range of {stream}.{column}"

    limits = {
        "observation.state": joints_plus("gripper_state", "width"),
        "action": joints_plus("action.sent", "gripper_target"),
        "demogate.action_mapped": joints_plus("action.mapped", "gripper_target"),
        "demogate.action_raw": declared("teleop.raw", "axes", 6),
        "demogate.projection_delta": declared("action.sent", "projection_delta", n),
        "demogate.wrench": declared("force", "wrench", 6),
        "demogate.authority": ([0.0], [float(len(AuthorityState) - 1)], "AuthorityState codes"),
        "demogate.calibration_epoch": ([0.0], [float(n_epoch_entries - 1)],
                                       f"rows of {CALIBRATION_EPOCH_TABLE_FILE}"),
        "demogate.episode_uuid_index": ([0.0], [float(n_episodes - 1)], "rows of the episode map"),
    }
    out = {}
    for key, ft in features.items():
        if key in limits:
            out[key] = limits[key]
        elif ft["dtype"] == "video":
            out[key] = [0.0] * 3, [255.0] * 3, "uint8 pixel values per channel"
        elif ft["dtype"] == "bool":
            width = int(np.prod(ft["shape"]))
            out[key] = [0.0] * width, [1.0] * width, "bool"
        else:
            out[key] = None, None, "no declared limit"
    return out


def feature_entries(features: dict[str, dict], units: dict[str, tuple[str, str | None, str]],
                    ranges: RangeAccumulator, limits: dict) -> dict[str, FeatureEntry]:
    entries = {}
    for key, ft in features.items():
        unit, frame, source = units.get(key, ("bool" if ft["dtype"] == "bool" else "pixel", None, key))
        lo, hi = ranges.measured(key)
        lim_lo, lim_hi, lim_source = limits[key]
        entries[key] = FeatureEntry(dtype=ft["dtype"], shape=list(ft["shape"]), names=ft.get("names"), unit=unit,
                                    frame=frame, source=source,
                                    range=FeatureRange(measured_min=lo, measured_max=hi, limit_min=lim_lo,
                                                       limit_max=lim_hi, limit_source=lim_source))
    return entries


# ---------------------------------------------------------------------------------------------------
# Calibration epochs
# ---------------------------------------------------------------------------------------------------


def epoch_table(episode_epochs: Sequence[dict[str, str]]) -> tuple[list[dict[str, str]], list[int]]:
    """Distinct entity -> epoch maps in first-seen order, and each episode's row in that table."""
    table: list[dict[str, str]] = []
    rows = []
    for epochs in episode_epochs:
        entry = dict(sorted(epochs.items()))
        if entry not in table:
            table.append(entry)
        rows.append(table.index(entry))
    return table, rows


def calibration_category(entity: str) -> str:
    if entity.endswith("hand_eye"):
        return "hand_eye"
    if entity.startswith("camera."):
        return "camera"
    if entity.startswith(("teleop", "device")):
        return "teleoperator"
    return "robot"


def calibration_manifest(registry: CalibrationRegistry, registry_sha256: str, table: list[dict[str, str]],
                         episode_epochs: Sequence[dict[str, str]]) -> CalibrationManifest:
    linked = Counter(epoch for epochs in episode_epochs for epoch in epochs.values())
    epochs = [ReleaseCalibrationEpoch(
        epoch_id=e.epoch_id, category=calibration_category(e.entity), entity=e.entity, algorithm=e.algorithm,
        algorithm_version=e.algorithm_version, input_sample_hash=e.input_sample_hash, residual=e.residual,
        residual_unknown_reason=None if e.residual is not None else f"{e.algorithm}: values taken from a source, "
                                                                    "not estimated",
        operator=e.operator, block_id=e.block_id, first_episode=e.first_episode, last_episode=e.last_episode,
        released_episodes=linked.get(e.epoch_id, 0)) for e in registry.epochs if linked.get(e.epoch_id)]
    present = {e.category for e in epochs}
    not_calibrated = {c: f"the registry holds no {c} epoch linked to a released episode"
                      for c in CALIBRATION_CATEGORIES if c not in present}
    return CalibrationManifest(
        registry_sha256=registry_sha256, epochs=epochs, not_calibrated=not_calibrated,
        not_applicable=[f"{n.block_id}: {n.item}: {n.reason}" for n in registry.not_applicable],
        epoch_table_file=CALIBRATION_EPOCH_TABLE_FILE, epoch_table=table)


# ---------------------------------------------------------------------------------------------------
# Code, dependencies, recorder
# ---------------------------------------------------------------------------------------------------


def source_sha256(root: Path) -> str:
    """sha256 over (path, content hash) of every Python source under the project's code folders."""
    digest = hashlib.sha256()
    for folder in SOURCE_DIRS:
        for path in sorted((root / folder).rglob("*.py")):
            rel = path.relative_to(root).as_posix()
            digest.update(f"{rel}\0{sha256_file(path)}\n".encode())
    return digest.hexdigest()


def recorder_entries(records: Iterable[EpisodeRecord]) -> list[RecorderEntry]:
    counts = Counter((r.recorder_version, r.mapper_version) for r in records)
    return [RecorderEntry(recorder_version=rec, recorder_sha256=hashlib.sha256(rec.encode()).hexdigest(),
                          mapper_version=mapper, episodes=n) for (rec, mapper), n in sorted(counts.items())]


# ---------------------------------------------------------------------------------------------------
# Stream health
# ---------------------------------------------------------------------------------------------------


def _max_or_none(values: list[float | None]) -> float | None:
    """None when any episode lacks the figure: a worst case over a partial set would understate it."""
    if not values or any(v is None for v in values):
        return None
    return float(max(values))


def stream_summaries(episodes: Sequence[AlignedEpisode]) -> dict[str, StreamSummary]:
    by_stream: dict[str, list] = {}
    for episode in episodes:
        for s in episode.streams:
            by_stream.setdefault(s.stream, []).append(s)
    out = {}
    for name, rows in sorted(by_stream.items()):
        health = [s.health for s in rows]
        unknown = []
        p50 = [h.inter_arrival_p50_s for h in health]
        if any(v is None for v in p50):
            unknown.append("arrival figures: some episodes record no arrival times "
                           f"(basis {sorted({h.basis for h in health})})")
        known_p50 = [v for v in p50 if v is not None]
        median_p50 = float(np.median(known_p50)) if known_p50 and len(known_p50) == len(p50) else None
        jitter = [None if h.inter_arrival_p95_s is None or h.inter_arrival_p50_s is None
                  else h.inter_arrival_p95_s - h.inter_arrival_p50_s for h in health]
        uncertainty = [s.offset_uncertainty_s for s in rows]
        if any(u is None for u in uncertainty):
            unknown.append("clock uncertainty: some episodes' sources state no bound")
        drops, samples = sum(h.drops for h in health), sum(h.samples for h in health)
        out[name] = StreamSummary(
            stream=name, episodes=len(rows), nominal_rate_hz=float(health[0].nominal_rate_hz),
            measured_rate_hz_median=1.0 / median_p50 if median_p50 else None,
            inter_arrival_p50_s_median=median_p50,
            inter_arrival_p95_s_max=_max_or_none([h.inter_arrival_p95_s for h in health]),
            inter_arrival_p99_s_max=_max_or_none([h.inter_arrival_p99_s for h in health]),
            jitter_p95_s_max=_max_or_none(jitter),
            max_arrival_gap_s=_max_or_none([h.max_arrival_gap_s for h in health]),
            age_p50_s_max=float(max(s.age_p50_s for s in rows)), age_max_s=float(max(s.age_max_s for s in rows)),
            deliveries=sum(h.deliveries for h in health), samples=samples, drops=drops,
            drop_fraction=drops / (drops + samples) if drops + samples else None,
            duplicates=sum(h.duplicates for h in health), reorders=sum(h.reorders for h in health),
            missing_frames=sum(s.mask_counts.get("missing", 0) for s in rows),
            stale_frames=sum(s.mask_counts.get("stale", 0) for s in rows),
            clock_uncertainty_s_max=_max_or_none(uncertainty), unknown=unknown)
    return out


# ---------------------------------------------------------------------------------------------------
# raw -> mapped -> sent: projection and saturation
# ---------------------------------------------------------------------------------------------------


def distribution(values: np.ndarray) -> Distribution:
    values = np.asarray(values, np.float64)
    if values.size == 0:
        return Distribution(count=0, p50=None, p95=None, p99=None, max=None, mean=None)
    p50, p95, p99 = np.percentile(values, [50, 95, 99])
    return Distribution(count=int(values.size), p50=float(p50), p95=float(p95), p99=float(p99),
                        max=float(values.max()), mean=float(values.mean()))


def saturation(values: np.ndarray, lo: np.ndarray, hi: np.ndarray, tolerance: float) -> tuple[int, int, int]:
    """Samples (rows) with any component within ``tolerance`` of its lower / upper bound, and the total."""
    values = np.asarray(values, np.float64).reshape(len(values), -1)
    at_lower = np.any(values <= np.asarray(lo) + tolerance, axis=1)
    at_upper = np.any(values >= np.asarray(hi) - tolerance, axis=1)
    return int(at_lower.sum()), int(at_upper.sum()), int(len(values))


class ProjectionAccumulator:
    """Reads each episode's raw action tables once; keeps counts and one float per sent command."""

    def __init__(self, joint_limits: np.ndarray | None, joint_limit_source: str, joint_tolerance_rad: float):
        self.joint_limits, self.joint_limit_source, self.tolerance = joint_limits, joint_limit_source, \
            joint_tolerance_rad
        self.codes: Counter = Counter()
        self.delta: list[np.ndarray] = []
        self.projected_delta: list[np.ndarray] = []
        self.saturation: dict[tuple[str, str], list] = {}
        self.unknown: list[str] = []

    def _saturate(self, stream: str, column: str, values, lo, hi, tolerance: float, source: str) -> None:
        at_lo, at_hi, n = saturation(values, lo, hi, tolerance)
        entry = self.saturation.setdefault((stream, column), [source, tolerance, 0, 0, 0])
        entry[2] += n
        entry[3] += at_lo
        entry[4] += at_hi

    def add(self, record: EpisodeRecord, tables: dict[str, Path]) -> None:
        """``tables``: stream name -> raw Parquet file, for the streams the store holds."""
        uuid = record.episode_uuid
        if "action.sent" not in tables:
            self.unknown.append(f"{uuid}: no action.sent table")
        else:
            path = tables["action.sent"]
            sent = read_table(path)
            codes = column_array(sent, "rejection_code", path)
            self.codes.update(str(c) for c in codes)
            delta = np.abs(column_array(sent, "projection_delta", path)).reshape(len(codes), -1).max(axis=1)
            self.delta.append(delta)
            self.projected_delta.append(delta[codes != "none"])
            if self.joint_limits is not None:
                self._saturate("action.sent", "joint_target", column_array(sent, "joint_target", path),
                               self.joint_limits[:, 0], self.joint_limits[:, 1], self.tolerance,
                               self.joint_limit_source)
        if "action.mapped" in tables and self.joint_limits is not None:
            path = tables["action.mapped"]
            self._saturate("action.mapped", "joint_target", column_array(read_table(path), "joint_target", path),
                           self.joint_limits[:, 0], self.joint_limits[:, 1], self.tolerance, self.joint_limit_source)
        rng = _declared(record, "teleop.raw", "axes")
        if "teleop.raw" in tables and rng is not None:
            path = tables["teleop.raw"]
            self._saturate("teleop.raw", "axes", column_array(read_table(path), "axes", path), [rng[0]] * 6,
                           [rng[1]] * 6, 0.0, "declared range of teleop.raw.axes (the device's full scale)")
        elif "teleop.raw" not in tables:
            self.unknown.append(f"{uuid}: no teleop.raw table (device saturation unknown)")

    def summary(self) -> ProjectionSummary:
        total = sum(self.codes.values())
        projected = total - self.codes.get("none", 0)
        unknown = list(self.unknown)
        if self.joint_limits is None:
            unknown.append(f"joint saturation: {self.joint_limit_source}")
        return ProjectionSummary(
            sent_commands=total, projected=projected, projected_fraction=projected / total if total else None,
            by_rejection_code={c: CodeCount(count=n, fraction=n / total) for c, n in sorted(self.codes.items())},
            delta_rad_all=distribution(np.concatenate(self.delta) if self.delta else np.zeros(0)),
            delta_rad_projected=distribution(np.concatenate(self.projected_delta) if self.projected_delta
                                             else np.zeros(0)),
            saturation=[SaturationSummary(stream=s, column=c, limit_source=src, tolerance=tol, samples=n,
                                          at_lower=lo, at_upper=hi, fraction=(lo + hi) / n if n else 0.0)
                        for (s, c), (src, tol, n, lo, hi) in sorted(self.saturation.items())],
            unknown=unknown)


# ---------------------------------------------------------------------------------------------------
# Authority, safety, outcome, reset
# ---------------------------------------------------------------------------------------------------


def _known(records: Sequence[EpisodeRecord], field: str) -> tuple[list[EpisodeRecord], list[str]]:
    known = [r for r in records if field not in r.unknown_fields]
    return known, [r.episode_uuid for r in records if field in r.unknown_fields]


def authority_segments(record: EpisodeRecord) -> list[tuple[AuthorityState, float]]:
    """(state, duration) of each authority segment; the last lasts until the episode's end."""
    transitions = sorted(record.authority_transitions, key=lambda t: t.t_event)
    ends = [t.t_event for t in transitions[1:]] + [max(record.t_end, transitions[-1].t_event)] if transitions else []
    return [(t.to_state, float(end - t.t_event)) for t, end in zip(transitions, ends)]


def intervention_latencies(record: EpisodeRecord) -> tuple[int, list[float]]:
    """Requests, and request -> HUMAN_RECOVERY latency of each accepted one."""
    transitions = sorted(record.authority_transitions, key=lambda t: t.t_event)
    requests, latencies = 0, []
    for i, tr in enumerate(transitions):
        if tr.to_state != AuthorityState.INTERVENTION_REQUESTED:
            continue
        requests += 1
        nxt = transitions[i + 1] if i + 1 < len(transitions) else None
        if nxt is not None and nxt.to_state == AuthorityState.HUMAN_RECOVERY:
            latencies.append(float(nxt.t_event - tr.t_event))
    return requests, latencies


def is_assisted(record: EpisodeRecord) -> bool:
    return any(t.to_state in ASSISTED_STATES for t in record.authority_transitions)


def authority_summary(records: Sequence[EpisodeRecord]) -> AuthoritySummary:
    with_authority, no_authority = _known(records, "authority_transitions")
    with_safety, no_safety = _known(records, "safety_events")
    duration = {s.value: 0.0 for s in AuthorityState}
    in_state = {s.value: 0 for s in AuthorityState}
    requests, latencies = 0, []
    for record in with_authority:
        seen = set()
        for state, dt in authority_segments(record):
            duration[state.value] += dt
            seen.add(state.value)
        for state in seen:
            in_state[state] += 1
        n, lat = intervention_latencies(record)
        requests += n
        latencies += lat
    counts = {k.value: 0 for k in SafetyEventKind}
    episodes_with = {k.value: 0 for k in SafetyEventKind}
    for record in with_safety:
        kinds = Counter(e.kind.value for e in record.safety_events)
        for kind, n in kinds.items():
            counts[kind] += n
            episodes_with[kind] += 1
    unknown = {k: v for k, v in (("authority_transitions", no_authority), ("safety_events", no_safety)) if v}
    return AuthoritySummary(duration_s=duration, episodes_in_state=in_state, interventions=requests,
                            interventions_accepted=len(latencies), intervention_latency_s=distribution(latencies),
                            safety_counts=counts, episodes_with_safety_event=episodes_with, unknown_episodes=unknown)


def _rate(n: int, d: int) -> float | None:
    return n / d if d else None


def outcome_summary(records: Sequence[EpisodeRecord]) -> OutcomeSummary:
    evaluated = [r for r in records if r.evaluation is not None]
    with_outcome, _ = _known(records, "outcome")
    assisted = [r for r in evaluated if is_assisted(r)]
    unassisted = [r for r in evaluated if not is_assisted(r)]
    success = lambda rs: sum(r.evaluation.success for r in rs)  # noqa: E731
    failures = Counter((r.evaluation.failure.value if r.evaluation.failure else "unlabelled")
                       for r in evaluated if not r.evaluation.success)
    return OutcomeSummary(
        episodes=len(records), evaluated=len(evaluated),
        unevaluated=[r.episode_uuid for r in records if r.evaluation is None],
        task_success=success(evaluated), unassisted_success=success(unassisted), assisted_success=success(assisted),
        task_success_rate=_rate(success(evaluated), len(evaluated)),
        unassisted_success_rate=_rate(success(unassisted), len(unassisted)),
        assisted_success_rate=_rate(success(assisted), len(assisted)),
        operator_reported_success=sum(r.outcome.operator_success for r in with_outcome),
        operator_evaluator_disagreements=[r.episode_uuid for r in evaluated if "outcome" not in r.unknown_fields
                                          and r.outcome.operator_success != r.evaluation.success],
        termination=dict(sorted(Counter(r.outcome.termination for r in with_outcome).items())),
        failure=dict(sorted(failures.items())))


def reset_summary(records: Sequence[EpisodeRecord], task_bins: Iterable[str]) -> ResetSummary:
    known, _ = _known(records, "reset")
    bins = {b: 0 for b in task_bins}
    for record in known:
        bins[record.reset.initial_state_bin] = bins.get(record.reset.initial_state_bin, 0) + 1
    count = lambda f: dict(sorted(Counter(f(r.reset) for r in known).items()))  # noqa: E731
    return ResetSummary(actor=count(lambda r: r.reset_actor), reason=count(lambda r: r.reason),
                        policy_version=count(lambda r: r.reset_policy_version), initial_state_bin=bins,
                        empty_initial_state_bins=[b for b, n in bins.items() if n == 0],
                        duration_s=distribution([r.reset.reset_duration_s for r in known]),
                        manual_adjustments=sum(r.reset.manual_adjustment for r in known))


# ---------------------------------------------------------------------------------------------------
# Splits and gate reports
# ---------------------------------------------------------------------------------------------------


def train_stats_file(dataset_dir: str, split: str) -> str:
    return f"{dataset_dir}/{TRAIN_STATS_DIR}/{split}.json"


def split_summaries(splits: dict[str, SplitManifest], release_dir: Path, dataset_dir: str) -> dict[str, ReleaseSplit]:
    out = {}
    for name, s in splits.items():
        stats = train_stats_file(dataset_dir, name)
        out[name] = ReleaseSplit(
            query_hash=s.query_hash, question=s.question, holdout_unit=s.holdout_unit, seed=s.seed,
            train=len(s.train), test=len(s.test), excluded=len(s.excluded), overlap_audit_empty=s.audit.empty,
            overlaps=s.audit.overlaps, train_stats_file=stats,
            train_stats_sha256=sha256_file(release_dir / stats) if (release_dir / stats).is_file() else None)
    return out


def gate_summaries(reports: Sequence[tuple[Path, GateReport]], released: Sequence[str]) -> dict[str, GateSummary]:
    out = {}
    for path, report in reports:
        episodes = {}
        for uuid in released:
            v = report.verdict_of(uuid)
            episodes[uuid] = (GateEpisode(verdict=v.verdict.value, reasons=[r.code for r in v.reasons]) if v
                              else GateEpisode(verdict="not_assessed", reasons=["not in the gate report"]))
        out[report.gate] = GateSummary(
            gate=report.gate, title=report.title, report_file=str(path), report_sha256=sha256_file(path),
            passed=report.passed, checks={c.name: c.passed for c in report.checks},
            verdict_counts=dict(sorted(Counter(e.verdict.value for e in report.episodes).items())),
            episodes=episodes, not_applicable=[f"{n.item}: {n.reason}" for n in report.not_applicable])
    return out
