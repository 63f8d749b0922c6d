"""Golden samples through the interface processors, compared element by element against frozen dumps.

Gate A's question is not "are the numbers about right" but "is every output in the position the
contract says". An aggregate comparator (RMS, max-abs, norms) cannot tell a permuted channel order from
the right one: seed 003's 6D-rotation bug flattened the rotation matrix row-major instead of
column-major, which keeps every norm and every extreme and moves every element. So outputs are
compared positionally, and a mismatch reports the first (row, column) that moved.

A dump is frozen by ``scripts/freeze_golden.py``: golden inputs, the processors' outputs, and the
versions of the processors that produced them. Refreezing is a deliberate act that bumps
``GOLDEN_VERSION``; a processor that changes its outputs without it fails gate A.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from demogate.sim import mapper
from demogate.sim.kinematics import ForwardKinematics
from demogate.sim.safety import SafetyLimits, SafetyProjection

GOLDEN_VERSION = "demogate.golden/1"
GOLDEN_DIR = Path(__file__).parent / "golden"


def golden_file(robot: str) -> Path:
    return GOLDEN_DIR / f"{robot}.json"


@dataclass(frozen=True)
class ParityResult:
    passed: bool
    max_abs_error: float
    first_mismatch: tuple[int, ...] | None  # index of the first element outside tolerance
    detail: str


def positional_parity(reference, candidate, atol: float = 1e-9, rtol: float = 1e-9) -> ParityResult:
    """Every element of ``candidate`` within tolerance of the element at the same position."""
    ref = np.asarray(reference, float)
    cand = np.asarray(candidate, float)
    if ref.shape != cand.shape:
        return ParityResult(False, float("inf"), None, f"shape {cand.shape} != reference {ref.shape}")
    err = np.abs(cand - ref)
    bad = ~(err <= atol + rtol * np.abs(ref))  # NaN anywhere is a mismatch
    finite = err[np.isfinite(err)]
    max_err = float(finite.max()) if finite.size else 0.0
    if not bad.any():
        return ParityResult(True, max_err, None, f"{ref.size} elements in place (max error {max_err:.3g})")
    first = tuple(int(i) for i in np.argwhere(bad)[0])
    return ParityResult(False, max_err, first,
                        f"{int(bad.sum())} of {ref.size} elements out of place; first at {first}: "
                        f"{cand[first]!r} != reference {ref[first]!r}")


def aggregate_parity(reference, candidate, rtol: float = 1e-9) -> bool:
    """The comparator gate A must NOT rely on: equal RMS and equal max-abs. Kept to show what it misses."""
    ref = np.asarray(reference, float)
    cand = np.asarray(candidate, float)
    if ref.size != cand.size:
        return False
    rms = lambda a: float(np.sqrt(np.mean(a ** 2)))  # noqa: E731
    return bool(np.isclose(rms(ref), rms(cand), rtol=rtol) and np.isclose(np.abs(ref).max(), np.abs(cand).max(),
                                                                           rtol=rtol))


def golden_inputs(n_joints: int) -> dict[str, np.ndarray]:
    """Deterministic inputs: one unit input per axis (sign and ordering), then irregular values."""
    rng = np.random.default_rng(20261214)
    axes = np.vstack([np.eye(6), rng.uniform(-30, 30, (6, 6))])  # mm x3, deg x3
    quats = rng.normal(size=(8, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    quats[:, 0] = np.abs(quats[:, 0])  # canonical hemisphere: the processors return w >= 0
    return {"device_axes": axes, "quat_wxyz": quats, "scalars": np.array([0.0, 1.0, -2.5, 90.0, 1000.0]),
            "joint_offsets": rng.uniform(-0.05, 0.05, (4, n_joints))}


def _safety_cases(robot: str, offsets: np.ndarray) -> dict[str, np.ndarray]:
    """Saturation below, at and beyond joint 0's upper limit, then a rate-limited step."""
    fk = ForwardKinematics(robot)
    limits = SafetyLimits(workspace_min_m=(-2.0, -2.0, -2.0), workspace_max_m=(2.0, 2.0, 2.0))
    proj = SafetyProjection(fk, limits)
    home = np.clip(np.asarray(fk.robot.home_qpos, float), proj.q_lo, proj.q_hi)
    sent, codes = [], []
    for label, delta in (("below", -0.01), ("at", 0.0), ("beyond", 0.2)):
        start = home.copy()
        start[0] = proj.q_hi[0] - 0.01 if label != "beyond" else proj.q_hi[0]
        proj.reset(start)
        proposal = start.copy()
        proposal[0] = proj.q_hi[0] + delta if label != "below" else start[0] + delta
        result = proj.project(proposal)
        sent.append(result.sent)
        codes.append(result.rejection_code)
    for off in offsets:
        proj.reset(home)
        result = proj.project(home + off * 10.0)  # ten times a small offset: beyond one control period's step
        sent.append(result.sent)
        codes.append(result.rejection_code)
    return {"sent": np.array(sent), "codes": np.array(codes, dtype=object)}


