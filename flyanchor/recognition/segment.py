"""Shared per-box chain of both recognisers: box → cloud → voxel grid → Euclidean clusters → nearest cluster.

Clustering runs on the voxel centroids (fast, density-independent, as in the paper); the selected
cluster is then mapped back to the **raw** back-projected points of its voxels, so that the geometry
(centroid, PCA, radius) is estimated from pixel-uniform samples rather than voxel centroids.

With ``n_candidates > 1`` every box also keeps the raw points of its next-nearest clusters
(:attr:`BoxSegment.candidates`, nearest first), so that a caller can pick another cluster than the
nearest one (the target recogniser picks the cluster that spans the box, see
:func:`flyanchor.recognition.pipeline.recognise_targets`).

The chain runs in the numba kernels of :mod:`.kernels` by default (``compiled=True``); the numpy /
scipy code kept here (``compiled=False``) is their readable reference and gives identical segments.
"""

from __future__ import annotations

import math
from concurrent.futures import Executor
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from flyanchor.recognition.cloud import PixelWindow, backproject_window, shrink_box
from flyanchor.recognition.clustering import _voxel_downsample, cluster_centroids, labels_from_pairs, neighbour_pairs
from flyanchor.recognition.kernels import backproject_windows, segment_clusters
from flyanchor.sensors import CameraIntrinsics

#: Offset [m] between the clouds of different boxes in the shared voxel grid / k-d tree.
_BOX_SEPARATION_M = 1.0e4

#: Fewest voxels for which :func:`segment_boxes` splits the k-d tree work across an executor (below
#: it, handing work to a thread costs more than it saves).
MIN_VOXELS_TO_SPLIT = 1000

#: :attr:`BoxSegment.reason` of a box without a valid depth pixel.
_NO_PIXELS = "no valid depth pixels in the box"


@dataclass(frozen=True)
class BoxSegment:
    """Result of :func:`segment_box`: ``points_world`` (N, 3) [m; world] raw points of the nearest
    cluster (empty if none), ``n_box_points`` valid points in the shrunk box, ``n_voxels`` occupied
    voxels, ``n_clusters`` kept clusters, ``window`` the pixel slice used, ``reason`` why empty ('' if not).
    ``candidates``: raw points (N_k, 3) [m; world] of up to ``n_candidates`` kept clusters of the box,
    nearest first (``candidates[0]`` is ``points_world``), with their centroid distances to the camera
    ``candidate_distances_m`` [m]; empty when there is no cluster."""

    points_world: NDArray[np.float64]
    n_box_points: int
    n_voxels: int
    n_clusters: int
    window: PixelWindow
    reason: str = ""
    candidates: tuple[NDArray[np.float64], ...] = ()
    candidate_distances_m: tuple[float, ...] = ()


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
    executor: Executor | None = None,
    n_candidates: int = 1,
    compiled: bool = True,
) -> list[BoxSegment]:
    """Run the chain for several boxes at once (arguments already validated by the caller).

    ``depth`` (H, W) [m or raw units × ``depth_scale``], ``boxes_xyxy`` M × (4,) [px; pixel-edge],
    ``T_world_camera`` (4, 4). Cluster size bounds count voxels, as in PCL after a VoxelGrid.

    All boxes share one voxel grid, one neighbour search and one connected-components pass: each box's cloud
    is translated by ``box index × ≈_BOX_SEPARATION_M`` (a whole number of voxels) along x before the grid is built, so no voxel
    and no neighbour pair can ever span two boxes. Results equal running the boxes one by one (up to
    floating-point rounding of the shifted coordinates), at a fraction of the per-call overhead.

    ``compiled`` (default): back-projection by :func:`.kernels.backproject_windows`, then (after numpy's
    camera → world product) voxel grid, clustering and ranking in one call of
    :func:`.kernels.segment_clusters`; False: the numpy / scipy reference (k-d tree ``query_pairs``,
    :func:`.clustering.labels_from_pairs`, :func:`_select`). Both give identical segments (see
    :mod:`.kernels`); the compiled path falls back to the reference for a depth dtype it does not
    read (:func:`kernel_depth_supported`) or a cloud it cannot key.

    ``executor`` (optional, owned by the caller, e.g. :class:`.pipeline.Recogniser`), reference path:
    when given and there are at least :data:`MIN_VOXELS_TO_SPLIT` voxels in two or more boxes, the
    boxes are cut into two groups of about equal voxel count and the k-d tree build + ``query_pairs``
    of one group runs on the executor while the caller does the other (both release the GIL).
    Neighbour pairs never span boxes, so the union of the two pair sets is the pair set of the whole;
    the components (smallest-index roots) do not depend on the edge order, so the results are
    identical to the single-threaded path. The compiled chain is not split (it is a fraction of the
    k-d tree's cost); it uses the executor only when :func:`start_segment_boxes` offloads it whole.
    Without an executor everything runs in the calling thread. :func:`start_segment_boxes` is the
    same in two steps, so a caller can do other work while the executor clusters. ``n_candidates``
    (≥ 1): kept clusters per box returned in :attr:`BoxSegment.candidates` (nearest first).
    """
    return start_segment_boxes(
        depth, intrinsics, boxes_xyxy, T_world_camera, shrink_ratios=shrink_ratios, voxel_size_m=voxel_size_m,
        cluster_tolerance_m=cluster_tolerance_m, min_cluster_points=min_cluster_points,
        max_cluster_points=max_cluster_points, min_range_m=min_range_m, max_range_m=max_range_m,
        depth_scale=depth_scale, nearest_mode=nearest_mode, executor=executor, n_candidates=n_candidates,
        compiled=compiled)()


