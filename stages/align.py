"""align: put every stream of an episode on the master camera's timeline, with age, uncertainty and masks.

Per episode, in this order:

1. Stamps are mapped from each stream's clock domain to the episode timeline with the sync
   probe's offset. Duplicate deliveries are dropped; stuck stamps (a sample carrying its
   predecessor's event time) and lone stamps off the sample grid are not used.
2. Clock steps are found against each stream's sample grid and undone (a frame drop leaves the
   grid intact; a jump shifts it; a source pause shows in arrivals too and is left alone).
3. Residual clock offsets the probe missed are estimated by cross-correlating motion signals
   (``demogate.clock_sync``) and applied only where significant.
4. Streams are resampled at the master's frame times: observations linearly (rotations by
   slerp), commands held, the gripper held or interpolated as configured, camera frames as the
   latest frame not after the instant. Each stream keeps its five masks, its age and a per-frame
   uncertainty with its three terms; nothing is merged or filled.

Every episode is processed on its own, so memory is bounded by the largest episode.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from demogate import clock_sync as cs
from demogate.clocks import episode_times
from demogate.errors import InputError
from demogate.executor import ExecutorConfig, map_tasks
from demogate.imported_align import ImportedNotAlignable, align_imported
from demogate.io import column_array, read_model, read_table, write_json, write_model, write_table
from demogate.rawstore import RawStore
from demogate.stage import atomic_outputs, load_params, run_stage
from demogate.stream_health import stream_health
from demogate.timeline import (METHOD_CODES, NO_COLUMNS, Resampled, ResampledStreams, repeated_mask, resample_blocks,
                               sample_masks, slerp_on)
from demogate.video import VideoError, decode_video
from schemas.aligned import (
    MASK_KINDS,
    AlignedEpisode,
    AlignedIndex,
    ClockStepRecord,
    ClockSync,
    StreamAlignment,
    UnalignedEpisode,
    UncertaintyTerm,
)
from schemas.calibration import CalibrationRegistry
from schemas.common import StrictModel
from schemas.imported import ImportedEpisodeRecord
from schemas.raw import EpisodeRecord, StreamSpec
from schemas.streams import expected_streams

STORE = Path("data/raw_store")
REGISTRY = Path("data/calibration/registry.json")
OUT = Path("data/aligned")
SUMMARY = Path("summaries/align.json")

STREAM_NAMES = tuple(s.name for s in expected_streams(["j0"], {k: 1.0 for k in (
    "device", "control", "joint_state", "gripper", "force", "camera")}))
CAMERA_PREFIX = "camera."


# ----------------------------------------------------------------------------------------------
# Configuration
# ----------------------------------------------------------------------------------------------


class StreamAge(StrictModel):
    max_age_ms: float = Field(gt=0, description="beyond it no sample is close enough: missing")
    stale_age_ms: float = Field(gt=0, description="beyond it (and within max age) a sample is stale")
    detect_frozen: bool = Field(False, description="a measured stream: a value repeated bit for bit is a "
                                                   "stuck sensor (commands legitimately repeat)")

    @model_validator(mode="after")
    def _stale_before_missing(self) -> "StreamAge":
        if self.stale_age_ms >= self.max_age_ms:
            raise ValueError(f"stale_age_ms ({self.stale_age_ms}) must be below max_age_ms ({self.max_age_ms})")
        return self


class MotionSource(StrictModel):
    name: str
    signal: Literal["speed", "tcp_speed", "image_motion"] = Field(
        description="speed: norm of a column's rate of change; tcp_speed: TCP speed from joint positions "
                    "(forward kinematics of the record's robot); image_motion: frame-difference energy")
    column: str | None = Field(None, description="the column a speed is taken of")
    channels: list[int] | None = Field(None, description="components of the column (None: all)")
    gate: str | None = Field(None, description="bool column; motion counts only while it is true (clutch)")
    image_rows: tuple[float, float] | None = Field(None, description="image_motion: band of the image kept, "
                                                                      "as fractions of its height")

    @model_validator(mode="after")
    def _column_matches_signal(self) -> "MotionSource":
        if self.name not in STREAM_NAMES:
            raise ValueError(f"unknown stream {self.name!r}; streams: {', '.join(STREAM_NAMES)}")
        if (self.signal == "speed") != (self.column is not None):
            raise ValueError("a speed signal names its column; tcp_speed and image_motion take none")
        if self.signal == "image_motion" and not self.name.startswith(CAMERA_PREFIX):
            raise ValueError(f"image_motion needs a camera stream, not {self.name}")
        if self.signal == "tcp_speed" and self.name != "joint_state":
            raise ValueError("tcp_speed is computed from joint_state positions")
        if self.image_rows is not None and (self.signal != "image_motion"
                                            or not 0.0 <= self.image_rows[0] < self.image_rows[1] <= 1.0):
            raise ValueError("image_rows is a band [top, bottom] of an image_motion signal, 0 <= top < bottom <= 1")
        return self

    def label(self) -> str:
        what = self.column if self.signal == "speed" else self.signal
        return f"{self.name}:{what}" + (f"[{self.channels}]" if self.channels else "") + \
            (f" rows {self.image_rows}" if self.image_rows else "") + (f" while {self.gate}" if self.gate else "")


class ClockRefinement(StrictModel):
    """A second pair of signals of the same two streams, with a sharper but periodic correlation
    peak: searched only around the first pair's estimate, whose lobe it refines."""

    stream: MotionSource
    partner: MotionSource
    lag_ms: float = Field(0.0, description="known delay of this signal behind the partner's")
    lag_tolerance_ms: float = Field(0.0, ge=0, description="how well that delay is known")
    window_ms: float = Field(gt=0, description="+- searched around the first pair's estimate: below the "
                                               "spacing of this signal's side peaks, above the first "
                                               "pair's error")


