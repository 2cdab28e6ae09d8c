"""Detector post-processing without a model: NMS, letterbox geometry, output decoding, AP."""

from __future__ import annotations

import numpy as np
import pytest

from flyanchor.detector.metrics import APAccumulator, interpolated_ap
from flyanchor.detector.onnx_detector import (batched_nms, box_iou, decode_yolo_output, letterbox, letterbox_geometry, nms,
                                              parse_names, resize_bilinear)


def test_box_iou_known_values() -> None:
    a = np.array([[0, 0, 10, 10]], dtype=float)
    b = np.array([[0, 0, 10, 10], [5, 0, 15, 10], [20, 20, 30, 30], [0, 0, 5, 5]], dtype=float)
    np.testing.assert_allclose(box_iou(a, b)[0], [1.0, 50 / 150, 0.0, 0.25])


def test_nms_keeps_best_of_each_overlapping_group() -> None:
    boxes = np.array([
        [0, 0, 10, 10],     # 0: group A, best
        [1, 1, 11, 11],     # 1: group A, IoU ≈ 0.68 with 0 → dropped
        [50, 50, 60, 60],   # 2: group B, alone
        [0, 0, 10, 10.5],   # 3: group A, lower score → dropped
        [6, 0, 16, 10],     # 4: IoU 0.25 with 0 → kept
    ], dtype=float)
    scores = np.array([0.9, 0.8, 0.3, 0.7, 0.6])
    keep = nms(boxes, scores, 0.5)
    assert keep.tolist() == [0, 4, 2]
    assert nms(np.zeros((0, 4)), np.zeros(0), 0.5).size == 0


def test_nms_is_class_wise() -> None:
    boxes = np.array([[0, 0, 10, 10], [0, 0, 10, 10], [0.5, 0, 10, 10], [100, 100, 120, 110]], dtype=float)
    scores = np.array([0.9, 0.8, 0.7, 0.6])
    classes = np.array([0, 1, 0, 1])
    keep = batched_nms(boxes, scores, classes, 0.5)
    # the identical box of another class survives; the same-class near-duplicate does not
    assert keep.tolist() == [0, 1, 3]
    assert nms(boxes, scores, 0.5).tolist() == [0, 3]


def test_letterbox_geometry_and_padding() -> None:
    rgb = np.full((480, 848, 3), 200, dtype=np.uint8)
    tensor, info = letterbox(rgb, 320)
    assert tensor.shape == (1, 3, 320, 320) and tensor.dtype == np.float32
    assert (info.new_width, info.new_height, info.left, info.top) == (320, 181, 0, 69)
    assert np.allclose(tensor[0, :, 0, :], 114 / 255) and np.allclose(tensor[0, :, -1, :], 114 / 255)
    assert np.allclose(tensor[0, :, 160, :], 200 / 255, atol=1e-3)
    tall = letterbox_geometry(100, 400, 320)
    assert (tall.new_width, tall.new_height, tall.left, tall.top) == (80, 320, 120, 0)


@pytest.mark.parametrize("size", [(480, 848), (360, 640), (400, 100), (320, 320), (17, 1000)])
def test_letterbox_box_round_trip(size: tuple[int, int]) -> None:
    h, w = size
    info = letterbox_geometry(w, h, 320)
    rng = np.random.default_rng(1)
    x1, y1 = rng.uniform(0, w * 0.8, 20), rng.uniform(0, h * 0.8, 20)
    boxes = np.stack([x1, y1, x1 + rng.uniform(1, w * 0.2, 20), y1 + rng.uniform(1, h * 0.2, 20)], axis=1)
    inp = info.to_input(boxes)
    assert np.all(inp >= -1e-9) and np.all(inp <= 320 + 1e-9)
    np.testing.assert_allclose(info.to_original(inp), boxes, atol=1e-9)
    # the full image maps onto the letterbox content exactly
    np.testing.assert_allclose(info.to_input(np.array([[0, 0, w, h]]))[0],
                               [info.left, info.top, info.left + info.new_width, info.top + info.new_height])


def test_letterbox_content_lands_where_the_geometry_says() -> None:
    rgb = np.zeros((480, 848, 3), dtype=np.uint8)
    rgb[100:200, 400:600] = 255  # a white rectangle
    tensor, info = letterbox(rgb, 320)
    m = tensor[0, 0] > 0.5
    ys, xs = np.nonzero(m)
    got = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], dtype=float)
    want = info.to_input(np.array([[400, 100, 600, 200]]))[0]
    assert np.all(np.abs(got - want) <= 1.5)


def test_numpy_resize_fallback_matches_constant_and_gradient() -> None:
    img = np.tile(np.arange(64, dtype=np.uint8)[None, :, None] * 4, (32, 1, 3))
    out = resize_bilinear(img, 32, 16)
    assert out.shape == (16, 32, 3)
    assert np.all(np.diff(out[0, :, 0]) > 0)  # monotone gradient preserved


def _synthetic_output(n: int = 50, nc: int = 3) -> tuple[np.ndarray, list[tuple[int, float, tuple[float, float, float, float]]]]:
    rng = np.random.default_rng(0)
    out = np.zeros((1, 4 + nc, n), dtype=np.float32)
    out[0, :4] = rng.uniform(10, 50, (4, n))
    out[0, 4:] = rng.uniform(0.0, 0.05, (nc, n))
    truth = [(7, 0.9, (100.0, 50.0, 40.0, 20.0), 2), (20, 0.6, (30.0, 200.0, 10.0, 60.0), 0), (33, 0.3, (300.0, 300.0, 8.0, 8.0), 1)]
    for idx, score, (cx, cy, w, h), c in truth:
        out[0, :4, idx] = (cx, cy, w, h)
        out[0, 4 + c, idx] = score
    return out, truth  # type: ignore[return-value]