def start_segment_boxes(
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
    executor: Executor | None = None,
    offload_whole: bool = False,
    split: bool = True,
    n_candidates: int = 1,
    compiled: bool = True,
) -> Callable[[], list[BoxSegment]]:
    """First step of :func:`segment_boxes`: cloud now (and the voxel grid on the reference path), the
    clustering (part of the k-d tree work on the reference path) handed to ``executor``; returns
    ``finish()`` → the list of :class:`BoxSegment` (call it once, in this thread).

    With ``offload_whole`` the whole clustering job (the compiled :func:`.kernels.segment_clusters`, or
    the reference's k-d tree job when it is not split) goes to the executor (for a caller that does
    other work before ``finish``); ``split=False`` never splits the reference's k-d tree job.
    """
    m = len(boxes_xyxy)
    windows = [shrink_box(b, r, intrinsics.width, intrinsics.height) for b, r in zip(boxes_xyxy, shrink_ratios)]
    if m == 0:
        return list
    R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
    # A whole number of voxels, so every box keeps the same voxel grid as when processed alone.
    separation = math.ceil(_BOX_SEPARATION_M / voxel_size_m) * voxel_size_m
    chain = _Chain(windows, t, separation, voxel_size_m, cluster_tolerance_m, min_cluster_points, max_cluster_points,
                   nearest_mode, n_candidates)
    if compiled and kernel_depth_supported(depth, depth_scale):
        scale = 1.0 if depth_scale is None else float(depth_scale)
        points_camera, counts = backproject_windows(
            depth, np.array(windows, dtype=np.int64), float(intrinsics.cx), float(intrinsics.cy), float(intrinsics.fx),
            float(intrinsics.fy), scale, float(min_range_m), float(max_range_m))
        return _start_compiled(points_camera.view(np.float64) @ R.T + t, counts, chain, executor, offload_whole)
    clouds = [
        backproject_window(depth, intrinsics, w, depth_scale=depth_scale, min_range_m=min_range_m, max_range_m=max_range_m)
        for w in windows
    ]
    counts = np.array([c.shape[0] for c in clouds], dtype=np.intp)
    points_world = np.concatenate(clouds) @ R.T + t
    return _start_reference(points_world, counts, chain, executor, offload_whole, split)


def kernel_depth_supported(depth: NDArray, depth_scale: float | None) -> bool:
    """Whether :func:`.kernels.backproject_windows` reads ``depth`` exactly as :func:`.cloud.backproject_window`
    does: a native-byte-order float32 / float64 or integer image (integers only with a ``depth_scale``)."""
    dt = depth.dtype
    if not dt.isnative:
        return False
    if dt in (np.float32, np.float64):
        return True
    return depth_scale is not None and dt.kind in "iu" and dt.itemsize <= 8


