"""Quaternion maths, the body model and forward kinematics against hand-computed poses."""

from __future__ import annotations

import numpy as np
import pytest

from sparsepose.core import body, kinematics
from sparsepose.core import quaternion as qt
from sparsepose.core.errors import SparseposeError

RNG = np.random.default_rng(1)


def random_quats(n: int) -> np.ndarray:
    return qt.normalize(RNG.normal(size=(n, 4)))


def test_multiply_matches_matrix_product():
    a, b = random_quats(50), random_quats(50)
    lhs = qt.to_matrix(qt.multiply(a, b))
    rhs = qt.to_matrix(a) @ qt.to_matrix(b)
    np.testing.assert_allclose(lhs, rhs, atol=1e-12)


def test_rotate_90_about_z_maps_x_to_y():
    q = qt.from_axis_angle([0, 0, 1], np.pi / 2)
    np.testing.assert_allclose(qt.rotate(q, [1.0, 0, 0]), [0, 1, 0], atol=1e-12)


@pytest.mark.parametrize("seq", ["xyz", "yxz", "zyx", "zxy", "xzy", "yzx"])
def test_euler_round_trip(seq):
    ang = RNG.uniform(-1.2, 1.2, size=(200, 3))
    np.testing.assert_allclose(qt.to_euler(seq, qt.from_euler(seq, ang)), ang, atol=1e-9)


def test_matrix_round_trip_and_double_cover():
    q = random_quats(100)
    back = qt.from_matrix(qt.to_matrix(q))
    np.testing.assert_allclose(qt.angle_between(q, back), 0, atol=1e-6)
    np.testing.assert_allclose(qt.angle_between(q, -q), 0, atol=1e-6)


def test_slerp_midpoint_and_shorter_arc():
    a = qt.IDENTITY
    b = qt.from_axis_angle([1, 0, 0], np.deg2rad(80))
    mid = qt.slerp(a, b, 0.5)
    assert np.rad2deg(qt.angle(mid)) == pytest.approx(40)
    # -b is the same rotation; slerp must take the short way, not 320°.
    mid2 = qt.slerp(a, -b, 0.5)
    assert np.rad2deg(qt.angle_between(mid, mid2)) == pytest.approx(0, abs=1e-6)


def test_remove_heading_keeps_inclination():
    tilt = qt.from_axis_angle([0, 1, 0], 0.3)
    yawed = qt.multiply(qt.from_axis_angle([0, 0, 1], 1.1), tilt)
    np.testing.assert_allclose(qt.angle_between(qt.remove_heading(yawed), tilt), 0, atol=1e-6)
    assert qt.heading(qt.from_axis_angle([0, 0, 1], 1.1)) == pytest.approx(1.1)


def test_rotvec_round_trip():
    v = RNG.normal(size=(20, 3))
    v = v / np.linalg.norm(v, axis=1, keepdims=True) * RNG.uniform(0, 3, size=(20, 1))
    np.testing.assert_allclose(qt.to_rotvec(qt.from_rotvec(v)), v, atol=1e-9)


def test_body_tree_and_partition():
    assert body.NUM_SEGMENTS == 23 and body.NUM_JOINTS == 22
    for i, p in enumerate(body.PARENTS):
        assert p < i  # parents precede children
    assert set(body.UPPER_BODY) | set(body.LOWER_BODY) == set(body.SEGMENTS)
    assert not set(body.UPPER_BODY) & set(body.LOWER_BODY)
    assert body.LOWER_BODY[0] == "Pelvis" and "T8" in body.UPPER_BODY


