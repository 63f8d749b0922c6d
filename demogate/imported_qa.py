"""The QA gates' checks for imported recordings: what the source's data support, and what they cannot.

A foreign recording (seed 001's HDF5, someone else's LeRobot dataset) lacks most of what the gates
read in a native episode: no device stream, no sent/mapped distinction, no authority or safety
stream, no sequence numbers or arrival times, often no joint positions. Each gate therefore runs,
for an imported episode, the checks whose inputs exist, and lists the rest as not applicable with
the reason; nothing is inferred to fill the gaps.

What is unknown still decides: seed 000's promotion rules reject units, frames or authority that
are unclear and a stop that may hide inside a success. Unknown authority or action boundary
therefore quarantines the episode (held back until someone supplies what the source lacks),
declared-but-unrecorded units make it conditional, and an unknown safety record quarantines it.
"""

from __future__ import annotations

import numpy as np

from demogate.clocks import episode_times
from demogate.gatekit import Findings
from demogate.io import column_array, read_table
from demogate.raw_replay import non_finite
from demogate.stream_health import timestamp_health
from schemas.common import Verdict
from schemas.imported import ImportedEpisodeRecord, NotApplicable

# Units a position column may carry, in metres.
METRES_PER_UNIT = {"m": 1.0, "mm": 1e-3}


def is_imported(record) -> bool:
    return isinstance(record, ImportedEpisodeRecord)


def not_applicable(items: dict[str, str]) -> list[NotApplicable]:
    return [NotApplicable(item=item, reason=reason) for item, reason in items.items()]


# ------------------------------------------------------------------------------------------------
# Gate A: interface contract
# ------------------------------------------------------------------------------------------------

GATE_A_NOT_APPLICABLE = {
    "mapping_replay": "no teleoperation device stream: device samples cannot be replayed through the mapper",
    "ik_consistency": "no mapped joint targets recorded",
    "contract_dictionary": "imported streams follow the importer's dictionary, not the native contract; "
                           "their units and frames are checked instead",
}


def contract_findings(record: ImportedEpisodeRecord, findings: Findings) -> None:
    """Units, frames, action boundary and authority of one imported episode, as far as the source states them."""
    uuid = record.episode_uuid
    unknown_units = [f"{s.name}.{c}" for s in record.streams for c, col in s.columns.items()
                     if col.unit == "unknown" and col.dtype == "float64"]
    if unknown_units:
        findings.flag(uuid, Verdict.QUARANTINE, "units_or_frames_unclear",
                      f"no unit known for {', '.join(unknown_units[:6])}" + (" ..." if len(unknown_units) > 6 else ""))
    declared = [s.name for s in record.streams if any(col.unit not in ("unknown", "index") and col.dtype == "float64"
                                                      for col in s.columns.values())]
    if declared:
        findings.flag(uuid, Verdict.CONDITIONAL, "units_declared_not_recorded",
                      f"units of {', '.join(declared)} come from the source config, not from the recording")
    if not any(s.name == "action.sent" for s in record.streams):
        findings.flag(uuid, Verdict.QUARANTINE, "action_boundary_unknown",
                      "the source records no action.sent: what the robot received cannot be told from what was "
                      "intended (" + "; ".join(f"{k}: {v}" for k, v in record.semantics.items()
                                                 if k.startswith(("action", "lerobot.action"))) + ")")
    if record.authority_transitions is None:
        findings.flag(uuid, Verdict.QUARANTINE, "authority_unknown",
                      "no authority stream recorded: human demonstration, correction and policy segments cannot "
                      "be told apart")
    for clock in record.clock_domains:
        if clock.offset_uncertainty_s is None:
            findings.flag(uuid, Verdict.CONDITIONAL, "clock_uncertainty_unknown",
                          f"{clock.name}: the source states no uncertainty of its clock")


# ------------------------------------------------------------------------------------------------
# Gate B: timing and authority reconstruction
# ------------------------------------------------------------------------------------------------

GATE_B_NOT_APPLICABLE = {
    "sequence_reconstruction": "no sequence numbers or arrival times: drops, duplicates and reorders are read "
                               "from event-time gaps, repeats and reversals only",
    "event_timeline": "no clutch, mode, intervention or watchdog events recorded",
    "authority_chain": "no authority transitions recorded",
}


