r"""Obstacle map: every surface the scan's depth frames saw, as voxels [m; world].

The targets manager maps only what the detector boxes. A neighbouring branch the detector misses
(seen end-on, it is a short blob: the shipped YOLO missed the tree scene's lower limb in 19 of 20
seeds while the oracle boxed it) is still in the depth image. This map keeps it: each scan frame's
valid depth pixels (every ``pixel_stride``-th row and column, within ``max_range_m``) are
back-projected with the camera's intrinsics and pose and binned into ``voxel_m`` cubes; a voxel
counts once per frame, and only voxels seen in at least ``min_frames`` frames are obstacles (depth
speckle and a passing edge artefact are not). A voxel's point is the mean of its points.

The planner keeps its tying path clear of these points as of the other targets' capsules, after
removing the points of the target being tied (within its radius plus a margin of its axis line;
see :func:`flyanchor.planner.tying.plan_clear_tying_path_world`).

Pure numeric core: numpy in, numpy out, no I/O.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field

from flyanchor.recognition.cloud import check_depth_image, strided_depth_to_points
from flyanchor.sensors import CameraIntrinsics

__all__ = ["ObstacleMap", "ObstacleMapConfig"]

#: Voxel indices are packed into one int64 key, 21 bits per axis (offset so that they are ≥ 0).
_BITS = 21
_OFFSET = 1 << (_BITS - 1)


class ObstacleMapConfig(BaseModel):
    """The scan's depth obstacle map. SI units."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    enabled: bool = Field(True, description="Map every surface the scan's depth frames see and keep the tying paths clear of it as of the other targets, because the detector can miss an obstacle (a branch seen end-on) that a tying path would otherwise run through.")
    voxel_m: float = Field(0.04, gt=0.0, le=1.0, description="Edge of the map's voxels [m].")
    pixel_stride: int = Field(4, ge=1, le=64, description="Every this-many-th row and column of a depth frame is mapped [px].")
    min_frames: int = Field(3, ge=1, description="A voxel is an obstacle once seen in this many frames [frames].")
    min_range_m: float = Field(0.4, ge=0.0, description="Depth nearer than this is not mapped [m] (the D455's minimum range).")
    max_range_m: float = Field(5.0, gt=0.0, description="Depth farther than this is not mapped [m] (noise grows as z²).")


class ObstacleMap:
    """Voxel map of the surfaces seen in depth frames (see the module docstring)."""

    def __init__(self, config: ObstacleMapConfig | None = None) -> None:
        self.config = config if config is not None else ObstacleMapConfig()
        if self.config.max_range_m <= self.config.min_range_m:
            raise ValueError(f"max_range_m ({self.config.max_range_m}) must exceed min_range_m ({self.config.min_range_m})")
        self._keys = np.zeros(0, dtype=np.int64)       # (V,) sorted voxel keys
        self._sum = np.zeros((0, 3))                   # (V, 3) sums of the voxels' points [m; world]
        self._count = np.zeros(0, dtype=np.int64)      # (V,) points per voxel
        self._frames = np.zeros(0, dtype=np.int64)     # (V,) frames that saw each voxel
        self.n_frames = 0

    def _key(self, idx: NDArray[np.int64]) -> NDArray[np.int64]:
        if idx.size and (np.abs(idx).max() >= _OFFSET):
            raise ValueError(f"points beyond the map's extent (±{_OFFSET * self.config.voxel_m:g} m)")
        u = (idx + _OFFSET).astype(np.int64)
        return (u[:, 0] << (2 * _BITS)) | (u[:, 1] << _BITS) | u[:, 2]

    def add_frame(self, depth_m: ArrayLike, intrinsics: CameraIntrinsics, T_world_camera: ArrayLike) -> int:
        """Map one depth frame (H, W) [m; 0 = invalid] seen through ``T_world_camera`` (4, 4) [camera
        optical → world]; returns the number of voxels it hit."""
        depth = check_depth_image(depth_m, intrinsics)
        if np.issubdtype(depth.dtype, np.integer):
            raise ValueError(f"depth_m must be float metres, got dtype {depth.dtype}")
        c = self.config
        p_world = strided_depth_to_points(depth, intrinsics, T_world_camera, c.pixel_stride,
                                          min_range_m=c.min_range_m, max_range_m=c.max_range_m)
        self.n_frames += 1
        if not len(p_world):
            return 0
        keys = self._key(np.floor(p_world / c.voxel_m).astype(np.int64))
        uk, inv, cnt = np.unique(keys, return_inverse=True, return_counts=True)
        sums = np.zeros((len(uk), 3))
        np.add.at(sums, inv, p_world)
        self._merge(uk, sums, cnt)
        return int(len(uk))

    def _merge(self, keys: NDArray[np.int64], sums: NDArray[np.float64], counts: NDArray[np.int64]) -> None:
        all_keys = np.concatenate([self._keys, keys])
        uk, inv = np.unique(all_keys, return_inverse=True)
        n = len(uk)
        s = np.zeros((n, 3))
        np.add.at(s, inv, np.concatenate([self._sum, sums]))
        cnt = np.bincount(inv, weights=np.concatenate([self._count, counts]), minlength=n).astype(np.int64)
        fr = np.bincount(inv, weights=np.concatenate([self._frames, np.ones(len(keys), dtype=np.int64)]), minlength=n).astype(np.int64)
        self._keys, self._sum, self._count, self._frames = uk, s, cnt, fr

    def points_world(self) -> NDArray[np.float64]:
        """The obstacles: one point (N, 3) [m; world] per voxel seen in ≥ ``min_frames`` frames (its points' mean)."""
        keep = self._frames >= self.config.min_frames
        return self._sum[keep] / self._count[keep, None]

    def __len__(self) -> int:
        return int(np.count_nonzero(self._frames >= self.config.min_frames))