class ClockPair(StrictModel):
    stream: MotionSource = Field(description="the stream whose clock is estimated")
    partner: MotionSource = Field(description="a stream closer to the reference")
    lag_ms: float = Field(0.0, description="known delay of the stream's motion behind the partner's "
                                           "(negative: the stream leads)")
    lag_tolerance_ms: float = Field(0.0, ge=0, description="how well that delay is known")
    refine: ClockRefinement | None = Field(None, description="signals that sharpen this pair's estimate")
    min_correlation: float | None = Field(None, gt=0, le=1, description="this pair's own floor for the peak "
                                                                     "correlation (default: clock_sync's)")

    @model_validator(mode="after")
    def _refinement_of_the_same_streams(self) -> "ClockPair":
        if self.refine is not None and (self.refine.stream.name, self.refine.partner.name) != (
                self.stream.name, self.partner.name):
            raise ValueError(f"refine must correlate {self.stream.name} against {self.partner.name}, "
                             f"not {self.refine.stream.name} against {self.refine.partner.name}")
        return self


class ClockSyncConfig(StrictModel):
    enabled: bool
    reference: str = Field(description="stream whose clock defines the timeline; its domain is never shifted")
    search_window_ms: float = Field(gt=0)
    min_correlation: float = Field(gt=0, le=1)
    max_sigma_ms: float = Field(gt=0, description="a peak less stable than this over the episode is inconclusive")
    significance_z: float = Field(gt=0)
    grid_ms: float = Field(gt=0)
    jackknife_blocks: int = Field(ge=3)
    pairs: list[ClockPair]

    @model_validator(mode="after")
    def _pairs_form_a_tree(self) -> "ClockSyncConfig":
        if self.reference not in STREAM_NAMES:
            raise ValueError(f"unknown reference stream {self.reference!r}")
        seen: set[str] = set()
        later = [p.stream.name for p in self.pairs]
        for i, pair in enumerate(self.pairs):
            name = pair.stream.name
            if name == self.reference:
                raise ValueError(f"pairs[{i}]: the reference stream {name} is not estimated")
            if name in seen:
                raise ValueError(f"pairs[{i}]: {name} is estimated twice")
            # A partner must already be settled: the reference, an earlier pair, or a stream kept on its probe.
            if pair.partner.name in later[i:]:
                raise ValueError(f"pairs[{i}]: partner {pair.partner.name} is estimated by this or a later pair")
            seen.add(name)
        return self


class ClockStepsConfig(StrictModel):
    detect: bool
    correct: bool = Field(description="undo detected clock jumps before alignment (pauses are never undone)")
    min_step_fraction: float = Field(gt=0, description="of the sample period")
    noise_factor: float = Field(gt=0)
    persist_samples: int = Field(ge=2)


class ImportedAlignConfig(StrictModel):
    """Ages for streams of imported recordings, in their own sample periods (no per-stream budget exists)."""

    max_age_periods: float = Field(gt=0)
    stale_age_periods: float = Field(gt=0)

    @model_validator(mode="after")
    def _stale_before_missing(self) -> "ImportedAlignConfig":
        if self.stale_age_periods >= self.max_age_periods:
            raise ValueError("stale_age_periods must be below max_age_periods")
        return self


class AlignConfig(StrictModel):
    master: Literal["camera.wrist", "camera.scene"]
    gripper_method: Literal["hold", "linear"]
    transport_bound_ms: float = Field(ge=0, description="u_transport of a stream stamped on arrival, not at source")
    streams: dict[str, StreamAge]
    clock_sync: ClockSyncConfig
    clock_steps: ClockStepsConfig
    imported: ImportedAlignConfig


class AlignParams(StrictModel):
    align: AlignConfig
    executor: ExecutorConfig


def _method(stream: str, cfg: AlignConfig) -> str:
    if stream.startswith(CAMERA_PREFIX):
        return "frame_hold"
    if stream.startswith("action.") or stream == "teleop.raw":
        return "hold"  # a command stays in force until replaced
    if stream == "gripper_state":
        return cfg.gripper_method
    return "linear"


# ----------------------------------------------------------------------------------------------
# One stream's trusted samples
# ----------------------------------------------------------------------------------------------


def first_deliveries(table):
    """Drop repeated deliveries of one sample (same seq): a duplicate is not a new observation."""
    seq = column_array(table, "seq")
    first = np.ones(len(seq), bool)
    first[1:] = seq[1:] != seq[:-1]
    return table if first.all() else table.filter(first)