def timing_findings(record: ImportedEpisodeRecord, paths: dict, max_gap_ms: float, max_camera_drop_fraction: float,
                    findings: Findings) -> dict:
    """Event-time health of every stored imported stream: drops, long gaps, repeated and reversed stamps."""
    uuid = record.episode_uuid
    row = {"episode": uuid[:8]}
    stamps = {spec.name: episode_times(record, column_array(read_table(paths[spec.name]), "t_event",
                                                            paths[spec.name]), spec.clock_domain)
              for spec in record.streams if spec.name in paths}
    cameras = [t for name, t in stamps.items() if name.startswith("camera.")]
    for spec in record.streams:
        if spec.name not in paths:
            continue
        t = stamps[spec.name]
        h = timestamp_health(t, spec.nominal_rate_hz)
        row[f"{spec.name} drops"] = h.drops
        expected = h.samples + h.drops
        if not spec.name.startswith("camera.") and any(np.array_equal(t, c) for c in cameras):
            # The source stored this stream at its camera's frame times (seed 001 does): its gaps are the
            # camera's dropped frames, reported once, under the camera.
            row[f"{spec.name} drops"] = "camera's"
            continue
        if spec.name.startswith("camera."):
            if expected and h.drops / expected > max_camera_drop_fraction:
                findings.flag(uuid, Verdict.CONDITIONAL, "camera_drops",
                              f"{spec.name}: {h.drops}/{expected} frames missing from the event-time grid")
        elif h.drops:
            findings.flag(uuid, Verdict.QUARANTINE, "sequence_gap",
                          f"{spec.name}: {h.drops} samples missing from the event-time grid")
        if h.max_event_gap_s is not None and h.max_event_gap_s * 1e3 > max_gap_ms:
            findings.flag(uuid, Verdict.QUARANTINE, "long_gap",
                          f"{spec.name}: {h.max_event_gap_s * 1e3:.0f} ms without a sample (limit {max_gap_ms:.0f})")
        if h.reorders:
            findings.flag(uuid, Verdict.QUARANTINE, "reordered_stamps",
                          f"{spec.name}: {h.reorders} samples stamped before their predecessor")
        if h.duplicates:
            findings.flag(uuid, Verdict.CONDITIONAL, "repeated_stamps",
                          f"{spec.name}: {h.duplicates} samples share their predecessor's stamp")
    return row


# ------------------------------------------------------------------------------------------------
# Gate C: commands, states and safety events
# ------------------------------------------------------------------------------------------------

GATE_C_NOT_APPLICABLE = {
    "safety_event_links": "no supervisor stream (watchdog, stops, rejections) recorded",
    "safety_envelope": "no safety limits recorded",
    "closing_drift_probe": "the source holds no drift-probe captures",
}


def safety_findings(record: ImportedEpisodeRecord, findings: Findings) -> None:
    uuid = record.episode_uuid
    if record.safety_events is None:
        findings.flag(uuid, Verdict.QUARANTINE, "safety_events_unknown",
                      "no safety events recorded: a protective stop inside this episode cannot be ruled out")
    if record.outcome is None:
        findings.flag(uuid, Verdict.CONDITIONAL, "outcome_unknown", "the source records no outcome or operator "
                                                                   "success")


# ------------------------------------------------------------------------------------------------
# Gate D: offline replay
# ------------------------------------------------------------------------------------------------

GATE_D_NOT_APPLICABLE = {
    "shadow_replay": "no joint positions or sent joint targets: nothing to replay through the kinematic model",
    "interface_replay": "no sent commands with acknowledgements and deadlines recorded",
    "frozen_streams": "imported values are resampled (often quantised) by the source recorder: a bit-exact "
                      "repeat is no evidence of a stuck sensor",
}


def _position_column(record: ImportedEpisodeRecord):
    """The measured TCP position stream and column an importer marked, with its unit in metres."""
    for spec in record.streams:
        if not record.semantics.get(spec.name, "").startswith("state.measured"):
            continue
        col = spec.columns.get("position")
        if col is not None and col.width == 3 and col.unit in METRES_PER_UNIT:
            return spec, METRES_PER_UNIT[col.unit]
    return None, None


def replay_findings(record: ImportedEpisodeRecord, paths: dict, aligned_table, teleport_mm: float,
                    max_gap_ms: float, findings: Findings) -> dict:
    """Non-finite values in every stored stream, master-time gaps, and one-frame TCP teleports."""
    uuid = record.episode_uuid
    row = {"episode": uuid[:8]}
    for spec in record.streams:
        if spec.name not in paths:
            continue
        table = read_table(paths[spec.name])
        columns = {c: column_array(table, c, paths[spec.name]) for c, col in spec.columns.items()
                   if col.dtype == "float64"}
        for f in non_finite(spec.name, columns, spec):
            findings.flag(uuid, Verdict.QUARANTINE, f.code, f.detail)
    t = column_array(aligned_table, "t")
    dt = np.diff(t)
    if np.any(dt <= 0):
        findings.flag(uuid, Verdict.REJECT, "clock_jump_backwards", f"{int(np.sum(dt <= 0))} non-increasing frames")
    if dt.size and dt.max() * 1e3 > max_gap_ms:
        findings.flag(uuid, Verdict.QUARANTINE, "long_gap", f"{dt.max() * 1e3:.0f} ms between master frames")
    spec, scale = _position_column(record)
    if spec is None:
        row["peak TCP jump mm"] = "n/a"
        return row
    table = read_table(paths[spec.name])
    t_src = episode_times(record, column_array(table, "t_event", paths[spec.name]), spec.clock_domain)
    pos = column_array(table, "position", paths[spec.name]) * scale
    order = np.argsort(t_src, kind="stable")
    t_src, pos = t_src[order], pos[order]
    finite = np.all(np.isfinite(pos), axis=1)
    t_src, pos = t_src[finite], pos[finite]
    jumps = np.linalg.norm(np.diff(pos, axis=0), axis=1) * 1e3 if len(pos) > 1 else np.zeros(0)
    # Across a gap the arm moves for several periods: that is the gap's finding, not a teleport.
    consecutive = np.diff(t_src) <= 1.5 / spec.nominal_rate_hz
    jumps = jumps[consecutive]
    peak = float(jumps.max()) if jumps.size else 0.0
    if peak > teleport_mm:
        findings.flag(uuid, Verdict.QUARANTINE, "teleport", f"{spec.name}.position: {peak:.0f} mm in one sample")
    row["peak TCP jump mm"] = round(peak, 1)
    return row
