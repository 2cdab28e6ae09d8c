"""Pipeline wiring, configuration model, detections and the benchmark entry point."""

from __future__ import annotations

import numpy as np
import pydantic
import pytest

from flyanchor.frames import look_at_camera
from flyanchor.recognition import (
    AnchorObservation,
    CameraIntrinsics,
    Detection,
    Detector,
    RecognitionConfig,
    Rejected,
    TargetObservation,
    recognise_anchors,
    recognise_targets,
)
from flyanchor.synthetic.raycast import Box, Cylinder, Plane, instance_bbox, render_depth

K = CameraIntrinsics.from_fov()


@pytest.fixture(scope="module")
def scene() -> dict:
    p_camera = np.array([0.0, 0.0, 1.0])
    T = look_at_camera(p_camera, p_camera + np.array([1.0, 0.0, 0.0]))
    prims = [
        Cylinder((2.0, -0.8, 1.1), (2.0, -0.1, 1.12), 0.02),
        Box((2.5, 0.5, 1.3), (0.1, 0.1, 0.04)),
        Plane((5.0, 0.0, 0.0), (-1.0, 0.0, 0.0)),
    ]
    r = render_depth(K, T, prims, rng=3)
    return dict(T=T, depth=r.depth_m, bar=instance_bbox(r.instance_id, 1), drone=instance_bbox(r.instance_id, 2))


def test_config_defaults_and_validation() -> None:
    cfg = RecognitionConfig()
    assert cfg.shrink_ratio == 0.6 and cfg.voxel_size_m == 0.01 and cfg.cluster_tolerance_m == 0.03
    assert (cfg.min_range_m, cfg.max_range_m) == (0.4, 6.0)
    with pytest.raises(pydantic.ValidationError):
        RecognitionConfig(voxel_sise_m=0.02)  # type: ignore[call-arg]  # extra="forbid"
    with pytest.raises(ValueError, match="1.7"):
        RecognitionConfig(shrink_ratio=1.7)
    with pytest.raises(ValueError, match="max_range_m.*0.3"):
        RecognitionConfig(max_range_m=0.3)
    with pytest.raises(ValueError, match="max_cluster_points.*2"):
        RecognitionConfig(min_cluster_points=5, max_cluster_points=2)
    with pytest.raises(pydantic.ValidationError):
        cfg.shrink_ratio = 0.5  # frozen


def test_detection_validation() -> None:
    d = Detection((1, 2, 30, 40), "bar", 0.5)
    assert d.box_xyxy == (1.0, 2.0, 30.0, 40.0)
    with pytest.raises(ValueError, match="1.5"):
        Detection((1, 2, 30, 40), "bar", 1.5)
    with pytest.raises(ValueError, match=r"\[30.0, 2.0, 1.0, 40.0\]"):
        Detection((30, 2, 1, 40))
    with pytest.raises(ValueError, match="nan"):
        Detection((float("nan"), 2, 30, 40))


def test_detector_protocol() -> None:
    class Fake:
        def detect(self, rgb: np.ndarray) -> list[Detection]:
            return [Detection((0, 0, 2, 2))]

    assert isinstance(Fake(), Detector)
    assert not isinstance(object(), Detector)


def test_targets_and_anchors_end_to_end(scene: dict) -> None:
    T, depth = scene["T"], scene["depth"]
    targets = recognise_targets(depth, [Detection(scene["bar"], "bar")], K, T)
    anchors = recognise_anchors(depth, [Detection(scene["drone"], "anchor")], K, T)
    assert isinstance(targets[0], TargetObservation) and targets[0].label == "bar"
    assert isinstance(anchors[0], AnchorObservation) and anchors[0].label == "anchor"
    assert np.linalg.norm(targets[0].p_world[[0, 2]] - [2.0, 1.11]) < 0.02
    assert np.linalg.norm(anchors[0].p_world - [2.5, 0.5, 1.3]) < 0.06


def test_array_boxes_with_labels_and_uint16(scene: dict) -> None:
    T, depth = scene["T"], scene["depth"]
    boxes = np.array([scene["bar"], scene["bar"]], dtype=float)
    raw = np.round(depth / 0.001).astype(np.uint16)
    a = recognise_targets(raw, boxes, K, T, labels=["bar", "branch"], depth_scale=0.001)
    b = recognise_targets(raw.astype(np.float64) * 0.001, boxes, K, T, labels=["bar", "branch"])
    assert [o.label for o in a] == ["bar", "branch"]
    np.testing.assert_allclose(a[0].p_world, b[0].p_world, atol=1e-12)
    np.testing.assert_allclose(a[1].q_world_xyzw, b[1].q_world_xyzw, atol=1e-12)
    assert recognise_targets(depth, np.zeros((0, 4)), K, T) == []


