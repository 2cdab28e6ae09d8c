"""Flying-anchor position from its cluster (paper: "Flying Anchor Recognition").

The paper takes the centroid of the nearest cluster as the anchor position. That centroid lies on the
*visible surface* of the drone, i.e. biased toward the camera by roughly half the body depth (≈ 3–5 cm
for a Tello-sized 0.1 × 0.1 × 0.04 m body). ``surface_offset_m`` optionally pushes the estimate this
far further along the camera → centroid ray to compensate; 0 (default) reproduces the paper.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flyanchor.recognition.kernels import column_means
from flyanchor.recognition.target_frame import Rejected
from flyanchor.validate import check_int_at_least, check_points, check_positive, check_vector


@dataclass(frozen=True)
class AnchorObservation:
    """Observed flying anchor: ``p_world`` (3,) [m; world], ``n_points`` in its cluster, detector ``label``,
    ``surface_centroid_world`` (3,) [m; world] the raw (uncorrected) cluster centroid."""

    p_world: NDArray[np.float64]
    n_points: int
    label: str = ""
    surface_centroid_world: NDArray[np.float64] | None = None


def estimate_anchor_position(
    points_world: ArrayLike,
    p_world_camera: ArrayLike,
    *,
    label: str = "",
    min_points: int = 10,
    surface_offset_m: float = 0.0,
) -> AnchorObservation | Rejected:
    """Anchor position from its cluster (N, 3) [m; world] seen from ``p_world_camera`` (3,) [m; world]."""
    pts = check_points("points_world", points_world)
    cam = check_vector("p_world_camera", p_world_camera, 3)
    n_min = check_int_at_least("min_points", min_points, 1)
    offset = check_positive("surface_offset_m", surface_offset_m, allow_zero=True)
    return _estimate_anchor_position(pts, cam, label, n_min, offset)


def _estimate_anchor_position(pts: NDArray[np.float64], cam: NDArray[np.float64], label: str, n_min: int,
                              offset: float, compiled: bool = True) -> AnchorObservation | Rejected:
    """Unchecked core of :func:`estimate_anchor_position` (finite (N, 3) float64 points). ``compiled``: the
    centroid by :func:`.kernels.column_means` (the same sums as ``pts.mean(axis=0)``), else by numpy."""
    n = pts.shape[0]
    if n < n_min:
        return Rejected(f"too few points: {n} < min_points={n_min}", label, n)
    # numba's arrays carry their own float64 dtype instance: the view gives numpy's, as the reference's.
    centroid = column_means(pts).view(np.float64) if compiled else pts.mean(axis=0)
    p = centroid
    if offset > 0.0:
        ray = centroid - cam
        p = centroid + offset * ray / max(float(np.linalg.norm(ray)), 1e-12)
    return AnchorObservation(p_world=p, n_points=n, label=label, surface_centroid_world=centroid)