def test_paper_configurations():
    d = body.sensor_configuration("d")
    assert d.segments == ("Pelvis", "RightForeArm", "LeftUpperArm", "RightLowerLeg", "LeftUpperLeg")
    assert d.inputs("upper") == ("Pelvis", "RightForeArm", "LeftUpperArm")
    assert d.inputs("lower") == ("Pelvis", "RightLowerLeg", "LeftUpperLeg")
    assert "RightForeArm" not in d.outputs("upper") and "Head" in d.outputs("upper")
    for name in "ABCDEF":
        cfg = body.sensor_configuration(name)
        assert len(cfg.segments) == 5 and cfg.segments[0] == "Pelvis"
    custom = body.sensor_configuration("lefthand, RightFoot")
    assert custom.segments == ("Pelvis", "LeftHand", "RightFoot")


def test_bad_configuration_names_the_options():
    with pytest.raises(SparseposeError, match="configurations are A, B, C, D, E, F"):
        body.sensor_configuration("Z")
    with pytest.raises(SparseposeError, match="unknown segment 'Elbow'"):
        body.sensor_configuration("Elbow,Head")


def test_fk_identity_is_the_npose():
    q = np.tile(qt.IDENTITY, (body.NUM_SEGMENTS, 1))
    pos = kinematics.joint_positions(q, body.REFERENCE_OFFSETS)
    # Right wrist: shoulder (0,-0.03,0.16 above T8) + upper arm (-0.16 y) + 0.29 + 0.26 down.
    t8 = np.array([-0.02, 0, 0.42])
    wrist = t8 + [0, -0.19, 0.16 - 0.29 - 0.26]
    np.testing.assert_allclose(pos[body.SEGMENT_INDEX["RightHand"]], wrist, atol=1e-12)


def test_fk_bent_knee_by_hand():
    q = np.tile(qt.IDENTITY, (body.NUM_SEGMENTS, 1))
    knee = body.SEGMENT_INDEX["RightLowerLeg"]
    # Flex the shank 90° backwards (rotation about +y by -90° swings -z to -x... check by hand):
    # rotating (0,0,-0.43) about y by +90° gives (-0.43, 0, 0): the foot moves behind the knee.
    q[knee] = qt.from_axis_angle([0, 1, 0], np.pi / 2)
    for child in (body.SEGMENT_INDEX["RightFoot"], body.SEGMENT_INDEX["RightToe"]):
        q[child] = q[knee]
    pos = kinematics.joint_positions(q, body.REFERENCE_OFFSETS)
    knee_pos = np.array([0, -0.09, -0.44])
    np.testing.assert_allclose(pos[body.SEGMENT_INDEX["RightFoot"]], knee_pos + [-0.43, 0, 0], atol=1e-12)


def test_joint_angles_read_flexion_on_the_right_axis():
    q = np.tile(qt.IDENTITY, (body.NUM_SEGMENTS, 1))
    elbow_seg = body.SEGMENT_INDEX["LeftForeArm"]
    q[elbow_seg : elbow_seg + 2] = qt.from_axis_angle([0, 1, 0], np.deg2rad(-70))
    ang = np.rad2deg(kinematics.joint_angles(q))
    j = body.JOINTS.index("jLeftElbow")
    np.testing.assert_allclose(ang[j], [-70, 0, 0], atol=1e-9)
    assert np.abs(np.delete(ang, j, axis=0)).max() < 1e-9


def test_left_right_mirror_reads_the_same():
    # Abduct both upper arms outwards by 30°: right about +x (arm to -y), left about -x.
    q = np.tile(qt.IDENTITY, (body.NUM_SEGMENTS, 1))
    for seg, sign in (("RightUpperArm", 1), ("LeftUpperArm", -1)):
        i = body.SEGMENT_INDEX[seg]
        q[i : i + 3] = qt.from_axis_angle([1, 0, 0], sign * np.deg2rad(30))
    ang = np.rad2deg(kinematics.joint_angles(q))
    r, le = body.JOINTS.index("jRightShoulder"), body.JOINTS.index("jLeftShoulder")
    np.testing.assert_allclose(ang[r], ang[le], atol=1e-9)
    assert abs(ang[r, 1]) == pytest.approx(30)