def test_pipeline_argument_errors(scene: dict) -> None:
    T, depth = scene["T"], scene["depth"]
    with pytest.raises(ValueError, match=r"\(2, 3\)"):
        recognise_targets(depth, np.zeros((2, 3)), K, T)
    with pytest.raises(ValueError, match="labels.*1"):
        recognise_targets(depth, np.array([scene["bar"]], dtype=float), K, T, labels=["a", "b"])
    with pytest.raises(ValueError, match="depth_scale"):
        recognise_targets(depth.astype(np.uint16), [Detection(scene["bar"])], K, T)
    with pytest.raises(ValueError, match="outside"):
        recognise_anchors(depth, [Detection((900, 10, 950, 40))], K, T)
    with pytest.raises(ValueError, match="T_world_camera"):
        recognise_anchors(depth, [Detection(scene["drone"])], K, np.ones((4, 4)))


def test_rejections_keep_box_order(scene: dict) -> None:
    T, depth = scene["T"], scene["depth"]
    empty_sky = Detection((0, 0, 40, 20), "bar")  # only the 5 m wall, beyond max_range_m below
    cfg = RecognitionConfig(max_range_m=4.0)
    out = recognise_targets(depth, [empty_sky, Detection(scene["bar"], "bar")], K, T, cfg)
    assert isinstance(out[0], Rejected) and isinstance(out[1], TargetObservation)


def test_benchmark_smoke() -> None:
    from flyanchor.bench_perception import run_perception_benchmark

    res = run_perception_benchmark(repeats=2, seed=1)
    assert {"perception_ms_median", "perception_ms_p90", "open3d_ms_median", "ratio_vs_open3d", "open3d_version"} <= res.keys()
    assert res["n_targets_ok"] == 4 and res["n_anchors_ok"] == 4
    assert res["perception_ms_median"] > 0
    assert res["threaded_results_identical"] is True
    keys = {"perception_1thread_ms_median", "perception_2thread_ms_median", "open3d_threads", "open3d_1thread_ms_median",
            "ratio_vs_open3d_same_threads", "parallel_capacity_2threads_before"}
    assert keys <= res.keys()
    assert res["open3d_threads"] is None or res["open3d_threads"] >= 1
    with pytest.raises(ValueError, match="repeats.*0"):
        run_perception_benchmark(repeats=0)


@pytest.mark.parametrize("mode", ["centroid", "point"])
def test_batched_segmentation_equals_one_box_at_a_time(scene: dict, mode: str) -> None:
    from flyanchor.recognition.segment import segment_box, segment_boxes

    T, depth = scene["T"], scene["depth"]
    boxes = [np.array(scene["bar"], float), np.array(scene["drone"], float), np.array(scene["bar"], float),
             np.array([0.0, 0.0, 60.0, 40.0])]
    ratios = [(0.6, 1.0), 0.8, 0.5, 1.0]
    kw = dict(voxel_size_m=0.01, cluster_tolerance_m=0.03, min_cluster_points=5, max_cluster_points=10**6,
              min_range_m=0.4, max_range_m=6.0, nearest_mode=mode)
    batch = segment_boxes(depth, K, boxes, T, shrink_ratios=ratios, **kw)
    for b, r, seg in zip(boxes, ratios, batch):
        one = segment_box(depth, K, b, T, shrink_ratio=r, **kw)
        assert (seg.n_box_points, seg.n_voxels, seg.n_clusters, seg.reason) == (one.n_box_points, one.n_voxels, one.n_clusters, one.reason)
        np.testing.assert_allclose(seg.points_world, one.points_world)
    assert batch[0].points_world.shape[0] > 100 and batch[2].points_world.shape[0] > 50


def test_target_box_touching_the_image_border_is_rejected_as_truncated() -> None:
    from flyanchor.recognition.pipeline import RecognitionConfig, recognise_targets
    from flyanchor.recognition.target_frame import Rejected
    from flyanchor.sensors import CameraIntrinsics

    K = CameraIntrinsics.from_fov(160, 120, 87.0, 58.0)
    depth = np.full((120, 160), 2.0)
    out = recognise_targets(depth, np.array([[0.0, 50.0, 60.0, 60.0]]), K, np.eye(4), labels=["bar"])[0]
    assert isinstance(out, Rejected) and "image border" in out.reason and "(0.0, 50.0, 60.0, 60.0)" in out.reason
    # With the check disabled the same box goes on to the cloud stages (and fails there for other reasons or passes).
    out2 = recognise_targets(depth, np.array([[0.0, 50.0, 60.0, 60.0]]), K, np.eye(4), RecognitionConfig(border_margin_px=None), labels=["bar"])[0]
    assert not (isinstance(out2, Rejected) and "image border" in out2.reason)
