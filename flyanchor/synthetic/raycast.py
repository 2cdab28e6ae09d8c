"""Analytic ray-cast depth renderer (pure numpy) with a RealSense-D455-like noise model.

Rays go through pixel centres (OpenCV convention, see :mod:`flyanchor.sensors`).
Ray directions are scaled to unit z in the camera optical frame, so the ray parameter of a hit *is*
its z-depth (the quantity a D455 reports), not the Euclidean ray length.

Noise (stereo depth RMS): ``σ_z = z² · σ_subpixel / (fx · B)`` with subpixel disparity error
``σ_subpixel = 0.08 px`` and baseline ``B = 0.095 m``. Pixels whose (noisy) depth lies outside
``[min_range_m, max_range_m]`` (default 0.4–6 m) or that hit nothing are invalid and set to 0.

Primitive instance ids are ``index in the list + 1``; 0 means "no hit". Each primitive is only cast
against the pixels of a tight screen window (the projection of its box corners / cylinder cap squares,
clipped at the camera plane; a plane's visible half-image), with the ray math done in the camera frame
where every per-pixel dot product is an outer sum of a row and a column vector. That keeps a 848×480
frame of the demo world (~20 primitives) at ~10–20 ms. :class:`Raycaster` keeps the per-camera
:class:`RayGrid` for repeated frames; ``_render_depth_reference`` is the straightforward (slow)
implementation the fast path is tested against.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence, Union

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from flyanchor.sensors import CameraIntrinsics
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


# --- fast renderer -----------------------------------------------------------------------------------------
#
# Everything below works in the camera optical frame, where every pixel ray is d = (x[u], y[v], 1) with the
# camera at the origin. Any scalar that is linear in d (a dot product with a fixed vector) is then an
# outer sum of a per-row and a per-column vector, so a primitive's window costs one broadcast add per such
# quantity instead of a (N, 3) matrix product. Each primitive is cast only against the pixels of a tight
# screen window: the projection of a convex hull of the primitive (box corners; the two squares around a
# cylinder's end caps; a sphere's bounding cube), clipped to z ≥ _Z_CLIP so parts behind the camera are
# handled exactly; a plane is cast against the bounding box of its visible half-plane.

_Z_CLIP = 0.5 * _EPS_T  # hits need t = z-depth > _EPS_T, so nothing hit lies behind this plane
_EPS_A = 1e-18  # |d_perp|² below this: ray parallel to a cylinder axis, no side hit (as the reference)
_EPS_DA = 1e-12  # |d · axis| below this: ray parallel to the cylinder caps (as the reference)
_CUBE_CORNERS = np.array([[sx, sy, sz] for sx in (-1.0, 1.0) for sy in (-1.0, 1.0) for sz in (-1.0, 1.0)])
_CUBE_CORNERS.flags.writeable = False


@dataclass(frozen=True, eq=False)
class RayGrid:
    """Pixel-centre rays of one camera: pixel (v, u) casts ``(x[u], y[v], 1)`` in the optical frame, with
    ``x`` (W,) = (u - cx) / fx and ``y`` (H,) = (v - cy) / fy. Build once per intrinsics (``from_intrinsics``)
    and pass to :func:`render_depth` / keep it in a :class:`Raycaster` to skip rebuilding it every frame."""

    intrinsics: CameraIntrinsics
    x: NDArray[np.float64]
    y: NDArray[np.float64]
    x2: NDArray[np.float64]  # x² (W,)
    y2p1: NDArray[np.float64]  # y² + 1 (H,)

    @classmethod
    def from_intrinsics(cls, intrinsics: CameraIntrinsics) -> "RayGrid":
        K = intrinsics
        x = (np.arange(K.width) - K.cx) / K.fx
        y = (np.arange(K.height) - K.cy) / K.fy
        arrays = (x, y, x * x, y * y + 1.0)
        for a in arrays:
            a.flags.writeable = False
        return cls(K, *arrays)


def _lin(ys: NDArray, xs: NDArray, c: NDArray) -> NDArray:
    """``c · (x, y, 1)`` over a window: (hh, hw) from row values ``ys`` (hh,) and column values ``xs`` (hw,)."""
    return (c[1] * ys + c[2])[:, None] + (c[0] * xs)[None, :]


def _convex_hull_2d(pts: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Counter-clockwise convex hull (Andrew's monotone chain)."""
    pts = sorted(set(pts))
    if len(pts) <= 2:
        return pts

    def cross(o: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[tuple[float, float]] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list[tuple[float, float]] = []
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return lower[:-1] + upper[:-1]


def _clip_polygon(poly: list[tuple[float, float]], axis: int, bound: float, keep_below: bool) -> list[tuple[float, float]]:
    """Sutherland–Hodgman: keep the part of a convex polygon with ``p[axis] <= bound`` (or ``>=``)."""
    out: list[tuple[float, float]] = []
    n = len(poly)
    for i in range(n):
        p, q = poly[i], poly[(i + 1) % n]
        p_in = p[axis] <= bound if keep_below else p[axis] >= bound
        q_in = q[axis] <= bound if keep_below else q[axis] >= bound
        if p_in:
            out.append(p)
        if p_in != q_in:
            s = (bound - p[axis]) / (q[axis] - p[axis])
            out.append((p[0] + s * (q[0] - p[0]), p[1] + s * (q[1] - p[1])))
    return out


def _hull_window(P: NDArray, K: CameraIntrinsics) -> tuple[int, int, int, int] | None:
    """Pixel window (u0, v0, u1, v1) covering every pixel whose ray meets the convex hull of the points
    ``P`` (N, 3) [camera frame] at z ≥ _Z_CLIP; None if there is none."""
    z = P[:, 2]
    front = z >= _Z_CLIP
    if not front.any():
        return None
    W, H = K.width, K.height
    if front.all():
        u = K.fx * P[:, 0] / z + K.cx
        v = K.fy * P[:, 1] / z + K.cy
        u_lo, u_hi, v_lo, v_hi = float(u.min()), float(u.max()), float(v.min()), float(v.max())
        if u_hi < -1.0 or u_lo > W or v_hi < -1.0 or v_lo > H:
            return None
    else:
        # Clip the hull to z ≥ _Z_CLIP: its vertices are the points in front plus the crossings of the
        # segments between front and behind points (a superset of the hull's edges) with the plane.
        F, B = P[front], P[~front]
        s = (_Z_CLIP - B[:, 2])[None, :] / (F[:, 2][:, None] - B[:, 2][None, :])
        X = (B[None, :, :] + s[..., None] * (F[:, None, :] - B[None, :, :])).reshape(-1, 3)
        X[:, 2] = _Z_CLIP
        Q = np.concatenate([F, X])
        u = K.fx * Q[:, 0] / Q[:, 2] + K.cx
        v = K.fy * Q[:, 1] / Q[:, 2] + K.cy
        # The footprint is the convex hull of those projections (huge but finite near the clip plane);
        # intersect it with the (slightly enlarged) image before taking its bounding box.
        poly = _convex_hull_2d(list(zip(u.tolist(), v.tolist())))
        if len(poly) >= 3:
            for axis, bound, below in ((0, -1.0, False), (0, float(W), True), (1, -1.0, False), (1, float(H), True)):
                poly = _clip_polygon(poly, axis, bound, below)
                if not poly:
                    return None
            us, vs = [p[0] for p in poly], [p[1] for p in poly]
        else:  # degenerate footprint: fall back to the points' bounding box
            us, vs = u.tolist(), v.tolist()
        u_lo, u_hi, v_lo, v_hi = max(min(us), -2.0), min(max(us), W + 1.0), max(min(vs), -2.0), min(max(vs), H + 1.0)
    u0 = max(int(math.floor(u_lo)) - 1, 0)
    v0 = max(int(math.floor(v_lo)) - 1, 0)
    u1 = min(int(math.ceil(u_hi)) + 2, W)
    v1 = min(int(math.ceil(v_hi)) + 2, H)
    if u1 <= u0 or v1 <= v0:
        return None
    return (u0, v0, u1, v1)


def _perpendicular_basis(axis: NDArray, hint: NDArray | None = None) -> tuple[NDArray, NDArray]:
    """Unit vectors e1, e2 with (e1, e2, axis) right-handed orthonormal; e1 ∥ the part of ``hint`` ⊥ axis if any."""
    if hint is not None:
        n = float(np.sqrt(hint @ hint))
        if n > 1e-12:
            e1 = hint / n
            return e1, np.cross(axis, e1)
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = helper - (helper @ axis) * axis
    e1 /= np.sqrt(e1 @ e1)
    return e1, np.cross(axis, e1)


class _Frame:
    """Depth / id buffers being rendered, plus the camera pose; primitives are cast into it one by one."""

    def __init__(self, grid: RayGrid, T: NDArray) -> None:
        K = grid.intrinsics
        self.K, self.grid = K, grid
        self.R, self.o = T[:3, :3], T[:3, 3]
        self.depth = np.full((K.height, K.width), np.inf)
        self.ids = np.zeros((K.height, K.width), dtype=np.int32)

    def to_camera(self, p_world: ArrayLike) -> NDArray:
        return (np.asarray(p_world, dtype=np.float64) - self.o) @ self.R

    def dir_to_camera(self, v_world: ArrayLike) -> NDArray:
        return np.asarray(v_world, dtype=np.float64) @ self.R

    def commit(self, window: tuple[int, int, int, int], t: NDArray, instance: int) -> None:
        """Depth-test ``t`` (hh, hw) [inf = miss] against the buffers inside ``window``."""
        u0, v0, u1, v1 = window
        sub = self.depth[v0:v1, u0:u1]
        closer = t < sub
        np.copyto(sub, t, where=closer)
        np.copyto(self.ids[v0:v1, u0:u1], instance, where=closer)

    # -- primitives ---------------------------------------------------------------------------------------

    def plane(self, pl: Plane, instance: int) -> None:
        n = self.dir_to_camera(pl.normal)
        num = float(self.to_camera(pl.point) @ n)  # (point - o) · n
        if num == 0.0:
            return  # camera on the plane: every hit would be at t = 0
        g = self.grid
        # Hits need sign(d · n) == sign(num): a half-plane of the image. Window = rows / columns where
        # some pixel of the full row / column qualifies (the extremes of a linear function are at the ends).
        sn = n if num > 0.0 else -n
        col_x = sn[0] * g.x
        row_y = sn[1] * g.y + sn[2]
        rows = np.nonzero(row_y + max(col_x[0], col_x[-1]) > 0.0)[0]
        cols = np.nonzero(col_x + max(row_y[0], row_y[-1]) > 0.0)[0]
        if rows.size == 0 or cols.size == 0:
            return
        K = self.K
        window = (max(int(cols[0]) - 2, 0), max(int(rows[0]) - 2, 0), min(int(cols[-1]) + 3, K.width), min(int(rows[-1]) + 3, K.height))
        u0, v0, u1, v1 = window
        dn = _lin(g.y[v0:v1], g.x[u0:u1], n)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = num / dn
        t[~((t > _EPS_T) & (t < np.inf))] = np.inf
        self.commit(window, t, instance)

    def box(self, box: Box, instance: int) -> None:
        Rb = Rotation.from_quat(box.q_world_xyzw).as_matrix()
        half = 0.5 * np.asarray(box.size, dtype=np.float64)
        c = self.to_camera(box.center)
        M = self.R.T @ Rb  # box axes in the camera frame (columns)
        window = _hull_window(c + (_CUBE_CORNERS * half) @ M.T, self.K)
        if window is None:
            return
        u0, v0, u1, v1 = window
        ys, xs = self.grid.y[v0:v1], self.grid.x[u0:u1]
        o_b = -(c @ M)  # camera origin in box coordinates
        # Slabs: entry t_near = max over axes of the nearer slab crossing, exit t_far = min of the farther.
        # fmin / fmax: a ray parallel to a slab gives ±inf (inside / outside it), or nan right on its face.
        t_near = t_far = None
        with np.errstate(divide="ignore", invalid="ignore"):
            for k in range(3):
                t2 = _lin(ys, xs, M[:, k])
                np.reciprocal(t2, out=t2)
                t1 = t2 * (-half[k] - o_b[k])
                t2 *= half[k] - o_b[k]
                lo = np.fmin(t1, t2)
                hi = np.fmax(t1, t2, out=t1)
                if t_near is None:
                    t_near, t_far = lo, hi
                else:
                    np.fmax(t_near, lo, out=t_near)
                    np.fmin(t_far, hi, out=t_far)
        miss = t_far < t_near
        t = np.where(t_near > _EPS_T, t_near, t_far)
        miss |= ~(t > _EPS_T)
        t[miss] = np.inf
        self.commit(window, t, instance)

    def sphere(self, sph: Sphere, instance: int) -> None:
        c = self.to_camera(sph.center)
        r = float(sph.radius)
        window = _hull_window(c + r * _CUBE_CORNERS, self.K)
        if window is None:
            return
        u0, v0, u1, v1 = window
        g = self.grid
        hb = _lin(g.y[v0:v1], g.x[u0:u1], -c)  # d · (o - center)
        a = g.y2p1[v0:v1, None] + g.x2[None, u0:u1]
        cc = float(c @ c) - r * r
        disc = hb * hb - a * cc
        t = np.full(disc.shape, np.inf)
        ok = disc >= 0.0
        hb, a, sq = hb[ok], a[ok], np.sqrt(disc[ok])
        t1 = (-hb - sq) / a
        t2 = (-hb + sq) / a
        t[ok] = np.where(t1 > _EPS_T, t1, np.where(t2 > _EPS_T, t2, np.inf))
        self.commit(window, t, instance)

    def cylinder(self, cyl: Cylinder, instance: int) -> None:
        p0 = self.to_camera(cyl.p0)
        axis = self.dir_to_camera(np.asarray(cyl.p1, dtype=np.float64) - np.asarray(cyl.p0, dtype=np.float64))
        length = float(np.sqrt(axis @ axis))
        axis /= length
        r = float(cyl.radius)
        w = -p0  # camera origin relative to p0
        wa = float(w @ axis)
        w_perp = w - wa * axis
        e1, e2 = _perpendicular_basis(axis, w_perp)
        rho = float(w_perp @ e1)  # |w_perp| (0 if the camera is on the axis)
        p1 = p0 + length * axis
        corners = np.array([sx * r * e1 + sy * r * e2 for sx in (-1.0, 1.0) for sy in (-1.0, 1.0)])
        window = _hull_window(np.concatenate([p0 + corners, p1 + corners]), self.K)
        if window is None:
            return
        u0, v0, u1, v1 = window
        ys, xs = self.grid.y[v0:v1], self.grid.x[u0:u1]
        # d_perp = q1 e1 + q2 e2: |d_perp|² = q1² + q2², d_perp · w_perp = rho q1, no cancellation.
        q1 = _lin(ys, xs, e1)
        q2 = _lin(ys, xs, e2)
        c = rho * rho - r * r
        # Rays that meet the infinite cylinder (discriminant ≥ 0); a cap hit lies inside it too.
        disc = (r * r) * (q1 * q1) - c * (q2 * q2)
        idx = np.flatnonzero(disc >= 0.0)
        t_win = np.full(disc.size, np.inf)
        if idx.size:
            q1, q2, disc = q1.ravel()[idx], q2.ravel()[idx], disc.ravel()[idx]
            da = (axis[1] * ys + axis[2])[idx // xs.size] + (axis[0] * xs)[idx % xs.size]
            a = q1 * q1 + q2 * q2
            hb = rho * q1
            sq = np.sqrt(disc)
            t = np.full(idx.size, np.inf)
            side = a > _EPS_A
            with np.errstate(divide="ignore", invalid="ignore"):
                for sign in (-1.0, 1.0):  # near root first: the first valid one wins
                    ti = (-hb + sign * sq) / a
                    s = wa + ti * da
                    good = side & (ti > _EPS_T) & (s >= 0.0) & (s <= length) & (t == np.inf)
                    t[good] = ti[good]
                if cyl.capped:
                    cap = np.abs(da) > _EPS_DA
                    for s_cap in (0.0, length):
                        ti = (s_cap - wa) / da
                        m1, m2 = rho + ti * q1, ti * q2
                        good = cap & (ti > _EPS_T) & (m1 * m1 + m2 * m2 <= r * r) & (ti < t)
                        t[good] = ti[good]
            t_win[idx] = t
        self.commit(window, t_win.reshape(v1 - v0, u1 - u0), instance)


class Raycaster:
    """Reusable renderer for one camera: holds the :class:`RayGrid` of ``intrinsics`` so repeated frames
    (a closed-loop demo) skip rebuilding it. ``render`` takes the same arguments as :func:`render_depth`."""

    def __init__(self, intrinsics: CameraIntrinsics) -> None:
        self.intrinsics = intrinsics
        self.grid = RayGrid.from_intrinsics(intrinsics)

    def render(
        self,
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
        """:func:`render_depth` with this camera's intrinsics and cached ray grid."""
        return render_depth(
            self.intrinsics, T_world_camera, primitives, noise=noise, rng=rng, min_range_m=min_range_m,
            max_range_m=max_range_m, subpixel_px=subpixel_px, baseline_m=baseline_m,
            edge_dropout_prob=edge_dropout_prob, edge_jump_m=edge_jump_m, ray_grid=self.grid,
        )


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
    ray_grid: RayGrid | None = None,
) -> DepthRender:
    """Ray-cast a z-depth image [m] and instance-id image of ``primitives`` [world] seen by the camera.

    ``T_world_camera`` (4, 4): camera optical frame → world. ``rng``: numpy Generator or seed for the
    noise. ``edge_dropout_prob``: probability of invalidating a pixel on a depth edge (a 4-neighbour
    whose true depth differs by more than ``edge_jump_m`` [m], or a hit next to a miss), mimicking
    stereo holes at object borders. ``ray_grid``: precomputed rays of ``intrinsics`` (see
    :class:`Raycaster`), built on the fly if None.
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
    if ray_grid is None:
        ray_grid = RayGrid.from_intrinsics(K)
    elif ray_grid.intrinsics != K:
        raise ValueError(f"ray_grid was built for {ray_grid.intrinsics!r}, not for intrinsics={K!r}")
    H, W = K.height, K.width

    frame = _Frame(ray_grid, T)
    for i, prim in enumerate(primitives):
        if isinstance(prim, Cylinder):
            frame.cylinder(prim, i + 1)
        elif isinstance(prim, Box):
            frame.box(prim, i + 1)
        elif isinstance(prim, Sphere):
            frame.sphere(prim, i + 1)
        else:
            frame.plane(prim, i + 1)
    depth_true, ids = frame.depth, frame.ids

    hit = ids != 0  # every committed t is finite
    depth_true[~hit] = 0.0
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    if noise:
        # Same values and RNG stream as depth_true + N(0, 1) · d455_depth_sigma(depth_true).
        depth = gen.standard_normal((H, W))
        depth *= d455_depth_sigma(depth_true, K.fx, subpixel_px=subpixel_px, baseline_m=baseline_m)
        depth += depth_true
    else:
        depth = depth_true.copy()
    valid = (depth >= lo) & (depth <= hi)
    valid &= hit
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


def _render_depth_reference(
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
    """Straightforward reference renderer (bounding-sphere windows, world-frame ray math): the
    behaviour :func:`render_depth` must reproduce. Kept for the equivalence tests only; slow."""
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
