"""Rigid-body frames, transforms and yaw helpers.

All rotations go through :class:`scipy.spatial.transform.Rotation`. Quaternions are in scipy's
scalar-last order (x, y, z, w). ``T_a_b`` is the 4x4 transform that maps points expressed in frame
``b`` into frame ``a``: ``p_a = T_a_b @ [p_b, 1]``. The world frame has z up.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from flyanchor.validate import check_points, check_quaternion, check_transform, check_vector

#: Unit vector of world "up" [world frame].
Z_UP_WORLD: NDArray[np.float64] = np.array([0.0, 0.0, 1.0])


def make_transform(rotation: Rotation | ArrayLike, translation: ArrayLike) -> NDArray[np.float64]:
    """Build ``T_a_b`` (4, 4) from the rotation of frame b in frame a and b's origin in a [m].

    ``rotation`` is a scipy Rotation or a (3, 3) rotation matrix.
    """
    R = rotation.as_matrix() if isinstance(rotation, Rotation) else np.asarray(rotation, dtype=np.float64)
    if R.shape != (3, 3):
        raise ValueError(f"rotation must be a Rotation or (3, 3) matrix, got shape {R.shape}")
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = check_vector("translation", translation, 3)
    return T


def pose_to_transform(p_a: ArrayLike, q_a_xyzw: ArrayLike) -> NDArray[np.float64]:
    """Position (3,) [m; frame a] and quaternion (x, y, z, w) of frame b in frame a → ``T_a_b`` (4, 4)."""
    q = check_quaternion("q_a_xyzw", q_a_xyzw)
    return make_transform(Rotation.from_quat(q), p_a)


def transform_to_pose(T_a_b: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``T_a_b`` (4, 4) → (position (3,) [m; frame a], quaternion (x, y, z, w) of b in a)."""
    T = check_transform("T_a_b", T_a_b)
    return T[:3, 3].copy(), Rotation.from_matrix(T[:3, :3]).as_quat()


def invert_transform(T_a_b: ArrayLike) -> NDArray[np.float64]:
    """``T_a_b`` (4, 4) → ``T_b_a`` (4, 4)."""
    T = np.asarray(T_a_b, dtype=np.float64)
    R = T[:3, :3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out


def transform_points(T_a_b: ArrayLike, points_b: ArrayLike) -> NDArray[np.float64]:
    """Map points (N, 3) [m; frame b] into frame a with ``T_a_b`` (4, 4) → (N, 3) [m; frame a]."""
    T = np.asarray(T_a_b, dtype=np.float64)
    pts = np.asarray(points_b, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        check_points("points_b", pts)
    return pts @ T[:3, :3].T + T[:3, 3]


def yaw_matrix(yaw_rad: float) -> NDArray[np.float64]:
    """Rotation (3, 3) about +z by ``yaw_rad`` [rad]: the paper's T(φ)."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def yaw_matrix_derivative(yaw_rad: float) -> NDArray[np.float64]:
    """dT(φ)/dφ (3, 3) for :func:`yaw_matrix`."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[-s, -c, 0.0], [c, -s, 0.0], [0.0, 0.0, 0.0]])


def wrap_angle(angle_rad: float | NDArray[np.float64]) -> float | NDArray[np.float64]:
    """Wrap an angle (or array of angles) [rad] to [-π, π)."""
    return (np.asarray(angle_rad) + np.pi) % (2.0 * np.pi) - np.pi if np.ndim(angle_rad) else (
        (float(angle_rad) + math.pi) % (2.0 * math.pi) - math.pi
    )


def yaw_of_rotation(rotation: Rotation) -> float:
    """Yaw [rad] of a rotation, as the heading of its x axis projected on the world xy plane."""
    x_axis = rotation.apply([1.0, 0.0, 0.0])
    return math.atan2(float(x_axis[1]), float(x_axis[0]))


def look_at_camera(p_world_camera: ArrayLike, p_world_target: ArrayLike) -> NDArray[np.float64]:
    """``T_world_camera`` (4, 4) of an optical camera (x right, y down, z forward) at
    ``p_world_camera`` [m; world] looking at ``p_world_target`` [m; world], image rows level.
    """
    eye = check_vector("p_world_camera", p_world_camera, 3)
    target = check_vector("p_world_target", p_world_target, 3)
    z = target - eye
    n = np.linalg.norm(z)
    if n < 1e-9:
        raise ValueError(f"p_world_target must differ from p_world_camera, both are {eye}")
    z = z / n
    x = np.cross(z, Z_UP_WORLD)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError(f"camera view direction {z} is vertical; roll is undefined")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_transform(np.column_stack([x, y, z]), eye)


def distance_to_line(p: ArrayLike, a: ArrayLike, b: ArrayLike) -> float:
    """Distance [m] from point ``p`` (3,) to the infinite line through ``a`` and ``b`` (3,) (one frame)."""
    a_ = np.asarray(a, dtype=np.float64)
    d = np.asarray(b, dtype=np.float64) - a_
    n = float(np.linalg.norm(d))
    if n < 1e-12:
        raise ValueError(f"a and b must differ to define a line, both are {a_.tolist()}")
    r = np.asarray(p, dtype=np.float64) - a_
    d /= n
    return float(np.linalg.norm(r - (r @ d) * d))
