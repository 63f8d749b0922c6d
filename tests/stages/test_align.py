import numpy as np

from demogate.io import column_array, read_model, read_table
from demogate.timeline import repeated_mask, resample_hold, resample_linear, resample_slerp, slerp
from schemas.aligned import MASK_KINDS, AlignedIndex


def test_linear_interpolation_marks_interpolated_and_pad():
    t = np.array([0.0, 1.0, 2.0])
    r = resample_linear(t, np.array([0.0, 10.0, 20.0]), np.array([-0.5, 0.0, 0.25, 2.0, 2.5]))
    np.testing.assert_allclose(r.values[1:4, 0], [0.0, 2.5, 20.0])
    assert r.pad.tolist() == [True, False, False, False, True]
    assert r.interpolated.tolist() == [False, False, True, False, False]
    assert np.isnan(r.values[0, 0]) and np.isnan(r.values[4, 0])


def test_hold_keeps_the_command_in_force_and_reports_its_age():
    r = resample_hold(np.array([0.0, 1.0]), np.array([1.0, 2.0]), np.array([0.5, 1.2]))
    np.testing.assert_allclose(r.values[:, 0], [1.0, 2.0])
    np.testing.assert_allclose(r.age, [0.5, 0.2])


def test_rotations_use_slerp_not_componentwise_lerp():
    q0 = np.array([[1.0, 0, 0, 0]])
    q1 = np.array([[np.cos(np.pi / 2), 0, 0, np.sin(np.pi / 2)]])  # 180 deg about z
    mid = slerp(q0, q1, np.array([0.5]))
    np.testing.assert_allclose(mid[0], [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)], atol=1e-9)
    r = resample_slerp(np.array([0.0, 1.0]), np.vstack([q0, q1]), np.array([0.5]))
    np.testing.assert_allclose(np.linalg.norm(r.values, axis=1), 1.0)


def test_repeated_mask_flags_reused_frames():
    assert repeated_mask(np.array([0, 1, 1, 2, -1, -1])).tolist() == [False, False, True, False, False, False]


def test_aligned_episodes_carry_values_ages_and_five_masks(tiny_project):
    index = read_model(tiny_project / "data/aligned/index.json", AlignedIndex)
    assert index.master_stream == "camera.wrist"
    table = read_table(tiny_project / "data/aligned/episodes" / index.episodes[0].file)
    t = column_array(table, "t")
    assert np.all(np.diff(t) > 0)
    for stream in ("joint_state", "gripper_state", "action.sent", "camera.scene"):
        for kind in MASK_KINDS:
            assert f"{stream}.mask.{kind}" in table.column_names
        age = column_array(table, f"{stream}.age")
        assert np.nanmax(np.abs(age)) < 0.3
    assert column_array(table, "joint_state.mask.interpolated").any()
    assert not column_array(table, "joint_state.mask.missing").any()
    assert index.episodes[0].calibration_epochs