@dataclass
class PreparedStream:
    """The samples of one stream that alignment may use, on the episode timeline."""

    spec: StreamSpec
    file: Path
    table: object                 # deduplicated rows, trusted ones only, sorted by corrected time
    seq: np.ndarray
    t: np.ndarray                 # probe offset and clock-jump corrections applied
    u_steps: np.ndarray           # per-sample uncertainty added by jump corrections
    raw_seq: np.ndarray           # every delivered row as recorded (health)
    raw_arrival: np.ndarray
    stuck_seq: np.ndarray
    bad: int
    steps: list[cs.ClockStep]
    steps_corrected: bool
    arrival_stamped: bool
    method: str = "linear"        # how align resamples it (_method): hold | linear | frame_hold
    correction_s: float = 0.0
    clock: ClockSync | None = None
    frozen: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))

    @property
    def period_s(self) -> float:
        return 1.0 / self.spec.nominal_rate_hz

    def __setattr__(self, name: str, value) -> None:
        super().__setattr__(name, value)
        if name in ("t", "correction_s"):  # the corrected stamps computed from the old ones are stale
            self.__dict__.pop("t_corrected", None)

    @functools.cached_property
    def t_corrected(self) -> np.ndarray:
        """The stamps with the clock correction applied, computed once per ``t`` and ``correction_s``."""
        if self.correction_s == 0.0 and math.copysign(1.0, self.correction_s) > 0:
            return self.t  # t - 0.0 is t bit for bit: no copy of the stamps
        return self.t - self.correction_s

    @property
    def method_code(self) -> int:
        return METHOD_CODES[self.method]

    @property
    def tolerance_s(self) -> float:
        """How long after a master frame a camera's frame may have been exposed and still be shown."""
        return 0.5 * self.period_s if self.method == "frame_hold" else 0.0

    @property
    def kernel_values(self) -> np.ndarray:
        """The float columns the kernel resamples: none for a camera (the row shown is its index)."""
        return NO_COLUMNS if self.method == "frame_hold" else self.float_values

    @functools.cached_property
    def float_fields(self) -> list[tuple[str, int]]:
        """The float columns alignment resamples, with their widths, in spec order."""
        fields = [(f, c.width) for f, c in self.spec.columns.items() if c.dtype == "float64"]
        if not fields:
            raise InputError(self.file, "stream has no float column to align", field="columns")
        return fields

    @functools.cached_property
    def float_slices(self) -> dict[str, slice]:
        out, start = {}, 0
        for f, width in self.float_fields:
            out[f] = slice(start, start + width)
            start += width
        return out

    @functools.cached_property
    def column_keys(self) -> list[tuple[str, tuple[slice, slice]]]:
        """Each float field with the index that cuts its columns out of a (rows, total width) block."""
        return [(f, (slice(None), cols)) for f, cols in self.float_slices.items()]

    @functools.cached_property
    def frame_index(self) -> np.ndarray:
        """A camera stream's video frame per row."""
        return column_array(self.table, "frame_index", self.file)

    @functools.cached_property
    def rotation_fields(self) -> list[str]:
        """Unit-quaternion columns: slerped where the stream is interpolated."""
        return [f for f, _ in self.float_fields if f.endswith("quat")]

    @functools.cached_property
    def frame_index_or_pad(self) -> np.ndarray:
        """``frame_index`` with -1 appended: taken at row -1 (a pad frame), it gives -1."""
        return np.append(self.frame_index, np.int64(-1))

    @functools.cached_property
    def float_values(self) -> np.ndarray:
        """Every float column side by side, (N, total width): one block, so one gather per lookup."""
        return np.hstack([column_array(self.table, f, self.file).reshape(len(self.t), -1)
                          for f, _ in self.float_fields])


def frozen_samples(table, spec: StreamSpec) -> np.ndarray:
    """Samples whose measured value equals their predecessor's bit for bit in any float column.

    A live sensor's noise never repeats exactly; a stuck one keeps publishing its last value
    with advancing seq and stamps (fault kind ``frozen``).
    """
    frozen = np.zeros(table.num_rows, bool)
    for name, col in spec.columns.items():
        if col.dtype != "float64":
            continue
        v = column_array(table, name).reshape(table.num_rows, -1)
        # Non-finite runs are a different defect (gate D's), not a reused reading.
        same = np.all(v[1:] == v[:-1], axis=1) & np.all(np.isfinite(v[1:]), axis=1)
        frozen[1:] |= same
    return frozen


