"""Evaluation metrics against hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest

from sparsepose.core import quaternion as qt
from sparsepose.core.body import JOINTS, REFERENCE_ENDS, REFERENCE_OFFSETS, SEGMENT_INDEX
from sparsepose.trainer.evaluate import metrics

ELBOW = JOINTS.index("jRightElbow")
WRIST = JOINTS.index("jRightWrist")


def identity_pose(n: int = 1) -> np.ndarray:
    q = np.zeros((n, 23, 4))
    q[..., 0] = 1.0
    return q


def about_y(deg: float) -> np.ndarray:
    return qt.from_axis_angle(np.array([0.0, 1.0, 0.0]), np.deg2rad(deg))


def test_rotated_forearm_gives_known_wrist_error() -> None:
    est = identity_pose()
    true = identity_pose()
    true[0, SEGMENT_INDEX["RightForeArm"]] = about_y(90.0)
    err = metrics.joint_position_errors(est, true, REFERENCE_OFFSETS, REFERENCE_ENDS)[0]
    forearm = np.linalg.norm(REFERENCE_OFFSETS[SEGMENT_INDEX["RightHand"]])  # 0.26 m
    expected = forearm * np.sqrt(2.0)  # (0,0,-L) rotated 90° about y is (-L,0,0)
    assert err[WRIST] == pytest.approx(expected, abs=1e-12)
    assert err[ELBOW] == pytest.approx(0.0, abs=1e-12)
    others = np.delete(err[: len(JOINTS)], WRIST)
    assert np.allclose(others, 0.0)
    # The hand's end point is carried along by the same displacement (hand orientation unchanged).
    hand_end = len(JOINTS) + metrics.END_POINTS.index("RightHandEnd")
    assert err[hand_end] == pytest.approx(expected, abs=1e-12)


def test_position_error_uses_the_subjects_own_offsets() -> None:
    est = identity_pose()
    true = identity_pose()
    true[0, SEGMENT_INDEX["RightForeArm"]] = about_y(90.0)
    big = metrics.joint_position_errors(est, true, 2.0 * REFERENCE_OFFSETS, REFERENCE_ENDS)[0]
    small = metrics.joint_position_errors(est, true, REFERENCE_OFFSETS, REFERENCE_ENDS)[0]
    assert big[WRIST] == pytest.approx(2.0 * small[WRIST])


def test_summary_mean_is_over_the_22_joints_in_cm() -> None:
    est = identity_pose(4)
    true = identity_pose(4)
    true[:, SEGMENT_INDEX["RightForeArm"]] = about_y(90.0)
    err = metrics.compare(est, true, REFERENCE_OFFSETS, REFERENCE_ENDS, frame_rate=30.0)
    s = err.summary()
    wrist_cm = 100 * 0.26 * np.sqrt(2.0)
    assert s["joint_position_error_cm"]["per_joint"]["jRightWrist"] == pytest.approx(wrist_cm)
    assert s["joint_position_error_cm"]["mean"] == pytest.approx(wrist_cm / 22)
    assert s["frames"] == 4
    # Elbow flexion 90° and the wrist (hand relative to forearm) -90°: flexion errors of 90° each.
    ang = s["joint_angle_error_deg"]
    assert ang["per_joint"]["jRightElbow"]["flexion_extension"] == pytest.approx(90.0)
    assert ang["per_joint"]["jRightWrist"]["flexion_extension"] == pytest.approx(90.0)
    assert ang["per_joint"]["jRightKnee"]["flexion_extension"] == pytest.approx(0.0)
    assert ang["flexion_extension_mean"] == pytest.approx(180.0 / 22)
    assert ang["mean"] == pytest.approx(180.0 / 66)


def test_joint_angle_difference_wraps_to_180() -> None:
    est = identity_pose()
    true = identity_pose()
    est[0, SEGMENT_INDEX["RightLowerLeg"]] = about_y(179.0)
    est[0, SEGMENT_INDEX["RightFoot"]] = about_y(179.0)
    true[0, SEGMENT_INDEX["RightLowerLeg"]] = about_y(-179.0)
    true[0, SEGMENT_INDEX["RightFoot"]] = about_y(-179.0)
    err = metrics.joint_angle_errors(est, true)[0]
    knee = JOINTS.index("jRightKnee")
    assert err[knee, 0] == pytest.approx(2.0, abs=1e-6)
    assert np.all(err <= 180.0)
    assert metrics.wrap_deg(np.array([190.0, -190.0, 360.0])) == pytest.approx([-170.0, 170.0, 0.0])


def test_quaternion_angle_is_double_cover_aware() -> None:
    a = qt.from_axis_angle(np.array([0.0, 0.0, 1.0]), np.deg2rad(30.0))
    b = qt.from_axis_angle(np.array([0.0, 0.0, 1.0]), np.deg2rad(120.0))
    assert metrics.quaternion_angle_deg(a, b) == pytest.approx(90.0)
    assert metrics.quaternion_angle_deg(a, -a) == pytest.approx(0.0, abs=1e-5)


def test_jitter_of_a_cubic_is_its_constant_jerk() -> None:
    rate = 30.0
    t = np.arange(20) / rate
    p = np.zeros((20, 2, 3))
    p[:, 0, 0] = t**3  # jerk 6 m/s³
    p[:, 1, 2] = 2.0 * t**2  # jerk 0
    j = metrics.third_difference(p, rate)
    assert j.shape == (17, 2)
    assert np.allclose(j[:, 0], 6.0)
    assert np.allclose(j[:, 1], 0.0, atol=1e-6)


def test_jitter_restarts_at_trial_boundaries() -> None:
    # Two still trials in different poses: no jerk inside either, a jump only across the boundary.
    est = identity_pose(10)
    est[5:, SEGMENT_INDEX["RightForeArm"]] = about_y(60.0)
    err = metrics.compare(est, est, REFERENCE_OFFSETS, REFERENCE_ENDS, 30.0, segments=[(0, 5), (5, 10)])
    assert err.jitter_summary()["estimate_m_s3"] == pytest.approx(0.0, abs=1e-9)
    joined = metrics.compare(est, est, REFERENCE_OFFSETS, REFERENCE_ENDS, 30.0)
    assert joined.jitter_summary()["estimate_m_s3"] > 1.0


def test_error_histogram_uses_3cm_bins() -> None:
    h = metrics.error_histogram(np.array([0.0, 1.0, 3.5, 7.0, 2.999]))
    assert h["bin_cm"] == 3.0
    assert h["edges_cm"][:4] == [0.0, 3.0, 6.0, 9.0]
    assert h["counts"][:3] == [3, 1, 1]
    assert sum(h["counts"]) == 5


def test_shape_errors_are_user_errors() -> None:
    from sparsepose.core.errors import SparseposeError

    with pytest.raises(SparseposeError, match="expected"):
        metrics.joint_angle_errors(np.zeros((3, 22, 4)), np.zeros((3, 22, 4)))
    with pytest.raises(SparseposeError, match="truth"):
        metrics.compare(identity_pose(2), identity_pose(3), REFERENCE_OFFSETS, REFERENCE_ENDS, 30.0)
