"""Gate A's positional parity: the frozen dumps hold, and a permuted channel order is caught where RMS/max is not."""

from __future__ import annotations

import json

import numpy as np
import pytest

from demogate.gatekit import Findings
from demogate.parity import (
    GOLDEN_VERSION,
    PROCESSORS,
    aggregate_parity,
    compare_to_dump,
    freeze,
    load_dump,
    positional_parity,
    run_processors,
)
from demogate.sim import mapper
from schemas.config import RobotConfig
from stages.gate_a import parity_checks
from tests.helpers import ROOT

import yaml

ROBOTS = sorted(p.stem for p in (ROOT / "conf/robot").glob("*.yaml"))


def _row_major_rot6d(q):
    """Seed 003's defect: the 3x2 block [c0 c1] of R flattened row by row instead of column by column.

    Same six numbers, other positions: [R00, R01, R10, R11, R20, R21] instead of [R00, R10, R20, R01, R11, R21].
    """
    r = mapper.quat_to_matrix(q)
    return r[..., :, :2].reshape(*r.shape[:-2], 6)


@pytest.mark.parametrize("robot", ROBOTS)
def test_current_processors_match_the_frozen_dump(robot):
    dump = load_dump(robot)
    assert dump["golden_version"] == GOLDEN_VERSION and dump["mapper_version"] == mapper.MAPPER_VERSION
    results = compare_to_dump(dump, run_processors(robot))
    assert results and all(r.passed for r in results.values()), {k: r.detail for k, r in results.items()}


def test_permuted_flatten_order_passes_rms_and_max_but_fails_positional_parity():
    dump = load_dump("panda")
    ref = np.asarray(dump["outputs"]["rotation.quat_to_rot6d"])
    permuted = _row_major_rot6d(np.asarray(dump["inputs"]["quat_wxyz"]))
    # Both flattenings hold the same six numbers, so every RMS and every extreme agree...
    assert aggregate_parity(ref, permuted)
    # ...and place the elements differently, which only a positional comparison sees.
    result = positional_parity(ref, permuted)
    assert not result.passed and result.first_mismatch is not None
    assert result.first_mismatch[1] in range(1, 6)


def test_a_channel_permutation_of_a_quaternion_is_caught_too():
    q = np.asarray(load_dump("panda")["inputs"]["quat_wxyz"])
    swapped = q[:, [0, 2, 1, 3]]
    assert aggregate_parity(q, swapped) and not positional_parity(q, swapped).passed


def test_parity_passes_equal_arrays_and_flags_shape_and_nan():
    a = np.arange(12.0).reshape(3, 4)
    assert positional_parity(a, a.copy()).passed
    assert not positional_parity(a, a.reshape(4, 3)).passed
    b = a.copy()
    b[2, 1] = np.nan
    result = positional_parity(a, b)
    assert not result.passed and result.first_mismatch == (2, 1)


def test_gate_a_fails_a_processor_whose_output_order_changed():
    robot = RobotConfig(**yaml.safe_load((ROOT / "conf/robot/panda.yaml").read_text()))
    clean = Findings([])
    parity_checks(robot, clean)
    assert all(c.passed for c in clean.checks) and len(clean.checks) >= len(PROCESSORS)

    broken = dict(PROCESSORS)
    broken["rotation.quat_to_rot6d"] = ("quat_wxyz", _row_major_rot6d)
    findings = Findings([])
    log = parity_checks(robot, findings, processors=broken)
    failed = [c.name for c in findings.checks if not c.passed]
    assert failed == ["parity.rotation.quat_to_rot6d"]
    assert log["results"]["rotation.quat_to_rot6d"]["first_mismatch"] is not None


def test_a_changed_rejection_code_fails_parity(tmp_path):
    dump = freeze("panda")
    dump["codes"]["safety.projection"][2] = "none"  # the beyond-limit case must say joint_limit
    path = tmp_path / "panda.json"
    path.write_text(json.dumps(dump))
    robot = RobotConfig(**yaml.safe_load((ROOT / "conf/robot/panda.yaml").read_text()))
    findings = Findings([])
    parity_checks(robot, findings, dump_file=path)
    assert [c.name for c in findings.checks if not c.passed] == ["parity.safety.projection.codes"]