def prepare_stream(record: EpisodeRecord, spec: StreamSpec, file: Path, cfg: AlignConfig,
                   detect_frozen: bool) -> PreparedStream:
    raw = read_table(file)
    raw_seq = column_array(raw, "seq", file)
    raw_arrival = column_array(raw, "t_arrival", file) - record.t_start
    table = first_deliveries(raw)
    seq = column_array(table, "seq", file)
    stamps = column_array(table, "t_event", file)
    arrival = column_array(table, "t_arrival", file) - record.t_start
    # A table whose event time is its arrival time has no source stamp: transport latency hides in it.
    arrival_stamped = bool(np.array_equal(stamps, column_array(table, "t_arrival", file)))
    t = episode_times(record, stamps, spec.clock_domain)
    stuck = cs.stuck_stamps(seq, stamps)
    trusted = ~stuck
    steps: list[cs.ClockStep] = []
    bad = 0
    if cfg.clock_steps.detect and trusted.sum() >= 3:
        idx = np.flatnonzero(trusted)
        review = cs.review_stamps(seq[idx], t[idx], arrival[idx], 1.0 / spec.nominal_rate_hz,
                                  cs.StepConfig(cfg.clock_steps.min_step_fraction, cfg.clock_steps.noise_factor,
                                                cfg.clock_steps.persist_samples))
        steps = review.steps
        trusted[idx[review.bad]] = False
        bad = int(review.bad.sum())
    u_steps = np.zeros(len(t))
    if cfg.clock_steps.correct and steps:
        t, u_steps = cs.remove_clock_jumps(seq, t, steps)
    keep = np.flatnonzero(trusted)
    order = keep[np.argsort(t[keep], kind="stable")]  # reordered arrivals are re-sorted by event time
    frozen = frozen_samples(table, spec) if detect_frozen else np.zeros(table.num_rows, bool)
    return PreparedStream(
        spec=spec, file=file, table=table.take(order), seq=seq[order], t=t[order], u_steps=u_steps[order],
        raw_seq=raw_seq, raw_arrival=raw_arrival, stuck_seq=seq[stuck], bad=bad, steps=steps,
        steps_corrected=cfg.clock_steps.correct, arrival_stamped=arrival_stamped, frozen=frozen[order],
        method=_method(spec.name, cfg))


# ----------------------------------------------------------------------------------------------
# Clock offsets from motion
# ----------------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=4)
def _forward_kinematics(robot: str):
    from demogate.sim.kinematics import ForwardKinematics  # builds a MuJoCo model: only when asked

    return ForwardKinematics(robot)


def motion_signal(source, stream: PreparedStream, record: EpisodeRecord, store: RawStore, uuid: str) -> cs.MotionSignal:
    """The motion magnitude a pair correlates; raises ValueError/InputError where it cannot exist."""
    t, table = stream.t, stream.table
    if source.signal == "speed":
        values = column_array(table, source.column, stream.file).reshape(len(t), -1)
        if source.channels:
            values = values[:, source.channels]
        gate = column_array(table, source.gate, stream.file).astype(bool) if source.gate else None
        return cs.speed_signal(t, values, gate)
    if source.signal == "tcp_speed":
        position, _ = _forward_kinematics(record.robot).tcp_pose(column_array(table, "position", stream.file))
        return cs.speed_signal(t, position)
    camera = next(c for c in record.cameras if c.stream == source.name)
    frames = decode_video(store.path(uuid, camera.video_file))
    index = column_array(table, "frame_index", stream.file)
    if len(index) and index.max() >= len(frames):
        raise VideoError(camera.video_file, f"{len(frames)} frames decoded, table indexes frame {index.max()}")
    return cs.image_motion(frames[index], stream.seq, t, source.image_rows or (0.0, 1.0))


