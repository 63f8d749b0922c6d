"""The non-actuating recorder: turns true-time simulator signals into raw stream records.

The simulator samples every sensor in true time. Real cells never see true time:
each stream is stamped by its own clock, arrives late over its own transport, and
cameras drop frames. This module applies exactly those effects, writes the raw
episode directory, and returns the ground truth separately so later stages can be
measured against it without ever reading it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from demogate.clocks import host_to_domain
from demogate.faults import (
    apply_stream_faults,
    camera_fault_drops,
    dropped_streams,
    missing_modality_records,
    truncate_video,
    video_truncations,
)
from demogate.io import write_model, write_table
from demogate.video import encode_video
from schemas.common import SafetyEventKind
from schemas.faults import FaultSpec
from schemas.raw import (
    AuthorityTransition,
    CameraSpec,
    ClockDomain,
    EpisodeRecord,
    EvaluatorOutcome,
    OperatorOutcome,
    ResetRecord,
    SafetyEvent,
    SafetyLimitsRecord,
)
from schemas.streams import CAMERAS, expected_streams

RECORDER_VERSION = "demogate.recorder/1.2.0"
EVALUATOR_VERSION = "demogate.insertion_evaluator/1.0.0"
VIDEO_CODEC = "libx264"


@dataclass(frozen=True)
class ClockTruth:
    offset_s: float
    drift_ppm: float
    probe_sigma_s: float
    # Defects the sync probe does not see: a constant delay (seed 002's ~333 ms encoder
    # delay) and a step of the clock at some episode time.
    unmodelled_offset_s: float = 0.0
    jump_at_s: float | None = None
    jump_s: float = 0.0


# Sensor noise, 1 sigma, added to measured streams as the recorder receives them. Real joint encoders,
# torque sensors, gripper width readings and F/T sensors never repeat a reading exactly for long; a
# stuck driver does, which is what gate D's frozen-stream check relies on.
SENSOR_NOISE = {
    ("joint_state", "position"): 1e-5,  # rad
    ("joint_state", "velocity"): 2e-3,  # rad/s
    ("joint_state", "effort"): 0.02,  # N*m
    ("gripper_state", "width"): 2e-5,  # m
    ("force", "wrench"): (0.05, 0.05, 0.05, 0.002, 0.002, 0.002),  # N x3, N*m x3
}


def _noisy(rng: np.random.Generator, stream: str, field: str, values: np.ndarray) -> np.ndarray:
    sigma = np.asarray(SENSOR_NOISE[(stream, field)], float)
    values = np.asarray(values, np.float64)
    return values + rng.normal(0.0, 1.0, values.shape) * sigma


@dataclass(frozen=True)
class CameraRegime:
    """How a camera link delivers frames: independent drops, drop bursts, late and repeated deliveries."""

    name: str
    drop_probability: float
    transport_ms: float
    transport_jitter_ms: float
    exposure_ms: float
    burst_probability: float = 0.0
    burst_max_frames: int = 1
    reorder_probability: float = 0.0
    # The driver decodes a delivered frame before the recorder sees it: a term of its own beside
    # transport and exposure, because a loaded host stretches decoding, not the link.
    decode_ms: float = 0.0
    decode_jitter_ms: float = 0.0
    duplicate_probability: float = 0.0


def camera_keep_mask(rng: np.random.Generator, n: int, regime: CameraRegime) -> np.ndarray:
    """Frames that survive the link: a burst drops 1..burst_max_frames consecutive frames."""
    keep = np.ones(n, bool)
    burst_left, recovering = 0, False
    for i in range(1, n):  # the first frame anchors the episode start for every reader
        if burst_left:
            keep[i], burst_left = False, burst_left - 1
            recovering = burst_left == 0
        elif recovering:
            recovering = False  # a link that just recovered delivers at least one frame
        elif rng.random() < regime.burst_probability:
            burst_left = int(rng.integers(0, regime.burst_max_frames))
            keep[i], recovering = False, burst_left == 0
        else:
            keep[i] = rng.random() >= regime.drop_probability
    return keep


@dataclass(frozen=True)
class EpisodeContext:
    episode_uuid: str
    session_id: str
    block_id: str
    index_in_block: int
    operator_id: str
    object_instance: str
    scene_id: str
    task_card_version: str
    initial_state_bin: str
    t_host_start: float
    rates_hz: dict[str, float]
    clocks: dict[str, ClockTruth]
    transport_ms: dict[str, float]
    camera_regime: CameraRegime
    seed: int
    safety_limits: SafetyLimitsRecord | None = None
    faults: tuple[FaultSpec, ...] = ()  # this episode's injected defects only


def _arrival(rng: np.random.Generator, t_host: np.ndarray, mean_ms: float, jitter_ms: float) -> np.ndarray:
    # Transport delay is never negative; an exponential tail gives the long-tail bursts real links show.
    jitter = rng.exponential(max(jitter_ms, 1e-6), size=t_host.shape) * 1e-3
    return t_host + mean_ms * 1e-3 + jitter


def _recorded_clock(rng: np.random.Generator, name: str, truth: ClockTruth) -> ClockDomain:
    """The sync probe's estimate: the truth plus probe noise, with the noise bound as uncertainty."""
    return ClockDomain(
        name=name,
        offset_s=float(truth.offset_s + rng.normal(0.0, truth.probe_sigma_s)),
        offset_uncertainty_s=float(3.0 * truth.probe_sigma_s),
        drift_ppm=float(truth.drift_ppm),
        source="sync_probe",
    )


