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
from demogate.timeline import Source, resample_frame_hold, resample_hold, resample_linear, resample_streams

STAMPS = np.array([0.0, 0.1, 0.1, 0.1, 0.25, 0.4, 0.4])  # duplicate stamps inside and at the end
QUERIES = np.array([-1.0, -1e-12, 0.0, 0.05, 0.1, 0.1 + 1e-12, 0.2, 0.4, 0.4 + 1e-12, 0.5, np.inf, -np.inf])


def _numpy_hold(t, values, q):
    index = np.searchsorted(t, q, side="right") - 1
    out = np.where((index >= 0)[:, None], values[np.maximum(index, 0)], np.nan)
    age = np.where(index >= 0, q - t[np.maximum(index, 0)], np.nan)
    return index, age, out


def test_hold_on_duplicates_and_queries_outside_the_stream():
    values = np.arange(len(STAMPS) * 2, dtype=float).reshape(-1, 2)
    r = resample_hold(STAMPS, values, QUERIES)
    expected = _numpy_hold(STAMPS, values, QUERIES)
    for got, want in zip((r.index, r.age, r.values), expected):
        np.testing.assert_array_equal(got, want)
    assert r.index[QUERIES.tolist().index(0.1)] == 3  # the last of equal stamps is the one in force
    assert not r.interpolated.any() and (r.neighbour == r.index).all()


def test_hold_of_an_empty_stream_pads_every_query():
    r = resample_hold(np.zeros(0), np.zeros((0, 3)), QUERIES)
    assert (r.index == -1).all() and np.isnan(r.age).all() and np.isnan(r.values).all()
    assert r.values.shape == (len(QUERIES), 3) and r.pad.all()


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
    r = resample_linear(t, values, q)
    right_np = np.clip(np.searchsorted(t, q, side="left"), 1, len(t) - 1)
    np.testing.assert_array_equal(r.right, right_np)
    np.testing.assert_array_equal(r.left, right_np - 1)
    span = t[right_np] - t[right_np - 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        w_np = np.where(span > 0, (q - t[right_np - 1]) / span, 0.0)
    np.testing.assert_array_equal(r.w, w_np)
    pad = (q < t[0]) | (q > t[-1])
    exact_left = q - t[right_np - 1] <= kernels.EXACT_S
    exact_right = q - t[right_np] >= -kernels.EXACT_S
    v_left, v_right = values[right_np - 1], values[right_np]
    expected = (v_right - v_left) * w_np[:, None] + v_left
    expected[exact_right] = v_right[exact_right]
    expected[pad] = np.nan
    np.testing.assert_array_equal(r.values, expected)  # equal NaN positions, every other value to the bit
    assert r.pad.tolist() == pad.tolist()
    assert (r.interpolated == ~(exact_left | exact_right | pad)).all() and r.interpolated.any()
    rest = np.where(pad, -1, np.where(exact_right, right_np, right_np - 1))
    np.testing.assert_array_equal(r.index, rest)
    np.testing.assert_array_equal(r.neighbour, np.where(r.interpolated, right_np, rest))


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
    np.testing.assert_array_equal(resample_hold(t, np.zeros((4, 1)), q).index,
                                  np.searchsorted(t, q, side="right") - 1)
    np.testing.assert_array_equal(resample_linear(t, np.zeros((4, 1)), q).right,
                                  np.clip(np.searchsorted(t, q, side="left"), 1, 3))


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
            "rows, times, flags, out = k.resample_streams((np.array([0.0, 1.0]),), (np.array([[1.5], [2.5]]),), "
            "np.array([k.HOLD]), np.array([0.0]), np.array([1.0, -1.0, 0.5])); print(out.tolist())")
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
        got = resample_hold(t, np.zeros((len(t), 1)), q).index
        np.testing.assert_array_equal(got, np.searchsorted(t, q, side="right") - 1)
    else:
        got = resample_linear(t, np.zeros((len(t), 1)), q).right
        np.testing.assert_array_equal(got, np.clip(np.searchsorted(t, q, side="left"), 1, len(t) - 1))


def test_streams_in_one_call_give_what_each_gives_alone():
    """An episode's streams resampled together (as align does) equal each stream resampled on its
    own, whatever their lengths, widths and methods, an empty and a one-sample stream included."""
    rng = np.random.default_rng(9)
    q = np.sort(rng.uniform(-0.5, 10.5, 700))

    def stamps(n, rate):
        return np.sort(np.cumsum(rng.uniform(0.5, 1.5, n)) / rate)

    sources = [Source("hold", stamps(900, 100.0), rng.normal(size=(900, 7))),
               Source("linear", stamps(1000, 100.0), rng.normal(size=(1000, 21))),
               Source("frame_hold", stamps(300, 30.0), None, 1 / 60),
               Source("linear", stamps(1, 1.0), rng.normal(size=(1, 3))),
               Source("hold", np.zeros(0), np.zeros((0, 2))),
               Source("linear", stamps(90, 10.0), rng.normal(size=90)),
               Source("hold", stamps(500, 50.0), rng.normal(size=(500, 1)))]
    together = resample_streams(sources, q)
    assert len(together) == len(sources)
    for source, joint in zip(sources, together):
        alone = resample_streams([source], q)[0]
        for name in ("values", "age", "pad", "interpolated", "index", "neighbour", "left", "right", "w"):
            got, want = getattr(joint, name), getattr(alone, name)
            if want is None:
                assert got is None, name
            else:
                np.testing.assert_array_equal(got, want, err_msg=f"{source.method} {name}")
        width = 0 if source.values is None else 1 if source.values.ndim == 1 else source.values.shape[1]
        assert joint.values.shape == (len(q), width)


def test_no_streams_besides_the_master_give_no_results():
    assert resample_streams([], np.array([0.0, 1.0])) == []


def test_sorted_queries_at_any_rate_ratio_find_what_searchsorted_finds():
    """The search predicts each row from the previous step: streams much faster and much slower
    than the queries, jittered, with a gap and a burst, must still land on searchsorted's rows."""
    rng = np.random.default_rng(12)
    q = np.sort(rng.uniform(0.0, 20.0, 400))
    fast = np.cumsum(rng.uniform(0.0005, 0.0015, 20000))
    slow = np.cumsum(rng.uniform(0.5, 1.5, 20))
    gappy = np.concatenate([np.linspace(0, 5, 500), np.linspace(12, 20, 800), np.full(30, 20.0)])
    for t in (fast, slow, gappy):
        np.testing.assert_array_equal(resample_hold(t, np.zeros(len(t)), q).index,
                                      np.searchsorted(t, q, side="right") - 1)
        np.testing.assert_array_equal(resample_linear(t, np.zeros(len(t)), q).right,
                                      np.clip(np.searchsorted(t, q, side="left"), 1, len(t) - 1))
        frames = resample_frame_hold(t, q, 0.01)
        expected = np.searchsorted(t, q + 0.01, side="right") - 1
        expected[(expected < 0) | (q > t[-1] + 0.01)] = -1
        np.testing.assert_array_equal(frames.index, expected)
