"""The compiled resampling passes on the edge cases a recorder produces, against NumPy's own answers.

Each case is compared with what ``np.searchsorted`` and the NumPy arithmetic of the interpolation
(``(v_right - v_left) * w + v_left``) give on the same arrays, bit for bit.
"""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from demogate import timeline_kernels as kernels
from demogate.timeline import resample_frame_hold, resample_hold, resample_linear

STAMPS = np.array([0.0, 0.1, 0.1, 0.1, 0.25, 0.4, 0.4])  # duplicate stamps inside and at the end
QUERIES = np.array([-1.0, -1e-12, 0.0, 0.05, 0.1, 0.1 + 1e-12, 0.2, 0.4, 0.4 + 1e-12, 0.5, np.inf, -np.inf])


def _numpy_hold(t, values, q):
    index = np.searchsorted(t, q, side="right") - 1
    out = np.where((index >= 0)[:, None], values[np.maximum(index, 0)], np.nan)
    age = np.where(index >= 0, q - t[np.maximum(index, 0)], np.nan)
    return index, age, out


def test_hold_on_duplicates_and_queries_outside_the_stream():
    values = np.arange(len(STAMPS) * 2, dtype=float).reshape(-1, 2)
    index, age, out = kernels.hold(STAMPS, values, QUERIES)
    expected = _numpy_hold(STAMPS, values, QUERIES)
    for got, want in zip((index, age, out), expected):
        np.testing.assert_array_equal(got, want)
    assert index[QUERIES.tolist().index(0.1)] == 3  # the last of equal stamps is the one in force


def test_hold_of_an_empty_stream_pads_every_query():
    index, age, out = kernels.hold(np.zeros(0), np.zeros((0, 3)), QUERIES)
    assert (index == -1).all() and np.isnan(age).all() and np.isnan(out).all() and out.shape == (len(QUERIES), 3)


def test_one_sample_holds_from_its_stamp_and_interpolates_nowhere():
    held = resample_hold(np.array([0.2]), np.array([5.0]), np.array([0.1, 0.2, 0.3]))
    assert held.pad.tolist() == [True, False, False] and held.values[1:, 0].tolist() == [5.0, 5.0]
    linear = resample_linear(np.array([0.2]), np.array([5.0]), np.array([0.1, 0.2, 0.3]))
    assert linear.pad.tolist() == [True, False, True] and linear.values[1, 0] == 5.0


