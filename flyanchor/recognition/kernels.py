"""Compiled (numba) kernels of the recognition chain.

Per-box front end (:func:`.segment.start_segment_boxes`):

* :func:`backproject_windows` — valid depth pixels of several pixel windows → points (N, 3) [m; camera
  optical frame], the loop of :func:`.cloud.backproject_window` over all windows at once.
* :func:`segment_clusters` — the rest of the chain after the camera → world transform: voxel grid
  (:func:`voxel_grid`), Euclidean clustering (:func:`component_roots`: cells one tolerance wide with
  sorted keys instead of a k-d tree, union-find instead of an edge list; :func:`labels_from_roots`),
  cluster centroids, the per-box ranking and the raw points of each box's nearest clusters.
* :func:`count_within` — per query set, the queries that have a point closer than a tolerance (the
  ``cKDTree.query(..., distance_upper_bound=tol)`` count of :func:`.pipeline.connected_outside_fractions`).

Target-frame / anchor steps (:mod:`.target_frame`, :mod:`.anchor_observation`, :func:`.pipeline.box_coverage`):
:func:`column_means`, :func:`centroid_offsets`, :func:`cross_section`, :func:`cylinder_profile`,
:func:`line_rms`, :func:`projected_extent` fuse the elementwise steps and reductions between the BLAS /
LAPACK calls, which stay numpy's.

The numpy / scipy code they replace stays the readable reference (``compiled=False`` on the callers);
``tests/test_recognition_kernels.py`` checks that both give identical results on random clouds and on
rendered frames. The arithmetic is the reference's, operation for operation, so the results agree bit
for bit:

* back-projection ``x = (col + (u0 − cx)) · (z / fx)`` (and y alike), float64 throughout;
* matrix and vector products are not done here: the callers keep numpy's (``points @ R.T + t``, the
  covariance, ``s @ s``: BLAS, whose rounding a loop would not reproduce on every machine);
* voxel keys ``floor(p / voxel)`` as :func:`.clustering.voxel_keys`, voxels ordered by key, voxel and
  cluster centroids summed in input order (``np.bincount``'s order) and then divided by the count;
* neighbour test ``(dx² + dy²) + dz² ≤ tol²``, the squared distance scipy's k-d tree computes
  (``sqeuclidean_distance_double``: 0 + dx² + dy² + dz², left to right); ``count_within`` uses its
  strict ``< tol²`` of ``query`` with ``distance_upper_bound``;
* distances ``sqrt((dx² + dy²) + dz²)``, the order in which ``np.linalg.norm(..., axis=1)`` sums a row;
* ``mean(axis=0)`` of (N, 3) points adds the rows one by one; the mean of a 1-D array is numpy's
  pairwise sum (:func:`pairwise_sum`) divided by N.

The only possible differences come from scipy's tree pruning, which compares rectangle bounds
(computed with their own rounding) with ``tol²``: a pair whose squared distance lies within a few
ulps of ``tol²`` may be classified differently by the two. Neither the tests nor the benchmark frames
have such a pair.

Kernels are compiled on first use and cached next to this file (``cache=True``; a cold compile of all
of them takes ≈ 30 s of CPU, once per machine; :func:`warm_up` does it at start-up). ``nogil=True``:
:class:`.pipeline.Recogniser` runs one on its worker thread while the caller runs another. Arrays
returned by numba carry their own float64 dtype instance; the callers view them as numpy's
``float64`` so that results (and their pickles) are exactly the reference's.
Shapes: N points, V voxels, M boxes / windows. Units SI; positions [m].
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

from flyanchor.numeric_kernels import pairwise_sum

#: A neighbour cell is this factor wider than the tolerance, so that two points within
#: the tolerance (as rounded) always fall in the same or adjacent cells despite the rounding of
#: ``p / cell``; valid while ``|p| / cell`` stays below :data:`MAX_CELL_INDEX`.
CELL_MARGIN = 1.0 + 1e-6

#: Largest ``|p| / cell`` [-] for which :data:`CELL_MARGIN` covers the rounding of the cell index
#: (≈ 2⁻⁵² · index ≪ 1e-6); beyond it the kernels report failure and the callers use the reference.
MAX_CELL_INDEX = 1.0e9

#: Voxel grids with this many cells or more cannot be keyed in an int64 (as in
#: :func:`.clustering.voxel_keys`); :func:`segment_clusters` reports failure for them.
MAX_VOXEL_KEYS = 2.0**62

@njit(cache=True, nogil=True)
def backproject_windows(depth: NDArray, windows: NDArray[np.int64], cx: float, cy: float, fx: float, fy: float,
                        scale: float, min_range_m: float, max_range_m: float,
                        ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Valid pixels of each window ``depth[v0:v1, u0:u1]`` → (points (N, 3) [m; camera optical frame], counts (M,)).

    ``depth`` (H, W) any real dtype, read as float64 times ``scale`` [m per unit] (1.0 for metres);
    ``windows`` (M, 4) int64 rows (u0, v0, u1, v1) inside the image; intrinsics ``cx, cy, fx, fy`` [px].
    A pixel is valid when ``0 < z``, ``min_range_m ≤ z ≤ max_range_m`` and z is finite (NaN fails every
    comparison). Points come window after window, each in row-major pixel order, as the concatenation
    of :func:`.cloud.backproject_window` over the windows.
    """
    m = windows.shape[0]
    total = 0
    for k in range(m):
        total += max(windows[k, 2] - windows[k, 0], 0) * max(windows[k, 3] - windows[k, 1], 0)
    out = np.empty((total, 3))
    counts = np.zeros(m, dtype=np.int64)
    n = 0
    for k in range(m):
        u0, v0, u1, v1 = windows[k, 0], windows[k, 1], windows[k, 2], windows[k, 3]
        off_u = u0 - cx
        off_v = v0 - cy
        start = n
        for r in range(v1 - v0):
            row_v = r + off_v
            for c in range(u1 - u0):
                z = np.float64(depth[v0 + r, u0 + c]) * scale
                if z > 0.0 and z >= min_range_m and z <= max_range_m and z != np.inf:
                    out[n, 0] = (c + off_u) * (z / fx)
                    out[n, 1] = row_v * (z / fy)
                    out[n, 2] = z
                    n += 1
        counts[k] = n - start
    return out[:n], counts


