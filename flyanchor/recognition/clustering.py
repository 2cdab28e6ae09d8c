"""Point-cloud downsampling and Euclidean clustering (numpy + scipy only).

* :func:`voxel_downsample` replaces the points of every occupied voxel by their centroid (like PCL's
  ``VoxelGrid`` / Open3D's ``voxel_down_sample``).
* :func:`euclidean_cluster_labels` is PCL's ``EuclideanClusterExtraction``: clusters are the connected
  components of the graph joining every two points at distance ≤ ``tolerance`` (edges from
  ``scipy.spatial.cKDTree.query_pairs``, components by :func:`connected_component_roots`);
  components with fewer than ``min_points`` or more than ``max_points`` points are discarded.
* :func:`nearest_cluster` picks the cluster whose **centroid** is closest to a reference point (the
  camera). The centroid, not the nearest point, is used so that a single noisy point (flying pixel)
  of a background cluster cannot make it win.

The recogniser's batched chain (:func:`.segment.segment_boxes`) runs compiled equivalents of these
steps (:mod:`.kernels`); the functions here are their reference and give identical results.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from flyanchor.validate import check_int_at_least, check_points, check_positive, check_vector


def voxel_keys(points: NDArray[np.float64], voxel_size: float) -> NDArray[np.int64]:
    """One int64 key (N,) per point identifying its voxel of edge ``voxel_size`` [m] (same key ⇔ same voxel)."""
    if points.shape[0] == 0:
        return np.empty(0, dtype=np.int64)
    # floor(p / voxel) per coordinate, in float (exact for |cell| < 2**53), then shifted to start at 0.
    # floor and the scaling are monotone, so the per-axis minimum / maximum are those of the points.
    inv = 1.0 / voxel_size
    cells_f = np.floor(points * inv)
    lo = np.floor(points.min(axis=0) * inv)
    hi = np.floor(points.max(axis=0) * inv)
    dims = (hi - lo + 1.0).astype(np.int64)
    if float(dims[0]) * float(dims[1]) * float(dims[2]) >= 2.0**62:
        # Astronomically sparse cloud: fall back to row-unique on the integer cells.
        cells = cells_f.astype(np.int64)
        _, keys = np.unique(cells - cells.min(axis=0), axis=0, return_inverse=True)
        return keys.reshape(-1).astype(np.int64)
    cells_f -= lo
    cells = cells_f.astype(np.int64)
    return (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]


def voxel_downsample(
    points: ArrayLike, voxel_size: float, *, return_inverse: bool = False
) -> NDArray[np.float64] | tuple[NDArray[np.float64], NDArray[np.intp]]:
    """Centroid per occupied voxel: points (N, 3) [m; any frame] → (M, 3) [m; same frame], M ≤ N.

    Voxels are the cells ``floor(p / voxel_size)`` of a grid anchored at the frame origin. Output rows
    are ordered by voxel key. With ``return_inverse`` also return (N,) the output row of every input
    point, so per-voxel labels can be mapped back to the raw points (``labels[inverse]``).
    """
    pts = check_points("points", points)
    vs = check_positive("voxel_size", voxel_size)
    centroids, inverse = _voxel_downsample(pts, vs)
    return (centroids, inverse) if return_inverse else centroids


def _voxel_downsample(pts: NDArray[np.float64], vs: float) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """Unchecked core of :func:`voxel_downsample` → (centroids (M, 3), inverse (N,))."""
    if pts.shape[0] == 0:
        return np.empty((0, 3)), np.empty(0, dtype=np.intp)
    keys = voxel_keys(pts, vs)
    # Ties (points of one voxel) may come in any order: group ids, inverse and the bincount sums
    # (taken in input order) do not depend on it, so the faster unstable sort gives identical output.
    order = np.argsort(keys)
    sorted_keys = keys[order]
    first = np.empty(sorted_keys.size, dtype=bool)
    first[0] = True
    np.not_equal(sorted_keys[1:], sorted_keys[:-1], out=first[1:])
    group_sorted = np.cumsum(first) - 1
    inverse = np.empty(keys.size, dtype=np.intp)
    inverse[order] = group_sorted
    m = int(group_sorted[-1]) + 1
    counts = np.bincount(group_sorted, minlength=m).astype(np.float64)
    centroids = np.empty((m, 3))
    for k in range(3):
        centroids[:, k] = np.bincount(inverse, weights=pts[:, k], minlength=m)
    centroids /= counts[:, None]
    return centroids, inverse


def connected_component_roots(n: int, i: NDArray[np.intp], j: NDArray[np.intp]) -> NDArray[np.intp]:
    """Connected components of an undirected graph with ``n`` nodes and edges (i[k], j[k]).

    Returns (n,) the smallest node index of each node's component. Vectorised hook-and-compress
    (Shiloach–Vishkin style): every round hooks each root to the smallest root it shares an edge with,
    then compresses paths by pointer jumping. Each round at least halves the number of components that
    still have outgoing edges, so there are O(log n) rounds. Faster than building a scipy sparse
    matrix for the small per-box graphs of the recogniser, and equivalent to
    ``scipy.sparse.csgraph.connected_components`` as a partition.
    """
    i = np.asarray(i, dtype=np.intp)
    j = np.asarray(j, dtype=np.intp)
    return _component_roots(n, np.minimum(i, j), np.maximum(i, j))


def _component_roots(n: int, lo: NDArray[np.intp], hi: NDArray[np.intp]) -> NDArray[np.intp]:
    """Core of :func:`connected_component_roots` for edges already oriented ``lo <= hi`` (as ``query_pairs`` gives)."""
    parent = np.arange(n, dtype=np.intp)
    if lo.size == 0:
        return parent
    # First round: every node is its own root, so hooking needs no gathers.
    np.minimum.at(parent, hi, lo)
    i, j = lo, hi
    while True:
        # Compress: parent[x] <= x always holds, so hooking larger roots to smaller ones never makes a cycle.
        # Two pointer jumps per pass (parent[parent[parent[x]]] ...) halve the passes; a root is a fixed point.
        while True:
            grand = parent[parent]
            if (grand == parent).all():
                break
            parent = grand[grand]
        pi, pj = parent[i], parent[j]
        # Integer positions, not a boolean mask: four gathers by index beat four boolean selections.
        open_edges = np.flatnonzero(pi != pj)
        if open_edges.size == 0:
            return parent
        i, j, pi, pj = i[open_edges], j[open_edges], pi[open_edges], pj[open_edges]
        np.minimum.at(parent, np.maximum(pi, pj), np.minimum(pi, pj))


def euclidean_cluster_labels(
    points: ArrayLike,
    tolerance: float,
    *,
    min_points: int = 1,
    max_points: int | None = None,
) -> tuple[NDArray[np.intp], int]:
    """Euclidean clustering of points (N, 3) [m] → (labels (N,), n_clusters).

    Two points are neighbours when their distance is ≤ ``tolerance`` [m]; clusters are the connected
    components of that graph. Kept clusters (``min_points ≤ size ≤ max_points``) are labelled
    ``0 .. n_clusters-1`` by decreasing size (ties: lowest first point index first); points of
    discarded clusters get label -1.
    """
    pts = check_points("points", points)
    tol = check_positive("tolerance", tolerance)
    lo = check_int_at_least("min_points", min_points, 1)
    hi = pts.shape[0] if max_points is None else check_int_at_least("max_points", max_points, 1)
    if hi < lo:
        raise ValueError(f"max_points must be >= min_points={lo}, got {max_points!r}")
    return _euclidean_cluster_labels(pts, tol, lo, hi)


def _euclidean_cluster_labels(pts: NDArray[np.float64], tol: float, lo: int, hi: int) -> tuple[NDArray[np.intp], int]:
    """Unchecked core of :func:`euclidean_cluster_labels`."""
    n = pts.shape[0]
    if n == 0:
        return np.empty(0, dtype=np.intp), 0
    pairs = neighbour_pairs(pts, tol)
    return labels_from_pairs(n, pairs[:, 0], pairs[:, 1], lo, hi)


def neighbour_pairs(pts: NDArray[np.float64], tol: float) -> NDArray[np.intp]:
    """Rows (i, j), i < j, of all point pairs at distance ≤ ``tol`` (``cKDTree.query_pairs``; releases the GIL)."""
    return cKDTree(pts).query_pairs(tol, output_type="ndarray")


def labels_from_pairs(n: int, i: NDArray[np.intp], j: NDArray[np.intp], lo: int, hi: int) -> tuple[NDArray[np.intp], int]:
    """Cluster labels (n,) and count from neighbour edges oriented ``i <= j`` (in any order), as in
    :func:`euclidean_cluster_labels`. The partition (and hence the labels) does not depend on edge order."""
    if n == 0:
        return np.empty(0, dtype=np.intp), 0
    roots = _component_roots(n, i, j)
    # Roots are the smallest index of each component: numbering them in increasing order gives
    # components ordered by their first point, and a stable sort on size keeps that as tie rule.
    is_root = roots == np.arange(n)
    comp_of_root = np.cumsum(is_root) - 1
    comp = comp_of_root[roots]
    n_comp = int(comp_of_root[-1]) + 1
    sizes = np.bincount(comp, minlength=n_comp)
    order = np.argsort(-sizes, kind="stable")
    keep = order[(sizes[order] >= lo) & (sizes[order] <= hi)]
    remap = np.full(n_comp, -1, dtype=np.intp)
    remap[keep] = np.arange(keep.size)
    return remap[comp], int(keep.size)


def euclidean_clusters(
    points: ArrayLike,
    tolerance: float,
    *,
    min_points: int = 1,
    max_points: int | None = None,
) -> list[NDArray[np.intp]]:
    """Like :func:`euclidean_cluster_labels` but return one sorted index array per kept cluster, largest first."""
    labels, n_clusters = euclidean_cluster_labels(points, tolerance, min_points=min_points, max_points=max_points)
    order = np.argsort(labels, kind="stable")
    bounds = np.searchsorted(labels[order], np.arange(n_clusters + 1))
    return [order[bounds[k] : bounds[k + 1]] for k in range(n_clusters)]


def cluster_centroids(points: NDArray[np.float64], labels: NDArray[np.intp], n_clusters: int) -> NDArray[np.float64]:
    """Centroids (n_clusters, 3) [m; frame of ``points``] of labelled points (label -1 ignored)."""
    kept = labels >= 0
    lab = labels[kept]
    counts = np.bincount(lab, minlength=n_clusters).astype(np.float64)
    out = np.empty((n_clusters, 3))
    for k in range(3):
        out[:, k] = np.bincount(lab, weights=points[kept, k], minlength=n_clusters)
    return out / np.maximum(counts, 1.0)[:, None]


def nearest_cluster(
    points: ArrayLike,
    labels: ArrayLike,
    n_clusters: int,
    p_reference: ArrayLike,
    *,
    mode: Literal["centroid", "point"] = "centroid",
) -> tuple[int, float]:
    """Cluster nearest to ``p_reference`` (3,) [m; frame of ``points``] → (label, distance [m]).

    ``mode="centroid"`` (default) compares cluster centroids; ``mode="point"`` compares each cluster's
    closest point. Returns (-1, inf) when there is no cluster.
    """
    pts = np.asarray(points, dtype=np.float64)
    lab = np.asarray(labels)
    ref = check_vector("p_reference", p_reference, 3)
    if n_clusters <= 0:
        return -1, float("inf")
    if mode == "centroid":
        d = np.linalg.norm(cluster_centroids(pts, lab, n_clusters) - ref, axis=1)
    elif mode == "point":
        kept = lab >= 0
        dist = np.linalg.norm(pts[kept] - ref, axis=1)
        d = np.full(n_clusters, np.inf)
        np.minimum.at(d, lab[kept], dist)
    else:
        raise ValueError(f"mode must be 'centroid' or 'point', got {mode!r}")
    best = int(np.argmin(d))
    return best, float(d[best])
