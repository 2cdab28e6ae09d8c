"""Object detector of flyanchor: classes ``bar``, ``branch``, ``anchor`` (a flying-anchor drone).

* :mod:`flyanchor.detector.dataset` — domain-randomised, auto-labelled simulator renders in YOLO format.
* :mod:`flyanchor.detector.onnx_detector` — :class:`YoloOnnxDetector`: an ultralytics YOLO11 detection
  ONNX run by onnxruntime (no torch), behind :class:`flyanchor.recognition.detection.Detector`;
  :func:`detector_benchmark` for ``flyanchor bench``.
* :mod:`flyanchor.detector.oracle` — :class:`OracleDetector`: boxes from simulator segmentation (simulation only).
* :mod:`flyanchor.detector.metrics` — COCO-style AP50 / AP50-95 in numpy.
* :mod:`flyanchor.detector.evaluate` — ``flyanchor detector eval``.
* :mod:`flyanchor.detector.train` — training through ultralytics (optional extra ``train``).
* :mod:`flyanchor.detector.cli` — ``flyanchor detector dataset|train|eval``.

Names are resolved lazily, so importing this package pulls in neither MuJoCo nor onnxruntime.
"""

from __future__ import annotations

from typing import Any

#: Class names of the shipped detector, in YOLO class-id order.
CLASS_NAMES: tuple[str, ...] = ("bar", "branch", "anchor")

_LAZY = {
    "YoloOnnxDetector": "flyanchor.detector.onnx_detector",
    "YoloOnnxConfig": "flyanchor.detector.onnx_detector",
    "detector_benchmark": "flyanchor.detector.onnx_detector",
    "default_model_path": "flyanchor.detector.onnx_detector",
    "rect_model_path": "flyanchor.detector.onnx_detector",
    "square_model_path": "flyanchor.detector.onnx_detector",
    "OracleDetector": "flyanchor.detector.oracle",
    "OracleConfig": "flyanchor.detector.oracle",
    "DatasetConfig": "flyanchor.detector.dataset",
    "write_dataset": "flyanchor.detector.dataset",
    "evaluate_model": "flyanchor.detector.evaluate",
}

__all__ = ["CLASS_NAMES", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'flyanchor.detector' has no attribute {name!r}")
