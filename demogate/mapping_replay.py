"""Replay an episode's recorded device samples through the production mapper and compare with action.mapped.

The mapper is deterministic: the same device samples give the same filtered target. So a recorded
episode whose action.mapped disagrees with its own teleop.raw replayed through the mapper of the
recorded version has a defect in one of them: a sign or unit error on a device axis, a permuted
rotation encoding, a mapper that is not the version the episode claims. Only rows the human mapper
produced are compared (owner ``human``), and the replay restarts from the recorded target at every
change of owner, because the cell resets the mapper at a handoff.

A restart cannot recover the clutch anchor the recording was made with (it was set before the first
recorded row), which leaves a constant position offset between replay and record (the filter's first
step, under a millimetre). The comparison removes the position offset found at the first compared row
after each restart: a defect that changes how device motion maps to robot motion still grows with the
motion. Rotation is compared absolutely: its offset is the device rotation of one sample, ~1e-8 rad,
and removing it would also remove a constant defect such as a permuted quaternion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from demogate.sim.mapper import Mapper, matrix_to_quat, quat_to_matrix


@dataclass(frozen=True)
class MappingReplay:
    rows_compared: int
    max_position_error_m: float
    max_rotation_error_rad: float
    max_gripper_error: float
    first_bad_row: int | None  # action.mapped row of the first disagreement

    def passed(self, position_tol_m: float, rotation_tol_rad: float, gripper_tol: float) -> bool:
        return (self.max_position_error_m <= position_tol_m and self.max_rotation_error_rad <= rotation_tol_rad
                and self.max_gripper_error <= gripper_tol)


def _rotation_angle(q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
    # Angle between unit quaternions, sign-insensitive; a non-unit or permuted quaternion shows as a large angle.
    dot = np.abs(np.sum(q_a * q_b, axis=-1)) / (np.linalg.norm(q_a, axis=-1) * np.linalg.norm(q_b, axis=-1))
    return 2.0 * np.arccos(np.clip(dot, -1.0, 1.0))


def replay_mapping(mapper: Mapper, device: dict[str, np.ndarray], mapped: dict[str, np.ndarray],
                   owner: np.ndarray, settle_s: float, position_tol_m: float, rotation_tol_rad: float,
                   gripper_tol: float) -> MappingReplay:
    """``device``/``mapped``: columns of teleop.raw and action.mapped (first deliveries, seq order).

    ``owner`` is the owner of each mapped row (from action.sent by mapped_seq). Rows within
    ``settle_s`` of a restart are not compared: the recorded target there carries the reset's
    filter state, which the replay does not have.
    """
    device_index = {int(s): i for i, s in enumerate(device["seq"])}
    axes, buttons, clutch = device["axes"], device["buttons"], device["clutch"]
    mode, confidence = device["mode"], device["tracking_confidence"]
    t_mapped = mapped["t_event"]
    pos_err, rot_err, grip_err = [], [], []
    first_bad = None
    next_device = None  # seq of the next device sample to feed
    restart_t = None
    reference = None  # position offset at the first compared row after a restart
    previous_owner = None
    for k, raw_seq in enumerate(mapped["raw_seq"]):
        human = owner[k] == "human"
        if human and (previous_owner != "human" or next_device is None):
            mapper.start_from(mapped["tcp_pos"][k], quat_to_matrix(mapped["tcp_quat"][k]),
                              float(mapped["gripper_target"][k]))
            next_device, restart_t, reference = int(raw_seq) + 1, t_mapped[k], None
            previous_owner = owner[k]
            continue
        previous_owner = owner[k]
        if not human:
            continue
        for seq in range(next_device, int(raw_seq) + 1):
            i = device_index.get(seq)
            if i is not None:  # a sample the recorder never got cannot be replayed; the gap shows as error
                mapper.ingest(axes[i], int(buttons[i]), bool(clutch[i]), str(mode[i]), float(confidence[i]))
        next_device = max(next_device, int(raw_seq) + 1)
        if t_mapped[k] - restart_t < settle_s:
            continue
        pos_offset = mapper.filt_pos - mapped["tcp_pos"][k]
        if reference is None:
            reference = pos_offset
        p = float(np.linalg.norm(pos_offset - reference))
        r = float(_rotation_angle(matrix_to_quat(mapper.filt_rot), np.asarray(mapped["tcp_quat"][k], float)))
        g = abs(float(np.clip(mapper.gripper, 0.0, 1.0)) - float(mapped["gripper_target"][k]))
        pos_err.append(p)
        rot_err.append(r)
        grip_err.append(g)
        if first_bad is None and (p > position_tol_m or r > rotation_tol_rad or g > gripper_tol
                                  or not np.isfinite([p, r, g]).all()):
            first_bad = k

    def worst(values):
        arr = np.asarray(values, float)
        return float(np.inf) if np.isnan(arr).any() else (float(arr.max()) if arr.size else 0.0)

    return MappingReplay(rows_compared=len(pos_err), max_position_error_m=worst(pos_err),
                         max_rotation_error_rad=worst(rot_err), max_gripper_error=worst(grip_err),
                         first_bad_row=first_bad)


@dataclass(frozen=True)
class IKConsistency:
    """How far the recorded IK solution's forward kinematics lands from the recorded target, per row."""

    rows: int
    max_position_error_m: float
    max_rotation_error_rad: float
    first_bad_row: int | None


def ik_consistency(fk, mapped: dict[str, np.ndarray], owner: np.ndarray, position_tol_m: float,
                   rotation_tol_rad: float) -> IKConsistency:
    """action.mapped carries both the Cartesian target and its joint solution: they must agree.

    Two fields of one record checked against each other through the robot model, so a defect in one
    of them (a permuted quaternion, a joint vector in degrees) shows even when it is constant over the
    episode, which the device replay cannot see. IK stops at its tolerance, hence a tolerance here.
    """
    rows = np.flatnonzero(owner == "human")
    if rows.size == 0:
        return IKConsistency(0, 0.0, 0.0, None)
    q = np.asarray(mapped["joint_target"], float)[rows]
    finite = np.all(np.isfinite(q), axis=1)
    pos_err = np.full(rows.size, np.inf)
    rot_err = np.full(rows.size, np.inf)
    if finite.any():
        pos, quat = fk.tcp_pose(q[finite])
        pos_err[finite] = np.linalg.norm(pos - np.asarray(mapped["tcp_pos"], float)[rows][finite], axis=1)
        rot_err[finite] = _rotation_angle(quat, np.asarray(mapped["tcp_quat"], float)[rows][finite])
    pos_err = np.where(np.isnan(pos_err), np.inf, pos_err)
    rot_err = np.where(np.isnan(rot_err), np.inf, rot_err)
    bad = (pos_err > position_tol_m) | (rot_err > rotation_tol_rad)
    return IKConsistency(int(rows.size), float(pos_err.max()), float(rot_err.max()),
                         int(rows[np.flatnonzero(bad)[0]]) if bad.any() else None)