@dataclass(frozen=True)
class _Chain:
    """Parameters of the steps after the cloud, shared by :func:`_start_compiled` and :func:`_start_reference`:
    the boxes' pixel ``windows``, camera position ``t`` (3,) [m; world], the boxes' shift ``separation`` [m]
    and the arguments of :func:`segment_boxes`."""

    windows: list[PixelWindow]
    t: NDArray[np.float64]
    separation: float
    voxel_size_m: float
    cluster_tolerance_m: float
    min_cluster_points: int
    max_cluster_points: int
    nearest_mode: str
    n_candidates: int


def _start_compiled(points_world: NDArray[np.float64], counts: NDArray[np.int64], chain: _Chain,
                    executor: Executor | None, offload_whole: bool) -> Callable[[], list[BoxSegment]]:
    """Voxel grid, clustering and ranking of the boxes' clouds by :func:`.kernels.segment_clusters`:
    ``points_world`` (N, 3) [m; world] box after box, ``counts`` (M,) points per box. The kernel runs on
    ``executor`` when ``offload_whole`` (it releases the GIL), else in ``finish()``. Falls back to
    :func:`_start_reference` where the kernel reports that it cannot key the cloud."""
    c = chain
    args = (points_world, counts, c.separation, c.voxel_size_m, c.cluster_tolerance_m, c.min_cluster_points,
            c.max_cluster_points, np.ascontiguousarray(c.t), c.nearest_mode == "centroid", max(1, c.n_candidates))
    result: Callable[[], tuple] = (executor.submit(segment_clusters, *args).result
                                   if executor is not None and offload_whole else lambda: segment_clusters(*args))

    def finish() -> list[BoxSegment]:
        ok, n_vox, n_clusters, cand_start, cand_dist, point_start, cand_points = result()
        if not ok:
            return _start_reference(points_world, counts.astype(np.intp), chain, None, False, False)()
        empty = np.empty((0, 3))
        # numba's arrays carry their own float64 dtype instance: a view with numpy's own keeps results
        # (and their pickles) exactly as the reference makes them.
        cand_points = cand_points.view(np.float64)
        out: list[BoxSegment] = []
        for k, window in enumerate(c.windows):
            n_points, n_voxels, n_kept = int(counts[k]), int(n_vox[k]), int(n_clusters[k])
            if n_points == 0:
                out.append(BoxSegment(empty, 0, 0, 0, window, _NO_PIXELS))
                continue
            if n_kept == 0:
                out.append(BoxSegment(empty, n_points, n_voxels, 0, window,
                                      _no_cluster(c.min_cluster_points, c.max_cluster_points, n_voxels)))
                continue
            js = range(int(cand_start[k]), int(cand_start[k + 1]))
            cands = tuple(cand_points[point_start[j]:point_start[j + 1]] for j in js)
            out.append(BoxSegment(cands[0], n_points, n_voxels, n_kept, window, candidates=cands,
                                  candidate_distances_m=tuple(float(cand_dist[j]) for j in js)))
        return out

    return finish


def _no_cluster(min_cluster_points: int, max_cluster_points: int, n_voxels: int) -> str:
    """:attr:`BoxSegment.reason` of a box whose voxels form no kept cluster."""
    return f"no cluster of {min_cluster_points}..{max_cluster_points} voxels among {n_voxels}"


def _start_reference(points_world: NDArray[np.float64], counts: NDArray[np.intp], chain: _Chain,
                     executor: Executor | None, offload_whole: bool, split: bool) -> Callable[[], list[BoxSegment]]:
    """numpy / scipy reference of :func:`_start_compiled` (shared voxel grid, k-d tree neighbour pairs,
    hook-and-compress components, :func:`_select`), with the executor split of :func:`_start_pairs`."""
    c = chain
    m = len(c.windows)
    box_of_point = np.repeat(np.arange(m), counts)
    shifted = points_world.copy()
    shifted[:, 0] += box_of_point * c.separation
    voxels, inverse = _voxel_downsample(shifted, c.voxel_size_m)
    box_of_voxel = np.empty(voxels.shape[0], dtype=np.intp)
    box_of_voxel[inverse] = box_of_point
    n_vox_per_box = np.bincount(box_of_voxel, minlength=m)
    pairs = _start_pairs(voxels, box_of_voxel, n_vox_per_box, c.cluster_tolerance_m, executor, offload_whole, split)

    def finish() -> list[BoxSegment]:
        i, j = pairs()
        labels, n_clusters = labels_from_pairs(voxels.shape[0], i, j, c.min_cluster_points, c.max_cluster_points)
        return _select(points_world, voxels, inverse, labels, n_clusters, box_of_voxel, n_vox_per_box, counts,
                       c.windows, c.t, c.separation, c.nearest_mode, c.min_cluster_points, c.max_cluster_points,
                       c.n_candidates)

    return finish