# Processor name -> (input key, function). The functions are the production ones, imported, never copied.
PROCESSORS: dict[str, tuple[str, Callable]] = {
    "mapper.device_to_base": ("device_axes", mapper.device_to_base),
    "mapper.device_to_base.coarse": ("device_axes", lambda a: mapper.device_to_base(a, mapper.MODE_SCALES["coarse"])),
    "mapper.base_to_device": ("device_axes", lambda a: mapper.base_to_device(mapper.device_to_base(a))),
    "units.mm_to_m": ("scalars", mapper.mm_to_m),
    "units.deg_to_rad": ("scalars", mapper.deg_to_rad),
    "rotation.quat_to_rot6d": ("quat_wxyz", mapper.quat_to_rot6d),
    "rotation.rot6d_to_quat": ("quat_wxyz", lambda q: mapper.rot6d_to_quat(mapper.quat_to_rot6d(q))),
    "rotation.quat_to_matrix": ("quat_wxyz", lambda q: mapper.quat_to_matrix(q).reshape(len(q), 9)),
}


def run_processors(robot: str, processors: dict[str, tuple[str, Callable]] | None = None) -> dict:
    """Outputs of every processor on the golden inputs, as plain lists (what a dump holds)."""
    processors = PROCESSORS if processors is None else processors
    inputs = golden_inputs(len(ForwardKinematics(robot).robot.home_qpos))
    outputs = {name: np.asarray(fn(inputs[key]), float).tolist() for name, (key, fn) in processors.items()}
    safety = _safety_cases(robot, inputs["joint_offsets"])
    outputs["safety.projection.sent"] = safety["sent"].tolist()
    return {"inputs": {k: v.tolist() for k, v in inputs.items()}, "outputs": outputs,
            "codes": {"safety.projection": safety["codes"].tolist()}}


def freeze(robot: str) -> dict:
    return {"golden_version": GOLDEN_VERSION, "robot": robot, "mapper_version": mapper.MAPPER_VERSION,
            **run_processors(robot)}


def load_dump(robot: str, path: Path | None = None) -> dict:
    return json.loads((path or golden_file(robot)).read_text())


def compare_to_dump(dump: dict, current: dict) -> dict[str, ParityResult]:
    """Positional parity of every processor output, and exact equality of rejection codes."""
    results = {}
    for name, ref in dump["outputs"].items():
        if name not in current["outputs"]:
            results[name] = ParityResult(False, float("inf"), None, "processor missing from the current build")
            continue
        results[name] = positional_parity(ref, current["outputs"][name])
    for name, ref in dump["codes"].items():
        got = current["codes"].get(name)
        same = got == ref
        first = None if same or got is None else next(i for i, (a, b) in enumerate(zip(ref, got)) if a != b)
        results[f"{name}.codes"] = ParityResult(bool(same), 0.0, None if first is None else (first,),
                                                f"rejection codes {got} vs reference {ref}")
    return results
