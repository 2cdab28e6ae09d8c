"""Shared per-box chain of both recognisers: box → cloud → voxel grid → Euclidean clusters → nearest cluster.

Clustering runs on the voxel centroids (fast, density-independent, as in the paper); the selected
cluster is then mapped back to the **raw** back-projected points of its voxels, so that the geometry
(centroid, PCA, radius) is estimated from pixel-uniform samples rather than voxel centroids.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

from flyanchor.recognition.camera_model import CameraIntrinsics
from flyanchor.recognition.cloud import PixelWindow, backproject_window, shrink_box
from flyanchor.recognition.clustering import _euclidean_cluster_labels, _voxel_downsample, cluster_centroids

#: Offset [m] between the clouds of different boxes in the shared voxel grid / k-d tree.
_BOX_SEPARATION_M = 1.0e4


@dataclass(frozen=True)
class BoxSegment:
    """Result of :func:`segment_box`: ``points_world`` (N, 3) [m; world] raw points of the nearest
    cluster (empty if none), ``n_box_points`` valid points in the shrunk box, ``n_voxels`` occupied
    voxels, ``n_clusters`` kept clusters, ``window`` the pixel slice used, ``reason`` why empty ('' if not)."""

    points_world: NDArray[np.float64]
    n_box_points: int
    n_voxels: int
    n_clusters: int
    window: PixelWindow
    reason: str = ""


def segment_boxes(
    depth: NDArray,
    intrinsics: CameraIntrinsics,
    boxes_xyxy: Sequence[NDArray[np.float64]],
    T_world_camera: NDArray[np.float64],
    *,
    shrink_ratios: Sequence[float | tuple[float, float]],
    voxel_size_m: float,
    cluster_tolerance_m: float,
    min_cluster_points: int,
    max_cluster_points: int,
    min_range_m: float,
    max_range_m: float,
    depth_scale: float | None = None,
    nearest_mode: str = "centroid",
) -> list[BoxSegment]:
    """Run the chain for several boxes at once (arguments already validated by the caller).

    ``depth`` (H, W) [m or raw units × ``depth_scale``], ``boxes_xyxy`` M × (4,) [px; pixel-edge],
    ``T_world_camera`` (4, 4). Cluster size bounds count voxels, as in PCL after a VoxelGrid.

    All boxes share one voxel grid, one k-d tree and one connected-components pass: each box's cloud
    is translated by ``box index × ≈_BOX_SEPARATION_M`` (a whole number of voxels) along x before the grid is built, so no voxel
    and no neighbour pair can ever span two boxes. Results equal running the boxes one by one (up to
    floating-point rounding of the shifted coordinates), at a fraction of the per-call overhead.
    """
    m = len(boxes_xyxy)
    windows = [shrink_box(b, r, intrinsics.width, intrinsics.height) for b, r in zip(boxes_xyxy, shrink_ratios)]
    clouds = [
        backproject_window(depth, intrinsics, w, depth_scale=depth_scale, min_range_m=min_range_m, max_range_m=max_range_m)
        for w in windows
    ]
    counts = np.array([c.shape[0] for c in clouds], dtype=np.intp)
    empty = np.empty((0, 3))
    if m == 0:
        return []
    R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
    points_world = np.concatenate(clouds) @ R.T + t
    box_of_point = np.repeat(np.arange(m), counts)
    # A whole number of voxels, so every box keeps the same voxel grid as when processed alone.
    separation = math.ceil(_BOX_SEPARATION_M / voxel_size_m) * voxel_size_m
    shifted = points_world.copy()
    shifted[:, 0] += box_of_point * separation
    voxels, inverse = _voxel_downsample(shifted, voxel_size_m)
    box_of_voxel = np.empty(voxels.shape[0], dtype=np.intp)
    box_of_voxel[inverse] = box_of_point
    n_vox_per_box = np.bincount(box_of_voxel, minlength=m)
    labels, n_clusters = _euclidean_cluster_labels(voxels, cluster_tolerance_m, min_cluster_points, max_cluster_points)
    kept = labels >= 0
    box_of_cluster = np.full(n_clusters, -1, dtype=np.intp)
    box_of_cluster[labels[kept]] = box_of_voxel[kept]
    if nearest_mode == "centroid":
        centroids = cluster_centroids(voxels, labels, n_clusters)
        centroids[:, 0] -= box_of_cluster * separation
        dist = np.linalg.norm(centroids - t, axis=1)
    else:
        voxels[:, 0] -= box_of_voxel * separation
        dist = np.full(n_clusters, np.inf)
        np.minimum.at(dist, labels[kept], np.linalg.norm(voxels[kept] - t, axis=1))
    point_labels = labels[inverse]
    out: list[BoxSegment] = []
    for k in range(m):
        if counts[k] == 0:
            out.append(BoxSegment(empty, 0, 0, 0, windows[k], "no valid depth pixels in the box"))
            continue
        mine = np.nonzero(box_of_cluster == k)[0]
        if mine.size == 0:
            out.append(BoxSegment(empty, int(counts[k]), int(n_vox_per_box[k]), 0, windows[k],
                                  f"no cluster of {min_cluster_points}..{max_cluster_points} voxels "
                                  f"among {int(n_vox_per_box[k])}"))
            continue
        best = int(mine[np.argmin(dist[mine])])
        out.append(BoxSegment(points_world[point_labels == best], int(counts[k]), int(n_vox_per_box[k]),
                              int(mine.size), windows[k]))
    return out


def segment_box(
    depth: NDArray,
    intrinsics: CameraIntrinsics,
    box_xyxy: NDArray[np.float64],
    T_world_camera: NDArray[np.float64],
    *,
    shrink_ratio: float | tuple[float, float],
    **kwargs: Any,
) -> BoxSegment:
    """Single-box form of :func:`segment_boxes` (same keyword arguments, one ``shrink_ratio``)."""
    return segment_boxes(depth, intrinsics, [box_xyxy], T_world_camera, shrink_ratios=[shrink_ratio], **kwargs)[0]