def synchronise_clocks(streams: dict[str, PreparedStream], record: EpisodeRecord, store: RawStore, uuid: str,
                       cfg: ClockSyncConfig) -> None:
    """Fill every stream's ``correction_s`` and ``clock``.

    A correction belongs to a clock domain, not to a stream: it is decided once per domain (the
    reference's is zero) and every stream of that domain gets it.
    """
    probes = {d.name: d for d in record.clock_domains}
    reference_domain = record.stream(cfg.reference).clock_domain
    # domain -> (correction, uncertainty bound, the stream whose pair decided it)
    settled: dict[str, tuple[float, float, str]] = {
        reference_domain: (0.0, probes[reference_domain].offset_uncertainty_s, cfg.reference)}

    def clock_of(s: PreparedStream, **kw) -> ClockSync:
        probe = probes[s.spec.clock_domain]
        base = dict(clock_domain=probe.name, probe_offset_s=probe.offset_s,
                    probe_uncertainty_s=probe.offset_uncertainty_s, partner=None, signals=None, expected_lag_s=None,
                    estimate_s=None, sigma_s=None, correlation=None, threshold_s=None, correction_s=0.0,
                    uncertainty_s=probe.offset_uncertainty_s)
        return ClockSync(**{**base, **kw})

    if not cfg.enabled:
        for s in streams.values():
            s.clock = clock_of(s, status="disabled", reason="align.clock_sync.enabled is false: the probe stands")
        return
    rule = cs.SyncRule(cfg.min_correlation, cfg.significance_z, cfg.max_sigma_ms * 1e-3)
    signals: dict[str, cs.MotionSignal] = {}  # a signal used by several pairs is computed once
    decided: dict[str, ClockSync] = {}
    for pair in cfg.pairs:
        name = pair.stream.name
        stream = streams.get(name)
        if stream is None or stream.spec.clock_domain in settled:
            continue  # absent, or its clock is already settled (the reference's, or an earlier pair's)
        pair_rule = rule if pair.min_correlation is None else dataclasses.replace(
            rule, min_correlation=pair.min_correlation)
        estimate, why = None, ""
        used, note = pair, ""  # the signals the decision rests on: the pair's own or its refinement
        partner = streams.get(pair.partner.name)
        if partner is None:
            why = f"partner {pair.partner.name} absent from the raw store"
        else:
            try:
                def curves(signal_pair, **kw):
                    for src, s in ((signal_pair.stream, stream), (signal_pair.partner, partner)):
                        if src.label() not in signals:
                            signals[src.label()] = motion_signal(src, s, record, store, uuid)
                    return cs.correlate(signals[signal_pair.partner.label()], signals[signal_pair.stream.label()],
                                        grid_s=cfg.grid_ms * 1e-3, blocks=cfg.jackknife_blocks, **kw)

                estimate = cs.peak_of(curves(pair, window_s=cfg.search_window_ms * 1e-3))
                # The first pair's peak only has to be clear (not stable to the millisecond): its delay
                # is known loosely anyway. The refining signals' delay is known well; of their peaks,
                # the one in the first pair's lobe is taken (both curves are read on one grid of clock
                # offsets around the first estimate, and summed to pick the grid point).
                if (pair.refine is not None and estimate is not None and not estimate.at_edge
                        and estimate.correlation >= pair_rule.min_correlation):
                    offset = estimate.lag_s - pair.lag_ms * 1e-3
                    window = pair.refine.window_ms * 1e-3
                    fine = cs.peak_of(curves(pair.refine, window_s=window, centre_s=offset + pair.refine.lag_ms * 1e-3),
                                      curves(pair, window_s=window, centre_s=offset + pair.lag_ms * 1e-3))
                    if pair_rule.conclusive(fine):
                        estimate, used = fine, pair.refine
                        note = f" (refined around {offset * 1e3:+.1f} ms from {pair.stream.label()} vs " \
                               f"{pair.partner.label()})"
                    else:
                        note = " (the refining signals gave no clear peak in that lobe: the first pair stands)"
            except (InputError, ValueError, KeyError) as exc:
                why = f"signal unavailable: {exc}"
        partner_domain = record.stream(pair.partner.name).clock_domain
        p_corr, p_unc, _ = settled.get(partner_domain, (0.0, probes[partner_domain].offset_uncertainty_s, ""))
        resolution = 0.5 * max(stream.period_s, partner.period_s if partner else 0.0)
        d = cs.decide(name, pair.partner.name, estimate, used.lag_ms * 1e-3, used.lag_tolerance_ms * 1e-3,
                      resolution, probes[stream.spec.clock_domain].offset_uncertainty_s, p_corr, p_unc, pair_rule, why)
        settled[stream.spec.clock_domain] = (d.correction_s, d.uncertainty_s, name)
        decided[name] = clock_of(stream, status=d.status, partner=pair.partner.name,
                                 signals=f"{used.stream.label()} vs {used.partner.label()}",
                                 expected_lag_s=used.lag_ms * 1e-3, estimate_s=d.estimate_s, sigma_s=d.sigma_s,
                                 correlation=d.correlation, threshold_s=d.threshold_s, correction_s=d.correction_s,
                                 uncertainty_s=d.uncertainty_s, reason=d.reason + note)
    for name, stream in streams.items():
        domain = stream.spec.clock_domain
        if name in decided:
            stream.clock = decided[name]
        elif domain in settled:
            correction, bound, by = settled[domain]
            is_reference = domain == reference_domain
            stream.clock = clock_of(stream, status="reference" if is_reference else "not_estimated",
                                    correction_s=correction, uncertainty_s=bound,
                                    reason=f"clock domain {domain} is settled by {by}"
                                           + (", the reference" if is_reference else ""))
        else:
            stream.clock = clock_of(stream, status="not_estimated",
                                    reason="no motion pair configured: the probe stands")
        stream.correction_s = stream.clock.correction_s


# ----------------------------------------------------------------------------------------------
# Resampling one stream at the master frame times
# ----------------------------------------------------------------------------------------------


def _term(values: np.ndarray, kind: str, source: str) -> UncertaintyTerm:
    finite = values[np.isfinite(values)]
    return UncertaintyTerm(median_s=float(np.median(finite)) if finite.size else None,
                           max_s=float(finite.max()) if finite.size else None, kind=kind, source=source)


@dataclass
class MasterFrames:
    name: str
    t: np.ndarray
    u_clock: np.ndarray
    u_exposure: np.ndarray
    clock_source: str