def _stamp(t_true: np.ndarray, ctx: EpisodeContext, domain: str) -> np.ndarray:
    truth = ctx.clocks[domain]
    t_true = np.asarray(t_true, dtype=np.float64)
    stamped = host_to_domain(t_true + ctx.t_host_start, truth.offset_s, truth.drift_ppm) + truth.unmodelled_offset_s
    if truth.jump_at_s is not None:
        stamped = stamped + np.where(t_true >= truth.jump_at_s, truth.jump_s, 0.0)
    return stamped


def record_episode(sim, ctx: EpisodeContext, out_dir: Path, encode=encode_video) -> dict:
    """Write one raw episode directory from a SimEpisode; return its ground truth.

    ``encode`` writes a video (``encode_video``'s signature); capture_sim passes one that runs each
    encoding in a fresh process, because x264 output in a process depends on what that process
    encoded or rendered before.
    """
    rng = np.random.default_rng(ctx.seed)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = ctx.t_host_start
    joint_names = list(sim.meta["joint_names"])
    streams = expected_streams(joint_names, ctx.rates_hz)
    clocks_truth = {name: truth for name, truth in ctx.clocks.items()}
    clocks_rec = [_recorded_clock(rng, name, truth) for name, truth in clocks_truth.items()]
    clocks_rec.append(ClockDomain(name="host", offset_s=0.0, offset_uncertainty_s=0.0, source="reference"))

    def base(t_true, domain, transport_key=None, transport_ms=None, jitter_ms=0.5):
        n = len(t_true)
        mean = transport_ms if transport_ms is not None else ctx.transport_ms[transport_key]
        t_event = _stamp(t_true, ctx, domain) if domain != "host" else t_true + t0
        return {
            "seq": np.arange(n, dtype=np.int64),
            "t_event": t_event,
            "t_arrival": _arrival(rng, t_true + t0, mean, jitter_ms),
            "clock_domain": np.full(n, domain, dtype=object),
        }

    injections = missing_modality_records(ctx.faults, ctx.episode_uuid)

    def write_stream(name: str, t_true: np.ndarray, columns: dict) -> None:
        """Faults are applied to what the recorder writes, never to the simulation itself."""
        columns, records = apply_stream_faults(name, columns, np.asarray(t_true), ctx.faults, ctx.episode_uuid)
        injections.extend(records)
        write_table(out_dir / f"{name}.parquet", columns)

    dev = sim.device
    write_stream("teleop.raw", dev.t, {
        **base(dev.t, "device", "device"),
        "axes": dev.axes, "buttons": np.asarray(dev.buttons, dtype=np.int64),
        "clutch": np.asarray(dev.clutch, dtype=bool), "mode": np.asarray(dev.mode, dtype=object),
        "tracking_confidence": np.asarray(dev.tracking_confidence, dtype=np.float64),
    })
    mapped = sim.mapped
    raw_seq = np.searchsorted(dev.t, mapped.t, side="right") - 1
    write_stream("action.mapped", mapped.t, {
        **base(mapped.t, "host", transport_ms=0.2),
        "raw_seq": raw_seq.astype(np.int64), "tcp_pos": mapped.tcp_pos, "tcp_quat": mapped.tcp_quat,
        "joint_target": mapped.joint_target, "gripper_target": np.asarray(mapped.gripper_target, np.float64),
    })
    sent = sim.sent
    sent_cols = base(sent.t, "host", transport_ms=0.3)
    write_stream("action.sent", sent.t, {
        **sent_cols,
        "mapped_seq": np.arange(len(sent.t), dtype=np.int64),
        "joint_target": sent.joint_target, "gripper_target": np.asarray(sent.gripper_target, np.float64),
        "projection_delta": sent.projection_delta,
        "rejection_code": np.asarray(sent.rejection_code, dtype=object),
        "controller_mode": np.full(len(sent.t), "joint_position", dtype=object),
        "deadline": np.asarray(sent.deadline, np.float64) + t0,
        "t_ack": _stamp(np.asarray(sent.t_ack, np.float64), ctx, "controller"),  # NaN stays NaN: never acked
        "owner": np.asarray(sent.owner, dtype=object),
    })
    js = sim.joint_state
    write_stream("joint_state", js.t, {
        **base(js.t, "controller", "joint_state"),
        "position": _noisy(rng, "joint_state", "position", js.position),
        "velocity": _noisy(rng, "joint_state", "velocity", js.velocity),
        "effort": _noisy(rng, "joint_state", "effort", js.effort),
    })
    gs = sim.gripper_state
    write_stream("gripper_state", gs.t, {
        # A width reading is a distance: noise around a closed gripper folds back, it does not go negative.
        **base(gs.t, "gripper", "gripper"), "width": np.abs(_noisy(rng, "gripper_state", "width", gs.width)),
    })
    fs = sim.force
    write_stream("force", fs.t, {**base(fs.t, "ft_sensor", "force"), "wrench": _noisy(rng, "force", "wrench",
                                                                                       fs.wrench)})

    regime = ctx.camera_regime
    cameras = []
    camera_truth = {}
    dropped = dropped_streams(ctx.faults)
    truncations = video_truncations(ctx.faults)
    for name in CAMERAS:
        t_mid, images = sim.cameras[name]
        keep = camera_keep_mask(rng, len(t_mid), regime)
        fault_dropped, drop_records = camera_fault_drops(ctx.faults, f"camera.{name}", t_mid, ctx.episode_uuid)
        keep &= ~fault_dropped
        injections.extend(drop_records)
        kept = np.flatnonzero(keep)
        # A duplicate delivery hands the same frame (same seq, same exposure) to the recorder twice.
        duplicated = rng.random(len(kept)) < regime.duplicate_probability
        duplicated[0] = False
        rows = np.repeat(kept, np.where(duplicated, 2, 1))
        domain = f"camera_{name}"
        t_true = np.asarray(t_mid)[rows]
        # Delivery = exposure midpoint + half the exposure (readout) + transport + decode, each its own term.
        cols = base(t_true, domain, transport_ms=regime.transport_ms + regime.exposure_ms / 2,
                    jitter_ms=regime.transport_jitter_ms)
        decode_s = _arrival(rng, np.zeros(len(rows)), regime.decode_ms, regime.decode_jitter_ms)
        cols["t_arrival"] = cols["t_arrival"] + decode_s
        period = 1.0 / ctx.rates_hz["camera"]
        late = rng.random(len(rows)) < regime.reorder_probability
        late[0] = False
        # A late frame arrives after its successor: the recorder logs it out of arrival order.
        cols["t_arrival"] = cols["t_arrival"] + np.where(late, rng.uniform(1.2, 2.5, len(rows)) * period, 0.0)
        cols["seq"] = rows.astype(np.int64)  # gaps in seq are the drops, repeats the duplicates
        cols["frame_index"] = np.arange(len(rows), dtype=np.int64)
        cols["exposure_s"] = np.full(len(rows), regime.exposure_ms * 1e-3)
        video = f"camera.{name}.mp4"
        h, w = images.shape[1:3]
        # A missing modality stays declared in episode.json with its files absent: the gap must be
        # visible to every reader, not hidden by a shorter stream list.
        cameras.append(CameraSpec(name=name, video_file=video, stream=f"camera.{name}", width=int(w),
                                  height=int(h), codec=VIDEO_CODEC))
        if f"camera.{name}" not in dropped:
            write_stream(f"camera.{name}", t_true, cols)
            encode(out_dir / video, images[rows], fps=int(ctx.rates_hz["camera"]), codec=VIDEO_CODEC)
            if f"camera.{name}" in truncations:
                injections.append(truncate_video(out_dir / video, truncations[f"camera.{name}"], ctx.episode_uuid))
        gaps = np.diff(np.asarray(t_mid)[kept])
        camera_truth[name] = {"frames_rendered": int(len(t_mid)), "frames_dropped": int((~keep).sum()),
                              "drop_fraction": float((~keep).mean()), "max_gap_s": float(gaps.max(initial=0.0)),
                              "duplicates": int(duplicated.sum()), "late_deliveries": int(late.sum()),
                              # Per-frame truth, by rendered-frame index (= recorded seq), for mask accuracy.
                              "dropped_seq": np.flatnonzero(~keep).tolist(),
                              "duplicated_seq": kept[duplicated].tolist(),
                              "late_seq": rows[late].tolist(),
                              "latency_terms_ms": {"readout": regime.exposure_ms / 2,
                                                   "transport": regime.transport_ms,
                                                   "transport_jitter_mean": regime.transport_jitter_ms,
                                                   "decode": regime.decode_ms,
                                                   "decode_jitter_mean": regime.decode_jitter_ms},
                              "decode_delay_s_mean": float(decode_s.mean()) if len(rows) else 0.0}

    duration = float(max(js.t[-1], sent.t[-1]))
    outcome = sim.outcome
    transitions = [
        AuthorityTransition(from_state=tr["from_state"], to_state=tr["to_state"], requester=tr["requester"],
                            approver=tr["approver"], reason=tr["reason"], t_event=float(tr["t"]) + t0,
                            sent_seq=int(tr["sent_seq"]))
        for tr in sim.authority_transitions
    ]
    safety_events = [
        SafetyEvent(kind=ev["kind"], t_event=float(ev["t"]) + t0, sent_seq=ev["sent_seq"], code=str(ev["code"]),
                    detail=str(ev["detail"]))
        for ev in sim.safety_events
    ]
    stopped = any(ev.kind in (SafetyEventKind.PROTECTIVE_STOP, SafetyEventKind.ESTOP) for ev in safety_events)
    if stopped:
        terminated_by = "stop"
    else:
        terminated_by = "success" if outcome.success else ("timeout" if outcome.failure == "timeout" else "failure")
    record = EpisodeRecord(
        episode_uuid=ctx.episode_uuid, session_id=ctx.session_id, block_id=ctx.block_id,
        index_in_block=ctx.index_in_block, operator_id=ctx.operator_id, object_instance=ctx.object_instance,
        scene_id=ctx.scene_id, robot=str(sim.meta["robot"]), dof=len(joint_names), joint_names=joint_names,
        task_card_version=ctx.task_card_version, t_start=t0, t_end=t0 + duration,
        clock_domains=clocks_rec, streams=streams, cameras=cameras, authority_transitions=transitions,
        safety_events=safety_events,
        outcome=OperatorOutcome(operator_success=bool(sim.operator_success),
                                failure=outcome.failure if outcome.failure else None,
                                termination=terminated_by),
        evaluation=EvaluatorOutcome(evaluator_version=EVALUATOR_VERSION, task_card_version=ctx.task_card_version,
                                    success=bool(outcome.success), peg_depth_m=float(outcome.peg_depth_m),
                                    lateral_error_m=float(outcome.lateral_error_m), tilt_deg=float(outcome.tilt_deg),
                                    failure=outcome.failure or None),
        reset=ResetRecord(reset_policy_version="manual_reset@1", reset_actor="human",
                          initial_state_bin=ctx.initial_state_bin,
                          reset_duration_s=float(rng.uniform(4.0, 12.0)), manual_adjustment=True,
                          reason="operator replaces peg and homes the arm"),
        safety_limits=ctx.safety_limits,
        mapper_version=str(sim.meta["mapper_version"]), recorder_version=RECORDER_VERSION,
    )
    write_model(out_dir / "episode.json", record)
    return {
        "episode_uuid": ctx.episode_uuid,
        "clocks": {name: vars(truth) for name, truth in clocks_truth.items()},
        "cameras": camera_truth,
        "outcome": {k: (v if not isinstance(v, np.generic) else v.item()) for k, v in vars(outcome).items()},
        "operator_success": bool(sim.operator_success),
        "policy_actions_after_request": sim.policy_actions_after_request,
        "phases": [(float(t), str(p)) for t, p in sim.phases],
        "model_sha256": str(sim.meta.get("model_sha256", "")),
        "injections": [r.model_dump(mode="json") for r in injections],
    }
