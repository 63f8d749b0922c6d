"""Trajectory quality, gripper anomalies and shadow-replay discontinuities, on raw streams at their native rate.

Pure functions of arrays (no I/O): gate D reads the streams and turns these measures into verdicts.

* TCP smoothness (seed 002, Sec. V-C / VII-D): local straightness, the chord over the path length of
  the TCP within short windows where the arm actually moves, and the RMS of the TCP position above a
  high-pass cutoff. Tremor, jitter and controller oscillation lengthen the path without moving the
  chord, and put energy above the few hertz a hand-guided motion has.
* Gripper: measured widths the gripper cannot physically have, commanded opens and closes the
  measured width never follows (a stuck gripper), and a command that reverses many times in a short
  window (chattering).
* Shadow replay: consecutive sent joint targets further apart than the joint speed limit allows in
  one command period (the controller would have to saturate), and jumps of the sent command at a
  mode or authority transition (no bumpless transfer).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import butter, sosfiltfilt

# The gripper command is a closed fraction that the mapper ramps through the middle of its range in a
# fraction of a second; hysteresis keeps one ramp one edge, and a command hovering mid-range none.
CLOSE_ABOVE = 0.75
OPEN_BELOW = 0.25
# Butterworth order of the smooth fit removed before the high-frequency RMS.
HIGH_PASS_ORDER = 4


@dataclass(frozen=True)
class Smoothness:
    straightness: float  # mean chord / path over the moving windows; NaN when the TCP never moved enough
    moving_windows: int
    hf_rms_mm: float  # NaN when the episode is too short for the filter


@dataclass(frozen=True)
class GripperEdge:
    row: int
    t: float  # s, on the episode timeline
    direction: str  # "close" | "open"


@dataclass(frozen=True)
class TransitionJump:
    name: str
    t: float  # s, on the episode timeline
    row: int  # first sent row at or after the transition
    jump_mm: float


def on_seq_grid(seq: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Rows of ``values`` on every sequence number from the first to the last; lost samples bridged linearly.

    Filters and windows count samples as time, so a dropped sample must not shorten the clock."""
    seq = np.asarray(seq, np.int64)
    values = np.asarray(values, float)
    grid = np.arange(seq[0], seq[-1] + 1)
    if len(grid) == len(seq):
        return values
    flat = values.reshape(len(values), -1)
    out = np.column_stack([np.interp(grid, seq, flat[:, i]) for i in range(flat.shape[1])])
    return out.reshape((len(grid), *values.shape[1:]))


def local_straightness(pos: np.ndarray, rate_hz: float, window_s: float, min_chord_m: float) -> tuple[float, int]:
    """Mean chord / path length over consecutive windows of ``window_s`` whose chord is at least ``min_chord_m``.

    A window where the TCP barely moves (holding, grasping) has a chord of the order of the noise and
    says nothing about the motion's quality, so it is left out."""
    n = max(2, int(round(window_s * rate_hz)))
    ratios = []
    for start in range(0, len(pos) - n + 1, n):
        w = pos[start:start + n]
        chord = float(np.linalg.norm(w[-1] - w[0]))
        if chord < min_chord_m:
            continue
        path = float(np.linalg.norm(np.diff(w, axis=0), axis=1).sum())
        ratios.append(chord / path)
    return (float(np.mean(ratios)) if ratios else float("nan")), len(ratios)


def high_frequency_rms(pos: np.ndarray, rate_hz: float, cutoff_hz: float) -> float:
    """RMS (m) of the 3-D TCP position after a zero-phase high-pass at ``cutoff_hz`` removes the smooth motion."""
    sos = butter(HIGH_PASS_ORDER, cutoff_hz, btype="highpass", fs=rate_hz, output="sos")
    pad = 3 * (2 * len(sos) + 1)
    if len(pos) <= pad:
        return float("nan")
    residual = sosfiltfilt(sos, pos, axis=0)
    return float(np.sqrt(np.mean(np.sum(residual ** 2, axis=1))))


def tcp_smoothness(pos: np.ndarray, rate_hz: float, window_s: float, min_chord_m: float,
                   cutoff_hz: float) -> Smoothness:
    straightness, windows = local_straightness(pos, rate_hz, window_s, min_chord_m)
    return Smoothness(straightness, windows, high_frequency_rms(pos, rate_hz, cutoff_hz) * 1e3)


