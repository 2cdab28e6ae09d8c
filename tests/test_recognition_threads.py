"""The pooled (2-thread) recogniser gives bit-identical results to the single-threaded functions."""

from __future__ import annotations

import pickle
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from flyanchor.bench_perception import build_benchmark_frame
from flyanchor.recognition.clustering import euclidean_cluster_labels
from flyanchor.recognition.pipeline import RecognitionConfig, Recogniser, recognise_anchors, recognise_targets
from flyanchor.recognition.segment import MIN_VOXELS_TO_SPLIT, segment_boxes


@pytest.fixture(scope="module")
def frame() -> dict:
    return build_benchmark_frame(seed=1)


def _single(frame: dict, cfg: RecognitionConfig) -> tuple[list, list]:
    K, T, depth = frame["intrinsics"], frame["T_world_camera"], frame["depth_m"]
    return (recognise_targets(depth, frame["targets"], K, T, cfg),
            recognise_anchors(depth, frame["anchors"], K, T, cfg))


@pytest.mark.parametrize("cfg", [RecognitionConfig(), RecognitionConfig(nearest_mode="point", voxel_size_m=0.005)])
def test_pooled_recogniser_is_bit_identical(frame: dict, cfg: RecognitionConfig) -> None:
    K, T, depth = frame["intrinsics"], frame["T_world_camera"], frame["depth_m"]
    ref = _single(frame, cfg)
    assert sum(not hasattr(r, "reason") for r in ref[0]) >= 3  # the frame really exercises the fits
    with Recogniser(cfg, threads=2) as rec:
        for _ in range(3):  # repeated calls on the same pool
            assert pickle.dumps(rec.recognise(depth, frame["targets"], frame["anchors"], K, T)) == pickle.dumps(ref)
        assert pickle.dumps(rec.targets(depth, frame["targets"], K, T)) == pickle.dumps(ref[0])
        assert pickle.dumps(rec.anchors(depth, frame["anchors"], K, T)) == pickle.dumps(ref[1])
    with Recogniser(cfg, threads=1) as rec1:
        assert pickle.dumps(rec1.recognise(depth, frame["targets"], frame["anchors"], K, T)) == pickle.dumps(ref)


def test_split_k_d_tree_path_is_taken_and_identical(frame: dict) -> None:
    """The reference chain of segment_boxes with an executor splits the tree work (enough voxels) and
    changes nothing."""
    cfg = RecognitionConfig()
    K, T, depth = frame["intrinsics"], frame["T_world_camera"], frame["depth_m"]
    boxes = [np.asarray(d.box_xyxy) for d in frame["targets"] + frame["anchors"]]
    kw = dict(shrink_ratios=[0.9] * len(boxes), voxel_size_m=cfg.voxel_size_m, cluster_tolerance_m=cfg.cluster_tolerance_m,
              min_cluster_points=cfg.min_cluster_points, max_cluster_points=cfg.max_cluster_points,
              min_range_m=cfg.min_range_m, max_range_m=cfg.max_range_m, compiled=False)
    ref = segment_boxes(depth, K, boxes, T, **kw)
    assert sum(s.n_voxels for s in ref) >= MIN_VOXELS_TO_SPLIT
    submitted: list[int] = []

    class CountingPool(ThreadPoolExecutor):
        def submit(self, fn, /, *args, **kwargs):  # type: ignore[override]
            submitted.append(1)
            return super().submit(fn, *args, **kwargs)

    with CountingPool(max_workers=1) as pool:
        got = segment_boxes(depth, K, boxes, T, executor=pool, **kw)
        # The compiled chain does not split (its clustering is offloaded whole or run here): same segments.
        compiled = segment_boxes(depth, K, boxes, T, executor=pool, **{**kw, "compiled": True})
    assert submitted, "the split path was not taken"
    assert pickle.dumps(got) == pickle.dumps(ref) == pickle.dumps(compiled)


def test_recogniser_rejects_bad_threads() -> None:
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError):
            Recogniser(threads=bad)  # type: ignore[arg-type]


def test_labels_independent_of_edge_order() -> None:
    from flyanchor.recognition.clustering import labels_from_pairs, neighbour_pairs

    pts = np.random.default_rng(0).uniform(0.0, 1.0, (400, 3))
    ref = euclidean_cluster_labels(pts, 0.08, min_points=2)
    p = neighbour_pairs(pts, 0.08)[np.random.default_rng(1).permutation(len(neighbour_pairs(pts, 0.08)))]
    got = labels_from_pairs(400, p[:, 0], p[:, 1], 2, 400)
    assert got[1] == ref[1] and np.array_equal(got[0], ref[0])