def resample_episode(streams: list[PreparedStream],
                     t: np.ndarray) -> tuple[ResampledStreams, list[dict[str, np.ndarray]]]:
    """Every stream of an episode (the master's excepted) at its master frames ``t``, in one compiled call.

    Observations are interpolated (quaternions slerped), commands held as they are, quaternions
    included; a camera gives the video frame shown: the latest exposed no later than half a period
    after t (-1 outside the stream). Returns the call's result (each stream's values in a (Q, k)
    block of its own, ages, pad and rows used) and, per stream, the columns that are not a cut of
    its block: a camera's ``frame_index``, an interpolated stream's slerped rotations.
    ``stream_columns`` names the rest.
    """
    resampled = resample_blocks(tuple([s.t_corrected for s in streams]), tuple([s.kernel_values for s in streams]),
                                tuple([s.method_code for s in streams]), tuple([s.tolerance_s for s in streams]), t)
    computed: list[dict[str, np.ndarray]] = []
    for k, s in enumerate(streams):
        if s.method == "frame_hold":
            computed.append({"frame_index": s.frame_index_or_pad.take(resampled.rows[k, 2])})
        elif s.method == "linear" and s.rotation_fields:  # interpolated in the block as plain numbers
            result = resampled.stream(k)
            computed.append({f: slerp_on(result, s.float_values[:, s.float_slices[f]]) for f in s.rotation_fields})
        else:
            computed.append({})
    return resampled, computed


