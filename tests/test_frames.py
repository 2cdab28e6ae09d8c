"""Frames and validators against scipy and analytic truth."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flyanchor.frames import (
    invert_transform,
    look_at_camera,
    make_transform,
    pose_to_transform,
    transform_points,
    transform_to_pose,
    wrap_angle,
    yaw_matrix,
    yaw_matrix_derivative,
    yaw_of_rotation,
)
from flyanchor.validate import check_covariance, check_points, check_positive, check_quaternion, check_transform


def test_pose_transform_round_trip_and_inverse() -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = Rotation.random(random_state=rng).as_quat()
        p = rng.normal(size=3)
        T = pose_to_transform(p, q)
        p2, q2 = transform_to_pose(T)
        assert np.allclose(p2, p)
        assert Rotation.from_quat(q2).approx_equal(Rotation.from_quat(q), atol=1e-9)
        pts = rng.normal(size=(5, 3))
        back = transform_points(invert_transform(T), transform_points(T, pts))
        assert np.allclose(back, pts)


def test_transform_points_matches_scipy() -> None:
    R = Rotation.from_euler("xyz", [0.3, -0.2, 1.1])
    T = make_transform(R, [1.0, 2.0, 3.0])
    pts = np.array([[1.0, 0.0, 0.0], [0.0, -2.0, 0.5]])
    assert np.allclose(transform_points(T, pts), R.apply(pts) + [1.0, 2.0, 3.0])


def test_yaw_matrix_is_scipy_rotation_about_z_and_derivative_is_exact() -> None:
    for yaw in np.linspace(-4.0, 4.0, 17):
        assert np.allclose(yaw_matrix(yaw), Rotation.from_euler("z", yaw).as_matrix())
        h = 1e-6
        fd = (yaw_matrix(yaw + h) - yaw_matrix(yaw - h)) / (2 * h)
        assert np.allclose(yaw_matrix_derivative(yaw), fd, atol=1e-8)
        assert math.isclose(yaw_of_rotation(Rotation.from_euler("z", yaw)), float(wrap_angle(yaw)), abs_tol=1e-9)


def test_wrap_angle_range_and_identity() -> None:
    a = np.linspace(-20.0, 20.0, 401)
    w = wrap_angle(a)
    assert np.all(w >= -math.pi) and np.all(w < math.pi)
    assert np.allclose(np.cos(w), np.cos(a)) and np.allclose(np.sin(w), np.sin(a))
    assert math.isclose(wrap_angle(3 * math.pi / 2), -math.pi / 2)


def test_look_at_camera_optical_axes() -> None:
    T = look_at_camera([0.0, 0.0, 1.0], [3.0, 4.0, 1.0])
    R = T[:3, :3]
    assert np.allclose(R[:, 2], [0.6, 0.8, 0.0])  # z forward toward the target
    assert R[2, 0] == pytest.approx(0.0)  # x right stays horizontal (no roll)
    assert R[2, 1] < 0 or np.isclose(R[2, 1], -1.0)  # y down
    assert np.isclose(np.linalg.det(R), 1.0)
    with pytest.raises(ValueError, match="vertical"):
        look_at_camera([0, 0, 0], [0, 0, 2])


def test_validators_name_the_value() -> None:
    with pytest.raises(ValueError, match="-1.5"):
        check_positive("voxel_size_m", -1.5)
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        check_points("points_world", np.zeros(4))
    with pytest.raises(ValueError, match="norm 2"):
        check_quaternion("q", [0.0, 0.0, 0.0, 2.0])
    bad = np.eye(4)
    bad[0, 0] = -1.0
    with pytest.raises(ValueError, match="rotation"):
        check_transform("T_world_camera", bad)
    with pytest.raises(ValueError, match="positive semi-definite"):
        check_covariance("P", np.diag([1.0, -1.0]), 2)


def test_distance_to_line_is_perpendicular_distance() -> None:
    from flyanchor.frames import distance_to_line

    assert distance_to_line([1.0, 2.0, 5.0], [0.0, 0.0, 0.0], [0.0, 0.0, 3.0]) == pytest.approx(np.sqrt(5.0))
    with pytest.raises(ValueError, match="must differ"):
        distance_to_line([0, 0, 0], [1, 1, 1], [1, 1, 1])