def test_decode_synthetic_output() -> None:
    out, truth = _synthetic_output()
    boxes, scores, cls = decode_yolo_output(out, 3, 0.25)
    order = np.argsort(-scores)
    assert scores[order].tolist() == pytest.approx([0.9, 0.6, 0.3])
    assert cls[order].tolist() == [2, 0, 1]
    np.testing.assert_allclose(boxes[order[0]], [80, 40, 120, 60])
    np.testing.assert_allclose(boxes[order[1]], [25, 170, 35, 230])
    assert decode_yolo_output(out, 3, 0.95)[0].shape == (0, 4)
    assert decode_yolo_output(out, 3, 0.25, max_candidates=2)[1].size == 2
    with pytest.raises(ValueError, match="expected output"):
        decode_yolo_output(out, 5, 0.25)


def test_parse_names_metadata() -> None:
    assert parse_names("{0: 'bar', 1: 'branch', 2: 'anchor'}", "m.onnx") == ["bar", "branch", "anchor"]
    assert parse_names("['a', 'b']", "m.onnx") == ["a", "b"]
    with pytest.raises(ValueError, match="m.onnx"):
        parse_names("{0: 'bar', 2: 'x'}", "m.onnx")
    with pytest.raises(ValueError, match="m.onnx"):
        parse_names("not python", "m.onnx")


def test_ap_perfect_half_and_empty() -> None:
    acc = APAccumulator(2)
    gt = np.array([[0, 0, 10, 10], [20, 20, 40, 40]], dtype=float)
    acc.add(gt, np.array([0.9, 0.8]), np.array([0, 1]), gt, np.array([0, 1]))
    ap, n = acc.compute()
    assert np.allclose(ap, 1.0) and n.tolist() == [1, 1]
    # one correct detection ranked below a false positive → precision 0.5 at recall 1
    acc = APAccumulator(1)
    acc.add(np.array([[0, 0, 10, 10], [50, 50, 60, 60]], dtype=float), np.array([0.5, 0.9]), np.array([0, 0]),
            np.array([[0, 0, 10, 10]], dtype=float), np.array([0]))
    assert np.allclose(acc.compute()[0], 0.5)
    # a box with IoU 0.68 counts at 0.5 … 0.65 only
    acc = APAccumulator(1)
    acc.add(np.array([[1, 1, 11, 11]], dtype=float), np.array([0.9]), np.array([0]), np.array([[0, 0, 10, 10]], dtype=float), np.array([0]))
    ap = acc.compute()[0][0]
    assert ap[:4].tolist() == [1.0] * 4 and ap[4:].tolist() == [0.0] * 6
    assert np.isnan(interpolated_ap(np.zeros(0, dtype=bool), np.zeros(0), 0))
    assert interpolated_ap(np.zeros(0, dtype=bool), np.zeros(0), 3) == 0.0


def test_ap_duplicate_detections_are_false_positives() -> None:
    acc = APAccumulator(1)
    gt = np.array([[0, 0, 10, 10]], dtype=float)
    acc.add(np.array([[0, 0, 10, 10], [0, 0, 10, 10]], dtype=float), np.array([0.9, 0.8]), np.array([0, 0]), gt, np.array([0]))
    assert np.allclose(acc.compute()[0], 1.0)  # the duplicate ranks after full recall
    acc = APAccumulator(1)
    gt2 = np.array([[0, 0, 10, 10], [30, 30, 40, 40]], dtype=float)
    acc.add(np.array([[0, 0, 10, 10], [0, 0, 10, 10], [30, 30, 40, 40]], dtype=float), np.array([0.9, 0.8, 0.7]), np.array([0, 0, 0]),
            gt2, np.array([0, 0]))
    # ranks: TP, FP, TP → precision at recall 1 is 2/3; recall ≤ 0.5 has precision 1
    ap = acc.compute()[0][0, 0]
    assert ap == pytest.approx((51 * 1.0 + 50 * (2 / 3)) / 101)


def test_a_rectangular_input_takes_the_image_at_the_square_inputs_scale() -> None:
    """A 848 × 480 image in a 192 × 320 (h × w) input: the same resized pixels as in the 320² square,
    less padding, and boxes map back to the same image coordinates."""
    rgb = np.random.default_rng(0).integers(0, 256, (480, 848, 3), dtype=np.uint8)
    square, sq = letterbox(rgb, 320)
    rect, rc = letterbox(rgb, 320, input_hw=(192, 320))
    assert rect.shape == (1, 3, 192, 320) and (rc.new_width, rc.new_height) == (sq.new_width, sq.new_height) == (320, 181)
    assert (rc.left, rc.top) == (0, 5) and sq.top == 69
    np.testing.assert_array_equal(rect[:, :, 5:186], square[:, :, 69:250])
    box = np.array([[10.0, 20.0, 300.0, 400.0]])
    np.testing.assert_allclose(rc.to_original(rc.to_input(box)), box)
    np.testing.assert_allclose(rc.to_input(box) - [0, rc.top, 0, rc.top], sq.to_input(box) - [0, sq.top, 0, sq.top])
    with pytest.raises(ValueError, match="input_hw"):
        letterbox_geometry(848, 480, 320, (192, 640))
