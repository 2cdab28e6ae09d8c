"""The shipped ONNX detector: loading errors, detections on shipped sample renders, the eval command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from flyanchor.detector.dataset import load_image, read_yolo_labels
from flyanchor.detector.onnx_detector import YoloOnnxDetector, box_iou, default_model_path, rect_model_path, square_model_path
from flyanchor.recognition.detection import Detection, Detector

MODELS = Path(__file__).resolve().parents[1] / "models"
SAMPLES = MODELS / "samples"
MODEL = square_model_path()  # the trained export
RECT_MODEL = MODELS / "flyanchor_yolo11n_320x192.onnx"
SAMPLE_IMAGES = sorted(p for p in (SAMPLES / "images" / "test").iterdir() if p.suffix in (".jpg", ".png")) if (SAMPLES / "images" / "test").is_dir() else []
#: Labelled objects smaller than this (shorter box side, render pixels) are not required to be found.
MIN_REQUIRED_SIDE_PX = 12.0


@pytest.fixture(scope="module")
def detector() -> YoloOnnxDetector:
    return YoloOnnxDetector(MODEL, score_threshold=0.25, iou_threshold=0.45)


def test_missing_model_file_is_named(tmp_path: Path) -> None:
    path = tmp_path / "nope.onnx"
    with pytest.raises(FileNotFoundError, match="nope.onnx"):
        YoloOnnxDetector(path)


def test_corrupt_model_file_is_named(tmp_path: Path) -> None:
    path = tmp_path / "garbage.onnx"
    path.write_bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    with pytest.raises(ValueError, match="garbage.onnx"):
        YoloOnnxDetector(path)
    empty = tmp_path / "empty.onnx"
    empty.write_bytes(b"")
    with pytest.raises(ValueError, match="empty.onnx"):
        YoloOnnxDetector(empty)


@pytest.mark.parametrize("name,what", [("foreign_pool.onnx", "output"), ("foreign_relu.onnx", "input")])
def test_foreign_model_is_rejected(name: str, what: str) -> None:
    with pytest.raises(ValueError, match=f"{name}.*{what}"):
        YoloOnnxDetector(SAMPLES / name)


def test_shipped_model_metadata(detector: YoloOnnxDetector) -> None:
    assert detector.names == ["bar", "branch", "anchor"]
    assert detector.input_size == 320
    assert isinstance(detector, Detector)
    assert MODEL.stat().st_size <= 12 * 1024 * 1024


def test_shipped_model_finds_labelled_objects(detector: YoloOnnxDetector) -> None:
    assert len(SAMPLE_IMAGES) >= 3
    found = {n: 0 for n in detector.names}
    required = {n: 0 for n in detector.names}
    for path in SAMPLE_IMAGES:
        rgb = load_image(path)
        h, w = rgb.shape[:2]
        cls, gt = read_yolo_labels(SAMPLES / "labels" / "test" / f"{path.stem}.txt", w, h)
        dets = detector.detect(rgb)
        assert all(isinstance(d, Detection) and 0 <= d.box_xyxy[0] < d.box_xyxy[2] <= w and 0 <= d.box_xyxy[1] < d.box_xyxy[3] <= h
                   for d in dets)
        for c, box in zip(cls, gt):
            if min(box[2] - box[0], box[3] - box[1]) < MIN_REQUIRED_SIDE_PX:
                continue
            name = detector.names[int(c)]
            required[name] += 1
            same = [d.box_xyxy for d in dets if d.label == name]
            if same and box_iou(np.array([box]), np.array(same)).max() >= 0.5:
                found[name] += 1
    for name in detector.names:
        assert required[name] > 0, f"no sample has a {name}"
        assert found[name] == required[name], f"{name}: found {found[name]} of {required[name]} labelled objects at IoU ≥ 0.5"


def test_detect_on_any_image_size(detector: YoloOnnxDetector) -> None:
    rgb = np.random.default_rng(0).integers(0, 256, (237, 411, 3), dtype=np.uint8)
    for d in detector.detect(rgb):
        assert 0 <= d.box_xyxy[0] < d.box_xyxy[2] <= 411 and 0 <= d.box_xyxy[1] < d.box_xyxy[3] <= 237
    with pytest.raises(ValueError, match="uint8"):
        detector.detect(rgb.astype(np.float32))


def test_eval_command_on_samples(tmp_path: Path) -> None:
    from rich.console import Console

    from flyanchor.cli import build_parser

    out = tmp_path / "eval.json"
    args = build_parser().parse_args(["detector", "eval", "--model", str(MODEL), "--data", str(SAMPLES), "--out", str(out),
                                      "--latency-repeats", "3"])
    assert args.func(args, Console(quiet=True)) == 0
    result = json.loads(out.read_text())
    assert set(result["map50"]) == {"bar", "branch", "anchor"} and result["n_images"] == len(SAMPLE_IMAGES)
    assert all(v is None or 0.0 <= v <= 1.0 for v in [*result["map50"].values(), *result["map50_95"].values()])
    assert result["latency_ms_median"] > 0


def test_threads_that_sleep_between_operators_give_the_same_boxes(detector: YoloOnnxDetector) -> None:
    from flyanchor.detector.onnx_detector import YoloOnnxConfig

    sleeping = YoloOnnxDetector(MODEL, config=YoloOnnxConfig(spin_wait=False))
    for path in SAMPLE_IMAGES:
        rgb = load_image(path)
        a, b = detector.detect_arrays(rgb), sleeping.detect_arrays(rgb)
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)
        assert len(a[0]) > 0


def test_the_shipped_detector_is_the_rectangular_model() -> None:
    assert default_model_path() == rect_model_path() == RECT_MODEL and RECT_MODEL.is_file()
    assert MODEL.name == "flyanchor_yolo11n_320.onnx" and MODEL.is_file()


def test_the_rectangular_model_finds_the_square_models_boxes(detector: YoloOnnxDetector) -> None:
    """``models/flyanchor_yolo11n_320x192.onnx`` (the shipped network with the letterbox padding cut off,
    ``scripts/rect_model.py``) takes the image at the same scale and finds the same boxes: every box
    scoring ≥ 0.4 in one has a box of the same class in the other with IoU ≥ 0.95 (≥ 0.85 for a box
    touching the image's top or bottom edge, where the cut-off padding was) and a score within 0.1."""
    rect = YoloOnnxDetector(RECT_MODEL, score_threshold=0.25, iou_threshold=0.45)
    assert rect.names == detector.names and rect.input_size == 320 and rect.input_hw == (192, 320)
    assert detector.input_hw == (320, 320)
    matched = 0
    for path in SAMPLE_IMAGES:
        rgb = load_image(path)
        dets = {"square": detector.detect(rgb), "rect": rect.detect(rgb)}
        for a, b in (("square", "rect"), ("rect", "square")):
            for d in dets[a]:
                if d.score < 0.4:
                    continue
                same = [e for e in dets[b] if e.label == d.label]
                assert same, (path.name, a, d)
                iou = box_iou(np.array([d.box_xyxy]), np.array([e.box_xyxy for e in same]))[0]
                k = int(np.argmax(iou))
                edge = d.box_xyxy[1] < 2.0 or d.box_xyxy[3] > rgb.shape[0] - 2.0
                assert iou[k] >= (0.85 if edge else 0.95) and abs(same[k].score - d.score) <= 0.1, (path.name, a, d, same[k], iou[k])
                matched += 1
    assert matched >= 8


def test_the_shipped_models_are_checked_by_their_sha256(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """--detector yolo runs the shipped file only if it is byte for byte the one in the model card;
    a modified copy is refused by name, and runs when passed as the user's own model path."""
    from flyanchor.detector import onnx_detector
    from flyanchor.detector.onnx_detector import SHIPPED_MODEL_SHA256, check_shipped_model
    from flyanchor.mission.simrun import resolve_detector_spec

    for name in SHIPPED_MODEL_SHA256:
        assert check_shipped_model(MODELS / name) == MODELS / name
    assert SHIPPED_MODEL_SHA256[RECT_MODEL.name] in (MODELS / "MODEL_CARD.md").read_text(encoding="utf-8")
    modified = tmp_path / RECT_MODEL.name
    data = bytearray(RECT_MODEL.read_bytes())
    data[-1] ^= 0x01
    modified.write_bytes(bytes(data))
    monkeypatch.setattr(onnx_detector, "default_model_path", lambda: modified)
    with pytest.raises(ValueError, match="sha256") as err:
        resolve_detector_spec("yolo")
    assert str(modified) in str(err.value)
    assert resolve_detector_spec(str(modified)) == (str(modified), modified)  # the user's own model