def stream_columns(s: PreparedStream, block: np.ndarray, computed: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """One stream's resampled columns by field, each (Q, width): views of its block (``resample_episode``)
    except where computed apart, in the stream's field order."""
    if s.method == "frame_hold":
        return computed
    if not computed:
        return {f: block[key] for f, key in s.column_keys}
    return {f: computed[f] if f in computed else block[key] for f, key in s.column_keys}


def resample_stream(s: PreparedStream, master: MasterFrames, cfg: AlignConfig, columns: dict,
                    resampled: tuple[dict[str, np.ndarray], Resampled]) -> StreamAlignment:
    """One stream's columns, masks, seq, ages and uncertainty terms at the master frames, from its
    resampling (``resample_episode``)."""
    name = s.spec.name
    ages = cfg.streams[name]
    method = s.method
    values, result = resampled
    columns.update({f"{name}.{f}": v for f, v in values.items()})
    if name.startswith(CAMERA_PREFIX):
        # A frame older than half a period is not this instant's frame: an earlier one reused.
        repeated = (np.abs(np.nan_to_num(result.age)) > 0.5 * s.period_s) | repeated_mask(result.index)
    else:
        rest = np.maximum(result.index, 0)
        other = np.maximum(result.neighbour if result.neighbour is not None else result.index, 0)
        # A value resting on (or interpolated from) a stuck sensor's copy is a reused value.
        repeated = ~result.pad & (s.frozen[rest] | (result.interpolated & s.frozen[other]))
    rest = np.maximum(result.index, 0)  # the source sample each frame rests on (0 where pad: masked)
    age = np.abs(result.age)
    masks = sample_masks(result, repeated, ages.max_age_ms * 1e-3, ages.stale_age_ms * 1e-3)
    for kind in MASK_KINDS:
        columns[f"{name}.mask.{kind}"] = masks[kind]
    columns[f"{name}.seq"] = np.where(result.pad, -1, s.seq[rest])
    columns[f"{name}.age"] = result.age
    nan = np.where(result.pad, np.nan, 0.0)
    u_clock = s.clock.uncertainty_s + s.u_steps[rest] + master.u_clock + nan
    if name.startswith(CAMERA_PREFIX):
        u_exposure = 0.5 * column_array(s.table, "exposure_s", s.file)[rest] + master.u_exposure + nan
        exposure_source = f"half the exposure of the {name} frame (exposure_s) + half the master frame's"
    else:
        u_exposure = master.u_exposure + nan
        exposure_source = f"{name} samples are instantaneous; half the master frame's exposure (exposure_s)"
    transport = cfg.transport_bound_ms * 1e-3 if s.arrival_stamped else 0.0
    u_transport = transport + nan
    columns[f"{name}.u_clock"] = u_clock
    columns[f"{name}.u_exposure"] = u_exposure
    columns[f"{name}.u_transport"] = u_transport
    columns[f"{name}.u"] = u_clock + u_exposure + u_transport
    clock_source = (f"{name}: {s.clock.status} ({s.clock.reason})"
                    + (f" + {sum(x.kind == 'clock_jump' for x in s.steps)} clock-jump correction(s)"
                       if s.steps_corrected and any(x.kind == "clock_jump" for x in s.steps) else "")
                    + f"; master: {master.clock_source}")
    finite = age[np.isfinite(age)]
    return StreamAlignment(
        stream=name, method=method, max_age_s=ages.max_age_ms * 1e-3, stale_age_s=ages.stale_age_ms * 1e-3,
        offset_s=s.clock.probe_offset_s + s.clock.correction_s, offset_uncertainty_s=s.clock.uncertainty_s,
        mask_counts={k: int(v.sum()) for k, v in masks.items()},
        age_p50_s=float(np.median(finite)) if finite.size else 0.0,
        age_max_s=float(finite.max()) if finite.size else 0.0,
        clock=s.clock,
        uncertainty={
            "clock": _term(u_clock, "bound", clock_source),
            "exposure": _term(u_exposure, "measured", exposure_source),
            "transport": _term(u_transport, "bound" if s.arrival_stamped else "none",
                               f"{name} is stamped on arrival: align.transport_bound_ms" if s.arrival_stamped
                               else f"{name} is stamped at its source (t_event): transport delay does not enter"),
        },
        health=_health(s),
    )


def missing_stream_columns(spec: StreamSpec, n: int, columns: dict) -> None:
    """A declared stream with no data: its columns exist, every frame masked missing, nothing filled."""
    name = spec.name
    if name.startswith(CAMERA_PREFIX):
        columns[f"{name}.frame_index"] = np.full(n, -1, np.int64)
    else:
        for fname, col in spec.columns.items():
            if col.dtype == "float64":
                columns[f"{name}.{fname}"] = np.full((n, col.width), np.nan)
    for kind in MASK_KINDS:
        columns[f"{name}.mask.{kind}"] = np.full(n, kind == "missing")
    columns[f"{name}.seq"] = np.full(n, -1, np.int64)
    for suffix in ("age", "u", "u_clock", "u_exposure", "u_transport"):
        columns[f"{name}.{suffix}"] = np.full(n, np.nan)


def _health(s: PreparedStream):
    steps = [ClockStepRecord(seq=x.seq, t_s=x.t_s, step_s=x.step_s, uncertainty_s=x.uncertainty_s, kind=x.kind,
                             corrected=x.kind == "clock_jump" and s.steps_corrected)
             for x in s.steps]
    # Latency of the samples used: first arrival (host) minus corrected event time.
    unique, first = np.unique(s.raw_seq, return_index=True)
    arrival = s.raw_arrival[first][np.searchsorted(unique, s.seq)]
    return stream_health(s.raw_seq, s.raw_arrival, s.t_corrected, s.spec.nominal_rate_hz, s.stuck_seq, s.bad, steps,
                         arrival - s.t_corrected)


# ----------------------------------------------------------------------------------------------
# One episode, all episodes
# ----------------------------------------------------------------------------------------------


class EpisodeNotAlignable(Exception):
    """This episode's data cannot give a timeline (a property of the episode, not of the stage's input)."""

    def __init__(self, code: str, detail: str):
        super().__init__(detail)
        self.code, self.detail = code, detail


def align_episode(store: RawStore, uuid: str, cfg: AlignConfig, epochs: dict[str, str],
                  out_file: Path) -> AlignedEpisode:
    record = store.record(uuid)
    entry = store.entry(uuid)
    present = [s for s in record.streams if s.file in entry.files]
    missing = [s for s in record.streams if s.file not in entry.files]
    if isinstance(record, ImportedEpisodeRecord):
        return _align_imported_episode(store, uuid, record, present, missing, cfg, epochs, out_file)
    for spec in record.streams:
        if spec.name != cfg.master and spec.name not in cfg.streams:
            raise InputError("params.yaml", f"no max age configured for stream {spec.name}", field="align.streams")
    if cfg.master not in {s.name for s in present}:
        raise EpisodeNotAlignable("master_stream_missing",
                                  f"no {cfg.master} table was recorded: the master timeline cannot exist")
    streams = {spec.name: prepare_stream(record, spec, store.path(uuid, spec.file), cfg,
                                         cfg.streams[spec.name].detect_frozen if spec.name in cfg.streams else False)
               for spec in present}
    for s in streams.values():
        if len(s.t) < 2:
            raise EpisodeNotAlignable("stream_untrusted", f"{s.spec.name}: fewer than two trusted samples")
    synchronise_clocks(streams, record, store, uuid, cfg.clock_sync)

    m = streams[cfg.master]
    t_all = m.t_corrected
    start = max(s.t_corrected[0] for s in streams.values())
    end = min(s.t_corrected[-1] for s in streams.values())
    keep = (t_all >= start) & (t_all <= end)
    if keep.sum() < 2:
        raise EpisodeNotAlignable("no_common_span", "fewer than two master frames inside the span common to "
                                                    "all streams")
    t = t_all[keep]
    exposure = column_array(m.table, "exposure_s", m.file)[keep]
    master = MasterFrames(
        name=m.spec.name, t=t, u_clock=m.clock.uncertainty_s + m.u_steps[keep], u_exposure=0.5 * exposure,
        clock_source=f"{m.spec.name}: {m.clock.status} ({m.clock.reason})")
    columns: dict[str, np.ndarray] = {
        "t": t,
        "t_host": t + record.t_start,
        f"{m.spec.name}.seq": m.seq[keep],
        f"{m.spec.name}.frame_index": column_array(m.table, "frame_index", m.file)[keep],
    }
    alignments = [StreamAlignment(
        stream=m.spec.name, method="master", max_age_s=0.0, stale_age_s=0.0,
        offset_s=m.clock.probe_offset_s + m.clock.correction_s, offset_uncertainty_s=m.clock.uncertainty_s,
        mask_counts={}, age_p50_s=0.0, age_max_s=0.0, clock=m.clock,
        uncertainty={"clock": _term(master.u_clock, "bound", master.clock_source),
                     "exposure": _term(master.u_exposure, "measured", "half the frame's exposure (exposure_s)"),
                     "transport": _term(np.zeros(len(t)), "none", "stamped at exposure (t_event)")},
        health=_health(m))]
    present = [streams[spec.name] for spec in record.streams if spec.name != cfg.master and spec.name in streams]
    resampled, computed = resample_episode(present, t)
    slot = {p.spec.name: k for k, p in enumerate(present)}
    for spec in record.streams:
        if spec.name == cfg.master:
            continue
        if spec.name in slot:
            k, s = slot[spec.name], streams[spec.name]
            values = stream_columns(s, resampled.block(k), computed[k])
            alignments.append(resample_stream(s, master, cfg, columns, (values, resampled.stream(k))))
        else:
            missing_stream_columns(spec, len(t), columns)
    write_table(out_file, columns)
    return AlignedEpisode(
        episode_uuid=uuid, file=out_file.name, master_stream=cfg.master, n_frames=len(t),
        trimmed_frames=int((~keep).sum()), fps=m.spec.nominal_rate_hz, calibration_epochs=epochs,
        streams=alignments, missing_streams=[s.name for s in missing], raw_hashes=dict(entry.files))


def _align_imported_episode(store: RawStore, uuid: str, record: ImportedEpisodeRecord, present, missing,
                            cfg: AlignConfig, epochs: dict[str, str], out_file: Path) -> AlignedEpisode:
    """Imported streams carry event times only: see ``demogate.imported_align``."""
    try:
        episode, columns = align_imported(
            record, {s.name: store.path(uuid, s.file) for s in present}, cfg.master, cfg.imported.max_age_periods,
            cfg.imported.stale_age_periods, epochs, dict(store.entry(uuid).files), out_file.name)
    except ImportedNotAlignable as why:
        raise EpisodeNotAlignable(why.code, why.detail) from why
    for spec in missing:
        missing_stream_columns(spec, episode.n_frames, columns)
    write_table(out_file, columns)
    return episode


def align_task(store_root: Path, uuid: str, cfg: AlignConfig, epochs: dict[str, str], out_file: Path
               ) -> AlignedEpisode | UnalignedEpisode:
    """One episode, as an executor task: everything it needs is in its arguments, and it writes only its file."""
    try:
        return align_episode(RawStore(store_root), uuid, cfg, epochs, out_file)
    except EpisodeNotAlignable as why:
        # One episode without a timeline must not stop a session: it is listed, and split excludes it.
        return UnalignedEpisode(episode_uuid=uuid, code=why.code, detail=why.detail)


def align_all(store_root: Path, registry_file: Path, cfg: AlignConfig, out_dir: Path,
              executor: ExecutorConfig | None = None) -> AlignedIndex:
    store = RawStore(store_root)
    registry = read_model(registry_file, CalibrationRegistry)
    links = {link.episode_uuid: link.epochs for link in registry.links}
    (out_dir / "episodes").mkdir(parents=True, exist_ok=True)
    for uuid in store.episode_uuids:
        if uuid not in links:
            raise InputError(registry_file, f"episode {uuid} has no calibration-epoch link", field="links")
    tasks = [(Path(store_root), uuid, cfg, links[uuid], out_dir / "episodes" / f"{uuid}.parquet")
             for uuid in store.episode_uuids]
    results = map_tasks(align_task, tasks, executor or ExecutorConfig(kind="process", workers=1), stage="align",
                        labels=list(store.episode_uuids))
    episodes = [r for r in results if isinstance(r, AlignedEpisode)]
    unaligned = [r for r in results if isinstance(r, UnalignedEpisode)]
    fps = episodes[0].fps if episodes else 0.0
    master = episodes[0].master_stream if episodes else cfg.master  # imported: the camera the source has
    index = AlignedIndex(master_stream=master, fps=fps, episodes=episodes, unaligned=unaligned)
    write_model(out_dir / "index.json", index)
    return index


def summarise(index: AlignedIndex) -> dict:
    """A few scalars for `dvc exp show`; per-stream detail stays in the index."""
    out: dict[str, float] = {"episodes": len(index.episodes), "frames": sum(e.n_frames for e in index.episodes)}
    for kind in MASK_KINDS:
        out[f"{kind}_frames"] = sum(s.mask_counts.get(kind, 0) for e in index.episodes for s in e.streams)
    streams = [s for e in index.episodes for s in e.streams]
    out["drops"] = sum(s.health.drops for s in streams)
    out["duplicates"] = sum(s.health.duplicates for s in streams)
    out["reorders"] = sum(s.health.reorders for s in streams)
    out["clock_jumps"] = sum(1 for s in streams for x in s.health.clock_steps if x.kind == "clock_jump")
    out["offsets_applied"] = sum(1 for s in streams if s.clock.status == "applied")
    out["max_abs_offset_applied_ms"] = round(max([abs(s.clock.correction_s) * 1e3 for s in streams] + [0.0]), 3)
    gaps = [s.health.max_arrival_gap_s for s in streams if s.health.max_arrival_gap_s is not None]
    out["max_arrival_gap_ms"] = round(max(gaps + [0.0]) * 1e3, 3)
    out["missing_streams"] = sum(len(e.missing_streams) for e in index.episodes)
    return out


def main() -> None:
    params = load_params(AlignParams)
    with atomic_outputs(OUT, SUMMARY) as (out, summary):
        index = align_all(STORE, REGISTRY, params.align, out, params.executor)
        write_json(summary, summarise(index))


if __name__ == "__main__":
    run_stage("align", main)
