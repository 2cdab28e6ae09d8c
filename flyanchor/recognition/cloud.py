"""Depth image (or a detection box of it) → point cloud [m; camera optical frame or world frame].

Only the pixels inside the (shrunk) box are read, by slicing, so the cost scales with the box area.
Invalid depth pixels (0, NaN, ±inf, outside ``[min_range_m, max_range_m]``) are dropped. The range
limits apply to the z-depth (distance along the optical axis), which is what the D455 reports.
:func:`backproject_window` is the reference of the compiled :func:`.kernels.backproject_windows`,
which the recogniser's chain uses for all the windows of a frame at once.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flyanchor.recognition.detection import check_box
from flyanchor.sensors import CameraIntrinsics
from flyanchor.validate import check_in_range, check_positive, check_transform

#: Slice bounds of an image region: (u0, v0, u1, v1) meaning ``image[v0:v1, u0:u1]``.
PixelWindow = tuple[int, int, int, int]


def check_depth_image(depth: ArrayLike, intrinsics: CameraIntrinsics | None = None) -> NDArray:
    """Return ``depth`` as an array if it is (H, W) float (metres) or unsigned/signed integer (raw units).

    When ``intrinsics`` is given the shape must be (intrinsics.height, intrinsics.width).
    """
    arr = np.asarray(depth)
    if arr.ndim != 2:
        raise ValueError(f"depth must be a 2-D (H, W) image, got shape {arr.shape}")
    if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise ValueError(f"depth must have a float (metres) or integer (raw units) dtype, got dtype {arr.dtype}")
    if intrinsics is not None and arr.shape != intrinsics.shape:
        raise ValueError(
            f"depth shape {arr.shape} does not match intrinsics (height, width) {intrinsics.shape}"
        )
    return arr


def _check_ratio(name: str, value: float) -> float:
    try:
        r = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number in (0, 1], got {value!r}") from None
    if not (0.0 < r <= 1.0):
        raise ValueError(f"{name} must lie in (0, 1], got {value!r}")
    return r


def shrink_box(
    box_xyxy: ArrayLike, shrink_ratio: float | tuple[float, float], width: int, height: int
) -> PixelWindow:
    """Shrink a box about its centre to ``shrink_ratio`` of its width and height, clip to the image.

    ``box_xyxy`` (4,) [px; pixel-edge coordinates]; ``shrink_ratio`` in (0, 1] (1 keeps the box), or a
    pair (ratio along x / width, ratio along y / height). Returns integer slice bounds (u0, v0, u1, v1)
    with at least one pixel. Raises ``ValueError`` when the box does not overlap the image.
    """
    box = check_box("box_xyxy", box_xyxy)
    if isinstance(shrink_ratio, (tuple, list, np.ndarray)):
        if len(shrink_ratio) != 2:
            raise ValueError(f"shrink_ratio must be a number or a (width, height) pair, got {shrink_ratio!r}")
        rx, ry = _check_ratio("shrink_ratio", shrink_ratio[0]), _check_ratio("shrink_ratio", shrink_ratio[1])
    else:
        rx = ry = _check_ratio("shrink_ratio", shrink_ratio)
    if box[2] <= 0 or box[3] <= 0 or box[0] >= width or box[1] >= height:
        raise ValueError(f"box_xyxy {box.tolist()} lies outside the {width}x{height} image")
    x1, y1, x2, y2 = box.tolist()
    cu, cv = 0.5 * (x1 + x2), 0.5 * (y1 + y2)
    hw, hh = 0.5 * rx * (x2 - x1), 0.5 * ry * (y2 - y1)
    # Python scalar math (same values as np.clip(np.floor(...)), without the per-call ufunc overhead).
    u0 = min(max(math.floor(cu - hw + 0.5), 0), width - 1)
    v0 = min(max(math.floor(cv - hh + 0.5), 0), height - 1)
    u1 = min(max(math.floor(cu + hw + 0.5), u0 + 1), width)
    v1 = min(max(math.floor(cv + hh + 0.5), v0 + 1), height)
    return u0, v0, u1, v1


def backproject_window(
    depth: NDArray,
    intrinsics: CameraIntrinsics,
    window: PixelWindow,
    *,
    depth_scale: float | None = None,
    min_range_m: float = 0.0,
    max_range_m: float = np.inf,
) -> NDArray[np.float64]:
    """Back-project the valid pixels of ``depth[v0:v1, u0:u1]`` → points (N, 3) [m; camera optical frame].

    ``depth`` (H, W): float [m] or integer raw units times ``depth_scale`` [m per unit] (required for
    integer images, ignored for float ones unless given). Row-major pixel order is preserved.
    """
    u0, v0, u1, v1 = window
    patch = depth[v0:v1, u0:u1]
    if np.issubdtype(patch.dtype, np.integer):
        if depth_scale is None:
            raise ValueError(f"depth_scale [m per unit] is required for integer depth of dtype {patch.dtype}")
        z = patch.astype(np.float64) * depth_scale
    else:
        z = patch.astype(np.float64, copy=False)
        if depth_scale is not None:
            z = z * depth_scale
    # NaN compares False, so it is dropped together with 0 (and inf via the upper bound).
    valid = (z > 0.0) & (z >= min_range_m) & (z <= max_range_m)
    if not np.isfinite(max_range_m):
        valid &= np.isfinite(z)
    rows, cols = np.nonzero(valid)
    zv = z[rows, cols]
    out = np.empty((zv.size, 3))
    out[:, 0] = (cols + (u0 - intrinsics.cx)) * (zv / intrinsics.fx)
    out[:, 1] = (rows + (v0 - intrinsics.cy)) * (zv / intrinsics.fy)
    out[:, 2] = zv
    return out


def box_to_points(
    depth: ArrayLike,
    intrinsics: CameraIntrinsics,
    box_xyxy: ArrayLike,
    T_world_camera: ArrayLike | None = None,
    *,
    shrink_ratio: float | tuple[float, float] = 1.0,
    depth_scale: float | None = None,
    min_range_m: float = 0.0,
    max_range_m: float = np.inf,
) -> NDArray[np.float64]:
    """Points of a detection box → (N, 3) [m; world frame if ``T_world_camera`` (4, 4) is given, else camera].

    The box (4,) [px; pixel-edge coordinates] is shrunk about its centre by ``shrink_ratio`` (e.g. 0.6
    keeps the central 60 % of its width and height) before back-projection, as in the paper, so that
    pixels of other objects near the box border are excluded.
    """
    arr = check_depth_image(depth, intrinsics)
    if depth_scale is not None:
        depth_scale = check_positive("depth_scale", depth_scale)
    lo = check_in_range("min_range_m", min_range_m, 0.0, np.inf)
    hi = check_positive("max_range_m", max_range_m) if np.isfinite(max_range_m) else np.inf
    if hi <= lo:
        raise ValueError(f"max_range_m must exceed min_range_m={lo}, got {max_range_m!r}")
    window = shrink_box(box_xyxy, shrink_ratio, intrinsics.width, intrinsics.height)
    points_camera = backproject_window(arr, intrinsics, window, depth_scale=depth_scale, min_range_m=lo, max_range_m=hi)
    if T_world_camera is None:
        return points_camera
    T = check_transform("T_world_camera", T_world_camera)
    return points_camera @ T[:3, :3].T + T[:3, 3]


def depth_to_points(
    depth: ArrayLike,
    intrinsics: CameraIntrinsics,
    T_world_camera: ArrayLike | None = None,
    *,
    depth_scale: float | None = None,
    min_range_m: float = 0.0,
    max_range_m: float = np.inf,
) -> NDArray[np.float64]:
    """Whole depth image → points (N, 3) [m; world if ``T_world_camera`` given, else camera optical frame]."""
    box = (0.0, 0.0, float(intrinsics.width), float(intrinsics.height))
    return box_to_points(
        depth, intrinsics, box, T_world_camera, shrink_ratio=1.0, depth_scale=depth_scale,
        min_range_m=min_range_m, max_range_m=max_range_m,
    )


def strided_depth_to_points(
    depth_m: ArrayLike,
    intrinsics: CameraIntrinsics,
    T_world_camera: ArrayLike,
    stride: int,
    *,
    min_range_m: float = 0.0,
    max_range_m: float = np.inf,
) -> NDArray[np.float64]:
    """Every ``stride``-th row and column of a float depth image (H, W) [m] within
    [``min_range_m``, ``max_range_m``] (0 and NaN dropped), back-projected with ``intrinsics`` (pixel
    centres at integer coordinates, as :func:`backproject_window`) through ``T_world_camera`` (4, 4)
    → points (N, 3) [m; world], row-major pixel order."""
    T = check_transform("T_world_camera", T_world_camera)
    z = np.asarray(depth_m, dtype=np.float64)[::stride, ::stride]
    valid = (z > 0.0) & (z >= min_range_m) & (z <= max_range_m)
    if not np.isfinite(max_range_m):
        valid &= np.isfinite(z)
    rows, cols = np.nonzero(valid)
    zv = z[rows, cols]
    p_cam = np.empty((zv.size, 3))
    p_cam[:, 0] = (cols * stride - intrinsics.cx) * (zv / intrinsics.fx)
    p_cam[:, 1] = (rows * stride - intrinsics.cy) * (zv / intrinsics.fy)
    p_cam[:, 2] = zv
    return p_cam @ T[:3, :3].T + T[:3, 3]
