"""``flyanchor detector eval``: AP of an ONNX detector on a YOLO split, with :class:`YoloOnnxDetector`.

Accepts this package's datasets and any YOLO-format export (e.g. CVAT's "YOLO 1.1"/ultralytics
layout): a ``data.yaml`` (``path``, ``train``/``val``/``test``, ``names``) or a folder holding
``images/<split>`` and ``labels/<split>``. Ground-truth classes are mapped to the model's classes by
name when the dataset names them, else by index.
"""

from __future__ import annotations

import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from flyanchor.detector.dataset import load_image, read_yolo_labels
from flyanchor.detector.metrics import IOU_THRESHOLDS, APAccumulator
from flyanchor.detector.onnx_detector import YoloOnnxConfig, YoloOnnxDetector

IMAGE_SUFFIXES: tuple[str, ...] = (".jpg", ".jpeg", ".png", ".bmp", ".webp")


def _label_for(image: Path) -> Path:
    """Label file of an image: ``…/images/…/x.jpg`` → ``…/labels/…/x.txt`` (ultralytics layout), or,
    when that does not exist, ``x.txt`` beside the image (CVAT "YOLO 1.1" layout)."""
    parts = list(image.parts)
    if "images" in parts:
        i = len(parts) - 1 - parts[::-1].index("images")
        cand = Path(*parts[:i], "labels", *parts[i + 1:]).with_suffix(".txt")
        if cand.is_file() or not image.with_suffix(".txt").is_file():
            return cand
    return image.with_suffix(".txt")


def resolve_split(data: str | Path, split: str = "test") -> tuple[list[tuple[Path, Path]], list[str] | None]:
    """(image / label file pairs, dataset class names or None) of ``split`` of a data.yaml or a dataset folder.

    A data.yaml split may be a folder of images or a ``.txt`` list of image paths (relative to ``path``)."""
    p = Path(data)
    names: list[str] | None = None
    if p.is_file():
        import yaml

        doc = yaml.safe_load(p.read_text(encoding="utf-8")) or {}
        root = Path(doc.get("path") or p.parent)
        if not root.is_absolute():
            root = (p.parent / root).resolve()
        rel = doc.get(split)
        if rel is None:
            raise ValueError(f"{p}: no '{split}' split")
        source = Path(rel) if Path(rel).is_absolute() else root / rel
        raw = doc.get("names")
        if isinstance(raw, dict):
            names = [str(raw[k]) for k in sorted(raw)]
        elif isinstance(raw, list):
            names = [str(v) for v in raw]
    elif p.is_dir():
        source = p / "images" / split
    else:
        raise FileNotFoundError(f"{p}: neither a data.yaml nor a dataset folder")
    if source.is_file() and source.suffix == ".txt":
        base = source.parent if not p.is_file() else root
        images = [Path(ln.strip()) if Path(ln.strip()).is_absolute() else base / ln.strip()
                  for ln in source.read_text(encoding="utf-8").splitlines() if ln.strip()]
    elif source.is_dir():
        images = sorted(f for f in source.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
    else:
        raise FileNotFoundError(f"{source}: images of split '{split}' not found")
    return [(im, _label_for(im)) for im in images], names


def evaluate_model(model: str | Path, data: str | Path, split: str = "test", score_threshold: float = 0.001,
                   iou_threshold: float = 0.6, latency_repeats: int = 50, max_images: int | None = None) -> dict[str, Any]:
    """Per-class AP50 / AP50-95 and detection latency of ``model`` on ``split`` of ``data``.

    Returns ``{map50: {class: AP}, map50_95: {...}, latency_ms_median, n_images, ...}``; the
    latency is one :meth:`YoloOnnxDetector.detect` call (letterbox, network, decoding, NMS) on an
    848×480 frame (the D455 colour size, upscaled from a test image) at the model's input size, with
    the default score threshold; ``latency_ms_median_native`` on the test image as stored.
    """
    pairs, ds_names = resolve_split(data, split)
    det = YoloOnnxDetector(model, config=YoloOnnxConfig(score_threshold=score_threshold, iou_threshold=iou_threshold, max_detections=300))
    names = det.names
    if ds_names is not None:
        remap = np.array([names.index(n) if n in names else -1 for n in ds_names], dtype=np.int64)
    else:
        remap = np.arange(len(names), dtype=np.int64)
    if max_images is not None:
        pairs = pairs[:max_images]
    if not pairs:
        raise FileNotFoundError(f"{data}: split '{split}' has no images")
    files = [im for im, _ in pairs]
    acc = APAccumulator(len(names))
    t0 = time.perf_counter()
    for f, label in pairs:
        rgb = load_image(f)
        h, w = rgb.shape[:2]
        gc, gb = read_yolo_labels(label, w, h)
        if gc.size:
            if gc.max() >= remap.size or gc.min() < 0:
                raise ValueError(f"{label}: class id outside 0..{remap.size - 1}")
            gc = remap[gc]
            keep = gc >= 0
            gc, gb = gc[keep], gb[keep]
        boxes, scores, cls = det.detect_arrays(rgb)
        acc.add(boxes, scores, cls, gb, gc)
    eval_s = time.perf_counter() - t0
    ap, n_gt = acc.compute()

    def per_class(values: np.ndarray) -> dict[str, float | None]:
        return {n: (None if not np.isfinite(v) else round(float(v), 4)) for n, v in zip(names, values)}

    fast = YoloOnnxDetector(model)
    sample = load_image(files[0])
    from PIL import Image

    frame = np.asarray(Image.fromarray(sample).resize((848, 480), Image.BILINEAR))
    lat = fast.latency_ms(frame, repeats=latency_repeats)
    lat_native = fast.latency_ms(sample, repeats=latency_repeats)
    return {
        "map50": per_class(ap[:, 0]),
        "map50_95": per_class(np.array([float(np.mean(r)) if np.all(np.isfinite(r)) else float("nan") for r in ap])),
        "latency_ms_median": round(lat["latency_ms_median"], 2),
        "latency_ms_p90": round(lat["latency_ms_p90"], 2),
        "latency_frame_px": [848, 480],
        "latency_ms_median_native": round(lat_native["latency_ms_median"], 2),
        "native_image_px": [int(sample.shape[1]), int(sample.shape[0])],
        "n_images": acc.n_images,
        "n_boxes": {n: int(k) for n, k in zip(names, n_gt)},
        "input_size": det.input_size,
        "iou_thresholds": [float(t) for t in IOU_THRESHOLDS],
        "score_threshold": score_threshold,
        "nms_iou_threshold": iou_threshold,
        "model": str(model),
        "data": str(data),
        "split": split,
        "eval_wall_s": round(eval_s, 1),
        "cpu": platform.processor() or platform.machine(),
        "threads": "onnxruntime default",
    }
