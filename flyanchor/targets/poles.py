r"""Vertical poles in the scan's obstacle map: landmarks that fix CubiX's V-SLAM drift along the bars.

The relocaliser (:mod:`flyanchor.targets.relocalise`) learns the drift from the mapped targets seen
again, but a bar says nothing along its own axis: in four_frames all four bars run along world y, so
the drift along y went uncorrected and it is what put anchor errors above 5 cm. The posts that carry
those bars (and any other upright pole the scan saw) are vertical, so each fixes the drift in x and y.

Extraction (once, when the scan ends) from the obstacle map's points [m; world]:

1. drop the points lower than ``min_height_above_ground_m`` above the ground CubiX stands on (the
   ground, and clutter lying on it) and those within ``target_margin_m`` of a mapped target's axis
   line (a bar and where it meets its posts);
2. Euclidean clustering (link ``link_m``);
3. a cluster is a pole when it is tall (vertical extent ≥ ``min_extent_m``) and thin: its points
   lie within ``max_radius_m`` of the vertical line through their median x, y.

Observation (:func:`observe_pole`): the points of one depth frame within ``gate_m`` (horizontally)
of a pole's line and inside its height range, once there are ``min_points`` of them spanning
``min_span_m`` in height, give the pole's median x, y. The pole's map position is the same statistic
over the scan's own frames, so the visible side of a post (the camera does not move between the scan
and the tying) biases both alike.

Pure numeric core: numpy in, numpy out, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field

from flyanchor.recognition.clustering import euclidean_cluster_labels
from flyanchor.validate import check_points, check_vector

__all__ = ["Pole", "PolesConfig", "extract_poles", "observe_pole", "pole_reference"]


class PolesConfig(BaseModel):
    """Vertical poles of the obstacle map used as relocalisation landmarks. SI units."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    enabled: bool = Field(True, description="Use the upright poles the scan saw (a frame's posts) as landmarks of the V-SLAM drift across them (x and y): bars along one axis leave the drift along it unobserved.")
    min_height_above_ground_m: float = Field(0.3, ge=0.0, le=5.0, description="Map points lower than this above the ground CubiX stands on are not poles (the ground, clutter on it) [m].")
    target_margin_m: float = Field(0.08, ge=0.0, le=1.0, description="Map points within a mapped target's radius plus this of its axis line are not poles (the bar, where it meets its posts) [m].")
    link_m: float = Field(0.07, gt=0.0, le=1.0, description="Euclidean clustering link distance between map points [m] (the obstacle map's 0.04 m voxels touch diagonally within 0.069 m).")
    min_extent_m: float = Field(0.6, gt=0.0, le=10.0, description="A pole's points span at least this in height [m].")
    max_radius_m: float = Field(0.08, gt=0.0, le=1.0, description="A pole's points lie within this horizontal distance of its vertical line [m] (a post of radius 3-4 cm in 4 cm voxels: ≤ 6 cm; a tree trunk of 13 cm is not a pole).")
    min_cluster_points: int = Field(10, ge=3, description="Clusters with fewer map points are not poles [-].")
    gate_m: float = Field(0.1, gt=0.0, le=1.0, description="A depth point within this horizontal distance of a pole's line (and inside its height range) is the pole's [m].")
    end_trim_m: float = Field(0.05, ge=0.0, le=1.0, description="The height range used is the pole's, less this at each end [m].")
    min_points: int = Field(12, ge=1, description="A frame observes a pole with at least this many of its points [-].")
    min_span_m: float = Field(0.3, gt=0.0, le=10.0, description="... spanning at least this in height [m] (a drone or a wire crossing the gate is short).")
    pixel_stride: int = Field(4, ge=1, le=64, description="Every this-many-th row and column of a depth frame is used for the poles [px].")


@dataclass(frozen=True)
class Pole:
    """A vertical pole: its line's horizontal position ``xy_world`` (2,) and height range ``z_lo_m``
    .. ``z_hi_m`` [m; world] (already trimmed by ``end_trim_m``)."""

    xy_world: NDArray[np.float64]
    z_lo_m: float
    z_hi_m: float

    def p_world(self) -> NDArray[np.float64]:
        """A point (3,) on the pole's line at mid-height [m; world]."""
        return np.array([self.xy_world[0], self.xy_world[1], 0.5 * (self.z_lo_m + self.z_hi_m)])


def _near_lines(points_world: NDArray[np.float64], lines: Sequence[tuple[NDArray[np.float64], NDArray[np.float64], float]]) -> NDArray[np.bool_]:
    """(N,) mask of points within distance r of any line (point (3,), unit direction (3,), r [m])."""
    near = np.zeros(len(points_world), dtype=bool)
    for p0, u, r in lines:
        d = points_world - p0
        d = d - np.outer(d @ u, u)
        near |= np.einsum("ij,ij->i", d, d) <= r * r
    return near


def extract_poles(points_world: ArrayLike, z_ground_m: float,
                  target_lines: Sequence[tuple[ArrayLike, ArrayLike, float]], config: PolesConfig | None = None) -> list[Pole]:
    """The vertical poles among the obstacle map's points (N, 3) [m; world] (see the module docstring).

    ``z_ground_m``: height of the ground CubiX stands on [m; world]. ``target_lines``: the mapped
    targets as (a point (3,) on the axis, the axis (3,), radius [m]); their points are not poles.
    Returns the poles, largest cluster first."""
    c = config if config is not None else PolesConfig()
    pts = check_points("points_world", points_world)
    lines = []
    for k, (p0, u, r) in enumerate(target_lines):
        uu = check_vector(f"target_lines[{k}] axis", u, 3)
        n = float(np.linalg.norm(uu))
        if n < 1e-9:
            raise ValueError(f"target_lines[{k}] axis must be non-zero, got {uu!r}")
        lines.append((check_vector(f"target_lines[{k}] point", p0, 3), uu / n, float(r) + c.target_margin_m))
    keep = pts[:, 2] >= z_ground_m + c.min_height_above_ground_m
    if lines:
        keep &= ~_near_lines(pts, lines)
    pts = pts[keep]
    if len(pts) < c.min_cluster_points:
        return []
    labels, n = euclidean_cluster_labels(pts, c.link_m, min_points=c.min_cluster_points)
    poles = []
    for k in range(n):
        q = pts[labels == k]
        z_lo, z_hi = float(q[:, 2].min()), float(q[:, 2].max())
        if z_hi - z_lo < c.min_extent_m:
            continue
        xy = np.median(q[:, :2], axis=0)
        if float(np.max(np.linalg.norm(q[:, :2] - xy, axis=1))) > c.max_radius_m:
            continue
        poles.append(Pole(xy, z_lo + c.end_trim_m, z_hi - c.end_trim_m))
    return poles


def observe_pole(points_world: ArrayLike, pole: Pole, offset_world: ArrayLike | None = None,
                 config: PolesConfig | None = None) -> NDArray[np.float64] | None:
    """The pole's median x, y in one frame's points (N, 3) [m; world, as seen through the drifting pose]
    → a point (3,) on its line (at its mid-height) [m; same frame], or None when the frame does not show
    enough of it. The gate is placed at the pole's line plus ``offset_world`` (3,) [m] (the drift
    estimated so far), so that the pole is still found once the pose has drifted."""
    c = config if config is not None else PolesConfig()
    pts = check_points("points_world", points_world)
    off = np.zeros(3) if offset_world is None else check_vector("offset_world", offset_world, 3)
    z = pts[:, 2] - off[2]
    inside = (z >= pole.z_lo_m) & (z <= pole.z_hi_m)
    dxy = pts[:, :2] - (pole.xy_world + off[:2])
    inside &= np.einsum("ij,ij->i", dxy, dxy) <= c.gate_m * c.gate_m
    q = pts[inside]
    if len(q) < c.min_points or float(q[:, 2].max() - q[:, 2].min()) < c.min_span_m:
        return None
    xy = np.median(q[:, :2], axis=0)
    return np.array([xy[0], xy[1], pole.p_world()[2] + off[2]])


def pole_reference(frames_points_world: Sequence[ArrayLike], pole: Pole, config: PolesConfig | None = None) -> Pole | None:
    """The pole as :func:`observe_pole` sees it in the scan's own frames (each (N, 3) [m; world]): its
    line moved to the mean of those observations, or None when no frame shows it."""
    obs = [o for o in (observe_pole(f, pole, None, config) for f in frames_points_world) if o is not None]
    if not obs:
        return None
    return Pole(np.mean(np.asarray(obs)[:, :2], axis=0), pole.z_lo_m, pole.z_hi_m)