@njit(cache=True, nogil=True)
def _max_abs(p: NDArray[np.float64]) -> float:
    """Largest |coordinate| of points (N, 3) (0 for none)."""
    out = 0.0
    for i in range(p.shape[0]):
        for k in range(3):
            out = max(out, abs(p[i, k]))
    return out


@njit(cache=True, nogil=True)
def _find(parent: NDArray[np.int64], x: int) -> int:
    """Root of ``x`` in the union-find forest ``parent``, halving the path on the way (no store when
    ``x`` is a root or a root's child, the common cases)."""
    p = parent[x]
    while p != x:
        g = parent[p]
        if g == p:
            return p
        parent[x] = g
        x = g
        p = parent[x]
    return x


@njit(cache=True, nogil=True)
def radix_argsort(keys: NDArray[np.int64]) -> NDArray[np.int64]:
    """Stable argsort (N,) of non-negative int64 ``keys`` (N,): LSD radix sort, 11 bits a pass, as many
    passes as the largest key needs (4 for the ≈ 40-bit keys of a few boxes)."""
    n = keys.shape[0]
    order = np.arange(n, dtype=np.int64)
    top = 0
    for i in range(n):
        top = max(top, keys[i])
    if n < 2 or top == 0:
        return order
    k = keys.copy()
    order_tmp = np.empty(n, dtype=np.int64)
    k_tmp = np.empty(n, dtype=np.int64)
    count = np.empty(2049, dtype=np.int64)
    shift = 0
    while (top >> shift) > 0:
        count[:] = 0
        for i in range(n):
            count[((k[i] >> shift) & 2047) + 1] += 1
        for d in range(2048):
            count[d + 1] += count[d]
        for i in range(n):
            d = (k[i] >> shift) & 2047
            j = count[d]
            order_tmp[j] = order[i]
            k_tmp[j] = k[i]
            count[d] = j + 1
        order, order_tmp = order_tmp, order
        k, k_tmp = k_tmp, k
        shift += 11
    return order


@njit(cache=True, nogil=True)
def _sorted_cells(p: NDArray[np.float64], inv_cell: float,
                  ) -> tuple[bool, NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], NDArray[np.int64],
                             NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """Points (N ≥ 1, 3) [m] binned into cells of edge ``1 / inv_cell`` [m] and sorted by cell.

    Returns (ok, lo (3,) and hi (3,) the integer cell bounds, dims (3,) of the keyed grid (one empty
    cell of padding on each side, so that a ±1 offset never carries into the next axis), order (N,)
    the points in cell order, cell_key (C,) the increasing keys ``((x − lo_x + 1)·dims_y + y − lo_y + 1)·dims_z + z − lo_z + 1``
    of the occupied cells, then start (C+1,) and the coordinates in cell order (N, 3): the points of
    cell c are at positions ``start[c]:start[c+1]``). ``ok`` is False (the rest unset) when the grid
    cannot be keyed in an int64.
    """
    n = p.shape[0]
    cells = np.empty((n, 3), dtype=np.int64)
    lo = np.empty(3, dtype=np.int64)
    hi = np.empty(3, dtype=np.int64)
    for i in range(n):
        for k in range(3):
            c = np.int64(math.floor(p[i, k] * inv_cell))
            cells[i, k] = c
            if i == 0 or c < lo[k]:
                lo[k] = c
            if i == 0 or c > hi[k]:
                hi[k] = c
    dims = np.empty(3, dtype=np.int64)
    for k in range(3):
        dims[k] = hi[k] - lo[k] + 3
    empty = np.empty(0, dtype=np.int64)
    if float(dims[0]) * float(dims[1]) * float(dims[2]) >= MAX_VOXEL_KEYS:
        return False, lo, hi, dims, empty, empty, empty, np.empty((0, 3))
    keys = np.empty(n, dtype=np.int64)
    for i in range(n):
        keys[i] = (((cells[i, 0] - lo[0] + 1) * dims[1] + (cells[i, 1] - lo[1] + 1)) * dims[2]
                   + (cells[i, 2] - lo[2] + 1))
    order = radix_argsort(keys)
    sorted_p = np.empty((n, 3))
    cell_key = np.empty(n, dtype=np.int64)
    start = np.empty(n + 1, dtype=np.int64)
    n_cells = 0
    for s in range(n):
        i = order[s]
        sorted_p[s, 0], sorted_p[s, 1], sorted_p[s, 2] = p[i, 0], p[i, 1], p[i, 2]
        if s == 0 or keys[i] != cell_key[n_cells - 1]:
            cell_key[n_cells] = keys[i]
            start[n_cells] = s
            n_cells += 1
    start[n_cells] = n
    return True, lo, hi, dims, order, cell_key[:n_cells], start[:n_cells + 1], sorted_p


