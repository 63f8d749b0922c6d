"""Fault injection: every kind changes exactly its rows and channels, and says so in its record."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from pydantic import ValidationError

from demogate.faults import (
    apply_stream_faults,
    camera_fault_drops,
    dropped_streams,
    faults_for_episode,
    missing_modality_records,
    truncate_file,
    truncate_video,
    video_truncations,
)
from schemas.faults import FaultLog, FaultSpec, InjectionRecord

N = 100
RATE = 100.0
UUID = "ep-0000"
# Windows start half a sample before a row so float rounding of the sample times cannot move them.
AT, DUR = 0.195, 0.3
ROWS = np.arange(20, 50)  # rows with t_true in [0.195, 0.495)


def _t_true(n=N):
    return np.arange(n) / RATE


def _base(n=N, domain="host"):
    # Stamped times are deliberately off the true times (a ~333 ms offset as in seed 002):
    # windows must follow t_true, not t_event.
    t = _t_true(n)
    return {
        "seq": np.arange(n, dtype=np.int64),
        "t_event": t + 1000.333,
        "t_arrival": t + 1000.0 + 0.002,
        "clock_domain": np.full(n, domain, dtype=object),
    }


def _mapped(n=N):
    rng = np.random.default_rng(0)
    quat = rng.normal(size=(n, 4))
    return {
        **_base(n),
        "raw_seq": np.arange(n, dtype=np.int64),
        "tcp_pos": rng.uniform(-0.5, 0.5, (n, 3)),
        "tcp_quat": quat / np.linalg.norm(quat, axis=1, keepdims=True),
        "joint_target": rng.uniform(-2, 2, (n, 7)),
        "gripper_target": rng.uniform(0, 1, n),
    }


def _teleop(n=N):
    rng = np.random.default_rng(1)
    return {
        **_base(n, "device"),
        "axes": rng.uniform(-100, 100, (n, 6)),
        "buttons": rng.integers(0, 4, n),
        "clutch": rng.random(n) < 0.9,
        "mode": np.array(rng.choice(["coarse", "fine", "idle"], n), dtype=object),
        "tracking_confidence": rng.uniform(0, 1, n),
    }


def _spec(**kw):
    return FaultSpec(**{"episode": 0, "at_s": AT, "duration_s": DUR, **kw})


def _changed(before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """Element-wise 'changed' mask that treats NaN == NaN as unchanged."""
    if before.dtype.kind == "f":
        same = (before == after) | (np.isnan(before) & np.isnan(after))
    else:
        same = before == after
    return ~same


def _assert_only(before: dict, after: dict, field: str, expected: np.ndarray):
    """``field`` changed exactly where ``expected`` is True; every other column is untouched."""
    assert set(after) == set(before)
    for name in before:
        mask = _changed(np.asarray(before[name]), after[name])
        if name == field:
            np.testing.assert_array_equal(mask, expected, err_msg=name)
        else:
            assert not mask.any(), f"{name} changed"


def _apply(stream, cols, faults):
    frozen_input = copy.deepcopy(cols)
    out, records = apply_stream_faults(stream, cols, _t_true(len(cols["seq"])), faults, UUID)
    for name in cols:  # the recorder's arrays are never written through
        np.testing.assert_array_equal(cols[name], frozen_input[name], err_msg=f"input {name} mutated")
        assert out[name] is not cols[name]
    return out, records


def _rows_mask(shape, rows, channel=None):
    mask = np.zeros(shape, bool)
    if channel is None:
        mask[rows] = True
    else:
        mask[rows, channel] = True
    return mask


def _check_record(rec: InjectionRecord, kind, stream, field, first, last):
    t = _t_true()
    assert (rec.episode_uuid, rec.kind, rec.stream, rec.field) == (UUID, kind, stream, field)
    assert (rec.first_row, rec.last_row) == (first, last)
    assert rec.t_start_s == pytest.approx(t[first]) and rec.t_end_s == pytest.approx(t[last])
    assert rec.params["at_s"] == AT


@pytest.mark.parametrize("kind,channel", [("nan", None), ("nan", 2), ("inf", None), ("inf", 0)])
def test_nan_inf_set_exactly_the_window(kind, channel):
    cols = _mapped()
    out, [rec] = _apply("action.mapped", cols, [_spec(kind=kind, stream="action.mapped", field="tcp_pos",
                                                      channel=channel)])
    expected = _rows_mask((N, 3), ROWS, channel)
    _assert_only(cols, out, "tcp_pos", expected)
    bad = np.isnan(out["tcp_pos"]) if kind == "nan" else np.isposinf(out["tcp_pos"])
    np.testing.assert_array_equal(bad, expected)
    _check_record(rec, kind, "action.mapped", "tcp_pos", 20, 49)
    assert rec.params["rows"] == ROWS.size


def test_unit_error_scales_window_m_to_mm():
    cols = _mapped()
    out, [rec] = _apply("action.mapped", cols, [_spec(kind="unit_error", stream="action.mapped", field="tcp_pos",
                                                      scale=1000.0)])
    _assert_only(cols, out, "tcp_pos", _rows_mask((N, 3), ROWS))
    np.testing.assert_allclose(out["tcp_pos"][ROWS], cols["tcp_pos"][ROWS] * 1000.0)
    _check_record(rec, "unit_error", "action.mapped", "tcp_pos", 20, 49)
    assert rec.params["scale"] == 1000.0


def test_unit_error_on_one_channel_rad_to_deg():
    cols = _teleop()
    out, _ = _apply("teleop.raw", cols, [_spec(kind="unit_error", stream="teleop.raw", field="axes", channel=4,
                                               scale=57.2958)])
    _assert_only(cols, out, "axes", _rows_mask((N, 6), ROWS, 4))


def test_sign_flip_negates_one_channel():
    cols = _mapped()
    out, [rec] = _apply("action.mapped", cols, [_spec(kind="sign_flip", stream="action.mapped",
                                                      field="joint_target", channel=3)])
    _assert_only(cols, out, "joint_target", _rows_mask((N, 7), ROWS, 3))
    np.testing.assert_array_equal(out["joint_target"][ROWS, 3], -cols["joint_target"][ROWS, 3])
    _check_record(rec, "sign_flip", "action.mapped", "joint_target", 20, 49)
    assert rec.params["channel"] == 3


def test_sign_flip_on_a_scalar_column():
    cols = _mapped()
    out, _ = _apply("action.mapped", cols, [_spec(kind="sign_flip", stream="action.mapped",
                                                  field="gripper_target", channel=0)])
    _assert_only(cols, out, "gripper_target", _rows_mask((N,), ROWS))


def test_channel_permutation_preserves_norm_but_moves_components():
    cols = _mapped()
    perm = [0, 3, 1, 2]
    out, [rec] = _apply("action.mapped", cols, [_spec(kind="channel_permutation", stream="action.mapped",
                                                      field="tcp_quat", channels=perm)])
    # w stays in place; the three moved components change in every window row.
    _assert_only(cols, out, "tcp_quat", _rows_mask((N, 4), ROWS) & np.array([False, True, True, True]))
    np.testing.assert_array_equal(out["tcp_quat"][ROWS], cols["tcp_quat"][ROWS][:, perm])
    # The seed-003 trap: an aggregate-norm check cannot see this defect.
    np.testing.assert_allclose(np.linalg.norm(out["tcp_quat"], axis=1), np.linalg.norm(cols["tcp_quat"], axis=1))
    assert rec.params["channels"] == perm


def test_teleport_jumps_one_channel_for_one_sample():
    cols = _mapped()
    out, [rec] = _apply("action.mapped", cols, [_spec(kind="teleport", stream="action.mapped", field="tcp_pos",
                                                      channel=2, offset=0.06)])
    _assert_only(cols, out, "tcp_pos", _rows_mask((N, 3), [20], 2))
    assert out["tcp_pos"][20, 2] == pytest.approx(cols["tcp_pos"][20, 2] + 0.06)
    _check_record(rec, "teleport", "action.mapped", "tcp_pos", 20, 20)
    assert rec.params["value_after"] - rec.params["value_before"] == pytest.approx(0.06)


def test_frozen_holds_first_value_while_time_advances():
    cols = _mapped()
    out, [rec] = _apply("action.mapped", cols, [_spec(kind="frozen", stream="action.mapped", field="joint_target")])
    _assert_only(cols, out, "joint_target", _rows_mask((N, 7), ROWS[1:]))
    np.testing.assert_array_equal(out["joint_target"][ROWS], np.broadcast_to(cols["joint_target"][20], (30, 7)))
    assert np.all(np.diff(out["t_event"]) > 0) and np.all(np.diff(out["seq"]) == 1)
    _check_record(rec, "frozen", "action.mapped", "joint_target", 20, 49)
    assert rec.params["held_row"] == 20


def test_frozen_works_on_a_string_column():
    cols = _teleop()
    out, _ = _apply("teleop.raw", cols, [_spec(kind="frozen", stream="teleop.raw", field="mode")])
    assert set(out["mode"][ROWS]) == {cols["mode"][20]}
    np.testing.assert_array_equal(out["mode"][:20], cols["mode"][:20])
    np.testing.assert_array_equal(out["mode"][50:], cols["mode"][50:])


def test_timestamp_duplicate_sticks_t_event_only():
    cols = _mapped()
    out, [rec] = _apply("action.mapped", cols, [_spec(kind="timestamp_duplicate", stream="action.mapped")])
    _assert_only(cols, out, "t_event", _rows_mask((N,), ROWS[1:]))
    assert np.all(out["t_event"][ROWS] == cols["t_event"][20])
    _check_record(rec, "timestamp_duplicate", "action.mapped", None, 20, 49)
    assert rec.params["t_event_held"] == cols["t_event"][20]


def test_velocity_spike_steps_and_stays_offset_through_the_window():
    cols = _mapped()
    out, [rec] = _apply("action.mapped", cols, [_spec(kind="velocity_spike", stream="action.mapped",
                                                      field="tcp_pos", channel=0, offset=0.08)])
    _assert_only(cols, out, "tcp_pos", _rows_mask((N, 3), ROWS, 0))
    step = np.diff(out["tcp_pos"][:, 0] - cols["tcp_pos"][:, 0])
    # One impossible step in, one back out at the window's end, none inside: unlike a single-sample teleport.
    assert np.flatnonzero(np.abs(step) > 1e-12).tolist() == [19, 49]
    _check_record(rec, "velocity_spike", "action.mapped", "tcp_pos", 20, 49)


def test_clock_offset_shifts_event_stamps_only():
    cols = _mapped()
    out, [rec] = _apply("action.mapped", cols, [FaultSpec(kind="clock_offset", episode=0, stream="action.mapped",
                                                          shift_s=0.333)])
    _assert_only(cols, out, "t_event", _rows_mask((N,), np.arange(N)))
    np.testing.assert_allclose(out["t_event"] - cols["t_event"], 0.333)
    assert (rec.kind, rec.first_row, rec.last_row, rec.params["shift_s"]) == ("clock_offset", 0, N - 1, 0.333)


def test_clock_jump_is_a_step_from_its_onset():
    cols = _mapped()
    out, [rec] = _apply("action.mapped", cols, [FaultSpec(kind="clock_jump", episode=0, stream="action.mapped",
                                                          at_s=AT, shift_s=-0.25)])
    shift = out["t_event"] - cols["t_event"]
    assert np.all(shift[:20] == 0) and np.allclose(shift[20:], -0.25)
    np.testing.assert_array_equal(out["seq"], cols["seq"])  # nothing lost: a jump is not a drop
    _check_record(rec, "clock_jump", "action.mapped", None, 20, N - 1)


def test_frame_drop_removes_rows_and_leaves_a_seq_gap():
    cols = _mapped()
    out, [rec] = _apply("action.mapped", cols, [_spec(kind="frame_drop", stream="action.mapped")])
    assert len(out["seq"]) == N - len(ROWS)
    assert np.flatnonzero(np.diff(out["seq"]) > 1).tolist() == [19]
    np.testing.assert_array_equal(out["tcp_pos"], np.delete(cols["tcp_pos"], ROWS, axis=0))
    assert rec.params["seq_dropped"] == [20, 49]


def test_later_faults_follow_the_rows_a_drop_left():
    cols = _mapped()
    out, recs = _apply("action.mapped", cols, [
        _spec(kind="frame_drop", stream="action.mapped"),
        FaultSpec(kind="nan", episode=0, stream="action.mapped", field="gripper_target", at_s=0.895)])
    assert np.isnan(out["gripper_target"][-10:]).all() and not np.isnan(out["gripper_target"][:-10]).any()
    assert len(recs) == 2


def test_reorder_delivers_every_other_sample_late():
    cols = _mapped()
    out, [rec] = _apply("action.mapped", cols, [_spec(kind="reorder", stream="action.mapped")])
    _assert_only(cols, out, "t_arrival", _rows_mask((N,), ROWS[::2]))
    arrival_order = np.argsort(out["t_arrival"], kind="stable")
    assert not np.array_equal(arrival_order, np.arange(N))
    np.testing.assert_array_equal(out["t_event"], cols["t_event"])


def test_camera_frame_drops_happen_before_encoding():
    t_mid = np.arange(40) / 20.0
    dropped, [rec] = camera_fault_drops([_spec(kind="frame_drop", stream="camera.wrist", at_s=0.49, duration_s=0.5)],
                                        "camera.wrist", t_mid, UUID)
    assert np.flatnonzero(dropped).tolist() == list(range(10, 20)) and rec.params["seq_dropped"] == [10, 19]
    # The table-level injector leaves camera drops alone, so video frames and table rows stay in step.
    cols = {**_base(40, "camera_wrist"), "frame_index": np.arange(40, dtype=np.int64), "exposure_s": np.full(40, 0.008)}
    out, recs = _apply("camera.wrist", cols, [_spec(kind="frame_drop", stream="camera.wrist")])
    assert recs == [] and len(out["seq"]) == 40


def test_a_drop_of_everything_is_refused():
    with pytest.raises(ValueError, match="missing_modality"):
        _apply("action.mapped", _mapped(), [FaultSpec(kind="frame_drop", episode=0, stream="action.mapped",
                                                      duration_s=5.0)])


def test_open_ended_window_runs_to_the_end():
    cols = _mapped()
    out, [rec] = _apply("action.mapped", cols, [FaultSpec(kind="nan", episode=0, stream="action.mapped",
                                                          field="gripper_target", at_s=0.895)])
    _assert_only(cols, out, "gripper_target", _rows_mask((N,), np.arange(90, N)))
    assert (rec.first_row, rec.last_row) == (90, N - 1) and "duration_s" not in rec.params


def test_camera_table_value_fault():
    n = 30
    cols = {**_base(n, "camera_wrist"), "frame_index": np.arange(n, dtype=np.int64), "exposure_s": np.full(n, 0.008)}
    out, [rec] = _apply("camera.wrist", cols, [_spec(kind="nan", stream="camera.wrist", field="exposure_s")])
    _assert_only(cols, out, "exposure_s", _rows_mask((n,), np.arange(20, n)))


def test_faults_compose_in_order_and_other_streams_are_skipped():
    cols = _mapped()
    faults = [
        _spec(kind="unit_error", stream="action.mapped", field="tcp_pos", scale=1000.0),
        _spec(kind="sign_flip", stream="action.mapped", field="tcp_pos", channel=0),
        _spec(kind="nan", stream="joint_state", field="position"),  # another stream
        FaultSpec(kind="missing_modality", episode=0, stream="camera.scene"),  # file fault
    ]
    out, records = _apply("action.mapped", cols, faults)
    assert [r.kind for r in records] == ["unit_error", "sign_flip"]
    np.testing.assert_allclose(out["tcp_pos"][ROWS, 0], -1000.0 * cols["tcp_pos"][ROWS, 0])
    np.testing.assert_allclose(out["tcp_pos"][ROWS, 1:], 1000.0 * cols["tcp_pos"][ROWS, 1:])


def test_no_fault_returns_equal_copies():
    cols = _mapped()
    out, records = _apply("action.mapped", cols, [])
    assert records == []
    for name in cols:
        np.testing.assert_array_equal(out[name], cols[name])


def test_fault_outside_the_episode_raises():
    with pytest.raises(ValueError, match="nan fault on action.mapped.tcp_pos of episode 0 at 5 s matches no row"):
        apply_stream_faults("action.mapped", _mapped(), _t_true(),
                            [FaultSpec(kind="nan", episode=0, stream="action.mapped", field="tcp_pos", at_s=5.0)],
                            UUID)


def test_window_between_samples_raises():
    with pytest.raises(ValueError, match="matches no row"):
        apply_stream_faults("action.mapped", _mapped(), _t_true(),
                            [_spec(kind="inf", stream="action.mapped", field="tcp_pos", at_s=0.2001, duration_s=0.005)],
                            UUID)


def test_single_row_freeze_raises():
    with pytest.raises(ValueError, match="at least 2"):
        apply_stream_faults("action.mapped", _mapped(), _t_true(),
                            [_spec(kind="frozen", stream="action.mapped", field="tcp_pos", duration_s=0.01)], UUID)


def test_joint_channel_checked_against_the_robot_at_apply_time():
    # Joint widths depend on the robot, so the spec cannot check this channel; the data can.
    fault = _spec(kind="sign_flip", stream="action.mapped", field="joint_target", channel=7)
    with pytest.raises(ValueError, match="channel 7 out of range"):
        apply_stream_faults("action.mapped", _mapped(), _t_true(), [fault], UUID)


def test_joint_permutation_length_checked_at_apply_time():
    fault = _spec(kind="channel_permutation", stream="action.mapped", field="joint_target", channels=[1, 0, 2])
    with pytest.raises(ValueError, match="channels has 3 entries"):
        apply_stream_faults("action.mapped", _mapped(), _t_true(), [fault], UUID)


def test_whole_session_plan_is_refused():
    plan = [_spec(kind="nan", stream="action.mapped", field="tcp_pos"),
            _spec(kind="nan", stream="action.mapped", field="tcp_pos", episode=1)]
    with pytest.raises(ValueError, match="several episodes"):
        apply_stream_faults("action.mapped", _mapped(), _t_true(), plan, UUID)
    assert [f.episode for f in faults_for_episode(plan, 1)] == [1]


def test_row_count_mismatch_raises():
    with pytest.raises(ValueError, match="t_true has 99"):
        apply_stream_faults("action.mapped", _mapped(), _t_true(99), [], UUID)


# --- spec validation: the error names the offending key -------------------------------------------------

def _error_locs(exc: pytest.ExceptionInfo) -> list[tuple]:
    return [e["loc"] for e in exc.value.errors()]


@pytest.mark.parametrize("kw,key,message", [
    (dict(kind="nan", stream="camera.depth", field="x"), "stream", "unknown stream 'camera.depth'"),
    (dict(kind="channel_permutation", stream="action.mapped", field="tcp_quat", channels=[0, 1, 1, 2]),
     "channels", "must be a permutation"),
    (dict(kind="channel_permutation", stream="action.mapped", field="tcp_quat", channels=[0, 1, 2, 3]),
     "channels", "identity"),
    (dict(kind="channel_permutation", stream="action.mapped", field="tcp_quat", channels=[1, 0, 2]),
     "channels", "has 4 components"),
    (dict(kind="channel_permutation", stream="action.mapped", field="tcp_quat"), "channels", "required"),
    (dict(kind="truncated_video", stream="camera.wrist", keep_fraction=1.5), "keep_fraction", r"\(0, 1\)"),
    (dict(kind="truncated_video", stream="camera.wrist"), "keep_fraction", "required"),
    (dict(kind="truncated_video", stream="joint_state", keep_fraction=0.5), "stream", "camera"),
    (dict(kind="nan", stream="joint_state"), "field", "field is required"),
    (dict(kind="frozen", stream="joint_state"), "field", "field is required"),
    (dict(kind="nan", stream="joint_state", field="tcp_pos"), "field", "has no column 'tcp_pos'"),
    (dict(kind="nan", stream="joint_state", field="t_event"), "field", "time column"),
    (dict(kind="nan", stream="teleop.raw", field="buttons"), "field", "float64"),
    (dict(kind="timestamp_duplicate", stream="joint_state", field="position"), "field", "omitted"),
    (dict(kind="unit_error", stream="joint_state", field="position"), "scale", "required"),
    (dict(kind="unit_error", stream="joint_state", field="position", scale=-1000.0), "scale", "> 0"),
    (dict(kind="unit_error", stream="joint_state", field="position", scale=1.0), "scale", "no defect"),
    (dict(kind="nan", stream="joint_state", field="position", scale=3.0), "scale", "not used by kind 'nan'"),
    (dict(kind="sign_flip", stream="force", field="wrench"), "channel", "required"),
    (dict(kind="sign_flip", stream="force", field="wrench", channel=6), "channel", "has 6 component"),
    (dict(kind="sign_flip", stream="force", field="wrench", channel=-1), "channel", ">= 0"),
    (dict(kind="teleport", stream="force", field="wrench", channel=0), "offset", "required"),
    (dict(kind="teleport", stream="force", field="wrench", channel=0, offset=0.0), "offset", "non-zero"),
    (dict(kind="frozen", stream="force", field="wrench", channel=0), "channel", "not used"),
    (dict(kind="missing_modality", stream="camera.scene", at_s=2.0), "at_s", "whole file"),
    (dict(kind="missing_modality", stream="camera.scene", duration_s=2.0), "duration_s", "whole file"),
    (dict(kind="nan", stream="force", field="wrench", at_s=-1.0), "at_s", "greater than or equal"),
    (dict(kind="nan", stream="force", field="wrench", duration_s=0.0), "duration_s", "greater than"),
    (dict(kind="nan", stream="force", field="wrench", episode=-1), "episode", "greater than or equal"),
    (dict(kind="stuck", stream="force", field="wrench"), "kind", "Input should be"),
    (dict(kind="clock_offset", stream="joint_state"), "shift_s", "required"),
    (dict(kind="clock_offset", stream="joint_state", shift_s=0.0), "shift_s", "non-zero"),
    (dict(kind="clock_jump", stream="joint_state", shift_s=0.1, duration_s=1.0), "duration_s", "persists"),
    (dict(kind="frame_drop", stream="joint_state"), "duration_s", "bounded window"),
    (dict(kind="reorder", stream="joint_state", field="position", duration_s=1.0), "field", "omitted"),
    (dict(kind="velocity_spike", stream="joint_state", field="position", channel=0), "offset", "required"),
    (dict(kind="nan", stream="force", field="wrench", sclae=3.0), "sclae", "Extra inputs"),
])
def test_invalid_spec_names_the_key(kw, key, message):
    with pytest.raises(ValidationError, match=message) as exc:
        FaultSpec(**{"episode": 0, **kw})
    assert (key,) in _error_locs(exc)


def test_spec_round_trips_through_json():
    spec = _spec(kind="channel_permutation", stream="action.mapped", field="tcp_quat", channels=[0, 2, 1, 3])
    assert FaultSpec.model_validate_json(spec.model_dump_json()) == spec


# --- file faults ---------------------------------------------------------------------------------------

def test_truncate_file_keeps_the_fraction(tmp_path):
    path = tmp_path / "camera.wrist.mp4"
    data = bytes(range(256)) * 40
    path.write_bytes(data)
    effect = truncate_file(path, 0.25)
    assert effect == {"keep_fraction": 0.25, "bytes_before": len(data), "bytes_after": len(data) // 4}
    assert path.read_bytes() == data[: len(data) // 4]


@pytest.mark.parametrize("fraction", [0.0, 1.0, 1.5])
def test_truncate_file_refuses_a_fraction_outside_0_1(tmp_path, fraction):
    path = tmp_path / "v.mp4"
    path.write_bytes(b"x" * 100)
    with pytest.raises(ValueError, match="keep_fraction"):
        truncate_file(path, fraction)
    assert path.stat().st_size == 100


def test_truncate_file_refuses_a_cut_that_changes_nothing(tmp_path):
    path = tmp_path / "v.mp4"
    path.write_bytes(b"x")
    with pytest.raises(ValueError, match="still change"):
        truncate_file(path, 0.5)


def test_truncate_video_record(tmp_path):
    path = tmp_path / "camera.scene.mp4"
    path.write_bytes(b"y" * 1000)
    fault = FaultSpec(kind="truncated_video", episode=3, stream="camera.scene", keep_fraction=0.6)
    rec = truncate_video(path, fault, UUID)
    assert path.stat().st_size == 600
    assert (rec.kind, rec.stream, rec.field, rec.first_row, rec.t_start_s) == (
        "truncated_video", "camera.scene", None, None, None)
    assert rec.params["bytes_after"] == 600 and rec.params["file"] == "camera.scene.mp4"


def test_missing_modality_and_truncation_helpers():
    drop = FaultSpec(kind="missing_modality", episode=2, stream="camera.wrist")
    cut = FaultSpec(kind="truncated_video", episode=2, stream="camera.scene", keep_fraction=0.5)
    value = FaultSpec(kind="nan", episode=2, stream="force", field="wrench")
    assert dropped_streams([drop, cut, value]) == {"camera.wrist"}
    assert video_truncations([drop, cut, value]) == {"camera.scene": cut}
    [rec] = missing_modality_records([drop, cut, value], UUID)
    assert (rec.kind, rec.stream, rec.first_row) == ("missing_modality", "camera.wrist", None)
    with pytest.raises(ValueError, match="missing_modality"):
        video_truncations([drop, FaultSpec(kind="truncated_video", episode=2, stream="camera.wrist",
                                           keep_fraction=0.5)])
    with pytest.raises(ValueError, match="already truncated"):
        video_truncations([cut, cut])
    with pytest.raises(ValueError, match="several episodes"):
        dropped_streams([drop, FaultSpec(kind="missing_modality", episode=3, stream="camera.wrist")])


def test_fault_log_round_trips():
    cols = _mapped()
    faults = [_spec(kind="teleport", stream="action.mapped", field="tcp_pos", channel=0, offset=0.08)]
    _, records = apply_stream_faults("action.mapped", cols, _t_true(), faults, UUID)
    log = FaultLog(session_id="s0", faults=faults, records=records)
    again = FaultLog.model_validate_json(log.model_dump_json())
    assert again == log and again.schema_version == "demogate.fault_log/1"
