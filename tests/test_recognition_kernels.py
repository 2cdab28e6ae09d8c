"""The numba kernels of the recognition chain against their numpy / scipy references: bit-identical
results on random clouds (including pairs within ulps of the tolerance) and on rendered frames with
jittered boxes."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
from scipy.spatial import cKDTree

from flyanchor.bench_perception import build_benchmark_frame
from flyanchor.recognition import kernels as kn
from flyanchor.recognition.anchor_observation import _estimate_anchor_position
from flyanchor.recognition.cloud import backproject_window
from flyanchor.recognition.clustering import (
    _voxel_downsample, connected_component_roots, labels_from_pairs, neighbour_pairs,
)
from flyanchor.recognition.detection import Detection
from flyanchor.recognition.pipeline import (
    RecognitionConfig, Recogniser, box_coverage, connected_outside_fractions, recognise_anchor_candidates,
    recognise_anchors, recognise_targets, target_shrink,
)
from flyanchor.recognition.segment import kernel_depth_supported, segment_boxes
from flyanchor.recognition.target_frame import (
    UP_WORLD_UNIT, _centroid_offsets_reference, _cross_section_reference, _cylinder_profile_reference,
    _estimate_target_frame, _line_rms_reference,
)
from flyanchor.sensors import CameraIntrinsics

SEEDS = range(8)
CONFIGS = [
    RecognitionConfig(),
    RecognitionConfig(cluster_selection="nearest"),
    RecognitionConfig(nearest_mode="point", voxel_size_m=0.005),
    RecognitionConfig(use_circle_fit=True, max_candidate_clusters=3),
]


def _same(a: object, b: object) -> bool:
    """Equal bit for bit, down to the dtype objects of the arrays (pickles compare both)."""
    return pickle.dumps(a) == pickle.dumps(b)


def _jitter(dets: list[Detection], rng: np.random.Generator, px: int = 4) -> list[Detection]:
    """The boxes moved by up to ``px`` pixels per edge (kept at least 2 px wide and high)."""
    out = []
    for d in dets:
        x1, y1, x2, y2 = np.asarray(d.box_xyxy) + rng.integers(-px, px + 1, 4)
        x1, x2 = sorted((float(x1), float(x2)))
        y1, y2 = sorted((float(y1), float(y2)))
        out.append(Detection((x1, y1, max(x2, x1 + 2.0), max(y2, y1 + 2.0)), d.label))
    return out


@pytest.fixture(scope="module")
def frames() -> list[dict]:
    return [build_benchmark_frame(seed) for seed in SEEDS]


def _boundary_cloud(rng: np.random.Generator, n: int, tol: float, offset: np.ndarray) -> np.ndarray:
    """n random points plus, for each, one at distance tol·(1 ± 1e-15) (pairs right at the tolerance)."""
    p = rng.uniform(0.0, 12.0 * tol, (n, 3))
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    q = p + u * tol * (1.0 + rng.uniform(-1e-15, 1e-15, (n, 1)))
    return np.concatenate([p, q]) + offset


# ------------------------------------------------------------------------------------------ primitives
@pytest.mark.parametrize("dtype", [np.float64, np.float32, np.uint16])
def test_backproject_windows_equals_backproject_window(dtype: type) -> None:
    rng = np.random.default_rng(1)
    K = CameraIntrinsics.from_fov(160, 120, 87.0, 58.0)
    z = rng.uniform(-0.5, 7.0, (120, 160))
    z[rng.random(z.shape) < 0.05] = 0.0
    if np.issubdtype(dtype, np.floating):
        z[rng.random(z.shape) < 0.05] = np.nan
        z[rng.random(z.shape) < 0.02] = np.inf
        depth, scale = z.astype(dtype), None
    else:
        depth, scale = np.clip(z * 1000.0, 0, 65535).astype(dtype), 0.001
    windows = [(0, 0, 160, 120), (3, 5, 40, 9), (150, 100, 160, 120), (10, 10, 11, 11)]
    for lo, hi in ((0.0, np.inf), (0.4, 6.0)):
        got, counts = kn.backproject_windows(depth, np.array(windows, dtype=np.int64), K.cx, K.cy, K.fx, K.fy,
                                             1.0 if scale is None else scale, lo, hi)
        ref = [backproject_window(depth, K, w, depth_scale=scale, min_range_m=lo, max_range_m=hi) for w in windows]
        assert counts.tolist() == [r.shape[0] for r in ref]
        assert np.array_equal(got, np.concatenate(ref))
    # A strided (non-contiguous) image reads the same.
    got, _ = kn.backproject_windows(depth[::2, ::2], np.array([(0, 0, 80, 60)], dtype=np.int64), K.cx, K.cy, K.fx,
                                    K.fy, 1.0 if scale is None else scale, 0.4, 6.0)
    ref = backproject_window(depth[::2, ::2], K, (0, 0, 80, 60), depth_scale=scale, min_range_m=0.4, max_range_m=6.0)
    assert np.array_equal(got, ref)


def test_kernel_depth_supported() -> None:
    assert kernel_depth_supported(np.zeros((2, 2)), None)
    assert kernel_depth_supported(np.zeros((2, 2), np.float32), None)
    assert kernel_depth_supported(np.zeros((2, 2), np.uint16), 0.001)
    assert not kernel_depth_supported(np.zeros((2, 2), np.uint16), None)  # the reference raises for it
    assert not kernel_depth_supported(np.zeros((2, 2), ">f8"), None)


def test_radix_argsort_is_a_stable_argsort() -> None:
    rng = np.random.default_rng(2)
    for n, top in ((0, 1), (1, 1), (7, 1), (500, 10), (5000, 1 << 40), (3000, (1 << 62) - 1)):
        keys = rng.integers(0, top, n, dtype=np.int64) if top > 1 else np.zeros(n, dtype=np.int64)
        assert np.array_equal(kn.radix_argsort(keys), np.argsort(keys, kind="stable"))


@pytest.mark.parametrize("seed", range(6))
def test_voxel_grid_equals_voxel_downsample(seed: int) -> None:
    rng = np.random.default_rng(seed)
    vs = [0.01, 0.005, 0.02][seed % 3]
    pts = np.concatenate([rng.normal(0.0, 0.2, (2000, 3)), rng.uniform(-1.0, 1.0, (500, 3)),
                          np.round(rng.uniform(-0.5, 0.5, (300, 3)) / vs) * vs])  # points on voxel faces
    pts[:, 0] += rng.integers(0, 4, pts.shape[0]) * 1.0e4  # boxes shifted apart, as in segment_boxes
    ok, centroids, inverse = kn.voxel_grid(pts, vs)
    ref_c, ref_i = _voxel_downsample(pts, vs)
    assert ok and np.array_equal(centroids, ref_c) and np.array_equal(inverse, ref_i)


def test_voxel_grid_reports_a_grid_too_large_to_key() -> None:
    ok, _, _ = kn.voxel_grid(np.array([[0.0, 0.0, 0.0], [1e6, 1e6, 1e6]]), 1e-6)
    assert not ok


@pytest.mark.parametrize("seed", range(8))
def test_component_roots_equal_k_d_tree_components(seed: int) -> None:
    rng = np.random.default_rng(10 + seed)
    tol = float(rng.uniform(0.01, 0.05))
    offset = rng.uniform(-5.0, 5.0, 3) + [rng.integers(0, 5) * 1.0e4, 0.0, 0.0]
    pts = np.concatenate([_boundary_cloud(rng, 400, tol, offset),
                          rng.uniform(0.0, 0.4, (600, 3)) + offset,
                          np.repeat(rng.uniform(0.0, 0.4, (5, 3)) + offset, 3, axis=0)])  # duplicates
    pts = pts[rng.permutation(pts.shape[0])]
    pairs = neighbour_pairs(pts, tol)
    ok, roots = kn.component_roots(pts, tol)
    assert ok and np.array_equal(roots, connected_component_roots(pts.shape[0], pairs[:, 0], pairs[:, 1]))
    for lo, hi in ((1, pts.shape[0]), (2, 40), (5, 10**6)):
        assert _same(kn.labels_from_roots(roots, lo, hi), labels_from_pairs(pts.shape[0], pairs[:, 0], pairs[:, 1], lo, hi))


def test_component_roots_small_and_out_of_range() -> None:
    for n in (0, 1):
        ok, roots = kn.component_roots(np.zeros((n, 3)), 0.03)
        assert ok and roots.tolist() == list(range(n))
    ok, roots = kn.component_roots(np.array([[0.0, 0.0, 0.0], [0.02, 0.0, 0.0], [0.1, 0.0, 0.0]]), 0.03)
    assert ok and roots.tolist() == [0, 0, 2]
    ok, _ = kn.component_roots(np.array([[0.0, 0.0, 0.0], [1e8, 0.0, 0.0]]), 0.03)
    assert not ok  # beyond MAX_CELL_INDEX: the caller runs the reference


@pytest.mark.parametrize("seed", range(6))
def test_count_within_equals_k_d_tree_query(seed: int) -> None:
    rng = np.random.default_rng(20 + seed)
    tol = float(rng.uniform(0.01, 0.06))
    offset = rng.uniform(-5.0, 5.0, 3)
    pts = rng.uniform(0.0, 0.3, (int(rng.integers(1, 800)), 3)) + offset
    near = pts[rng.integers(0, pts.shape[0], 300)] + rng.normal(0.0, tol, (300, 3))
    u = rng.normal(size=(300, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    edge = pts[rng.integers(0, pts.shape[0], 300)] + u * tol * (1.0 + rng.uniform(-1e-15, 1e-15, (300, 1)))
    far = rng.uniform(-1.0, 1.0, (100, 3)) + offset
    sets = [near, edge, far, np.empty((0, 3))]
    ok, hits = kn.count_within(pts, np.concatenate(sets), np.array([0, 300, 600, 700, 700]), tol)
    d, _ = cKDTree(pts).query(np.concatenate(sets[:3]), k=1, distance_upper_bound=tol)
    finite = np.isfinite(d)
    assert ok and hits.tolist() == [int(finite[:300].sum()), int(finite[300:600].sum()), int(finite[600:].sum()), 0]
    assert 0 < hits[1] < 300  # the tolerance really is hit from both sides
    for bands in (sets[:2], [far], [near]):
        assert connected_outside_fractions(pts, bands, tol) == connected_outside_fractions(pts, bands, tol,
                                                                                           compiled=False)


def test_pairwise_sum_is_numpys_sum() -> None:
    rng = np.random.default_rng(3)
    for n in [*range(0, 300), 1000, 1031, 4096, 8193, 20000]:
        a = rng.normal(size=n) * rng.uniform(1e-3, 1e3, n)
        assert kn.pairwise_sum(a) == np.sum(a)
        if n:
            assert kn.pairwise_sum(a) / n == np.mean(a)


def test_target_frame_steps_equal_their_references() -> None:
    rng = np.random.default_rng(4)
    for n in (3, 31, 130, 1032, 5000):
        pts = rng.normal(0.0, [0.2, 0.02, 0.01], (n, 3)) + rng.uniform(-3.0, 3.0, 3)
        c, rel = kn.centroid_offsets(pts)
        c_ref, rel_ref = _centroid_offsets_reference(pts)
        assert np.array_equal(c, c_ref) and np.array_equal(rel, rel_ref)
        assert np.array_equal(kn.column_means(pts), pts.mean(axis=0))
        v = rng.normal(size=2)
        v /= math.hypot(*v)
        k_lo, k_hi = int(round(0.02 * (n - 1))), int(round(0.98 * (n - 1)))
        got, ref = kn.cross_section(rel, v[0], v[1], k_lo, k_hi), _cross_section_reference(rel, v[0], v[1], k_lo, k_hi)
        assert all(np.array_equal(g, r) for g, r in zip(got, ref))
        s, d = ref[0], ref[1]
        r_sil, s_mid = 0.5 * math.sqrt(12.0 * float(s @ s) / n), 0.5 * (ref[2] + ref[3])
        got, ref = kn.cylinder_profile(s, d, r_sil, s_mid), _cylinder_profile_reference(s, d, r_sil, s_mid)
        assert all(np.array_equal(g, r) for g, r in zip(got, ref))
        slope = float(s @ ref[3]) / float(s @ s)
        assert kn.line_rms(ref[3], s, slope) == _line_rms_reference(ref[3], s, slope)
        p_cam = pts + [0.0, 0.0, 5.0]
        assert kn.projected_extent(p_cam, 430.0, 1) == float(np.ptp(430.0 * p_cam[:, 1] / p_cam[:, 2]))


@pytest.mark.parametrize("circle", [False, True])
def test_estimate_target_frame_compiled_equals_reference(circle: bool) -> None:
    rng = np.random.default_rng(5)
    cam = np.array([0.0, 0.0, 1.2])
    n_ok = 0
    for _ in range(40):
        n = int(rng.integers(20, 1500))
        t = rng.uniform(-0.2, 0.2, n)
        ang = rng.uniform(-1.4, 1.4, n)
        r = rng.uniform(0.01, 0.05)
        pts = np.column_stack([2.0 - r * np.cos(ang), t, 1.0 + r * np.sin(ang)]) + rng.normal(0.0, 0.002, (n, 3))
        args = (pts, cam, "bar", 30, 75.0, 3.0, float(rng.uniform(0.0, 0.01)), circle, UP_WORLD_UNIT)
        got, ref = _estimate_target_frame(*args, compiled=True), _estimate_target_frame(*args, compiled=False)
        assert _same(got, ref)
        n_ok += not hasattr(got, "reason")
        a_got = _estimate_anchor_position(pts, cam, "anchor", 10, 0.03, compiled=True)
        assert _same(a_got, _estimate_anchor_position(pts, cam, "anchor", 10, 0.03, compiled=False))
    assert n_ok > 20


# ------------------------------------------------------------------------------------------ frames
@pytest.mark.parametrize("mode, voxel, n_candidates", [("centroid", 0.01, 6), ("point", 0.005, 1), ("centroid", 0.02, 3)])
def test_segment_boxes_compiled_equals_reference(frames: list[dict], mode: str, voxel: float, n_candidates: int) -> None:
    cfg = RecognitionConfig()
    rng = np.random.default_rng(6)
    for f in frames:
        for j in range(3):
            tg = f["targets"] if j == 0 else _jitter(f["targets"], rng)
            an = f["anchors"] if j == 0 else _jitter(f["anchors"], rng)
            boxes = [np.asarray(d.box_xyxy) for d in tg + an]
            shrinks = [target_shrink(d.box_xyxy, cfg) for d in tg] + [cfg.anchor_shrink_ratio] * len(an)
            kw = dict(shrink_ratios=shrinks, voxel_size_m=voxel, cluster_tolerance_m=0.03, min_cluster_points=5,
                      max_cluster_points=10**6, min_range_m=0.4, max_range_m=6.0, nearest_mode=mode,
                      n_candidates=n_candidates)
            got = segment_boxes(f["depth_m"], f["intrinsics"], boxes, f["T_world_camera"], **kw)
            ref = segment_boxes(f["depth_m"], f["intrinsics"], boxes, f["T_world_camera"], compiled=False, **kw)
            assert _same(got, ref)


def test_segment_boxes_edge_cases_equal_reference(frames: list[dict]) -> None:
    f = frames[0]
    K, T, depth = f["intrinsics"], f["T_world_camera"], f["depth_m"]
    boxes = [np.array([0.0, 0.0, 40.0, 30.0]), np.asarray(f["targets"][0].box_xyxy), np.array([5.0, 5.0, 6.0, 6.0])]
    kw = dict(shrink_ratios=[1.0, (0.6, 1.0), 1.0], voxel_size_m=0.01, cluster_tolerance_m=0.03, min_range_m=0.4,
              max_range_m=np.inf, n_candidates=4)
    holes = depth.copy()
    holes[:40, :50] = np.nan  # the first box has no valid pixel
    for d, lo, hi in ((holes, 5, 10**6), (depth, 10**5, 10**6), (depth, 1, 3)):
        got = segment_boxes(d, K, boxes, T, min_cluster_points=lo, max_cluster_points=hi, **kw)
        assert _same(got, segment_boxes(d, K, boxes, T, min_cluster_points=lo, max_cluster_points=hi, compiled=False, **kw))
    assert segment_boxes(depth, K, [], T, min_cluster_points=5, max_cluster_points=10, **kw) == []
    # Millimetre integer depth with a scale, and float32 metres.
    for d, scale in ((np.round(depth * 1000.0).astype(np.uint16), 0.001), (depth.astype(np.float32), None)):
        got = segment_boxes(d, K, boxes, T, min_cluster_points=5, max_cluster_points=10**6, depth_scale=scale, **kw)
        assert _same(got, segment_boxes(d, K, boxes, T, min_cluster_points=5, max_cluster_points=10**6,
                                        depth_scale=scale, compiled=False, **kw))
    # A voxel grid too fine to key: the compiled path falls back to the reference.
    kw_fine = dict(kw, voxel_size_m=1e-7, cluster_tolerance_m=1e-6)
    got = segment_boxes(depth, K, boxes[1:2], T, min_cluster_points=1, max_cluster_points=10**6,
                        **{**kw_fine, "shrink_ratios": [1.0]})
    assert _same(got, segment_boxes(depth, K, boxes[1:2], T, min_cluster_points=1, max_cluster_points=10**6,
                                    compiled=False, **{**kw_fine, "shrink_ratios": [1.0]}))


@pytest.mark.parametrize("cfg", CONFIGS, ids=["default", "nearest", "point", "circle"])
def test_recognition_compiled_equals_reference_on_jittered_boxes(frames: list[dict], cfg: RecognitionConfig) -> None:
    """8 frames × 5 box sets (the true boxes and 4 jittered ones): same clusters, same frames, bit for bit."""
    rng = np.random.default_rng(7)
    n_targets = n_rejected = 0
    for f in frames:
        K, T, depth = f["intrinsics"], f["T_world_camera"], f["depth_m"]
        for j in range(5):
            tg = f["targets"] if j == 0 else _jitter(f["targets"], rng)
            an = f["anchors"] if j == 0 else _jitter(f["anchors"], rng)
            got = (recognise_targets(depth, tg, K, T, cfg), recognise_anchors(depth, an, K, T, cfg),
                   recognise_anchor_candidates(depth, an, K, T, cfg))
            ref = (recognise_targets(depth, tg, K, T, cfg, compiled=False),
                   recognise_anchors(depth, an, K, T, cfg, compiled=False),
                   recognise_anchor_candidates(depth, an, K, T, cfg, compiled=False))
            assert _same(got, ref)
            n_targets += len(got[0])
            n_rejected += sum(hasattr(r, "reason") for r in got[0])
    assert n_rejected < n_targets  # the fits really run (and some boxes are rejected on the way)


def test_recogniser_compiled_offload_equals_reference(frames: list[dict]) -> None:
    f = frames[1]
    K, T, depth = f["intrinsics"], f["T_world_camera"], f["depth_m"]
    ref = (recognise_targets(depth, f["targets"], K, T, compiled=False),
           recognise_anchors(depth, f["anchors"], K, T, compiled=False))
    for threads in (1, 2):
        with Recogniser(threads=threads) as rec, Recogniser(threads=threads, compiled=False) as rec_ref:
            assert _same(rec.recognise(depth, f["targets"], f["anchors"], K, T), ref)
            assert _same(rec_ref.recognise(depth, f["targets"], f["anchors"], K, T), ref)
    with pytest.raises(ValueError, match="compiled"):
        Recogniser(compiled=1)  # type: ignore[arg-type]


def test_box_coverage_compiled_equals_reference(frames: list[dict]) -> None:
    f = frames[2]
    K, T = f["intrinsics"], f["T_world_camera"]
    pts = np.random.default_rng(8).normal(0.0, 0.1, (300, 3)) + [2.5, 0.0, 1.3]
    for window in ((100, 100, 400, 120), (10, 10, 20, 300)):
        for along_u in (True, False):
            assert box_coverage(pts, window, along_u, K, T) == box_coverage(pts, window, along_u, K, T, compiled=False)


def test_warm_up_runs() -> None:
    kn.warm_up()  # compiled already by the tests above: loads them, and must not raise