@njit(cache=True, nogil=True)
def _link_pairs(parent: NDArray[np.int64], xs: NDArray[np.float64], ys: NDArray[np.float64], zs: NDArray[np.float64],
                a0: int, a1: int, b0: int, b1: int, same: bool, tol2: float) -> None:
    """Link in ``parent`` every pair (i in a0:a1, j in b0:b1; j > i when ``same``, the two ranges being
    one cell) at squared distance ``(dx² + dy²) + dz² ≤ tol2``; pairs already in one component are skipped."""
    for i in range(a0, a1):
        ri = _find(parent, i)
        xi, yi, zi = xs[i], ys[i], zs[i]
        for j in range(i + 1 if same else b0, b1):
            if parent[j] == ri:  # the common case, without the rest of the find
                continue
            rj = _find(parent, j)
            if ri == rj:
                continue
            ex = xi - xs[j]
            ey = yi - ys[j]
            ez = zi - zs[j]
            if (ex * ex + ey * ey) + ez * ez <= tol2:
                if ri < rj:
                    parent[rj] = ri
                else:
                    parent[ri] = rj
                    ri = rj


@njit(cache=True, nogil=True)
def _any_pair_within(xs: NDArray[np.float64], ys: NDArray[np.float64], zs: NDArray[np.float64], a0: int, a1: int,
                     b0: int, b1: int, tol2: float) -> bool:
    """Whether some pair (i in a0:a1, j in b0:b1) lies at squared distance ``(dx² + dy²) + dz² ≤ tol2``."""
    for i in range(a0, a1):
        xi, yi, zi = xs[i], ys[i], zs[i]
        for j in range(b0, b1):
            ex = xi - xs[j]
            ey = yi - ys[j]
            ez = zi - zs[j]
            if (ex * ex + ey * ey) + ez * ez <= tol2:
                return True
    return False


@njit(cache=True, nogil=True)
def _one_root(parent: NDArray[np.int64], a0: int, a1: int) -> bool:
    """Whether the positions a0:a1 (a0 < a1) are all in one component."""
    r = _find(parent, a0)
    for i in range(a0 + 1, a1):
        if _find(parent, i) != r:
            return False
    return True


