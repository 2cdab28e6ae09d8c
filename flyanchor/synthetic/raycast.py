"""Analytic ray-cast depth renderer (pure numpy) with a RealSense-D455-like noise model.

Rays go through pixel centres (OpenCV convention, see :mod:`flyanchor.recognition.camera_model`).
Ray directions are scaled to unit z in the camera optical frame, so the ray parameter of a hit *is*
its z-depth (the quantity a D455 reports), not the Euclidean ray length.

Noise (stereo depth RMS): ``σ_z = z² · σ_subpixel / (fx · B)`` with subpixel disparity error
``σ_subpixel = 0.08 px`` and baseline ``B = 0.095 m``. Pixels whose (noisy) depth lies outside
``[min_range_m, max_range_m]`` (default 0.4–6 m) or that hit nothing are invalid and set to 0.

Primitive instance ids are ``index in the list + 1``; 0 means "no hit". Each primitive is only cast
against the pixels of its conservative screen rectangle (projected bounding sphere), which keeps a
848×480 frame with ~10 primitives at a few tens of ms.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence, Union

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from flyanchor.recognition.camera_model import CameraIntrinsics
from flyanchor.validate import check_in_range, check_positive, check_transform, check_vector

#: D455 stereo parameters used by the noise model.
D455_BASELINE_M: float = 0.095
D455_SUBPIXEL_PX: float = 0.08
_EPS_T = 1e-9


@dataclass(frozen=True)
class Cylinder:
    """Finite cylinder between end points ``p0``/``p1`` (3,) [m; world], ``radius`` [m], flat caps if ``capped``."""

    p0: tuple[float, float, float]
    p1: tuple[float, float, float]
    radius: float
    capped: bool = True

    def __post_init__(self) -> None:
        p0, p1 = check_vector("p0", self.p0, 3), check_vector("p1", self.p1, 3)
        if np.linalg.norm(p1 - p0) < 1e-9:
            raise ValueError(f"p1 must differ from p0, both are {p0.tolist()}")
        check_positive("radius", self.radius)


@dataclass(frozen=True)
class Sphere:
    """Sphere of ``radius`` [m] about ``center`` (3,) [m; world]."""

    center: tuple[float, float, float]
    radius: float

    def __post_init__(self) -> None:
        check_vector("center", self.center, 3)
        check_positive("radius", self.radius)


@dataclass(frozen=True)
class Box:
    """Oriented box: ``center`` (3,) [m; world], full ``size`` (3,) [m] along its own axes, orientation
    ``q_world_xyzw`` (4,) scipy (x, y, z, w) of the box axes in the world (identity = axis aligned)."""

    center: tuple[float, float, float]
    size: tuple[float, float, float]
    q_world_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        check_vector("center", self.center, 3)
        size = check_vector("size", self.size, 3)
        if np.any(size <= 0):
            raise ValueError(f"size must be > 0 along every axis, got {size.tolist()}")
        q = check_vector("q_world_xyzw", self.q_world_xyzw, 4)
        if abs(np.linalg.norm(q) - 1.0) > 1e-6:
            raise ValueError(f"q_world_xyzw must be a unit quaternion (x, y, z, w), got {q.tolist()}")


@dataclass(frozen=True)
class Plane:
    """Infinite plane through ``point`` (3,) [m; world] with ``normal`` (3,) (default: ground z = 0)."""

    point: tuple[float, float, float] = (0.0, 0.0, 0.0)
    normal: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        check_vector("point", self.point, 3)
        if np.linalg.norm(check_vector("normal", self.normal, 3)) < 1e-9:
            raise ValueError(f"normal must be non-zero, got {self.normal!r}")


Primitive = Union[Cylinder, Sphere, Box, Plane]


@dataclass(frozen=True)
class DepthRender:
    """Rendered frame: ``depth_m`` (H, W) float64 [m; z-depth, 0 = invalid], ``instance_id`` (H, W) int32
    (0 = no hit, else primitive index + 1; set wherever geometry was hit, even if the depth pixel is
    invalid), ``depth_true_m`` (H, W) noise-free z-depth [m] (0 where nothing was hit)."""

    depth_m: NDArray[np.float64]
    instance_id: NDArray[np.int32]
    depth_true_m: NDArray[np.float64]


def d455_depth_sigma(z_m: ArrayLike, fx_px: float, *, subpixel_px: float = D455_SUBPIXEL_PX,
                     baseline_m: float = D455_BASELINE_M) -> NDArray[np.float64]:
    """Depth noise standard deviation [m] at z-depth ``z_m`` [m]: ``z² · subpixel / (fx · B)``."""
    z = np.asarray(z_m, dtype=np.float64)
    return z * z * (subpixel_px / (fx_px * baseline_m))


# --- per-primitive intersection: origin (3,) and directions (N, 3) [world] → t (N,) (inf = miss) ----------

def _hit_sphere(o: NDArray, d: NDArray, sph: Sphere) -> NDArray:
    w = o - np.asarray(sph.center, dtype=np.float64)
    a = np.einsum("ij,ij->i", d, d)
    hb = d @ w
    c = float(w @ w) - sph.radius**2
    disc = hb * hb - a * c
    t = np.full(d.shape[0], np.inf)
    ok = disc >= 0.0
    sq = np.sqrt(disc[ok])
    t1 = (-hb[ok] - sq) / a[ok]
    t2 = (-hb[ok] + sq) / a[ok]
    t[ok] = np.where(t1 > _EPS_T, t1, np.where(t2 > _EPS_T, t2, np.inf))
    return t


def _hit_cylinder(o: NDArray, d: NDArray, cyl: Cylinder) -> NDArray:
    p0 = np.asarray(cyl.p0, dtype=np.float64)
    axis = np.asarray(cyl.p1, dtype=np.float64) - p0
    length = float(np.linalg.norm(axis))
    axis /= length
    w = o - p0
    wa = float(w @ axis)
    w_perp = w - wa * axis
    da = d @ axis
    d_perp = d - da[:, None] * axis
    a = np.einsum("ij,ij->i", d_perp, d_perp)
    hb = d_perp @ w_perp
    c = float(w_perp @ w_perp) - cyl.radius**2
    disc = hb * hb - a * c
    t = np.full(d.shape[0], np.inf)
    ok = (disc >= 0.0) & (a > 1e-18)
    idx = np.nonzero(ok)[0]
    sq = np.sqrt(disc[idx])
    for sign in (-1.0, 1.0):
        ti = (-hb[idx] + sign * sq) / a[idx]
        s = wa + ti * da[idx]
        good = (ti > _EPS_T) & (s >= 0.0) & (s <= length)
        t[idx] = np.where(good, np.minimum(t[idx], ti), t[idx])
    if cyl.capped:
        nz = np.abs(da) > 1e-12
        idx = np.nonzero(nz)[0]
        for s_cap in (0.0, length):
            ti = (s_cap - wa) / da[idx]
            q = w_perp + ti[:, None] * d_perp[idx]
            good = (ti > _EPS_T) & (np.einsum("ij,ij->i", q, q) <= cyl.radius**2)
            t[idx] = np.where(good, np.minimum(t[idx], ti), t[idx])
    return t


def _hit_box(o: NDArray, d: NDArray, box: Box) -> NDArray:
    R = Rotation.from_quat(box.q_world_xyzw).as_matrix()
    o_b = R.T @ (o - np.asarray(box.center, dtype=np.float64))
    d_b = d @ R
    half = 0.5 * np.asarray(box.size, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d_b
        t1 = (-half - o_b) * inv
        t2 = (half - o_b) * inv
    # Rays parallel to a slab: inside the slab → unbounded, outside → miss.
    par = d_b == 0.0
    inside = np.abs(o_b) <= half
    t1 = np.where(par, np.where(inside, -np.inf, np.inf), t1)
    t2 = np.where(par, np.where(inside, np.inf, -np.inf), t2)
    t_near = np.minimum(t1, t2).max(axis=1)
    t_far = np.maximum(t1, t2).min(axis=1)
    t = np.where(t_near > _EPS_T, t_near, t_far)
    return np.where((t_far >= t_near) & (t > _EPS_T), t, np.inf)


def _hit_plane(o: NDArray, d: NDArray, pl: Plane) -> NDArray:
    n = np.asarray(pl.normal, dtype=np.float64)
    dn = d @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        t = float((np.asarray(pl.point, dtype=np.float64) - o) @ n) / dn
    return np.where(np.isfinite(t) & (t > _EPS_T), t, np.inf)


def _bounding_sphere(prim: Primitive) -> tuple[NDArray, float] | None:
    if isinstance(prim, Sphere):
        return np.asarray(prim.center, dtype=np.float64), float(prim.radius)
    if isinstance(prim, Cylinder):
        p0, p1 = np.asarray(prim.p0, dtype=np.float64), np.asarray(prim.p1, dtype=np.float64)
        return 0.5 * (p0 + p1), 0.5 * float(np.linalg.norm(p1 - p0)) + float(prim.radius)
    if isinstance(prim, Box):
        return np.asarray(prim.center, dtype=np.float64), 0.5 * float(np.linalg.norm(prim.size))
    return None


def _screen_window(center_camera: NDArray, radius: float, K: CameraIntrinsics) -> tuple[int, int, int, int] | None:
    """Conservative pixel window (u0, v0, u1, v1) of a sphere [camera frame]; None = whole image.

    The sphere lies inside its axis-aligned bounding cube; x/z and y/z over that cube are extreme at
    its corners, so projecting the 4 (x, z) and (y, z) corner combinations bounds the image footprint.
    """
    x, y, z = (float(c) for c in center_camera)
    if z - radius <= 1e-3:
        return None
    zs = (z - radius, z + radius)
    us = [K.fx * xi / zi + K.cx for xi in (x - radius, x + radius) for zi in zs]
    vs = [K.fy * yi / zi + K.cy for yi in (y - radius, y + radius) for zi in zs]
    u0 = max(int(math.floor(min(us))) - 1, 0)
    v0 = max(int(math.floor(min(vs))) - 1, 0)
    u1 = min(int(math.ceil(max(us))) + 2, K.width)
    v1 = min(int(math.ceil(max(vs))) + 2, K.height)
    return (u0, v0, u1, v1)


def render_depth(
    intrinsics: CameraIntrinsics,
    T_world_camera: ArrayLike,
    primitives: Sequence[Primitive],
    *,
    noise: bool = True,
    rng: np.random.Generator | int | None = 0,
    min_range_m: float = 0.4,
    max_range_m: float = 6.0,
    subpixel_px: float = D455_SUBPIXEL_PX,
    baseline_m: float = D455_BASELINE_M,
    edge_dropout_prob: float = 0.0,
    edge_jump_m: float = 0.05,
) -> DepthRender:
    """Ray-cast a z-depth image [m] and instance-id image of ``primitives`` [world] seen by the camera.

    ``T_world_camera`` (4, 4): camera optical frame → world. ``rng``: numpy Generator or seed for the
    noise. ``edge_dropout_prob``: probability of invalidating a pixel on a depth edge (a 4-neighbour
    whose true depth differs by more than ``edge_jump_m`` [m], or a hit next to a miss), mimicking
    stereo holes at object borders.
    """
    T = check_transform("T_world_camera", T_world_camera)
    lo = check_positive("min_range_m", min_range_m, allow_zero=True)
    hi = check_positive("max_range_m", max_range_m)
    if hi <= lo:
        raise ValueError(f"max_range_m must exceed min_range_m={lo}, got {max_range_m!r}")
    p_drop = check_in_range("edge_dropout_prob", edge_dropout_prob, 0.0, 1.0)
    for i, prim in enumerate(primitives):
        if not isinstance(prim, (Cylinder, Sphere, Box, Plane)):
            raise ValueError(f"primitives[{i}] must be a Cylinder, Sphere, Box or Plane, got {prim!r}")
    K = intrinsics
    H, W = K.height, K.width
    R, o = T[:3, :3], T[:3, 3].copy()
    T_camera_world_R = R.T
    cols = (np.arange(W) - K.cx) / K.fx
    rows = (np.arange(H) - K.cy) / K.fy

    depth_true = np.full((H, W), np.inf)
    ids = np.zeros((H, W), dtype=np.int32)
    for i, prim in enumerate(primitives):
        window = None
        bs = _bounding_sphere(prim)
        if bs is not None:
            window = _screen_window(T_camera_world_R @ (bs[0] - o), bs[1], K)
        u0, v0, u1, v1 = window if window is not None else (0, 0, W, H)
        if u1 <= u0 or v1 <= v0:
            continue
        hw, hh = u1 - u0, v1 - v0
        d_cam = np.empty((hh * hw, 3))
        d_cam[:, 0] = np.tile(cols[u0:u1], hh)
        d_cam[:, 1] = np.repeat(rows[v0:v1], hw)
        d_cam[:, 2] = 1.0
        d_world = d_cam @ R.T
        if isinstance(prim, Sphere):
            t = _hit_sphere(o, d_world, prim)
        elif isinstance(prim, Cylinder):
            t = _hit_cylinder(o, d_world, prim)
        elif isinstance(prim, Box):
            t = _hit_box(o, d_world, prim)
        else:
            t = _hit_plane(o, d_world, prim)
        t = t.reshape(hh, hw)
        sub = depth_true[v0:v1, u0:u1]
        closer = t < sub
        sub[closer] = t[closer]
        ids[v0:v1, u0:u1][closer] = i + 1

    hit = np.isfinite(depth_true)
    depth_true[~hit] = 0.0
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    depth = depth_true.copy()
    if noise:
        sigma = d455_depth_sigma(depth_true, K.fx, subpixel_px=subpixel_px, baseline_m=baseline_m)
        depth += gen.standard_normal((H, W)) * sigma
    valid = hit & (depth >= lo) & (depth <= hi)
    if p_drop > 0.0:
        edge = np.zeros((H, W), dtype=bool)
        big = np.where(hit, depth_true, 1e6)
        jump_x = np.abs(np.diff(big, axis=1)) > edge_jump_m
        jump_y = np.abs(np.diff(big, axis=0)) > edge_jump_m
        edge[:, 1:] |= jump_x
        edge[:, :-1] |= jump_x
        edge[1:, :] |= jump_y
        edge[:-1, :] |= jump_y
        valid &= ~(edge & (gen.random((H, W)) < p_drop))
    depth[~valid] = 0.0
    return DepthRender(depth_m=depth, instance_id=ids, depth_true_m=depth_true)


def instance_bbox(instance_id: ArrayLike, target_id: int) -> tuple[int, int, int, int] | None:
    """Tight box (x1, y1, x2, y2) [px; pixel-edge coordinates, x2/y2 exclusive] of ``target_id`` pixels
    in an instance-id image (H, W), or None if the id does not occur."""
    ids = np.asarray(instance_id)
    if ids.ndim != 2:
        raise ValueError(f"instance_id must be a 2-D (H, W) image, got shape {ids.shape}")
    mask = ids == target_id
    cols = np.nonzero(mask.any(axis=0))[0]
    if cols.size == 0:
        return None
    rows = np.nonzero(mask.any(axis=1))[0]
    return int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1
