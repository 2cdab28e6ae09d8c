"""Voxel downsampling, Euclidean clustering and nearest-cluster selection against brute force."""

from __future__ import annotations


import numpy as np
import pytest
from scipy.spatial.distance import cdist

from flyanchor.recognition.clustering import (
    connected_component_roots,
    euclidean_cluster_labels,
    euclidean_clusters,
    nearest_cluster,
    voxel_downsample,
)


def brute_force_components(points: np.ndarray, tol: float) -> list[frozenset[int]]:
    """Reference: flood fill on the O(N²) distance matrix (distance ≤ tol)."""
    adj = cdist(points, points) <= tol
    seen = np.zeros(len(points), dtype=bool)
    comps = []
    for start in range(len(points)):
        if seen[start]:
            continue
        stack, comp = [start], set()
        seen[start] = True
        while stack:
            i = stack.pop()
            comp.add(i)
            for j in np.nonzero(adj[i] & ~seen)[0]:
                seen[j] = True
                stack.append(int(j))
        comps.append(frozenset(comp))
    return comps


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_clusters_equal_radius_graph_components(seed: int) -> None:
    rng = np.random.default_rng(seed)
    pts = rng.uniform(0.0, 1.0, (400, 3))
    tol = 0.09
    ref = brute_force_components(pts, tol)
    got = euclidean_clusters(pts, tol)
    assert set(frozenset(c.tolist()) for c in got) == set(ref)
    assert len(ref) > 5  # the test is not trivially one blob
    sizes = [len(c) for c in got]
    assert sizes == sorted(sizes, reverse=True)


def test_min_max_points_respected() -> None:
    rng = np.random.default_rng(5)
    pts = rng.uniform(0.0, 1.0, (400, 3))
    tol = 0.09
    ref = brute_force_components(pts, tol)
    lo, hi = 3, 40
    expected = {c for c in ref if lo <= len(c) <= hi}
    labels, n = euclidean_cluster_labels(pts, tol, min_points=lo, max_points=hi)
    got = {frozenset(np.nonzero(labels == k)[0].tolist()) for k in range(n)}
    assert got == expected and n == len(expected) > 0
    dropped = set().union(*[c for c in ref if not lo <= len(c) <= hi])
    assert set(np.nonzero(labels == -1)[0].tolist()) == dropped


def test_connected_component_roots_path_and_isolated() -> None:
    # Path 5-3-1-4-0-2 in adversarial index order, plus isolated node 6.
    i = np.array([5, 3, 1, 4, 0])
    j = np.array([3, 1, 4, 0, 2])
    roots = connected_component_roots(7, i, j)
    assert roots.tolist() == [0, 0, 0, 0, 0, 0, 6]


def test_voxel_downsample_equals_brute_force() -> None:
    rng = np.random.default_rng(7)
    pts = rng.normal(0.0, 0.05, (3000, 3)) + [0.3, -1.2, 2.0]
    vs = 0.02
    got, inverse = voxel_downsample(pts, vs, return_inverse=True)
    cells = np.floor(pts / vs).astype(int)
    ref = {}
    for key in {tuple(c) for c in cells}:
        ref[key] = pts[np.all(cells == key, axis=1)].mean(axis=0)
    assert got.shape == (len(ref), 3)
    got_by_cell = {tuple(np.floor(g / vs).astype(int)): g for g in got}
    assert got_by_cell.keys() == ref.keys()
    for key, c in ref.items():
        np.testing.assert_allclose(got_by_cell[key], c, atol=1e-12)
    # Inverse maps every point to its own voxel's centroid.
    np.testing.assert_array_equal(np.floor(got[inverse] / vs).astype(int), cells)


def test_voxel_downsample_errors() -> None:
    with pytest.raises(ValueError, match="voxel_size.*-0.1"):
        voxel_downsample(np.zeros((3, 3)), -0.1)
    with pytest.raises(ValueError, match=r"\(5, 2\)"):
        voxel_downsample(np.zeros((5, 2)), 0.1)
    assert voxel_downsample(np.zeros((0, 3)), 0.1).shape == (0, 3)


def test_cluster_argument_errors() -> None:
    with pytest.raises(ValueError, match="tolerance.*0"):
        euclidean_cluster_labels(np.zeros((3, 3)), 0.0)
    with pytest.raises(ValueError, match="min_points.*0"):
        euclidean_cluster_labels(np.zeros((3, 3)), 0.1, min_points=0)
    with pytest.raises(ValueError, match="max_points.*2"):
        euclidean_cluster_labels(np.zeros((3, 3)), 0.1, min_points=5, max_points=2)
    with pytest.raises(ValueError, match="mode.*'far'"):
        nearest_cluster(np.zeros((3, 3)), np.zeros(3, dtype=int), 1, np.zeros(3), mode="far")  # type: ignore[arg-type]