@njit(cache=True, nogil=True)
def component_roots(p: NDArray[np.float64], tol: float) -> tuple[bool, NDArray[np.int64]]:
    """Connected components of the graph joining points (N, 3) [m] at squared distance
    ``(dx² + dy²) + dz² ≤ tol²`` → (ok, (N,) the smallest point index of each point's component), what
    :func:`.clustering.connected_component_roots` gives for the edges of ``neighbour_pairs``.

    Points are binned into cells slightly wider than ``tol`` (:data:`CELL_MARGIN`) and sorted by a
    linear cell key (:func:`_sorted_cells`); merge walks over the sorted keys find each cell's occupied
    neighbours among the 13 offsets after (0, 0, 0) in (dx, dy, dz) order. Each cell is compared with
    itself and those neighbours; pairs already in one component are skipped, the others within the
    tolerance link their roots (union-find). The partition does not depend on the order of the links;
    each component's root is then its smallest index. ``ok`` is False (no roots) when
    ``max |p| / tol`` reaches :data:`MAX_CELL_INDEX` or the cell grid cannot be keyed in an int64.
    """
    n = p.shape[0]
    if n < 2:
        return True, np.arange(n, dtype=np.int64)
    if _max_abs(p) >= MAX_CELL_INDEX * tol:
        return False, np.empty(0, dtype=np.int64)
    tol2 = tol * tol
    ok, _, _, dims, order, cell_key, start, sp = _sorted_cells(p, 1.0 / (tol * CELL_MARGIN))
    if not ok:
        return False, np.empty(0, dtype=np.int64)
    n_cells = cell_key.shape[0]
    dy, dz = dims[1], dims[2]
    xs, ys, zs = sp[:, 0].copy(), sp[:, 1].copy(), sp[:, 2].copy()
    # Occupied neighbour cells among the 13 offsets after (0, 0, 0) in (dx, dy, dz) order (-1: empty).
    # Cells of one (x, y) column are consecutive in key order, by z: (0, 0, +1) is the next cell or
    # none, and each of the columns (0, +1), (+1, -1), (+1, 0), (+1, +1) takes one merge walk over the
    # sorted keys (keys + a fixed step are sorted too) to its dz = -1 key, then at most 3 cells.
    nbr = np.full((n_cells, 13), -1, dtype=np.int64)
    for c in range(n_cells - 1):
        if cell_key[c + 1] == cell_key[c] + 1:
            nbr[c, 0] = c + 1
    for col in range(4):
        ddx = 0 if col == 0 else 1
        ddy = 1 if col == 0 else col - 2
        step = (ddx * dy + ddy) * dz - 1
        j = 0
        for c in range(n_cells):
            target = cell_key[c] + step
            while j < n_cells and cell_key[j] < target:
                j += 1
            if j == n_cells:
                break
            for t in range(j, min(j + 3, n_cells)):
                dk = cell_key[t] - target
                if dk > 2:
                    break
                nbr[c, 1 + 3 * col + dk] = t
    # Union-find over the cell-ordered positions (contiguous coordinates, no indirection in the pair
    # loops). Cells are taken in decreasing key order, each with itself and then with its neighbours
    # of larger key, which are done already: of two cells whose points are each in one component
    # ("uniform"), one link joins them whole, so their pairs are only searched until it is found.
    parent = np.arange(n, dtype=np.int64)
    uniform = np.zeros(n_cells, dtype=np.bool_)
    for c in range(n_cells - 1, -1, -1):
        a0, a1 = start[c], start[c + 1]
        _link_pairs(parent, xs, ys, zs, a0, a1, a0, a1, True, tol2)
        uniform[c] = _one_root(parent, a0, a1)
        for o in range(13):
            nb = nbr[c, o]
            if nb < 0:
                continue
            b0, b1 = start[nb], start[nb + 1]
            if uniform[c] and uniform[nb]:
                ra, rb = _find(parent, a0), _find(parent, b0)
                if ra != rb and _any_pair_within(xs, ys, zs, a0, a1, b0, b1, tol2):
                    parent[max(ra, rb)] = min(ra, rb)
            else:
                _link_pairs(parent, xs, ys, zs, a0, a1, b0, b1, False, tol2)
        if not uniform[c]:
            uniform[c] = _one_root(parent, a0, a1)
    # Component root = its smallest original index.
    smallest = np.full(n, n, dtype=np.int64)
    for s in range(n):
        r = _find(parent, s)
        smallest[r] = min(smallest[r], order[s])
    roots = np.empty(n, dtype=np.int64)
    for s in range(n):
        roots[order[s]] = smallest[_find(parent, s)]
    return True, roots


@njit(cache=True, nogil=True)
def labels_from_roots(roots: NDArray[np.int64], lo: int, hi: int) -> tuple[NDArray[np.int64], int]:
    """Cluster labels (N,) and count from component roots (N,) (smallest index of each component),
    as :func:`.clustering.labels_from_pairs`: kept components (``lo ≤ size ≤ hi``) numbered by
    decreasing size, ties by smallest index; -1 for the others."""
    n = roots.shape[0]
    comp_of_root = np.empty(n, dtype=np.int64)
    n_comp = 0
    for i in range(n):
        if roots[i] == i:
            comp_of_root[i] = n_comp
            n_comp += 1
    comp = np.empty(n, dtype=np.int64)
    sizes = np.zeros(n_comp, dtype=np.int64)
    for i in range(n):
        comp[i] = comp_of_root[roots[i]]
        sizes[comp[i]] += 1
    order = np.argsort(-sizes, kind="mergesort")
    remap = np.full(n_comp, -1, dtype=np.int64)
    n_kept = 0
    for r in range(n_comp):
        c = order[r]
        if lo <= sizes[c] <= hi:
            remap[c] = n_kept
            n_kept += 1
    labels = np.empty(n, dtype=np.int64)
    for i in range(n):
        labels[i] = remap[comp[i]]
    return labels, n_kept


