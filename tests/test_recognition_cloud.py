"""Intrinsics and depth → point-cloud conversion."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flyanchor.frames import make_transform
from flyanchor.recognition.cloud import box_to_points, depth_to_points, shrink_box
from flyanchor.sensors import CameraIntrinsics


@pytest.fixture
def K() -> CameraIntrinsics:
    return CameraIntrinsics(width=64, height=48, fx=50.0, fy=55.0, cx=31.5, cy=23.5)


def test_from_fov_d455_defaults() -> None:
    K = CameraIntrinsics.from_fov()
    assert (K.width, K.height) == (848, 480)
    assert K.fx == pytest.approx(424.0 / math.tan(math.radians(43.5)))
    assert K.fy == pytest.approx(240.0 / math.tan(math.radians(29.0)))
    assert (K.cx, K.cy) == (423.5, 239.5)
    # The left image edge (pixel edge at u = -0.5) lies at half the hfov.
    assert math.degrees(math.atan((K.cx + 0.5) / K.fx)) == pytest.approx(43.5)


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        (dict(width=0, height=48, fx=50.0, fy=50.0, cx=1.0, cy=1.0), "0"),
        (dict(width=64, height=48, fx=-3.5, fy=50.0, cx=1.0, cy=1.0), "-3.5"),
        (dict(width=64, height=48, fx=50.0, fy=float("nan"), cx=1.0, cy=1.0), "nan"),
    ],
)
def test_intrinsics_validation(kwargs: dict, needle: str) -> None:
    with pytest.raises(ValueError, match=needle):
        CameraIntrinsics(**kwargs)


def test_from_fov_validation() -> None:
    with pytest.raises(ValueError, match="hfov_deg.*190"):
        CameraIntrinsics.from_fov(hfov_deg=190.0)
    with pytest.raises(ValueError, match="width.*-4"):
        CameraIntrinsics.from_fov(width=-4)


def test_backprojection_of_known_pixel_matches_analytic(K: CameraIntrinsics) -> None:
    depth = np.zeros((48, 64))
    depth[10, 40] = 2.0
    pts = depth_to_points(depth, K)
    assert pts.shape == (1, 3)
    np.testing.assert_allclose(pts[0], [(40 - 31.5) * 2.0 / 50.0, (10 - 23.5) * 2.0 / 55.0, 2.0])
    # Re-projection lands on the same pixel.
    np.testing.assert_allclose(K.project(pts)[0], [40.0, 10.0])


def test_transform_applied(K: CameraIntrinsics) -> None:
    rng = np.random.default_rng(3)
    depth = rng.uniform(0.5, 3.0, (48, 64))
    T = make_transform(Rotation.from_rotvec([0.3, -0.2, 1.0]), [1.0, -2.0, 0.5])
    pts_cam = depth_to_points(depth, K)
    pts_world = depth_to_points(depth, K, T)
    np.testing.assert_allclose(pts_world, pts_cam @ T[:3, :3].T + T[:3, 3], atol=1e-12)
    assert pts_cam.shape == (48 * 64, 3)


def test_uint16_with_scale_equals_float(K: CameraIntrinsics) -> None:
    rng = np.random.default_rng(4)
    raw = rng.integers(0, 5000, (48, 64)).astype(np.uint16)
    raw[0, :10] = 0
    scale = 0.001
    a = box_to_points(raw, K, (5, 5, 60, 40), depth_scale=scale, shrink_ratio=0.8, min_range_m=0.4, max_range_m=4.0)
    b = box_to_points(raw.astype(np.float64) * scale, K, (5, 5, 60, 40), shrink_ratio=0.8, min_range_m=0.4, max_range_m=4.0)
    np.testing.assert_allclose(a, b, rtol=1e-12)
    assert a.shape[0] > 100
    assert a[:, 2].min() >= 0.4 and a[:, 2].max() <= 4.0


def test_invalid_pixels_dropped(K: CameraIntrinsics) -> None:
    depth = np.full((48, 64), 1.5)
    depth[0, 0] = np.nan
    depth[1, 1] = 0.0
    depth[2, 2] = np.inf
    depth[3, 3] = -np.inf
    depth[4, 4] = 0.2  # below min range
    depth[5, 5] = 9.0  # beyond max range
    pts = depth_to_points(depth, K, min_range_m=0.4, max_range_m=6.0)
    assert pts.shape == (48 * 64 - 6, 3)
    assert np.all(np.isfinite(pts)) and np.all(pts[:, 2] == 1.5)
    # Without a max range, inf is still dropped (not finite) but 9 m is kept.
    assert depth_to_points(depth, K).shape[0] == 48 * 64 - 4


def test_shrink_ratio_behaviour() -> None:
    assert shrink_box((10, 20, 110, 70), 1.0, 640, 480) == (10, 20, 110, 70)
    assert shrink_box((10, 20, 110, 70), 0.6, 640, 480) == (30, 30, 90, 60)
    assert shrink_box((10, 20, 110, 70), (0.6, 1.0), 640, 480) == (30, 20, 90, 70)
    # Clipped to the image, never empty.
    assert shrink_box((-50, -50, 20, 20), 1.0, 640, 480) == (0, 0, 20, 20)
    assert shrink_box((10.0, 10.0, 10.4, 10.4), 0.1, 640, 480)[2:] == (11, 11)


def test_shrink_keeps_central_pixels(K: CameraIntrinsics) -> None:
    depth = np.zeros((48, 64))
    depth[20:30, 20:40] = 1.0  # 10 x 20 box
    n_full = box_to_points(depth, K, (20, 20, 40, 30)).shape[0]
    n_half = box_to_points(depth, K, (20, 20, 40, 30), shrink_ratio=0.5).shape[0]
    assert (n_full, n_half) == (200, 50)
    pts = box_to_points(depth, K, (20, 20, 40, 30), shrink_ratio=0.5)
    u = K.project(pts)[:, 0]
    assert u.min() == pytest.approx(25.0) and u.max() == pytest.approx(34.0)


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        (dict(shrink_ratio=0.0), "shrink_ratio.*0.0"),
        (dict(shrink_ratio=1.5), "shrink_ratio.*1.5"),
        (dict(box_xyxy=(100, 5, 120, 20)), "outside"),
        (dict(box_xyxy=(30, 5, 20, 20)), r"\[30.0, 5.0, 20.0, 20.0\]"),
        (dict(depth_scale=-1.0), "depth_scale.*-1.0"),
        (dict(min_range_m=3.0, max_range_m=2.0), "max_range_m.*2.0"),
    ],
)
def test_box_argument_errors(K: CameraIntrinsics, kwargs: dict, needle: str) -> None:
    args = dict(box_xyxy=(5, 5, 20, 20))
    args.update(kwargs)
    with pytest.raises(ValueError, match=needle):
        box_to_points(np.ones((48, 64)), K, **args)


def test_depth_image_errors(K: CameraIntrinsics) -> None:
    with pytest.raises(ValueError, match=r"\(48, 64, 3\)"):
        depth_to_points(np.ones((48, 64, 3)), K)
    with pytest.raises(ValueError, match=r"\(40, 64\)"):
        depth_to_points(np.ones((40, 64)), K)
    with pytest.raises(ValueError, match="bool"):
        depth_to_points(np.ones((48, 64), dtype=bool), K)
    with pytest.raises(ValueError, match="uint16"):
        depth_to_points(np.ones((48, 64), dtype=np.uint16), K)
    with pytest.raises(ValueError, match="T_world_camera"):
        depth_to_points(np.ones((48, 64)), K, np.eye(4) * 2.0)
