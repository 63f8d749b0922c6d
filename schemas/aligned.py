"""Aligned episodes: every stream resampled onto a master timeline with age, uncertainty and masks.

The per-frame table (``data/aligned/episodes/<uuid>.parquet``) holds, for every stream ``s``
other than the master: its value columns ``s.<field>``, ``s.seq`` (source sample the value rests
on, -1 where none), the five masks ``s.mask.<kind>``, the age ``s.age`` (seconds, ``t - t_event``)
and the uncertainty ``s.u = s.u_clock + s.u_exposure + s.u_transport`` (seconds, bounds relative
to the master frame's time). Cameras carry ``s.frame_index`` (row of the raw video) instead of
values. Shared columns: ``t`` (episode timeline), ``t_host``, ``<master>.seq``,
``<master>.frame_index``. A stream the record declares but the raw store lacks keeps its columns,
all masked ``missing``, values NaN and indices -1: never filled.

The index (:class:`AlignedIndex`) says how each stream was put there: the clock corrections
applied and why, the uncertainty terms and where they come from, and the stream's health.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from schemas.common import StrictModel

ALIGNED_SCHEMA = "demogate.aligned_index/2"

MASK_KINDS = ("pad", "missing", "repeated", "interpolated", "stale")
UNCERTAINTY_TERMS = ("clock", "exposure", "transport")


class ClockStepRecord(StrictModel):
    """A change of a stream's stamps against its sample grid (see demogate.clock_sync)."""

    seq: int = Field(description="first sample after the step")
    t_s: float = Field(description="its stamp before correction, episode timeline, s")
    step_s: float = Field(description="how far the stamps moved; positive: later")
    uncertainty_s: float = Field(description="bound on the error of step_s")
    kind: Literal["clock_jump", "source_pause"] = Field(
        description="clock_jump: the stamps stepped while arrivals kept pace; source_pause: the source "
                    "stopped producing (arrivals stopped too), a gap rather than a clock defect")
    corrected: bool = Field(description="later stamps were shifted back by step_s before alignment")


class StreamHealth(StrictModel):
    """Seed 000 section 1.1 for one stream of one episode; None where undefined (too few samples)."""

    basis: Literal["seq", "t_event"] = Field(
        "seq", description="seq: counted from sequence numbers and arrival times as recorded; t_event: the "
                           "source recorded neither (imported), so drops, duplicates and reorders are read "
                           "from event-time gaps, repeats and reversals, and arrival figures are None")
    nominal_rate_hz: float
    deliveries: int = Field(description="rows in the raw table, duplicate deliveries included")
    samples: int = Field(description="distinct sequence numbers delivered")
    inter_arrival_p50_s: float | None
    inter_arrival_p95_s: float | None
    inter_arrival_p99_s: float | None
    max_arrival_gap_s: float | None
    max_event_gap_s: float | None = Field(description="largest gap between trusted event times, corrected")
    drops: int = Field(description="sequence numbers missing between delivered samples")
    drop_ranges: list[list[int]] = Field(description="inclusive [first, last] seq of each gap")
    duplicates: int = Field(description="extra deliveries of a sequence number")
    duplicate_seq: list[int]
    reorders: int = Field(description="samples that arrived after a higher-numbered sample")
    reordered_seq: list[int]
    stuck_stamps: int = Field(description="samples stamped with their predecessor's event time; not used")
    stuck_ranges: list[list[int]] = Field(description="inclusive [first, last] seq of each run of stuck stamps")
    bad_stamps: int = Field(description="lone stamps off the sample grid; not used")
    clock_steps: list[ClockStepRecord]
    latency_p50_s: float | None = Field(description="arrival minus corrected event time (host clock)")
    latency_p95_s: float | None
    arrived_before_event: int = Field(
        description="samples whose corrected event time is after their arrival: an uncorrected offset")


ClockStatus = Literal["reference", "applied", "not_significant", "inconclusive", "unavailable", "not_estimated",
                      "disabled"]


class ClockSync(StrictModel):
    """How a stream's stamps were mapped onto the episode timeline."""

    clock_domain: str
    probe_offset_s: float = Field(description="the recorder's sync-probe estimate, applied first")
    probe_uncertainty_s: float | None = Field(description="None: unknown (an imported source states none)")
    status: ClockStatus = Field(
        description="reference: the reference stream's clock; applied: a cross-correlation offset was "
                    "applied; not_significant: estimated, within its doubt, not applied; inconclusive: no "
                    "clear correlation peak; unavailable: a signal could not be computed; not_estimated: "
                    "no motion pair configured; disabled: clock_sync off")
    partner: str | None = Field(description="stream whose motion the estimate is against")
    signals: str | None = Field(description="the two motion signals correlated")
    expected_lag_s: float | None = Field(description="known delay of this stream's motion behind the partner's")
    estimate_s: float | None = Field(description="offset against the partner: correlation lag minus expected lag")
    sigma_s: float | None = Field(description="standard error (jackknife over time blocks + grid)")
    correlation: float | None
    threshold_s: float | None = Field(description="|estimate| had to exceed this to be applied")
    correction_s: float = Field(description="subtracted from the probe-mapped stamps (own + partner's)")
    uncertainty_s: float | None = Field(description="bound on the remaining clock error of this stream; None: "
                                                     "unknown (an imported source states none)")
    reason: str


class UncertaintyTerm(StrictModel):
    """One term of u for a stream, over the episode's aligned frames."""

    median_s: float | None
    max_s: float | None
    kind: Literal["measured", "bound", "none", "unknown"] = Field(
        description="unknown: the source did not record what the term needs (imported recordings)")
    source: str = Field(description="where the number comes from")


class StreamAlignment(StrictModel):
    stream: str
    method: Literal["linear", "slerp", "hold", "frame_hold", "nearest", "master"]
    max_age_s: float
    stale_age_s: float
    offset_s: float = Field(description="total offset applied: probe estimate + correction, s")
    offset_uncertainty_s: float | None = Field(description="bound on the remaining clock error, s; None: unknown")
    mask_counts: dict[str, int]
    age_p50_s: float
    age_max_s: float
    clock: ClockSync
    uncertainty: dict[str, UncertaintyTerm] = Field(description="clock / exposure / transport, vs the master frame")
    health: StreamHealth


class AlignedEpisode(StrictModel):
    episode_uuid: str
    file: str
    master_stream: str
    n_frames: int
    trimmed_frames: int = Field(description="master frames outside the span common to all streams")
    fps: float
    calibration_epochs: dict[str, str]
    streams: list[StreamAlignment] = Field(description="every stream present in the raw store")
    missing_streams: list[str] = Field(description="declared by the record, absent from the raw store: "
                                                   "their columns are all masked missing")
    raw_hashes: dict[str, str] = Field(description="raw file -> sha256 this episode was aligned from")

    def stream(self, name: str) -> StreamAlignment:
        for s in self.streams:
            if s.stream == name:
                return s
        raise KeyError(name)


class UnalignedEpisode(StrictModel):
    """An episode whose data give no timeline (e.g. its master camera was never recorded)."""

    episode_uuid: str
    code: str
    detail: str


class AlignedIndex(StrictModel):
    schema_version: Literal["demogate.aligned_index/2"] = ALIGNED_SCHEMA
    master_stream: str
    fps: float
    episodes: list[AlignedEpisode]
    unaligned: list[UnalignedEpisode] = Field(default_factory=list, description="listed, never dropped silently")