@njit(cache=True, nogil=True)
def voxel_grid(p: NDArray[np.float64], voxel_size: float,
               ) -> tuple[bool, NDArray[np.float64], NDArray[np.int64]]:
    """Voxel centroids of points (N, 3) [m] → (ok, centroids (V, 3) [m] ordered by voxel key, inverse (N,)),
    as :func:`.clustering.voxel_downsample` with ``return_inverse``. ``ok`` is False (and the arrays
    empty) when the grid has :data:`MAX_VOXEL_KEYS` cells or more (the reference then falls back to
    a row-unique; the callers use the reference)."""
    n = p.shape[0]
    if n == 0:
        return True, np.empty((0, 3)), np.empty(0, dtype=np.int64)
    inv = 1.0 / voxel_size
    pmin = np.empty(3)
    pmax = np.empty(3)
    for k in range(3):
        pmin[k] = p[0, k]
        pmax[k] = p[0, k]
    for i in range(1, n):
        for k in range(3):
            v = p[i, k]
            if v < pmin[k]:
                pmin[k] = v
            if v > pmax[k]:
                pmax[k] = v
    lo = np.empty(3)
    dims = np.empty(3, dtype=np.int64)
    for k in range(3):
        lo[k] = math.floor(pmin[k] * inv)
        dims[k] = np.int64(math.floor(pmax[k] * inv) - lo[k] + 1.0)
    if float(dims[0]) * float(dims[1]) * float(dims[2]) >= MAX_VOXEL_KEYS:
        return False, np.empty((0, 3)), np.empty(0, dtype=np.int64)
    keys = np.empty(n, dtype=np.int64)
    for i in range(n):
        c0 = np.int64(math.floor(p[i, 0] * inv) - lo[0])
        c1 = np.int64(math.floor(p[i, 1] * inv) - lo[1])
        c2 = np.int64(math.floor(p[i, 2] * inv) - lo[2])
        keys[i] = (c0 * dims[1] + c1) * dims[2] + c2
    order = radix_argsort(keys)
    inverse = np.empty(n, dtype=np.int64)
    g = -1
    prev = keys[order[0]] - 1
    for s in range(n):
        i = order[s]
        if keys[i] != prev:
            g += 1
            prev = keys[i]
        inverse[i] = g
    n_vox = g + 1
    sums = np.zeros((n_vox, 3))
    counts = np.zeros(n_vox)
    for i in range(n):
        v = inverse[i]
        sums[v, 0] += p[i, 0]
        sums[v, 1] += p[i, 1]
        sums[v, 2] += p[i, 2]
        counts[v] += 1.0
    for v in range(n_vox):
        for k in range(3):
            sums[v, k] /= counts[v]
    return True, sums, inverse


