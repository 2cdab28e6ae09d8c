"""Target frame of a bar / branch from its point cluster (paper: "Environmental Recognition").

Frame definition (paper, Japanese text): y along the main principal component of the cluster, z in the
vertical plane containing y (pointing up), x = y × z pointing toward the camera.

* ``z = normalize(up − (up·y) y)``; ``x = y × z``; y's sign is chosen so that
  ``x · (p_camera − centroid) > 0`` (flipping y flips x and leaves z unchanged, so this is unique).
* **Origin on the bar axis, not on its surface.** A depth camera sees only the near side of a
  cylinder, so the surface centroid lies ≈ π/4·r in front of the axis (for pixel-uniform sampling of
  the visible half). We estimate the radius and move the origin to the axis, keeping the centroid's
  position *along* the axis:

  1. *Silhouette model* (always computed): in the cross-section plane ⊥ y, let ``v`` be the viewing
     direction (camera → centroid, projected) and ``l = y × v`` the lateral direction. The lateral
     coordinates of a visible cylinder are ≈ uniform on [−r, r], so ``r = ½·sqrt(12·var(s) + f²)``
     where ``f`` is the pixel footprint [m] (quantisation correction; 0 if unknown). The lateral
     centre is the mid-range of ``s``; the depth of the axis along ``v`` is the least-squares value
     of ``d_i + sqrt(r² − s_i²)`` (each point lies ``sqrt(r² − s²)`` in front of the axis).
     Depth noise hardly moves points laterally, so this stays robust at long range.
  2. *Algebraic (Kåsa) circle fit* of the cross-section by ``numpy.linalg.lstsq``. It is used instead
     of the silhouette model only when it is well-conditioned and consistent with it: fitted radius
     within ±35 % of the silhouette radius, RMS residual < 0.3·r, centre behind the surface.

* Rejections (never a garbage frame): too few points, no dominant axis (λ₁/λ₂ below
  ``min_eigen_ratio``), principal axis tilted more than ``max_axis_tilt_deg`` from horizontal
  (then "z in the vertical plane" is ill-defined).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from flyanchor.frames import Z_UP_WORLD
from flyanchor.recognition.kernels import centroid_offsets, cross_section, cylinder_profile
from flyanchor.recognition.kernels import line_rms as line_rms_kernel
from flyanchor.validate import (check_in_range, check_int_at_least, check_points, check_positive, check_quaternion,
                                check_vector)


@dataclass(frozen=True)
class Rejected:
    """No observation could be made; ``reason`` says why (human readable)."""

    reason: str
    label: str = ""
    n_points: int = 0


@dataclass(frozen=True)
class TargetObservation:
    """One wire-attachment target (bar / branch) observed in the world frame: what recognition makes of
    a box (:func:`estimate_target_frame`), and what the targets manager
    (:class:`flyanchor.targets.manager.TargetsManager`) filters.

    * ``p_world`` (3,) [m; world]: frame origin, on the estimated bar axis.
    * ``q_world_xyzw`` (4,): orientation of the target frame in the world, scipy (x, y, z, w), unit.
    * ``T_world_target`` (4, 4): the same pose as a transform (None: made from the two).
    * ``diameter_m`` [m]: estimated bar diameter; ``visible_length_m`` [m]: 2nd–98th percentile
      extent of the cluster along y (each None when not observed).
    * ``n_points``: points in the selected cluster; ``label``: detector class (None: unknown).
    * ``surface_centroid_world`` (3,) [m; world]: raw centroid of the visible surface (the paper's origin).
    * ``radius_method``: "circle" (Kåsa fit accepted) or "silhouette".
    * ``cylinder_rms_m`` [m]: RMS depth residual of the points about the fitted cylinder (silhouette
      model: each point ``sqrt(r² − s²)`` in front of the axis); ``line_rms_m`` [m]: the same about the
      best straight depth profile ``d = a + b·s`` across the bar (what a strip of a plane gives). A
      real cylinder has ``cylinder_rms_m`` ≲ ``line_rms_m``; a planar strip (a wall or the ground
      seen across a box) has ``cylinder_rms_m`` ≫ ``line_rms_m`` once its bulge exceeds the depth noise.

    The arrays are read-only copies; a bad field raises ValueError naming it and its value.
    """

    p_world: NDArray[np.float64]
    q_world_xyzw: NDArray[np.float64]
    T_world_target: NDArray[np.float64] | None = None
    diameter_m: float | None = None
    visible_length_m: float | None = None
    n_points: int = 0
    label: str | None = None
    surface_centroid_world: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    radius_method: str = "silhouette"
    cylinder_rms_m: float = 0.0
    line_rms_m: float = 0.0

    def __post_init__(self) -> None:
        p = check_vector("p_world", self.p_world, 3).copy()
        q = check_quaternion("q_world_xyzw", self.q_world_xyzw).copy()
        if self.T_world_target is None:
            T = np.eye(4)
            T[:3, :3] = Rotation.from_quat(q).as_matrix()
            T[:3, 3] = p
        else:
            T = np.array(self.T_world_target, dtype=np.float64)
            if T.shape != (4, 4) or not np.all(np.isfinite(T)):
                raise ValueError(f"T_world_target must be a finite (4, 4) transform, got {self.T_world_target!r}")
        for arr in (p, q, T):
            arr.flags.writeable = False
        object.__setattr__(self, "p_world", p)
        object.__setattr__(self, "q_world_xyzw", q)
        object.__setattr__(self, "T_world_target", T)
        if self.label is not None and not isinstance(self.label, str):
            raise ValueError(f"label must be a string or None, got {self.label!r}")
        if self.diameter_m is not None:
            object.__setattr__(self, "diameter_m", check_positive("diameter_m", self.diameter_m))
        if self.visible_length_m is not None:
            object.__setattr__(self, "visible_length_m",
                               check_positive("visible_length_m", self.visible_length_m, allow_zero=True))


def target_axes(
    axis_world: ArrayLike, centroid_world: ArrayLike, p_world_camera: ArrayLike, up_world: ArrayLike = Z_UP_WORLD
) -> NDArray[np.float64]:
    """Rotation matrix (3, 3) [x y z as columns; world] of the target frame for a main axis (3,) [world].

    Raises ``ValueError`` when ``axis_world`` is (numerically) vertical.
    """
    y = np.asarray(axis_world, dtype=np.float64)
    y = y / np.linalg.norm(y)
    up = np.asarray(up_world, dtype=np.float64)
    z = up - float(up @ y) * y
    nz = float(np.linalg.norm(z))
    if nz < 1e-6:
        raise ValueError(f"axis_world {y} is vertical; the target z axis is undefined")
    z /= nz
    x = np.array([y[1] * z[2] - y[2] * z[1], y[2] * z[0] - y[0] * z[2], y[0] * z[1] - y[1] * z[0]])
    if float(x @ (np.asarray(p_world_camera, dtype=np.float64) - np.asarray(centroid_world, dtype=np.float64))) < 0.0:
        y, x = -y, -x
    return np.column_stack([x, y, z])


def _kasa_circle(a: NDArray[np.float64], b: NDArray[np.float64]) -> tuple[float, float, float, float] | None:
    """Algebraic circle fit of 2-D points → (centre a, centre b, radius, rms radial residual) or None."""
    A = np.column_stack([a, b, np.ones_like(a)])
    rhs = -(a * a + b * b)
    sol, _, rank, sv = np.linalg.lstsq(A, rhs, rcond=None)
    if rank < 3 or sv[-1] < 1e-9 * sv[0]:
        return None
    ca, cb = -0.5 * sol[0], -0.5 * sol[1]
    r2 = ca * ca + cb * cb - sol[2]
    if not np.isfinite(r2) or r2 <= 0.0:
        return None
    r = math.sqrt(r2)
    rms = float(np.sqrt(np.mean((np.hypot(a - ca, b - cb) - r) ** 2)))
    return float(ca), float(cb), r, rms


def estimate_target_frame(
    points_world: ArrayLike,
    p_world_camera: ArrayLike,
    *,
    label: str = "",
    min_points: int = 30,
    max_axis_tilt_deg: float = 75.0,
    min_eigen_ratio: float = 3.0,
    pixel_footprint_m: float = 0.0,
    use_circle_fit: bool = False,
    up_world: ArrayLike = Z_UP_WORLD,
) -> TargetObservation | Rejected:
    """Target frame from one bar cluster (N, 3) [m; world] seen from ``p_world_camera`` (3,) [m; world].

    ``max_axis_tilt_deg`` [deg]: largest accepted angle between the principal axis and the horizontal
    plane (75° ⇔ reject axes within 15° of vertical). ``min_eigen_ratio``: required ratio of the two
    largest covariance eigenvalues. ``pixel_footprint_m`` [m]: lateral pixel size at the target, for
    the silhouette-width quantisation correction (0 = none). See the module docstring for the method.
    """
    pts = check_points("points_world", points_world)
    cam = check_vector("p_world_camera", p_world_camera, 3)
    n_min = check_int_at_least("min_points", min_points, 3)
    tilt_max = check_in_range("max_axis_tilt_deg", max_axis_tilt_deg, 0.0, 90.0)
    ratio_min = check_in_range("min_eigen_ratio", min_eigen_ratio, 1.0, np.inf)
    footprint = check_positive("pixel_footprint_m", pixel_footprint_m, allow_zero=True)
    up = check_vector("up_world", up_world, 3)
    up = up / np.linalg.norm(up)
    return _estimate_target_frame(pts, cam, label, n_min, tilt_max, ratio_min, footprint, use_circle_fit, up)


#: Default ``up_world``, validated and normalised once (what :func:`estimate_target_frame` computes).
UP_WORLD_UNIT: NDArray[np.float64] = check_vector("up_world", Z_UP_WORLD, 3) / np.linalg.norm(check_vector("up_world", Z_UP_WORLD, 3))


def _centroid_offsets_reference(pts: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(centroid (3,) [m], pts − centroid (N, 3) [m]) of points (N ≥ 1, 3) [m] (numpy reference of
    :func:`.kernels.centroid_offsets`)."""
    centroid = pts.mean(axis=0)
    return centroid, pts - centroid


def _cross_section_reference(local: NDArray[np.float64], v0: float, v1: float, k_lo: int, k_hi: int,
                             ) -> tuple[NDArray[np.float64], NDArray[np.float64], float, float, float]:
    """Cross-section (s, d) (N,) [m] of points ``local`` (N, 3) [m; target axes] for the viewing direction
    (v0, v1), min and max of s, visible length [m] (numpy reference of :func:`.kernels.cross_section`)."""
    a, along, b = local[:, 0], local[:, 1], local[:, 2]
    part = np.partition(along, (k_lo, k_hi))
    s = b * v0 - a * v1  # l2 = (-v1, v0)
    d = a * v0 + b * v1
    return s, d, float(s.min()), float(s.max()), float(part[k_hi] - part[k_lo])


def _cylinder_profile_reference(s: NDArray[np.float64], d: NDArray[np.float64], r_sil: float, s_mid: float,
                                ) -> tuple[float, float, float, NDArray[np.float64]]:
    """(depth of the cylinder axis [m], RMS residual about it [m], mean(d) [m], d − mean(d) (N,) [m]) of a
    cross-section (s, d) (N,) [m] (numpy reference of :func:`.kernels.cylinder_profile`)."""
    sc = s - s_mid
    bulge = np.sqrt(np.maximum(r_sil * r_sil - sc * sc, 0.0))
    depth_axis = float(np.mean(d + bulge))
    cylinder_rms = float(np.sqrt(np.mean((d + bulge - depth_axis) ** 2)))
    d_mean = float(d.mean())
    return depth_axis, cylinder_rms, d_mean, d - d_mean


def _line_rms_reference(d0: NDArray[np.float64], s: NDArray[np.float64], slope: float) -> float:
    """RMS [m] of ``d0 − slope · s`` (N,) [m] (numpy reference of :func:`.kernels.line_rms`)."""
    return float(np.sqrt(np.mean((d0 - slope * s) ** 2)))


def _estimate_target_frame(
    pts: NDArray[np.float64], cam: NDArray[np.float64], label: str, n_min: int, tilt_max: float,
    ratio_min: float, footprint: float, use_circle_fit: bool, up: NDArray[np.float64], compiled: bool = True,
) -> TargetObservation | Rejected:
    """Unchecked core of :func:`estimate_target_frame` (finite (N, 3) float64 points, unit ``up``).

    ``compiled``: the elementwise steps and reductions by the kernels of :mod:`.kernels` (numpy's
    summation order, identical results), else by their numpy references; the covariance, its
    eigenvectors, the projections and dot products are numpy's (BLAS / LAPACK) either way."""
    n = pts.shape[0]
    if n < n_min:
        return Rejected(f"too few points: {n} < min_points={n_min}", label, n)

    if compiled:
        centroid, rel = centroid_offsets(pts)
        # numba's arrays carry their own float64 dtype instance; numpy's keeps results as the reference's.
        centroid, rel = centroid.view(np.float64), rel.view(np.float64)
    else:
        centroid, rel = _centroid_offsets_reference(pts)
    cov = rel.T @ rel / n
    evals, evecs = np.linalg.eigh(cov)
    if evals[2] <= 0.0 or evals[2] < ratio_min * max(evals[1], 0.0):
        ratio = evals[2] / evals[1] if evals[1] > 0 else float("inf")
        return Rejected(
            f"degenerate spread: no dominant principal axis (eigenvalue ratio {ratio:.2f} < min_eigen_ratio={ratio_min})",
            label, n,
        )
    y = evecs[:, 2]
    tilt_deg = math.degrees(math.asin(min(1.0, abs(float(y @ up)))))
    if tilt_deg > tilt_max:
        return Rejected(
            f"principal axis near vertical: tilted {tilt_deg:.1f} deg from horizontal "
            f"({90.0 - tilt_deg:.1f} deg from vertical) > max_axis_tilt_deg={tilt_max}",
            label, n,
        )
    R = target_axes(y, centroid, cam, up)
    x, y, z = R[:, 0], R[:, 1], R[:, 2]

    # Project once onto the target axes: columns (x, y, z) coordinates relative to the centroid.
    local = rel @ R
    k_lo, k_hi = int(round(0.02 * (n - 1))), int(round(0.98 * (n - 1)))

    # Cross-section plane ⊥ y, spanned by (x, z); v = viewing direction, l = lateral direction.
    view = centroid - cam
    v2 = np.array([float(view @ x), float(view @ z)])
    v2 /= max(math.hypot(v2[0], v2[1]), 1e-12)
    v0, v1 = float(v2[0]), float(v2[1])
    s, d, s_min, s_max, visible_length = (cross_section if compiled else _cross_section_reference)(
        local, v0, v1, k_lo, k_hi)
    ss = float(s @ s)
    r_sil = 0.5 * math.sqrt(12.0 * ss / n + footprint * footprint)  # mean(s) = 0
    s_mid = 0.5 * (s_min + s_max)
    depth_axis, cylinder_rms, d_mean, d0 = (cylinder_profile if compiled else _cylinder_profile_reference)(
        s, d, r_sil, s_mid)
    # Straight depth profile d = a + b·s (least squares; mean(s) = 0): a planar strip across the bar.
    slope = float(s @ d0) / ss if ss > 0.0 else 0.0
    line_rms = (line_rms_kernel if compiled else _line_rms_reference)(d0, s, slope)
    centre2 = np.array([-s_mid * v2[1] + depth_axis * v2[0], s_mid * v2[0] + depth_axis * v2[1]])
    radius, method = r_sil, "silhouette"

    if use_circle_fit and r_sil > 0.0:
        fit = _kasa_circle(local[:, 0], local[:, 2])
        if fit is not None:
            ca, cb, r_fit, rms = fit
            behind = (ca * v2[0] + cb * v2[1]) > d_mean
            if abs(r_fit - r_sil) < 0.35 * r_sil and rms < 0.3 * r_fit and behind:
                centre2, radius, method = np.array([ca, cb]), r_fit, "circle"

    p_world = centroid + centre2[0] * x + centre2[1] * z
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p_world
    return TargetObservation(
        p_world=p_world,
        q_world_xyzw=Rotation.from_matrix(R, assume_valid=True).as_quat(),
        T_world_target=T,
        diameter_m=2.0 * radius,
        visible_length_m=visible_length,
        n_points=n,
        label=label,
        surface_centroid_world=centroid,
        radius_method=method,
        cylinder_rms_m=cylinder_rms,
        line_rms_m=line_rms,
    )