def test_100k_points_blobs_clustered_exactly() -> None:
    rng = np.random.default_rng(11)
    centres = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.5], [1.0, 1.0, 1.0]])
    sizes = [40_000, 30_000, 20_000, 10_000]
    pts = np.concatenate([rng.uniform(-0.1, 0.1, (n, 3)) + c for n, c in zip(sizes, centres)])
    truth = np.repeat(np.arange(4), sizes)
    perm = rng.permutation(len(pts))
    pts, truth = pts[perm], truth[perm]
    down, inverse = voxel_downsample(pts, 0.01, return_inverse=True)
    labels, n = euclidean_cluster_labels(down, 0.03)
    point_labels = labels[inverse]
    assert n == 4
    # Same partition as the truth, clusters ordered by size (blob 0 largest).
    assert np.array_equal(point_labels, truth)
    # Raw 100k points directly (no voxel grid): still exactly the four blobs.
    labels_raw, n_raw = euclidean_cluster_labels(pts, 0.02, min_points=100)
    assert n_raw == 4 and np.array_equal(labels_raw, truth)


def test_nearest_cluster_centroid_vs_point() -> None:
    # Cluster 0: big, centroid at 2 m but with one point reaching to 0.5 m; cluster 1: compact at 1 m.
    a = np.column_stack([np.linspace(0.5, 3.5, 31), np.zeros(31), np.zeros(31)])
    b = np.array([[1.0, 0.5, 0.0], [1.0, 0.52, 0.0]])
    pts = np.concatenate([a, b])
    labels = np.array([0] * 31 + [1, 1])
    assert nearest_cluster(pts, labels, 2, np.zeros(3))[0] == 1
    assert nearest_cluster(pts, labels, 2, np.zeros(3), mode="point")[0] == 0
    assert nearest_cluster(pts, labels, 0, np.zeros(3)) == (-1, float("inf"))


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_component_roots_fast_path_equals_brute_force_radius_graph(seed: int) -> None:
    """The oriented-edge core (fed by ``query_pairs``) and the public function (any orientation, duplicates)
    both give the smallest index of each brute-force connected component of the radius graph."""
    from scipy.spatial import cKDTree

    from flyanchor.recognition.clustering import _component_roots

    rng = np.random.default_rng(seed)
    # Voxel centroids of a few noisy patches, as in the recogniser (tolerance = 3 voxels).
    raw = np.concatenate([rng.normal(0.0, 0.04, (600, 3)) * [1.0, 1.0, 0.1] + c
                          for c in rng.uniform(-0.3, 0.3, (6, 3))])
    pts = voxel_downsample(raw, 0.01)
    tol = 0.03
    ref = brute_force_components(pts, tol)
    expected = np.empty(len(pts), dtype=np.intp)
    for comp in ref:
        expected[list(comp)] = min(comp)
    pairs = cKDTree(pts).query_pairs(tol, output_type="ndarray")
    assert np.all(pairs[:, 0] < pairs[:, 1])  # the orientation the fast path relies on
    np.testing.assert_array_equal(_component_roots(len(pts), pairs[:, 0], pairs[:, 1]), expected)
    flip = rng.random(len(pairs)) < 0.5
    i = np.where(flip, pairs[:, 1], pairs[:, 0])
    j = np.where(flip, pairs[:, 0], pairs[:, 1])
    dup = rng.integers(0, len(pairs), len(pairs) // 4)
    np.testing.assert_array_equal(
        connected_component_roots(len(pts), np.r_[i, j[dup]], np.r_[j, i[dup]]), expected)
    labels, n = euclidean_cluster_labels(pts, tol)
    assert n == len(ref) > 1
    assert {frozenset(np.nonzero(labels == k)[0].tolist()) for k in range(n)} == set(ref)
    assert connected_component_roots(5, np.empty(0, int), np.empty(0, int)).tolist() == [0, 1, 2, 3, 4]


def test_voxel_keys_match_integer_cells() -> None:
    from flyanchor.recognition.clustering import voxel_keys

    rng = np.random.default_rng(3)
    pts = rng.uniform(-2.0, 3.0, (5000, 3)) + [1.0e4, 0.0, 0.0] * rng.integers(0, 3, (5000, 1))
    vs = 0.01
    cells = np.floor(pts * (1.0 / vs)).astype(np.int64)
    cells -= cells.min(axis=0)
    dims = cells.max(axis=0) + 1
    np.testing.assert_array_equal(voxel_keys(pts, vs), (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_component_roots_random_graphs_equal_scipy(seed: int) -> None:
    """Random sparse graphs, long chains in random index order and duplicate edges: the hook-and-compress
    core returns the smallest index of each scipy connected component."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    rng = np.random.default_rng(seed)
    n = 3000
    perm = rng.permutation(n)
    chain_i, chain_j = perm[:-1][: n // 2], perm[1:][: n // 2]  # one long path over half the nodes
    rand_i, rand_j = rng.integers(0, n, 1500), rng.integers(0, n, 1500)
    i = np.r_[chain_i, rand_i, rand_i[:100]]
    j = np.r_[chain_j, rand_j, rand_j[:100]]
    n_comp, lab = connected_components(coo_matrix((np.ones(i.size), (i, j)), shape=(n, n)), directed=False)
    first = np.full(n_comp, n)
    np.minimum.at(first, lab, np.arange(n))
    np.testing.assert_array_equal(connected_component_roots(n, i, j), first[lab])
