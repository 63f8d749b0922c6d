"""Alignment of imported recordings: streams that carry event times only, on one foreign clock.

An imported episode (``schemas.imported.ImportedEpisodeRecord``) has no sequence numbers, no
arrival times and usually no exposure times, and its streams are often already resampled by the
source recorder onto its camera's frame times (seed 001 does so). Align therefore does for it only
what the data support:

- the master is ``align.master`` where the episode has that camera, else its first camera (the
  choice is recorded per episode);
- values are looked up at the master's frame times with the same resamplers as native streams;
  a stream with an Euler-angle column is held, never interpolated (interpolating Euler angles is
  wrong across wraps and axes), other observations are interpolated linearly, commands held;
- max and stale ages are a number of the stream's own sample periods (``align.imported``), since no
  per-stream budget was ever configured for a foreign stream;
- stream health is read from event times (``demogate.stream_health.timestamp_health``);
- clock offsets between the original streams cannot be recovered from data resampled onto one
  clock, so none is estimated, and every uncertainty term the source gives no basis for is NaN per
  frame and ``unknown`` in the index, never zero.

The aligned table has the native layout (``schemas.aligned``); ``<stream>.seq`` is the row of the
imported table the value rests on, the only sample identity such a source has.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from demogate.clocks import episode_times
from demogate.errors import InputError
from demogate.io import column_array, read_table
from demogate.stream_health import timestamp_health
from demogate.timeline import repeated_mask, resample_frame_hold, resample_hold, resample_linear, sample_masks
from schemas.aligned import MASK_KINDS, AlignedEpisode, ClockSync, StreamAlignment, UncertaintyTerm
from schemas.imported import ImportedEpisodeRecord
from schemas.raw import StreamSpec

CAMERA_PREFIX = "camera."
# Stream names an importer gives commands (a command stays in force until replaced).
COMMAND_PREFIXES = ("action", "lerobot.action")


class ImportedNotAlignable(Exception):
    def __init__(self, code: str, detail: str):
        super().__init__(detail)
        self.code, self.detail = code, detail


def imported_master(record: ImportedEpisodeRecord, preferred: str, present: set[str]) -> str:
    cameras = [c.stream for c in record.cameras if c.stream in present]
    if preferred in cameras:
        return preferred
    if not cameras:
        raise ImportedNotAlignable("master_stream_missing", "the imported episode has no camera stream to be "
                                                            "the master timeline")
    return cameras[0]


def _method(spec: StreamSpec) -> str:
    if spec.name.startswith(CAMERA_PREFIX):
        return "frame_hold"
    if spec.name.startswith(COMMAND_PREFIXES):
        return "hold"
    if any(col.frame and "euler" in col.frame for col in spec.columns.values()):
        return "hold"  # never interpolate Euler angles
    return "linear"


def _unknown_clock(record: ImportedEpisodeRecord, spec: StreamSpec, reference: bool) -> ClockSync:
    domain = record.clock(spec.clock_domain)
    return ClockSync(
        clock_domain=spec.clock_domain, probe_offset_s=domain.offset_s,
        probe_uncertainty_s=domain.offset_uncertainty_s, status="reference" if reference else "not_estimated",
        partner=None, signals=None, expected_lag_s=None, estimate_s=None, sigma_s=None, correlation=None,
        threshold_s=None, correction_s=0.0, uncertainty_s=domain.offset_uncertainty_s,
        reason=f"imported: {domain.source}; offsets between the original streams cannot be recovered from "
               f"values the source already put on one clock")


def _unknown_term(why: str) -> UncertaintyTerm:
    return UncertaintyTerm(median_s=None, max_s=None, kind="unknown", source=why)


def _stamps(record: ImportedEpisodeRecord, spec: StreamSpec, file: Path) -> tuple[object, np.ndarray]:
    table = read_table(file)
    t = episode_times(record, column_array(table, "t_event", file), spec.clock_domain)
    if len(t) > 1 and np.any(np.diff(t) < 0):
        order = np.argsort(t, kind="stable")  # reordered rows are re-sorted; health counts them
        return table.take(order), t[order]
    return table, t


def align_imported(record: ImportedEpisodeRecord, files: dict[str, Path], preferred_master: str,
                   max_age_periods: float, stale_age_periods: float, epochs: dict[str, str], raw_hashes: dict[str, str],
                   out_name: str) -> tuple[AlignedEpisode, dict[str, np.ndarray]]:
    """Align one imported episode; ``files`` maps every present stream to its stored table."""
    present = {s.name: s for s in record.streams if s.name in files}
    master_name = imported_master(record, preferred_master, set(present))
    tables = {name: _stamps(record, spec, files[name]) for name, spec in present.items()}
    for name, (_, t) in tables.items():
        if len(t) < 2:
            raise ImportedNotAlignable("stream_untrusted", f"{name}: fewer than two samples")
    start = max(t[0] for _, t in tables.values())
    end = min(t[-1] for _, t in tables.values())
    m_table, m_t = tables[master_name]
    keep = (m_t >= start) & (m_t <= end)
    if keep.sum() < 2:
        raise ImportedNotAlignable("no_common_span", "fewer than two master frames inside the span common to all "
                                                     "streams")
    t = m_t[keep]
    n = len(t)
    master_rows = np.flatnonzero(keep)
    master_file = files[master_name]
    columns: dict[str, np.ndarray] = {
        "t": t, "t_host": t + record.t_start, f"{master_name}.seq": master_rows,
        f"{master_name}.frame_index": column_array(m_table, "frame_index", master_file)[keep]}
    master_clock = record.clock(present[master_name].clock_domain)
    exposure_known = "exposure_s" in m_table.column_names
    exposure_why = ("half the master frame's exposure (exposure_s)" if exposure_known
                    else "exposure times were not recorded by the source")
    clock_why = ("the source states no uncertainty of its clock" if master_clock.offset_uncertainty_s is None
                 else f"the source clock ({master_clock.source})")
    transport_why = "no arrival times recorded: transport delay is unknown"
    if exposure_known:
        half = 0.5 * column_array(m_table, "exposure_s", master_file)[keep]
        master_exposure = UncertaintyTerm(median_s=float(np.median(half)), max_s=float(half.max()), kind="measured",
                                          source=exposure_why)
    else:
        master_exposure = _unknown_term(exposure_why)
    master_clock_term = (_unknown_term(clock_why) if master_clock.offset_uncertainty_s is None else UncertaintyTerm(
        median_s=master_clock.offset_uncertainty_s, max_s=master_clock.offset_uncertainty_s, kind="bound",
        source=clock_why))
    alignments = [StreamAlignment(
        stream=master_name, method="master", max_age_s=0.0, stale_age_s=0.0, offset_s=master_clock.offset_s,
        offset_uncertainty_s=master_clock.offset_uncertainty_s, mask_counts={}, age_p50_s=0.0, age_max_s=0.0,
        clock=_unknown_clock(record, present[master_name], True),
        uncertainty={"clock": master_clock_term, "exposure": master_exposure,
                     "transport": _unknown_term(transport_why)},
        health=timestamp_health(tables[master_name][1], present[master_name].nominal_rate_hz))]
    for name, spec in present.items():
        if name == master_name:
            continue
        table, t_src = tables[name]
        period = 1.0 / spec.nominal_rate_hz
        method = _method(spec)
        if method == "frame_hold":
            result = resample_frame_hold(t_src, t, 0.5 * period)
            idx = column_array(table, "frame_index", files[name])
            columns[f"{name}.frame_index"] = np.where(result.pad, -1, idx[np.maximum(result.index, 0)])
            repeated = repeated_mask(result.index)
        else:
            fields = [(f, c.width) for f, c in spec.columns.items() if c.dtype == "float64"]
            if not fields:
                raise InputError(files[name], "stream has no float column to align", field="columns")
            values = np.hstack([column_array(table, f, files[name]).reshape(len(t_src), -1) for f, _ in fields])
            result = (resample_hold if method == "hold" else resample_linear)(t_src, values, t)
            start_col = 0
            for f, w in fields:
                columns[f"{name}.{f}"] = result.values[:, start_col:start_col + w]
                start_col += w
            repeated = repeated_mask(result.index) & ~result.interpolated
        age = np.abs(result.age)
        masks = sample_masks(result, repeated, max_age_periods * period, stale_age_periods * period)
        for kind in MASK_KINDS:
            columns[f"{name}.mask.{kind}"] = masks[kind]
        columns[f"{name}.seq"] = np.where(result.pad, -1, np.maximum(result.index, 0))
        columns[f"{name}.age"] = result.age
        clock = _unknown_clock(record, spec, False)
        # A clock bound exists only where the source stated one for both domains; exposure and
        # transport were never recorded. NaN propagates into u: unknown, never zero.
        bound = (np.nan if clock.uncertainty_s is None or master_clock.offset_uncertainty_s is None
                 else clock.uncertainty_s + master_clock.offset_uncertainty_s)
        u_clock = np.where(result.pad, np.nan, bound)
        columns[f"{name}.u_clock"] = u_clock
        columns[f"{name}.u_exposure"] = np.full(n, np.nan)
        columns[f"{name}.u_transport"] = np.full(n, np.nan)
        columns[f"{name}.u"] = u_clock + np.nan
        finite = age[np.isfinite(age)]
        alignments.append(StreamAlignment(
            stream=name, method=method, max_age_s=max_age_periods * period, stale_age_s=stale_age_periods * period,
            offset_s=clock.probe_offset_s, offset_uncertainty_s=clock.uncertainty_s,
            mask_counts={k: int(v.sum()) for k, v in masks.items()},
            age_p50_s=float(np.median(finite)) if finite.size else 0.0,
            age_max_s=float(finite.max()) if finite.size else 0.0, clock=clock,
            uncertainty={"clock": _unknown_term(clock_why) if np.isnan(bound) else UncertaintyTerm(
                             median_s=bound, max_s=bound, kind="bound", source="the source's stated clock bounds"),
                         "exposure": _unknown_term(f"{name} has no exposure; " + exposure_why),
                         "transport": _unknown_term(transport_why)},
            health=timestamp_health(t_src, spec.nominal_rate_hz)))
    missing_streams = [s.name for s in record.streams if s.name not in files]
    episode = AlignedEpisode(
        episode_uuid=record.episode_uuid, file=out_name, master_stream=master_name, n_frames=n,
        trimmed_frames=int((~keep).sum()), fps=present[master_name].nominal_rate_hz, calibration_epochs=epochs,
        streams=alignments, missing_streams=missing_streams, raw_hashes=raw_hashes)
    return episode, columns