@njit(cache=True, nogil=True)
def _rank_clusters(dist: NDArray[np.float64], box_of_cluster: NDArray[np.int64], m: int, n_candidates: int,
                   ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """Per box, its clusters (labels ascending) stably sorted by ``dist`` → (n_clusters_per_box (M,),
    cand_start (M+1,), cand (C,)): the first ``n_candidates`` of box k are ``cand[cand_start[k]:cand_start[k+1]]``."""
    n_clusters = dist.shape[0]
    per_box = np.zeros(m, dtype=np.int64)
    for c in range(n_clusters):
        per_box[box_of_cluster[c]] += 1
    first = np.zeros(m + 1, dtype=np.int64)
    for k in range(m):
        first[k + 1] = first[k] + per_box[k]
    fill = first[:m].copy()
    by_box = np.empty(n_clusters, dtype=np.int64)
    for c in range(n_clusters):
        b = box_of_cluster[c]
        by_box[fill[b]] = c
        fill[b] += 1
    cand_start = np.zeros(m + 1, dtype=np.int64)
    for k in range(m):
        cand_start[k + 1] = cand_start[k] + min(per_box[k], n_candidates)
    cand = np.empty(cand_start[m], dtype=np.int64)
    for k in range(m):
        mine = by_box[first[k]:first[k + 1]]
        ranked = mine[np.argsort(dist[mine], kind="mergesort")]
        for r in range(cand_start[k + 1] - cand_start[k]):
            cand[cand_start[k] + r] = ranked[r]
    return per_box, cand_start, cand


@njit(cache=True, nogil=True)
def segment_clusters(points_world: NDArray[np.float64], counts: NDArray[np.int64], separation: float,
                     voxel_size: float, tol: float, min_points: int, max_points: int, p_camera: NDArray[np.float64],
                     centroid_mode: bool, n_candidates: int,
                     ) -> tuple[bool, NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], NDArray[np.float64],
                                NDArray[np.int64], NDArray[np.float64]]:
    """Shared voxel grid + Euclidean clustering + nearest-cluster ranking of M boxes (the numpy chain of
    :func:`.segment.start_segment_boxes` after the world transform, in one call).

    ``points_world`` (N, 3) [m; world]: the clouds of the boxes one after the other, ``counts`` (M,) points
    per box. Box k's points are shifted by ``k · separation`` [m] along x before the voxel grid (a whole
    number of voxels), ``voxel_size``, ``tol`` [m], cluster sizes ``min_points..max_points`` [voxels],
    ``p_camera`` (3,) [m; world]; ``centroid_mode``: cluster distance from its centroid (else from its
    nearest voxel); ``n_candidates`` ≥ 1 clusters kept per box, nearest first.

    Returns ``(ok, n_voxels (M,), n_clusters (M,), cand_start (M+1,), cand_dist (C,), point_start (C+1,),
    cand_points (P, 3) [m; world])``: candidate j of box k (``cand_start[k] ≤ j < cand_start[k+1]``,
    nearest first) is at distance ``cand_dist[j]`` [m] and has the raw points
    ``cand_points[point_start[j]:point_start[j+1]]`` (input order). ``ok`` is False when the voxel grid
    is too large to key (:data:`MAX_VOXEL_KEYS`) or the coordinates too large for the neighbour cells
    (:data:`MAX_CELL_INDEX`); the caller then runs the reference.
    """
    n = points_world.shape[0]
    m = counts.shape[0]
    box_of_point = np.empty(n, dtype=np.int64)
    shifted = np.empty((n, 3))
    i = 0
    for k in range(m):
        shift = np.float64(k) * separation
        for _ in range(counts[k]):
            box_of_point[i] = k
            shifted[i, 0] = points_world[i, 0] + shift
            shifted[i, 1] = points_world[i, 1]
            shifted[i, 2] = points_world[i, 2]
            i += 1
    fail = (False, np.empty(0, dtype=np.int64), np.empty(0, dtype=np.int64), np.empty(0, dtype=np.int64),
            np.empty(0), np.empty(0, dtype=np.int64), np.empty((0, 3)))
    ok, voxels, inverse = voxel_grid(shifted, voxel_size)
    if not ok:
        return fail
    ok, roots = component_roots(voxels, tol)
    if not ok:
        return fail
    n_vox = voxels.shape[0]
    box_of_voxel = np.empty(n_vox, dtype=np.int64)
    for i in range(n):
        box_of_voxel[inverse[i]] = box_of_point[i]
    n_vox_per_box = np.zeros(m, dtype=np.int64)
    for v in range(n_vox):
        n_vox_per_box[box_of_voxel[v]] += 1
    labels, n_clusters = labels_from_roots(roots, min_points, max_points)

    box_of_cluster = np.full(n_clusters, -1, dtype=np.int64)
    for v in range(n_vox):
        if labels[v] >= 0:
            box_of_cluster[labels[v]] = box_of_voxel[v]
    dist = np.empty(n_clusters)
    if centroid_mode:
        csum = np.zeros((n_clusters, 3))
        ccount = np.zeros(n_clusters)
        for v in range(n_vox):
            c = labels[v]
            if c >= 0:
                csum[c, 0] += voxels[v, 0]
                csum[c, 1] += voxels[v, 1]
                csum[c, 2] += voxels[v, 2]
                ccount[c] += 1.0
        for c in range(n_clusters):
            den = max(ccount[c], 1.0)
            ex = csum[c, 0] / den - np.float64(box_of_cluster[c]) * separation - p_camera[0]
            ey = csum[c, 1] / den - p_camera[1]
            ez = csum[c, 2] / den - p_camera[2]
            dist[c] = math.sqrt((ex * ex + ey * ey) + ez * ez)
    else:
        dist[:] = np.inf
        for v in range(n_vox):
            c = labels[v]
            if c >= 0:
                ex = voxels[v, 0] - np.float64(box_of_voxel[v]) * separation - p_camera[0]
                ey = voxels[v, 1] - p_camera[1]
                ez = voxels[v, 2] - p_camera[2]
                dist[c] = min(dist[c], math.sqrt((ex * ex + ey * ey) + ez * ez))

    per_box, cand_start, cand = _rank_clusters(dist, box_of_cluster, m, n_candidates)
    n_cand = cand.shape[0]
    slot = np.full(n_clusters, -1, dtype=np.int64)
    cand_dist = np.empty(n_cand)
    for j in range(n_cand):
        slot[cand[j]] = j
        cand_dist[j] = dist[cand[j]]
    point_start = np.zeros(n_cand + 1, dtype=np.int64)
    for i in range(n):
        c = labels[inverse[i]]
        if c >= 0 and slot[c] >= 0:
            point_start[slot[c] + 1] += 1
    for j in range(n_cand):
        point_start[j + 1] += point_start[j]
    fill = point_start[:n_cand].copy()
    cand_points = np.empty((point_start[n_cand], 3))
    for i in range(n):
        c = labels[inverse[i]]
        if c >= 0 and slot[c] >= 0:
            j = fill[slot[c]]
            cand_points[j, 0] = points_world[i, 0]
            cand_points[j, 1] = points_world[i, 1]
            cand_points[j, 2] = points_world[i, 2]
            fill[slot[c]] += 1
    return True, n_vox_per_box, per_box, cand_start, cand_dist, point_start, cand_points