def test_linear_is_numpys_arithmetic_bit_for_bit():
    rng = np.random.default_rng(2)
    t = np.sort(np.concatenate([np.cumsum(rng.uniform(0.001, 0.02, 3000)), [0.5, 0.5, 0.5]]))
    values = rng.normal(size=(len(t), 5)) * 10.0 ** rng.integers(-6, 6, 5)
    q = np.sort(np.concatenate([rng.uniform(t[0] - 1.0, t[-1] + 1.0, 5000), t[::7], t[:: 11] + 1e-12]))
    (left, right, index, neighbour), (w, age), (pad, exact_left, exact_right, interpolated), out = \
        kernels.linear(t, values, q)
    right_np = np.clip(np.searchsorted(t, q, side="left"), 1, len(t) - 1)
    np.testing.assert_array_equal(right, right_np)
    np.testing.assert_array_equal(left, right_np - 1)
    span = t[right_np] - t[right_np - 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        w_np = np.where(span > 0, (q - t[right_np - 1]) / span, 0.0)
    np.testing.assert_array_equal(w, w_np)
    v_left, v_right = values[right_np - 1], values[right_np]
    expected = (v_right - v_left) * w_np[:, None] + v_left
    expected[exact_right] = v_right[exact_right]
    expected[pad] = np.nan
    np.testing.assert_array_equal(out, expected)  # equal NaN positions, every other value to the bit
    assert pad.tolist() == ((q < t[0]) | (q > t[-1])).tolist()
    assert (interpolated == ~(exact_left | exact_right | pad)).all() and interpolated.any()


def test_nan_values_pass_through_only_to_the_frames_that_use_them():
    t = np.array([0.0, 1.0, 2.0, 3.0])
    values = np.array([[0.0], [np.nan], [2.0], [3.0]])
    r = resample_linear(t, values, np.array([0.5, 1.0, 1.5, 2.5]))
    assert np.isnan(r.values[:3, 0]).all() and r.values[3, 0] == 2.5 and not r.pad.any()
    held = resample_hold(t, values, np.array([0.5, 1.5, 2.5]))
    assert held.values[0, 0] == 0.0 and np.isnan(held.values[1, 0]) and held.values[2, 0] == 2.0


def test_nan_stamps_and_queries_sort_last_as_in_searchsorted():
    t = np.array([0.0, 0.1, 0.2, np.nan])
    q = np.array([0.05, np.nan, 0.15, 0.3])  # unsorted: a NaN in the middle
    index, _, _ = kernels.hold(t, np.zeros((4, 1)), q)
    np.testing.assert_array_equal(index, np.searchsorted(t, q, side="right") - 1)
    (left, right, *_), *_ = kernels.linear(t, np.zeros((4, 1)), q)
    np.testing.assert_array_equal(right, np.clip(np.searchsorted(t, q, side="left"), 1, 3))


def test_frame_hold_before_the_first_and_after_the_last_frame():
    frames = np.array([0.0, 0.1, 0.1, 0.2])
    q = np.array([-0.06, -0.01, 0.1, 0.19, 0.24, 0.26])
    r = resample_frame_hold(frames, q, tolerance_s=0.05)
    assert r.pad.tolist() == [True, False, False, False, False, True]
    assert r.index.tolist() == [-1, 0, 2, 3, 3, -1]
    np.testing.assert_array_equal(r.age[1:5], q[1:5] - frames[[0, 2, 3, 3]])
    empty = resample_frame_hold(np.zeros(0), q, tolerance_s=0.05)
    assert empty.pad.all() and (empty.index == -1).all()


def test_a_checkout_without_a_writable_cache_compiles_in_memory(tmp_path):
    """No writable place for numba's cache (read-only tree, no NUMBA_CACHE_DIR, no usable home):
    the module still imports and computes, it only compiles once per process."""
    package = tmp_path / "demogate"
    package.mkdir()
    shutil.copy(Path(kernels.__file__), package / "timeline_kernels.py")
    (package / "__init__.py").write_text("")
    (package / "__pycache__").write_text("")   # a file: no cache directory can exist here
    blocked = tmp_path / "not_a_directory"
    blocked.write_text("")
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env.update(HOME=str(blocked), XDG_CACHE_HOME=str(blocked / "cache"), PYTHONPATH=str(tmp_path))
    code = ("import numpy as np; from demogate import timeline_kernels as k; "
            "print(k.gather_held(np.array([[1.5], [2.5]]), np.array([1, -1, 0])).ravel().tolist())")
    proc = subprocess.run([sys.executable, "-W", "error::UserWarning", "-c", code], env=env, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[2.5, nan, 1.5]"


@pytest.mark.parametrize("side", ["hold", "linear"])
def test_unsorted_queries_are_searched_exactly(side):
    rng = np.random.default_rng(4)
    t = np.sort(rng.uniform(0.0, 10.0, 500))
    q = rng.uniform(-1.0, 11.0, 2000)
    if side == "hold":
        got = kernels.hold(t, np.zeros((len(t), 1)), q)[0]
        np.testing.assert_array_equal(got, np.searchsorted(t, q, side="right") - 1)
    else:
        got = kernels.linear(t, np.zeros((len(t), 1)), q)[0][1]
        np.testing.assert_array_equal(got, np.clip(np.searchsorted(t, q, side="left"), 1, len(t) - 1))
