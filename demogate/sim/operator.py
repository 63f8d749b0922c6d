"""Scripted operator and the simulated 6-DoF teleop device they hold.

The operator's intent is a time-parameterised TCP pose in the robot base frame plus a grip command, through
the phases approach, pre_grasp, grasp, lift, transport, align, insert, release, retreat. Waypoints are
joined by minimum-jerk segments. Like a person watching the wrist camera, the operator looks at the scene at
a few moments (peg on the table, peg over the hole) and corrects the rest of the plan by what they see, with
a perception error; in between they move open-loop. Habits (speed, tremor, overshoot, hesitation) come from
`OperatorSpec`; everything is deterministic from the seed.

`TeleopDevice` turns intent into raw device samples: the operator's hand moves a position device whose frame
is rotated relative to the robot base (see mapper.R_BASE_DEVICE) and scaled by mode, in mm and degrees,
with clutching (the hand re-centres the device while the clutch is open), a coarse/fine mode switch before
alignment, the grip button and a tracking confidence.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from demogate.sim.mapper import (
    MODE_SCALES,
    R_BASE_DEVICE,
    base_to_device,
    matrix_to_rotvec,
    rad_to_deg,
    rotvec_to_matrix,
)

PHASES = (
    "approach",
    "pre_grasp",
    "grasp",
    "lift",
    "transport",
    "align",
    "insert",
    "release",
    "retreat",
    "done",
)

BUTTON_GRIP = 1 << 0
BUTTON_DEADMAN = 1 << 1


@dataclass(frozen=True)
class OperatorSpec:
    operator_id: str = "op_a"
    speed_scale: float = 1.0  # > 1 is faster
    tremor_mm: float = 0.3  # hand tremor amplitude at the device, mm
    tremor_hz: float = 9.0
    overshoot_mm: float = 3.0  # past the hover point over the hole, along the transport direction
    hesitation_s: float = 0.3  # extra pause before committing to the insertion
    perception_noise_mm: float = 0.4  # error of what the operator sees vs truth (1 sigma)
    reclutch_in_transport: bool = True


OPERATORS: dict[str, OperatorSpec] = {
    "op_a": OperatorSpec(),
    "op_b": OperatorSpec(
        operator_id="op_b", speed_scale=1.25, tremor_mm=0.6, tremor_hz=7.0, overshoot_mm=6.0,
        hesitation_s=0.6, perception_noise_mm=0.6,
    ),
    # Not part of the default collection: a shaky, imprecise operator whose insertions sometimes jam.
    "op_novice": OperatorSpec(
        operator_id="op_novice", speed_scale=0.9, tremor_mm=1.0, tremor_hz=8.0, overshoot_mm=8.0,
        hesitation_s=0.8, perception_noise_mm=3.0,
    ),
}
DEFAULT_OPERATORS = ("op_a", "op_b")


@dataclass
class Observation:
    """What the operator sees at a look: poses in the base frame (truth; the operator adds their own error)."""

    tcp_pos: np.ndarray
    peg_bottom_pos: np.ndarray
    peg_yaw: float
    hole_top_pos: np.ndarray


@dataclass
class Intent:
    pos: np.ndarray  # (3,) base frame, m
    rot: np.ndarray  # (3, 3) base frame
    grip: bool
    phase: str
    clutch: bool = True
    mode: str = "coarse"


@dataclass
class _Key:
    t: float
    pos: np.ndarray
    yaw: float
    grip: bool
    phase: str
    clutch: bool = True
    mode: str = "coarse"
    look: str | None = None  # observation taken when this key is reached


def _min_jerk(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10 - 15 * s + 6 * s * s)


def _rz(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _wrap_quarter(yaw: float) -> float:
    """Nearest equivalent grasp yaw for a square section (90 degree symmetry)."""
    return (yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4


class ScriptedOperator:
    """Intent generator for one episode."""

    def __init__(
        self,
        spec: OperatorSpec,
        seed: int,
        tcp_pos0: np.ndarray,
        tcp_rot0: np.ndarray,
        observe: Callable[[], Observation],
        peg_height_m: float,
        peg_square: bool,
        hole_depth_m: float,
    ):
        self.spec = spec
        self.rng = np.random.default_rng([seed, 11])
        self._observe = observe
        self.rot_down = np.asarray(tcp_rot0, float)  # the tool-down orientation at home, yaw 0
        self.peg_height = peg_height_m
        self.hole_depth = hole_depth_m
        self.looks: list[tuple[float, str, np.ndarray]] = []
        obs = observe()
        self._build(np.asarray(tcp_pos0, float), obs, peg_square)
        self._next_key = 1

    # -- plan --------------------------------------------------------------------------------------

    def _seen(self, p: np.ndarray) -> np.ndarray:
        noise = self.rng.normal(0.0, self.spec.perception_noise_mm * 1e-3, size=3)
        noise[2] = 0.0  # heights are read off the fixture/peg geometry, not estimated
        return p + noise

    def _build(self, p0: np.ndarray, obs: Observation, peg_square: bool) -> None:
        sp = self.spec
        k = 1.0 / sp.speed_scale
        grasp_below_top = 0.010  # pads centred 10 mm below the peg top leave the fingertips clear of the walls
        peg = self._seen(obs.peg_bottom_pos)
        hole = self._seen(obs.hole_top_pos)
        yaw_peg = _wrap_quarter(obs.peg_yaw + np.deg2rad(self.rng.normal(0, 1.0))) if peg_square else 0.0
        self.grasp_offset = self.peg_height - grasp_below_top  # TCP height above the peg bottom
        grasp_z = peg[2] + self.grasp_offset
        hover_grasp = np.array([peg[0], peg[1], grasp_z + 0.08])
        grasp = np.array([peg[0], peg[1], grasp_z])
        lift = np.array([peg[0], peg[1], grasp_z + 0.10])
        hover_hole_z = hole[2] + 0.015 + self.grasp_offset  # peg bottom 15 mm above the opening
        hover_hole = np.array([hole[0], hole[1], hover_hole_z])
        travel = hover_hole[:2] - lift[:2]
        travel_dir = travel / max(np.linalg.norm(travel), 1e-9)
        overshoot = np.array([*(travel_dir * sp.overshoot_mm * 1e-3), 0.0])
        pre_insert = np.array([hole[0], hole[1], hole[2] + 0.003 + self.grasp_offset])
        # Aim the peg bottom 1 mm short of the hole floor: a position-servoed arm then presses lightly.
        inserted = np.array([hole[0], hole[1], hole[2] - self.hole_depth + 0.001 + self.grasp_offset])
        retreat = inserted + np.array([0.0, 0.0, 0.10])

        keys: list[_Key] = []
        t = 0.0

        def add(dt: float, pos, yaw, grip, phase, clutch=True, mode="coarse", look=None):
            nonlocal t
            t += dt
            keys.append(_Key(t, np.array(pos, float), yaw, grip, phase, clutch, mode, look))

        add(0.0, p0, 0.0, False, "approach")
        add(0.3 * k, p0, 0.0, False, "approach")  # reaction time before moving
        add(1.8 * k, hover_grasp, yaw_peg, False, "approach")
        add(0.4 * k, hover_grasp, yaw_peg, False, "pre_grasp", look="peg")
        add(1.3 * k, grasp, yaw_peg, False, "pre_grasp")
        add(0.2 * k, grasp, yaw_peg, True, "grasp")
        add(0.6, grasp, yaw_peg, True, "grasp")  # gripper closes at its own speed, not the operator's
        add(1.0 * k, lift, yaw_peg, True, "lift")
        mid = 0.5 * (lift + hover_hole) + np.array([0, 0, 0.02])
        if sp.reclutch_in_transport:
            add(1.0 * k, mid, 0.5 * yaw_peg, True, "transport")
            add(0.1, mid, 0.5 * yaw_peg, True, "transport", clutch=False)
            add(0.4, mid, 0.5 * yaw_peg, True, "transport", clutch=False)  # hand re-centres the device
            add(0.1, mid, 0.5 * yaw_peg, True, "transport")
            add(1.0 * k, hover_hole + overshoot, 0.0, True, "transport")
        else:
            add(2.0 * k, hover_hole + overshoot, 0.0, True, "transport")
        add(0.5 * k, hover_hole, 0.0, True, "align", mode="fine")
        add(0.5 + sp.hesitation_s, hover_hole, 0.0, True, "align", mode="fine", look="hole_hover")
        add(0.6 * k, pre_insert, 0.0, True, "align", mode="fine")
        add(0.5, pre_insert, 0.0, True, "align", mode="fine", look="hole_close")
        add(1.6 * k, inserted, 0.0, True, "insert", mode="fine")
        add(0.3, inserted, 0.0, True, "insert", mode="fine")
        add(0.1, inserted, 0.0, False, "release", mode="fine")
        add(0.6, inserted, 0.0, False, "release", mode="fine")
        add(1.0 * k, retreat, 0.0, False, "retreat")
        add(0.3, retreat, 0.0, False, "done")
        self.keys = keys
        self.duration_s = keys[-1].t
        # A key's phase names the segment that ends at it; a phase starts when its first segment starts.
        self.phases: list[tuple[float, str]] = []
        for prev, key in zip(keys[:-1], keys[1:]):
            if not self.phases or self.phases[-1][1] != key.phase:
                self.phases.append((prev.t if key.phase != "done" else key.t, key.phase))

    def _apply_look(self, key_idx: int) -> None:
        key = self.keys[key_idx]
        obs = self._observe()
        if key.look == "peg":
            # Wrist-camera view of the peg under the gripper: re-centre the grasp on it.
            err = self._seen(obs.peg_bottom_pos)[:2] - obs.tcp_pos[:2]
        else:
            # Peg over the hole: move so that the seen peg bottom sits on the seen hole axis. With no peg in
            # the hand (it stayed on the table) there is nothing to line up and the plan goes on unchanged.
            if np.linalg.norm(obs.peg_bottom_pos[:2] - obs.tcp_pos[:2]) > 0.03:
                self.looks.append((key.t, key.look, np.zeros(3)))
                return
            err = self._seen(obs.hole_top_pos)[:2] - self._seen(obs.peg_bottom_pos)[:2]
        shift = np.array([err[0], err[1], 0.0])
        for later in self.keys[key_idx + 1 :]:
            if key.look == "peg" and later.phase not in ("pre_grasp", "grasp", "lift"):
                break
            later.pos = later.pos + shift
        self.looks.append((key.t, key.look, shift))

    # -- evaluation --------------------------------------------------------------------------------

    def intent(self, t: float) -> Intent:
        """Intent at time t (call with non-decreasing t: looks fire as their key time passes)."""
        keys = self.keys
        while self._next_key < len(keys) and t >= keys[self._next_key].t:
            if keys[self._next_key].look:
                self._apply_look(self._next_key)
            self._next_key += 1
        i = min(self._next_key, len(keys) - 1)
        a, b = keys[i - 1], keys[i]
        s = 1.0 if t >= b.t else _min_jerk((t - a.t) / max(b.t - a.t, 1e-9))
        pos = a.pos + s * (b.pos - a.pos)
        yaw = a.yaw + s * (b.yaw - a.yaw)
        phase = b.phase if t < self.duration_s else "done"
        # A segment carries the grip/clutch/mode of the key it leads to: pressing starts with the segment.
        return Intent(pos, _rz(yaw) @ self.rot_down, b.grip, phase, clutch=b.clutch, mode=b.mode)


# --------------------------------------------------------------------------------------------------
# Device
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DeviceSpec:
    rate_hz: float = 100.0
    workspace_mm: float = 100.0  # half-width of the device's reachable cube
    confidence_mean: float = 0.97
    confidence_noise: float = 0.01
    # (t_start, duration) windows of lost tracking (confidence 0.1): the mapper holds the target and re-anchors
    # afterwards, so the robot ends up offset from the intent by the hand motion made during the loss.
    tracking_dropouts: tuple[tuple[float, float], ...] = ()
    dropout_confidence: float = 0.1


@dataclass
class DeviceSample:
    t: float
    axes: np.ndarray  # (6,) [mm x3, deg x3], device frame
    buttons: int
    clutch: bool
    mode: str
    tracking_confidence: float


@dataclass
class _HandAnchor:
    dev_pos: np.ndarray
    dev_rot: np.ndarray
    tgt_pos: np.ndarray
    tgt_rot: np.ndarray


class TeleopDevice:
    """The operator's hand on a clutched position device.

    The hand follows the operator's own model of the mapping (they learnt it): while engaged, device pose
    = anchor + inverse mapping of (intent - anchor target). With the clutch open the hand drifts back to the
    device centre; on re-engagement the anchor pair is re-taken, exactly as the mapper does.
    """

    def __init__(self, spec: DeviceSpec, operator: OperatorSpec, seed: int):
        self.spec = spec
        self.op = operator
        self.rng = np.random.default_rng([seed, 23])
        self._dev_pos = np.zeros(3)
        self._dev_rot = np.eye(3)
        self._anchor: _HandAnchor | None = None
        self._mode: str | None = None
        self._was_lost = False
        # Tremor: two incommensurate sinusoids per axis around the operator's tremor frequency.
        self._tr_f = operator.tremor_hz * self.rng.uniform(0.85, 1.15, size=(2, 3))
        self._tr_ph = self.rng.uniform(0, 2 * np.pi, size=(2, 3))

    def _tremor_mm(self, t: float) -> np.ndarray:
        w = np.sin(2 * np.pi * self._tr_f * t + self._tr_ph)
        return self.op.tremor_mm * 0.5 * w.sum(axis=0)

    def tracking_lost(self, t: float) -> bool:
        return any(t0 <= t < t0 + dur for t0, dur in self.spec.tracking_dropouts)

    def sample(self, t: float, intent: Intent) -> DeviceSample:
        engaged = intent.clutch
        lost = self.tracking_lost(t)
        # During a tracking loss the hand keeps following the intent; once tracking returns, the operator
        # re-takes the mapping from where the robot now is, as the mapper does.
        recovered = self._was_lost and not lost
        self._was_lost = lost
        if engaged:
            if self._anchor is None or intent.mode != self._mode or recovered:
                self._anchor = _HandAnchor(self._dev_pos.copy(), self._dev_rot.copy(), intent.pos.copy(),
                                           intent.rot.copy())
                self._mode = intent.mode
            a = self._anchor
            d_rot_base = intent.rot @ a.tgt_rot.T
            delta = np.concatenate([intent.pos - a.tgt_pos, matrix_to_rotvec(d_rot_base)])
            d_dev = base_to_device(delta, MODE_SCALES[intent.mode])
            self._dev_pos = a.dev_pos + d_dev[:3]
            self._dev_rot = rotvec_to_matrix(np.deg2rad(d_dev[3:])) @ a.dev_rot
        else:
            self._anchor = None
            # Re-centring: the hand moves the device back toward its origin while the robot holds.
            self._dev_pos = self._dev_pos * 0.9
        lim = self.spec.workspace_mm
        self._dev_pos = np.clip(self._dev_pos, -lim, lim)
        pos = self._dev_pos + self._tremor_mm(t)
        rot = rad_to_deg(matrix_to_rotvec(self._dev_rot))
        buttons = BUTTON_DEADMAN | (BUTTON_GRIP if intent.grip else 0)
        conf = float(np.clip(self.spec.confidence_mean + self.rng.normal(0, self.spec.confidence_noise), 0, 1))
        if lost:
            conf = self.spec.dropout_confidence
        return DeviceSample(t, np.concatenate([pos, rot]), buttons, engaged, intent.mode, conf)


__all__ = [
    "BUTTON_DEADMAN",
    "BUTTON_GRIP",
    "DeviceSample",
    "DeviceSpec",
    "Intent",
    "OPERATORS",
    "Observation",
    "OperatorSpec",
    "PHASES",
    "R_BASE_DEVICE",
    "ScriptedOperator",
    "TeleopDevice",
]