@njit(cache=True, nogil=True)
def count_within(points: NDArray[np.float64], queries: NDArray[np.float64], query_start: NDArray[np.int64],
                 tol: float) -> tuple[bool, NDArray[np.int64]]:
    """Per query set, how many queries have a point at squared distance ``(dx² + dy²) + dz² < tol²``.

    ``points`` (N, 3) [m], ``queries`` (Q, 3) [m; same frame] with set s being
    ``queries[query_start[s]:query_start[s+1]]`` (``query_start`` (S+1,)), ``tol`` [m] > 0. Queries
    outside the points' bounding box grown by 2 tol are skipped (fl(dx²) ≤ the rounded squared
    distance, so they have no point within tol); for the others, the points are binned as in
    :func:`component_roots` and the occupied cells around the query's cell are found by binary search
    of the sorted keys, once per run of consecutive queries in one cell (pixels of an image row).
    Returns (ok, counts (S,)); ``ok`` is False when the coordinates are too large for the cells
    (:data:`MAX_CELL_INDEX`), and the caller uses the reference.
    """
    n_sets = query_start.shape[0] - 1
    counts = np.zeros(n_sets, dtype=np.int64)
    if points.shape[0] == 0 or queries.shape[0] == 0:
        return True, counts
    limit = MAX_CELL_INDEX * tol
    if _max_abs(points) >= limit or _max_abs(queries) >= limit:
        return False, counts
    box_lo = np.empty(3)
    box_hi = np.empty(3)
    for k in range(3):
        box_lo[k] = points[0, k]
        box_hi[k] = points[0, k]
    for j in range(points.shape[0]):
        for k in range(3):
            box_lo[k] = min(box_lo[k], points[j, k])
            box_hi[k] = max(box_hi[k], points[j, k])
    for k in range(3):
        box_lo[k] -= 2.0 * tol
        box_hi[k] += 2.0 * tol
    inside = np.zeros(queries.shape[0], dtype=np.bool_)
    any_inside = False
    for q in range(queries.shape[0]):
        if (box_lo[0] <= queries[q, 0] <= box_hi[0] and box_lo[1] <= queries[q, 1] <= box_hi[1]
                and box_lo[2] <= queries[q, 2] <= box_hi[2]):
            inside[q] = True
            any_inside = True
    if not any_inside:
        return True, counts
    tol2 = tol * tol
    inv_cell = 1.0 / (tol * CELL_MARGIN)
    ok, lo, hi, dims, _, cell_key, start, sp = _sorted_cells(points, inv_cell)
    if not ok:
        return False, counts
    near = np.empty(27, dtype=np.int64)  # occupied cells around the current query cell
    n_near = 0
    px, py, pz = np.int64(0), np.int64(0), np.int64(0)
    have = False
    for s in range(n_sets):
        for q in range(query_start[s], query_start[s + 1]):
            if not inside[q]:
                continue
            qx, qy, qz = queries[q, 0], queries[q, 1], queries[q, 2]
            ix = np.int64(math.floor(qx * inv_cell))
            iy = np.int64(math.floor(qy * inv_cell))
            iz = np.int64(math.floor(qz * inv_cell))
            if not (have and ix == px and iy == py and iz == pz):
                n_near = 0
                for cx in range(max(ix - 1, lo[0]), min(ix + 1, hi[0]) + 1):
                    for cy in range(max(iy - 1, lo[1]), min(iy + 1, hi[1]) + 1):
                        z0, z1 = max(iz - 1, lo[2]), min(iz + 1, hi[2])
                        if z0 > z1:
                            continue
                        base = ((cx - lo[0] + 1) * dims[1] + (cy - lo[1] + 1)) * dims[2] - lo[2] + 1
                        c = np.searchsorted(cell_key, base + z0)
                        while c < cell_key.shape[0] and cell_key[c] <= base + z1:
                            near[n_near] = c
                            n_near += 1
                            c += 1
                px, py, pz, have = ix, iy, iz, True
            hit = False
            for t in range(n_near):
                c = near[t]
                for u in range(start[c], start[c + 1]):
                    ex = sp[u, 0] - qx
                    ey = sp[u, 1] - qy
                    ez = sp[u, 2] - qz
                    if (ex * ex + ey * ey) + ez * ez < tol2:
                        hit = True
                        break
                if hit:
                    break
            if hit:
                counts[s] += 1
    return True, counts


# --------------------------------------------------------------------------------------------------
# Target frame / anchor position steps (:mod:`.target_frame`, :mod:`.anchor_observation`).
#
# The BLAS / LAPACK steps (covariance, eigenvectors, projections, dot products) stay in numpy; these
# kernels fuse the elementwise chains and reductions between them. Sums follow numpy's own order:
# ``mean(axis=0)`` of an (N, 3) array adds the rows one by one, ``mean`` of a 1-D array is the
# pairwise sum of :func:`pairwise_sum`.
# --------------------------------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def column_means(pts: NDArray[np.float64]) -> NDArray[np.float64]:
    """Mean (3,) of points (N ≥ 1, 3) as ``pts.mean(axis=0)``: rows added one by one, then / N."""
    n = pts.shape[0]
    out = np.zeros(3)
    for i in range(n):
        out[0] += pts[i, 0]
        out[1] += pts[i, 1]
        out[2] += pts[i, 2]
    for k in range(3):
        out[k] /= n
    return out


