"""Obstacle map: the scan's depth frames as voxels, against ray-cast geometry with known surfaces."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from flyanchor.frames import look_at_camera
from flyanchor.sensors import CameraIntrinsics
from flyanchor.synthetic.raycast import Cylinder, Plane, render_depth
from flyanchor.targets import ObstacleMap, ObstacleMapConfig

K = CameraIntrinsics.from_fov()  # 848 x 480, the D455's field of view


def _capsule_gap(points: np.ndarray, p0: np.ndarray, p1: np.ndarray, r: float) -> np.ndarray:
    ab = p1 - p0
    t = np.clip((points - p0) @ ab / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(points - (p0 + t[:, None] * ab), axis=1) - r


def test_a_wall_seen_in_enough_frames_becomes_points_on_its_plane() -> None:
    T = look_at_camera([0.0, 0.0, 1.0], [3.0, 0.0, 1.0])  # looking along +x at a wall x = 2.5 m
    wall = Plane((2.5, 0.0, 0.0), (-1.0, 0.0, 0.0))
    m = ObstacleMap(ObstacleMapConfig(voxel_m=0.05, min_frames=3, pixel_stride=4))
    for k in range(2):
        assert m.add_frame(render_depth(K, T, [wall], rng=k).depth_m, K, T) > 100
    assert len(m) == 0 and m.points_world().shape == (0, 3)  # seen twice: not yet an obstacle
    m.add_frame(render_depth(K, T, [wall], rng=2).depth_m, K, T)
    pts = m.points_world()
    assert len(pts) == len(m) > 1000
    # each point is the mean of its voxel's points: on the wall within the depth noise (σ ≈ 1.2 cm at 2.5 m)
    assert np.abs(pts[:, 0] - 2.5).max() < 0.03
    # the wall's seen extent: the field of view at 2.5 m (87° x 58°)
    half_w, half_h = 2.5 * np.tan(np.radians(43.5)), 2.5 * np.tan(np.radians(29.0))
    assert np.abs(pts[:, 1]).max() == pytest.approx(half_w, abs=0.1)
    assert np.abs(pts[:, 2] - 1.0).max() == pytest.approx(half_h, abs=0.1)
    assert m.n_frames == 3


def test_range_gate_and_invalid_pixels_are_not_mapped() -> None:
    T = look_at_camera([0.0, 0.0, 1.0], [3.0, 0.0, 1.0])
    depth = np.full((K.height, K.width), 2.0)
    depth[:, : K.width // 2] = 0.0            # invalid (0)
    depth[: K.height // 2, K.width // 2:] = np.nan
    m = ObstacleMap(ObstacleMapConfig(min_frames=1, max_range_m=1.5))
    assert m.add_frame(depth, K, T) == 0      # 2 m is beyond max_range_m
    m2 = ObstacleMap(ObstacleMapConfig(min_frames=1))
    m2.add_frame(depth, K, T)
    pts = m2.points_world()
    assert len(pts) > 0 and np.all(pts[:, 1] < 0.05)  # only the right lower quarter (camera x → world -y)
    assert np.all(pts[:, 2] < 1.05)


def test_branches_map_to_their_surfaces_from_several_views() -> None:
    # two branches, one seen nearly end-on (the case the detector misses), from three scan views
    p0a, p1a, ra = np.array([2.5, 0.4, 1.9]), np.array([1.5, 1.0, 2.0]), 0.045
    p0b, p1b, rb = np.array([2.5, 0.35, 1.48]), np.array([1.75, 0.45, 1.85]), 0.035
    prims = [Cylinder(tuple(p0a), tuple(p1a), ra), Cylinder(tuple(p0b), tuple(p1b), rb)]
    m = ObstacleMap(ObstacleMapConfig(voxel_m=0.03, min_frames=2))
    for k, yaw_aim in enumerate((-0.3, 0.0, 0.3)):
        T = look_at_camera([0.0, 0.0, 0.6], [2.0, 0.5 + yaw_aim, 1.8])
        m.add_frame(render_depth(K, T, prims, rng=k).depth_m, K, T)
    pts = m.points_world()
    gap = np.minimum(_capsule_gap(pts, p0a, p1a, ra), _capsule_gap(pts, p0b, p1b, rb))
    assert len(pts) > 50 and np.abs(gap).max() < 0.04
    on_b = np.abs(_capsule_gap(pts, p0b, p1b, rb)) < 0.04
    assert on_b.sum() > 10  # the end-on branch is in the map


def test_bad_input_is_refused() -> None:
    with pytest.raises(ValidationError):
        ObstacleMapConfig(voxel_m=0.0)
    with pytest.raises(ValueError, match="max_range_m"):
        ObstacleMap(ObstacleMapConfig(min_range_m=3.0, max_range_m=2.0))
    m = ObstacleMap()
    T = np.eye(4)
    with pytest.raises(ValueError):
        m.add_frame(np.ones((10, 10)), K, T)  # not the intrinsics' image size
    with pytest.raises(ValueError, match="float metres"):
        m.add_frame(np.ones((K.height, K.width), dtype=np.uint16), K, T)
    with pytest.raises(ValueError, match="T_world_camera"):
        m.add_frame(np.ones((K.height, K.width)), K, np.ones((4, 4)))