def width_out_of_range(width: np.ndarray, max_width_m: float, tolerance_m: float) -> np.ndarray:
    """Rows whose measured opening lies outside [0, max_width] by more than the sensor's tolerance."""
    width = np.asarray(width, float)
    return np.flatnonzero(np.isfinite(width) & ((width < -tolerance_m) | (width > max_width_m + tolerance_m)))


def gripper_edges(t: np.ndarray, target: np.ndarray) -> list[GripperEdge]:
    """Commanded closes and opens of a closed-fraction command, with hysteresis; the first state is no edge."""
    edges, state = [], None
    for i, g in enumerate(np.asarray(target, float)):
        if not np.isfinite(g):
            continue
        new = "close" if g >= CLOSE_ABOVE else "open" if g <= OPEN_BELOW else state
        if state is not None and new != state:
            edges.append(GripperEdge(i, float(t[i]), new))
        state = new
    return edges


def unfollowed_edges(edges: list[GripperEdge], t_width: np.ndarray, width: np.ndarray, budget_s: float,
                     min_stroke_m: float) -> list[GripperEdge]:
    """Edges after which the measured width does not move by ``min_stroke_m`` the commanded way within ``budget_s``.

    The reference is the last width measured before the command; an edge with no measurement before it or
    none inside the budget is not judged (that is a gap or a missing-stream finding, not a stuck gripper)."""
    t_width, width = np.asarray(t_width, float), np.asarray(width, float)
    ok = np.isfinite(width)
    t_width, width = t_width[ok], width[ok]
    stuck = []
    for e in edges:
        before = np.flatnonzero(t_width < e.t)
        inside = (t_width >= e.t) & (t_width <= e.t + budget_s)
        if not before.size or not inside.any():
            continue
        moved = width[before[-1]] - width[inside] if e.direction == "close" else width[inside] - width[before[-1]]
        if moved.max() < min_stroke_m:
            stuck.append(e)
    return stuck


def busiest_window(edges: list[GripperEdge], window_s: float) -> tuple[int, float]:
    """(largest number of edges inside any window of ``window_s``, the time that window starts)."""
    times = np.array([e.t for e in edges])
    best, at = 0, float("nan")
    for t0 in times:
        count = int(np.sum((times >= t0) & (times < t0 + window_s)))
        if count > best:
            best, at = count, float(t0)
    return best, at


def step_speed(q: np.ndarray, seq: np.ndarray, rate_hz: float) -> np.ndarray:
    """(steps, joints) speed each consecutive pair of commands asks for, with time from seq (not stamps)."""
    dt = np.diff(np.asarray(seq, np.int64)) / rate_hz
    return np.abs(np.diff(q, axis=0)) / dt[:, None]


def transition_jump(pos: np.ndarray, row: int, window: int = 2, reference: int = 5) -> float:
    """Jump (m) of a sent TCP path at ``row``: the largest deviation of a step within ``window`` steps of the
    row from the componentwise median step of ``reference`` steps on either side.

    Comparing against the local step, not against zero, keeps steady motion through a transition quiet;
    the window of a few steps covers a mapper that applies the new mode a cycle late."""
    steps = np.diff(pos, axis=0)  # steps[j] goes from row j to row j + 1
    lo, hi = max(0, row - 1 - window), min(len(steps), row + window)
    if hi <= lo:
        return 0.0
    ref_rows = [*range(max(0, lo - reference), lo), *range(hi, min(len(steps), hi + reference))]
    ref = np.median(steps[ref_rows], axis=0) if ref_rows else np.zeros(pos.shape[1])
    return float(np.linalg.norm(steps[lo:hi] - ref, axis=1).max())


def transition_jumps(pos: np.ndarray, t: np.ndarray, transitions: list[tuple[str, float]]) -> list[TransitionJump]:
    """The sent command's jump at each named transition (episode time, s) that falls inside the sent stream."""
    out = []
    for name, t_transition in transitions:
        row = int(np.searchsorted(t, t_transition))
        if row <= 0 or row >= len(t):
            continue  # the episode's first command or one after the last has no step to compare
        out.append(TransitionJump(name, float(t_transition), row, transition_jump(pos, row) * 1e3))
    return out