@njit(cache=True, nogil=True)
def centroid_offsets(pts: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(centroid (3,), pts − centroid (N, 3)) of points (N ≥ 1, 3) [m], as ``pts.mean(axis=0)`` and the difference."""
    c = column_means(pts)
    rel = np.empty_like(pts)
    for i in range(pts.shape[0]):
        rel[i, 0] = pts[i, 0] - c[0]
        rel[i, 1] = pts[i, 1] - c[1]
        rel[i, 2] = pts[i, 2] - c[2]
    return c, rel


@njit(cache=True, nogil=True)
def cross_section(local: NDArray[np.float64], v0: float, v1: float, k_lo: int, k_hi: int,
                  ) -> tuple[NDArray[np.float64], NDArray[np.float64], float, float, float]:
    """Cross-section coordinates of points ``local`` (N, 3) [m; target axes (x, y, z), relative to the
    centroid] for the unit viewing direction (v0, v1) in the (x, z) plane → (s (N,) lateral [m],
    d (N,) along the view [m], min s, max s, visible length [m] = order statistic ``k_hi`` − ``k_lo``
    of y): ``s = z·v0 − x·v1``, ``d = x·v0 + z·v1``."""
    n = local.shape[0]
    s = np.empty(n)
    d = np.empty(n)
    along = np.empty(n)
    for i in range(n):
        a, b = local[i, 0], local[i, 2]
        s[i] = b * v0 - a * v1
        d[i] = a * v0 + b * v1
        along[i] = local[i, 1]
    s_min, s_max = s[0], s[0]
    for i in range(1, n):
        s_min = min(s_min, s[i])
        s_max = max(s_max, s[i])
    part = np.partition(along, np.array([k_lo, k_hi]))
    return s, d, s_min, s_max, part[k_hi] - part[k_lo]


@njit(cache=True, nogil=True)
def cylinder_profile(s: NDArray[np.float64], d: NDArray[np.float64], r_sil: float, s_mid: float,
                     ) -> tuple[float, float, float, NDArray[np.float64]]:
    """Depth profile of a cross-section (s, d) (N,) [m] against a cylinder of radius ``r_sil`` [m]
    centred at lateral ``s_mid`` [m] → (depth of its axis = mean(d + bulge), RMS residual about it,
    mean(d), d − mean(d) (N,)), bulge = √max(r² − (s − s_mid)², 0)."""
    n = s.shape[0]
    r2 = r_sil * r_sil
    axis_d = np.empty(n)
    for i in range(n):
        sc = s[i] - s_mid
        axis_d[i] = d[i] + math.sqrt(max(r2 - sc * sc, 0.0))
    depth_axis = pairwise_sum(axis_d) / n
    for i in range(n):
        e = axis_d[i] - depth_axis
        axis_d[i] = e * e
    cylinder_rms = math.sqrt(pairwise_sum(axis_d) / n)
    d_mean = pairwise_sum(d) / n
    d0 = np.empty(n)
    for i in range(n):
        d0[i] = d[i] - d_mean
    return depth_axis, cylinder_rms, d_mean, d0


@njit(cache=True, nogil=True)
def line_rms(d0: NDArray[np.float64], s: NDArray[np.float64], slope: float) -> float:
    """RMS [m] of ``d0 − slope · s`` (N,) [m]: the residual about the straight profile d = slope · s."""
    n = d0.shape[0]
    sq = np.empty(n)
    for i in range(n):
        e = d0[i] - slope * s[i]
        sq[i] = e * e
    return math.sqrt(pairwise_sum(sq) / n)


@njit(cache=True, nogil=True)
def projected_extent(p_camera: NDArray[np.float64], f: float, axis: int) -> float:
    """max − min [px] over points (N ≥ 1, 3) [m; camera optical frame] of ``f · p[axis] / p[2]``
    (``f`` [px]): the extent of their projections along u (axis 0, f = fx) or v (axis 1, f = fy)."""
    lo = f * p_camera[0, axis] / p_camera[0, 2]
    hi = lo
    for i in range(1, p_camera.shape[0]):
        c = f * p_camera[i, axis] / p_camera[i, 2]
        lo = min(lo, c)
        hi = max(hi, c)
    return hi - lo


def warm_up() -> None:
    """Compile (or load from the cache) every kernel for the argument types the recognisers pass:
    float64, float32 and uint16 depth images, float64 clouds. With a cold cache this takes ≈ 30 s of
    CPU once per machine; a process that must not stall on its first frame calls it at start-up."""
    depth = np.full((4, 4), 2.0)
    window = np.array([[0, 0, 4, 4]], dtype=np.int64)
    for image, scale in ((depth, 1.0), (depth.astype(np.float32), 1.0), ((depth * 1000.0).astype(np.uint16), 0.001)):
        backproject_windows(image, window, 1.5, 1.5, 2.0, 2.0, scale, 0.1, 10.0)
    pts = np.column_stack([np.linspace(1.9, 2.1, 40), np.zeros(40), np.linspace(0.99, 1.01, 40)])
    p_camera = np.zeros(3)
    for centroid_mode in (True, False):
        segment_clusters(pts, np.array([40], dtype=np.int64), 1.0e4, 0.01, 0.03, 1, 100, p_camera, centroid_mode, 2)
    count_within(pts, pts, np.array([0, 40], dtype=np.int64), 0.03)
    column_means(pts)
    _, rel = centroid_offsets(pts)
    s, d, _, _, _ = cross_section(rel, 0.6, 0.8, 1, 38)
    _, _, _, d0 = cylinder_profile(s, d, 0.02, 0.0)
    line_rms(d0, s, 0.1)
    projected_extent(pts, 400.0, 0)
