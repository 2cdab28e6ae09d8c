"""Mask the known targets out of a depth image before anchor recognition.

A drone hovering behind a bar (from the camera's side) shares its detection box with the bar, and
the nearest cluster inside the box is then the bar, not the drone: the camera fix lands on the bar,
off by the drone's distance behind it along the viewing ray. The targets manager already knows
every target as a capsule (axis segment and radius), so the depth pixels inside anchor boxes whose
points lie within a margin of a known target are set invalid (0) before the anchor chain runs.
Pure numpy: depth in, depth out.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flyanchor.sensors import CameraIntrinsics
from flyanchor.validate import check_in_range, check_positive, check_transform, check_vector


@dataclass(frozen=True)
class KnownCapsule:
    """A known target: axis p0 → p1 (3,) [m; world] and radius [m]."""

    p0_world: NDArray[np.float64]
    p1_world: NDArray[np.float64]
    radius_m: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "p0_world", check_vector("p0_world", self.p0_world, 3))
        object.__setattr__(self, "p1_world", check_vector("p1_world", self.p1_world, 3))
        object.__setattr__(self, "radius_m", check_positive("radius_m", self.radius_m))

    @classmethod
    def from_frame(cls, T_world_target: ArrayLike, diameter_m: float, length_m: float) -> "KnownCapsule":
        """From a target frame (4, 4) (y along the axis), its diameter and (visible) length [m]."""
        T = check_transform("T_world_target", T_world_target)
        half = 0.5 * check_positive("length_m", length_m)
        return cls(T[:3, 3] - half * T[:3, 1], T[:3, 3] + half * T[:3, 1], 0.5 * check_positive("diameter_m", diameter_m))


def points_near_capsules(points_world: NDArray[np.float64], capsules: Sequence[KnownCapsule], margin_m: float) -> NDArray[np.bool_]:
    """(N,) mask of points (N, 3) [m; world] within radius + ``margin_m`` [m] of any capsule."""
    near = np.zeros(len(points_world), dtype=bool)
    for c in capsules:
        ab = c.p1_world - c.p0_world
        t = np.clip((points_world - c.p0_world) @ ab / max(float(ab @ ab), 1e-18), 0.0, 1.0)
        d = points_world - (c.p0_world + t[:, None] * ab)
        near |= np.einsum("ij,ij->i", d, d) <= (c.radius_m + margin_m) ** 2
    return near


def mask_known_targets(depth_m: ArrayLike, intrinsics: CameraIntrinsics, T_world_camera: ArrayLike,
                       boxes_xyxy: ArrayLike, capsules: Sequence[KnownCapsule], margin_m: float = 0.05) -> NDArray[np.float32]:
    """Copy of ``depth_m`` (H, W) [m] with the pixels inside ``boxes_xyxy`` (M, 4) [px; pixel-edge]
    whose points lie within ``margin_m`` [m] of a known target set to 0 (invalid).

    ``T_world_camera`` (4, 4): camera optical frame → world. Pixels outside the boxes are untouched.
    """
    depth = np.asarray(depth_m)
    if depth.ndim != 2 or depth.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(f"depth_m must have shape ({intrinsics.height}, {intrinsics.width}), got {depth.shape}")
    T = check_transform("T_world_camera", T_world_camera)
    margin = check_in_range("margin_m", margin_m, 0.0, 10.0)
    boxes = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
    out = np.array(depth, dtype=np.float32, copy=True)
    if not capsules or not len(boxes):
        return out
    H, W = out.shape
    for x1, y1, x2, y2 in boxes:
        u0, v0 = max(0, int(np.floor(x1))), max(0, int(np.floor(y1)))
        u1, v1 = min(W, int(np.ceil(x2))), min(H, int(np.ceil(y2)))
        if u1 <= u0 or v1 <= v0:
            continue
        z = out[v0:v1, u0:u1].astype(np.float64)
        rows, cols = np.nonzero(z > 0.0)
        if not len(rows):
            continue
        zv = z[rows, cols]
        pc = np.stack([(cols + (u0 - intrinsics.cx)) * (zv / intrinsics.fx),
                       (rows + (v0 - intrinsics.cy)) * (zv / intrinsics.fy), zv], axis=1)
        pw = pc @ T[:3, :3].T + T[:3, 3]
        near = points_near_capsules(pw, capsules, margin)
        out[v0 + rows[near], u0 + cols[near]] = 0.0
    return out


__all__ = ["KnownCapsule", "mask_known_targets", "points_near_capsules"]