def _select(points_world: NDArray[np.float64], voxels: NDArray[np.float64], inverse: NDArray[np.intp],
            labels: NDArray[np.intp], n_clusters: int, box_of_voxel: NDArray[np.intp], n_vox_per_box: NDArray[np.intp],
            counts: NDArray[np.intp], windows: list[PixelWindow], t: NDArray[np.float64], separation: float,
            nearest_mode: str, min_cluster_points: int, max_cluster_points: int,
            n_candidates: int = 1) -> list[BoxSegment]:
    """Nearest kept cluster per box → its raw points, plus those of the next ``n_candidates - 1``
    nearest (last step of :func:`start_segment_boxes`)."""
    m = len(windows)
    empty = np.empty((0, 3))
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
    # Each box's raw points are one contiguous run (clouds are concatenated in box order).
    starts = np.concatenate([[0], np.cumsum(counts)])
    out: list[BoxSegment] = []
    for k in range(m):
        if counts[k] == 0:
            out.append(BoxSegment(empty, 0, 0, 0, windows[k], _NO_PIXELS))
            continue
        mine = np.nonzero(box_of_cluster == k)[0]
        if mine.size == 0:
            out.append(BoxSegment(empty, int(counts[k]), int(n_vox_per_box[k]), 0, windows[k],
                                  _no_cluster(min_cluster_points, max_cluster_points, int(n_vox_per_box[k]))))
            continue
        lo, hi = int(starts[k]), int(starts[k + 1])
        own_points, own_labels = points_world[lo:hi], point_labels[lo:hi]
        ranked = mine[np.argsort(dist[mine], kind="stable")][:max(1, n_candidates)]
        cands = tuple(own_points[own_labels == c] for c in ranked)
        out.append(BoxSegment(cands[0], int(counts[k]), int(n_vox_per_box[k]), int(mine.size), windows[k],
                              candidates=cands, candidate_distances_m=tuple(float(dist[c]) for c in ranked)))
    return out


def _start_pairs(voxels: NDArray[np.float64], box_of_voxel: NDArray[np.intp], n_vox_per_box: NDArray[np.intp],
                 tol: float, executor: Executor | None, offload_whole: bool, split: bool,
                 ) -> Callable[[], tuple[NDArray[np.intp], NDArray[np.intp]]]:
    """Start the neighbour-pair search of the shared voxel array → ``result()`` giving edges (i, j), i < j.

    With an executor the boxes are cut at the box boundary nearest to half the voxels and the larger
    part's k-d tree runs on the executor; ``result()`` does the other part in the calling thread.
    """
    n = voxels.shape[0]

    def whole() -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        p = neighbour_pairs(voxels, tol)
        return p[:, 0], p[:, 1]

    if executor is None or n == 0:
        return whole
    cut = 0
    # Voxels are sorted by key and boxes are shifted apart along x (the major key), so each box's
    # voxels form one contiguous run in box order; check it rather than rely on it.
    if (split and n >= MIN_VOXELS_TO_SPLIT and np.count_nonzero(n_vox_per_box) >= 2
            and bool((box_of_voxel[1:] >= box_of_voxel[:-1]).all())):
        bounds = np.cumsum(n_vox_per_box)[:-1]
        cut = int(bounds[np.argmin(np.abs(bounds - 0.5 * n))])  # a box boundary
    if not 0 < cut < n:
        if not offload_whole:
            return whole
        return executor.submit(whole).result
    # The executor takes the larger part (the caller may do other work before result()).
    big_first = cut >= n - cut
    lo_part, hi_part = voxels[:cut], voxels[cut:]
    future = executor.submit(neighbour_pairs, lo_part if big_first else hi_part, tol)

    def result() -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        mine = neighbour_pairs(hi_part if big_first else lo_part, tol)
        theirs = future.result()
        first, second = (theirs, mine) if big_first else (mine, theirs)
        second = second + cut
        return np.concatenate([first[:, 0], second[:, 0]]), np.concatenate([first[:, 1], second[:, 1]])

    return result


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
