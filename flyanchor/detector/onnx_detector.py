"""An ultralytics YOLO11 detection model (ONNX) run by onnxruntime — no torch.

Pipeline of :meth:`YoloOnnxDetector.detect` for an RGB image (H, W, 3) uint8:

1. **Letterbox** (:func:`letterbox`): resize keeping the aspect ratio (bilinear; Pillow if installed)
   so the image fits the model's square input (S, S), pad the rest with grey 114, centred.
2. **Tensor**: (1, 3, S, S) float32 in [0, 1] (NCHW, RGB order, like ultralytics' exporter expects).
3. **Run** → output ``(1, 4 + nc, N)``: for each of the N anchor points, box centre x, centre y,
   width, height [input px] and nc class probabilities (already sigmoid-activated; no objectness).
4. **Decode** (:func:`decode_yolo_output`): score = max class probability, class = argmax, score
   threshold, boxes to (x1, y1, x2, y2).
5. **Class-wise NMS** (:func:`batched_nms`), keep at most ``max_detections``.
6. Boxes back to the original image's pixel-edge coordinates (:meth:`LetterboxInfo.to_original`), clipped.

Class names and the input size come from the model's metadata (``names`` is a Python dict literal,
``imgsz`` a list literal, both written by the ultralytics exporter); a static input shape is used
when ``imgsz`` is absent. A missing, corrupt or foreign model raises :class:`FileNotFoundError` /
:class:`ValueError` naming the file.
"""

from __future__ import annotations

import ast
import hashlib
import statistics
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

from flyanchor.recognition.detection import Detection

#: Padding value of the letterbox (ultralytics' grey).
PAD_VALUE: int = 114


class YoloOnnxConfig(BaseModel):
    """Post-processing and runtime settings of :class:`YoloOnnxDetector`."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    score_threshold: float = Field(0.25, ge=0.0, le=1.0, description="minimum class probability kept [-]")
    iou_threshold: float = Field(0.45, gt=0.0, le=1.0, description="NMS IoU above which the lower-scored box of a class is dropped [-]")
    max_detections: int = Field(100, ge=1, le=10000, description="detections kept per image after NMS")
    max_candidates: int = Field(3000, ge=1, le=100000, description="highest-scoring boxes entering NMS")
    num_threads: int | None = Field(None, ge=1, le=256, description="onnxruntime intra-op threads (None: its default)")
    spin_wait: bool = Field(True, description="onnxruntime's intra-op threads spin between operators (its default; "
                                              "off, they sleep and leave the cores to the other threads of the process)")


@dataclass(frozen=True)
class LetterboxInfo:
    """Geometry of one letterbox: original size (``width``, ``height``) [px], resized content size
    (``new_width``, ``new_height``) [px], padding ``left`` / ``top`` [px] inside the input, whose longer
    side is ``input_size`` [px] (a square input, or the rectangle ``input_hw`` of
    :func:`letterbox_geometry`)."""

    width: int
    height: int
    new_width: int
    new_height: int
    left: int
    top: int
    input_size: int

    @property
    def scale_xy(self) -> tuple[float, float]:
        """Input px per original px along x and y (equal up to rounding of the resized size)."""
        return self.new_width / self.width, self.new_height / self.height

    def to_input(self, boxes_xyxy: NDArray[np.floating]) -> NDArray[np.float64]:
        """Boxes (N, 4) in original pixel-edge coordinates → model-input coordinates [px]."""
        sx, sy = self.scale_xy
        b = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
        return b * np.array([sx, sy, sx, sy]) + np.array([self.left, self.top, self.left, self.top], dtype=np.float64)

    def to_original(self, boxes_xyxy: NDArray[np.floating], clip: bool = True) -> NDArray[np.float64]:
        """Boxes (N, 4) in model-input coordinates [px] → original pixel-edge coordinates, optionally clipped to the image."""
        sx, sy = self.scale_xy
        b = (np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4) - np.array([self.left, self.top, self.left, self.top], dtype=np.float64))
        b = b / np.array([sx, sy, sx, sy])
        if clip:
            b[:, 0::2] = np.clip(b[:, 0::2], 0.0, float(self.width))
            b[:, 1::2] = np.clip(b[:, 1::2], 0.0, float(self.height))
        return b


def letterbox_geometry(width: int, height: int, input_size: int,
                       input_hw: tuple[int, int] | None = None) -> LetterboxInfo:
    """Where an image ``width`` × ``height`` [px] lands in the input: the image scaled as into a square
    of side ``input_size`` [px], centred in that square or in the rectangle ``input_hw`` = (height,
    width) [px] (the same scale while the scaled image fits it: a rectangular input only drops
    padding)."""
    if width < 1 or height < 1:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    in_h, in_w = (input_size, input_size) if input_hw is None else (int(input_hw[0]), int(input_hw[1]))
    if in_h < 1 or in_w < 1 or max(in_h, in_w) > input_size:
        raise ValueError(f"input_hw must be positive and at most input_size={input_size}, got {input_hw!r}")
    r = min(input_size / width, input_size / height, in_w / width, in_h / height)
    nw, nh = max(1, min(in_w, int(round(width * r)))), max(1, min(in_h, int(round(height * r))))
    return LetterboxInfo(width, height, nw, nh, (in_w - nw) // 2, (in_h - nh) // 2, input_size)


def _axis_weights(n_in: int, n_out: int) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.float32]]:
    """Bilinear sample indices (i0, i1) and weights of i1 for resizing one axis, pixel-centre aligned."""
    x = (np.arange(n_out, dtype=np.float64) + 0.5) * (n_in / n_out) - 0.5
    x = np.clip(x, 0.0, n_in - 1.0)
    i0 = np.floor(x).astype(np.intp)
    i1 = np.minimum(i0 + 1, n_in - 1)
    return i0, i1, (x - i0).astype(np.float32)


def resize_bilinear(rgb: NDArray[np.uint8], new_width: int, new_height: int) -> NDArray[np.float32]:
    """Bilinear resize (H, W, C) uint8 → (new_height, new_width, C) float32 in [0, 255].

    When shrinking by more than 2×, the image is first box-averaged by an integer factor so the result is not aliased."""
    img = np.asarray(rgb)
    h, w = img.shape[:2]
    f = int(min(w // max(new_width, 1), h // max(new_height, 1)))
    src = img.astype(np.float32)
    if f >= 2:
        hh, ww = (h // f) * f, (w // f) * f
        src = src[:hh, :ww].reshape(hh // f, f, ww // f, f, -1).mean(axis=(1, 3))
        h, w = src.shape[:2]
    if (h, w) == (new_height, new_width):
        return src
    y0, y1, wy = _axis_weights(h, new_height)
    x0, x1, wx = _axis_weights(w, new_width)
    top = src[y0]
    bot = src[y1]
    wy = wy[:, None, None]
    rows = top + (bot - top) * wy  # (nh, w, C)
    left, right = rows[:, x0], rows[:, x1]
    return left + (right - left) * wx[None, :, None]


def resize_image(rgb: NDArray[np.uint8], new_width: int, new_height: int) -> NDArray[np.uint8]:
    """Resize (H, W, 3) uint8 → (new_height, new_width, 3) uint8: Pillow's antialiased bilinear filter
    when Pillow is installed (≈ 2 ms for 848×480 → 320×181), else :func:`resize_bilinear` in numpy."""
    img = np.ascontiguousarray(rgb)
    if img.shape[1] == new_width and img.shape[0] == new_height:
        return img
    try:
        from PIL import Image
    except ImportError:
        return np.clip(np.rint(resize_bilinear(img, new_width, new_height)), 0, 255).astype(np.uint8)
    return np.asarray(Image.fromarray(img).resize((new_width, new_height), Image.BILINEAR))


def letterbox(rgb: NDArray[np.uint8], input_size: int, pad_value: int = PAD_VALUE,
              input_hw: tuple[int, int] | None = None) -> tuple[NDArray[np.float32], LetterboxInfo]:
    """Letterbox an RGB image (H, W, 3) uint8 into the model tensor (1, 3, S, S) float32 in [0, 1], or
    (1, 3, h, w) for a rectangular input ``input_hw`` = (h, w) [px] (see :func:`letterbox_geometry`)."""
    img = np.asarray(rgb)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"rgb must be an (H, W, 3) uint8 image, got shape {img.shape} dtype {img.dtype}")
    info = letterbox_geometry(img.shape[1], img.shape[0], input_size, input_hw)
    in_h, in_w = (input_size, input_size) if input_hw is None else input_hw
    canvas = np.full((3, in_h, in_w), pad_value, dtype=np.uint8)
    resized = resize_image(img, info.new_width, info.new_height)
    canvas[:, info.top:info.top + info.new_height, info.left:info.left + info.new_width] = resized.transpose(2, 0, 1)
    tensor = canvas[None].astype(np.float32)
    tensor *= np.float32(1.0 / 255.0)
    return tensor, info


# --- post-processing ---------------------------------------------------------------------------------------


def box_iou(a: NDArray[np.floating], b: NDArray[np.floating]) -> NDArray[np.float64]:
    """Pairwise IoU (N, M) of boxes ``a`` (N, 4) and ``b`` (M, 4), xyxy."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.prod(np.clip(rb - lt, 0.0, None), axis=2)
    area_a = np.prod(np.clip(a[:, 2:] - a[:, :2], 0.0, None), axis=1)
    area_b = np.prod(np.clip(b[:, 2:] - b[:, :2], 0.0, None), axis=1)
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def nms(boxes_xyxy: NDArray[np.floating], scores: NDArray[np.floating], iou_threshold: float) -> NDArray[np.intp]:
    """Greedy non-maximum suppression: indices of the kept boxes (K,), highest score first.

    ``boxes_xyxy`` (N, 4), ``scores`` (N,); a box is dropped when its IoU with a kept, higher-scored
    box exceeds ``iou_threshold``. Each step compares one kept box against all remaining ones at once."""
    b = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    if b.shape[0] != s.shape[0]:
        raise ValueError(f"boxes ({b.shape[0]}) and scores ({s.shape[0]}) differ in length")
    order = np.argsort(-s, kind="stable")
    areas = np.prod(np.clip(b[:, 2:] - b[:, :2], 0.0, None), axis=1)
    keep: list[int] = []
    while order.size:
        i = int(order[0])
        keep.append(i)
        rest = order[1:]
        if rest.size == 0:
            break
        lt = np.maximum(b[i, :2], b[rest, :2])
        rb = np.minimum(b[i, 2:], b[rest, 2:])
        inter = np.prod(np.clip(rb - lt, 0.0, None), axis=1)
        union = areas[i] + areas[rest] - inter
        iou = np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)
        order = rest[iou <= iou_threshold]
    return np.asarray(keep, dtype=np.intp)


def batched_nms(boxes_xyxy: NDArray[np.floating], scores: NDArray[np.floating], classes: NDArray[np.integer],
                iou_threshold: float) -> NDArray[np.intp]:
    """Class-wise NMS: boxes of different classes never suppress each other. Indices kept (K,), by score.

    Implemented as one NMS over boxes shifted by ``class × (span + 1)`` so classes cannot overlap."""
    b = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
    if b.shape[0] == 0:
        return np.zeros(0, dtype=np.intp)
    c = np.asarray(classes).reshape(-1).astype(np.float64)
    span = float(np.max(b) - min(float(np.min(b)), 0.0)) + 1.0
    return nms(b + (c * span)[:, None], scores, iou_threshold)


def decode_yolo_output(output: NDArray[np.floating], num_classes: int, score_threshold: float,
                       max_candidates: int = 3000) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
    """Decode an ultralytics detection output (1, 4 + nc, N) or (4 + nc, N) →
    (boxes (K, 4) xyxy [input px], scores (K,), class ids (K,)), scores ≥ ``score_threshold``,
    at most ``max_candidates`` highest first."""
    out = np.asarray(output)
    if out.ndim == 3:
        if out.shape[0] != 1:
            raise ValueError(f"expected batch 1, got output shape {out.shape}")
        out = out[0]
    if out.ndim != 2 or out.shape[0] != 4 + num_classes:
        raise ValueError(f"expected output (1, {4 + num_classes}, N) for {num_classes} classes, got {np.asarray(output).shape}")
    cls_prob = out[4:]
    cls = np.argmax(cls_prob, axis=0)
    score = cls_prob[cls, np.arange(out.shape[1])]
    idx = np.flatnonzero(score >= score_threshold)
    if idx.size > max_candidates:
        idx = idx[np.argpartition(-score[idx], max_candidates - 1)[:max_candidates]]
    cx, cy, w, h = (out[k, idx].astype(np.float64) for k in range(4))
    boxes = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)
    return boxes, score[idx].astype(np.float64), cls[idx].astype(np.int64)


def parse_names(text: str, source: str) -> list[str]:
    """Class names from ultralytics' ``names`` metadata (a dict literal ``{0: 'bar', ...}`` or a list literal)."""
    try:
        value = ast.literal_eval(text)
    except (ValueError, SyntaxError) as exc:
        raise ValueError(f"{source}: metadata 'names' is not a Python literal ({exc}): {text[:80]!r}") from None
    if isinstance(value, dict):
        keys = sorted(value)
        if keys != list(range(len(keys))):
            raise ValueError(f"{source}: metadata 'names' must map 0..n-1 to names, got keys {keys}")
        return [str(value[k]) for k in keys]
    if isinstance(value, (list, tuple)):
        return [str(v) for v in value]
    raise ValueError(f"{source}: metadata 'names' must be a dict or list, got {type(value).__name__}")


def _parse_imgsz(text: str, source: str) -> tuple[int, int]:
    """The metadata ``imgsz`` (one side, or [height, width]) → (height, width) [px]."""
    try:
        value = ast.literal_eval(text)
    except (ValueError, SyntaxError):
        raise ValueError(f"{source}: metadata 'imgsz' is not a literal: {text!r}") from None
    sizes = [int(v) for v in (value if isinstance(value, (list, tuple)) else [value])]
    if len(sizes) not in (1, 2) or min(sizes) < 1:
        raise ValueError(f"{source}: metadata imgsz = {sizes} is not one side or [height, width] in px")
    return (sizes[0], sizes[-1])


class YoloOnnxDetector:
    """:class:`~flyanchor.recognition.detection.Detector` running an ultralytics YOLO detection ONNX.

    ``model_path``: the ``.onnx`` file; ``score_threshold`` / ``iou_threshold`` (override ``config``);
    ``input_size`` [px]: square input side, by default from the metadata ``imgsz`` (or the static
    input shape). A model whose input is a rectangle (a square model with the letterbox padding cut
    off, e.g. ``models/flyanchor_yolo11n_320x192.onnx``) takes the image at the scale of its longer
    side. ``class_names`` overrides the metadata names. Attributes: ``names``, ``input_size`` (the
    longer side) and ``input_hw`` (height, width) [px].
    """

    def __init__(self, model_path: str | Path, score_threshold: float | None = None, iou_threshold: float | None = None,
                 input_size: int | None = None, config: YoloOnnxConfig | None = None,
                 class_names: Sequence[str] | None = None) -> None:
        cfg = config or YoloOnnxConfig()
        upd = {k: v for k, v in (("score_threshold", score_threshold), ("iou_threshold", iou_threshold)) if v is not None}
        self.config = YoloOnnxConfig.model_validate({**cfg.model_dump(), **upd})
        self.model_path = Path(model_path)
        src = str(self.model_path)
        if not self.model_path.is_file():
            raise FileNotFoundError(f"{src}: detector model file not found")
        import onnxruntime as ort

        opts = ort.SessionOptions()
        if self.config.num_threads is not None:
            opts.intra_op_num_threads = self.config.num_threads
        if not self.config.spin_wait:
            opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        opts.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(src, sess_options=opts, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types for bad protobufs / graphs
            raise ValueError(f"{src}: not a loadable ONNX model ({type(exc).__name__}: {str(exc).strip()[:200]})") from None
        meta = self.session.get_modelmeta().custom_metadata_map or {}
        inputs, outputs = self.session.get_inputs(), self.session.get_outputs()
        if len(inputs) != 1 or len(inputs[0].shape) != 4:
            raise ValueError(f"{src}: not a YOLO detection model: expected one (1, 3, S, S) input, got "
                             f"{[(i.name, i.shape) for i in inputs]}")
        shape = inputs[0].shape
        if isinstance(shape[1], int) and shape[1] != 3:
            raise ValueError(f"{src}: not a YOLO detection model: input has {shape[1]} channels, expected 3")
        if inputs[0].type != "tensor(float)":
            raise ValueError(f"{src}: input type {inputs[0].type} is not supported (float32 exports only)")
        if str(meta.get("end2end", "False")).lower() == "true" or (len(outputs[0].shape) == 3 and outputs[0].shape[2] == 6):
            raise ValueError(f"{src}: end-to-end (NMS-included) exports are not supported; export with nms=False")
        if meta.get("task", "detect") != "detect":
            raise ValueError(f"{src}: task {meta.get('task')!r} is not 'detect'")
        if class_names is not None:
            self.names = [str(n) for n in class_names]
        elif "names" in meta:
            self.names = parse_names(meta["names"], src)
        else:
            raise ValueError(f"{src}: no 'names' in the model metadata (not an ultralytics export?); pass class_names")
        if input_size is not None:
            hw = (int(input_size), int(input_size))
        elif "imgsz" in meta:
            hw = _parse_imgsz(meta["imgsz"], src)
        elif isinstance(shape[2], int) and isinstance(shape[3], int):
            hw = (int(shape[2]), int(shape[3]))
        else:
            raise ValueError(f"{src}: input size unknown (no 'imgsz' metadata, dynamic input shape); pass input_size")
        for dim, want in ((shape[2], hw[0]), (shape[3], hw[1])):
            if isinstance(dim, int) and dim != want:
                raise ValueError(f"{src}: static input shape {shape} does not match input size {hw[0]}x{hw[1]} (h x w)")
        self.input_hw: tuple[int, int] = hw
        self.input_size = max(hw)
        if len(outputs) < 1 or len(outputs[0].shape) != 3:
            raise ValueError(f"{src}: not a YOLO detection model: expected output (1, 4 + nc, N), got "
                             f"{[(o.name, o.shape) for o in outputs]}")
        ch = outputs[0].shape[1]
        if isinstance(ch, int) and ch != 4 + len(self.names):
            raise ValueError(f"{src}: output has {ch} channels but {len(self.names)} class names need {4 + len(self.names)}")
        self._input_name = inputs[0].name
        self._output_name = outputs[0].name
        self._checked_output = isinstance(ch, int)

    # -- pipeline --------------------------------------------------------------------------------------

    def run_raw(self, tensor: NDArray[np.float32]) -> NDArray[np.float32]:
        """Run the network on a prepared tensor (1, 3, h, w) (:attr:`input_hw`) → raw output (1, 4 + nc, N)."""
        out = self.session.run([self._output_name], {self._input_name: tensor})[0]
        if not self._checked_output:
            if out.ndim != 3 or out.shape[1] != 4 + len(self.names):
                raise ValueError(f"{self.model_path}: output shape {out.shape} is not (1, {4 + len(self.names)}, N)")
            self._checked_output = True
        return out

    def detect_arrays(self, rgb: NDArray[np.uint8]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
        """Detect in ``rgb`` (H, W, 3) uint8 → (boxes (K, 4) xyxy [px, original image], scores (K,), class ids (K,))."""
        tensor, info = letterbox(rgb, self.input_size, input_hw=self.input_hw)
        out = self.run_raw(tensor)
        c = self.config
        boxes, scores, cls = decode_yolo_output(out, len(self.names), c.score_threshold, c.max_candidates)
        keep = batched_nms(boxes, scores, cls, c.iou_threshold)[: c.max_detections]
        boxes = info.to_original(boxes[keep])
        ok = (boxes[:, 2] - boxes[:, 0] > 1e-3) & (boxes[:, 3] - boxes[:, 1] > 1e-3)
        return boxes[ok], scores[keep][ok], cls[keep][ok]

    def detect(self, rgb: NDArray[np.uint8]) -> list[Detection]:
        """Detect objects in ``rgb`` (H, W, 3) uint8; boxes in pixel-edge coordinates of that image."""
        boxes, scores, cls = self.detect_arrays(rgb)
        return [Detection(tuple(float(v) for v in b), self.names[int(k)], float(min(max(s, 0.0), 1.0)))  # type: ignore[arg-type]
                for b, s, k in zip(boxes, scores, cls)]

    def latency_ms(self, rgb: NDArray[np.uint8], repeats: int = 50, warmup: int = 5) -> dict[str, float]:
        """Wall time [ms] of :meth:`detect` on one image (pre- and post-processing included): median, p90."""
        for _ in range(warmup):
            self.detect(rgb)
        times = []
        for _ in range(max(1, repeats)):
            t0 = time.perf_counter()
            self.detect(rgb)
            times.append(1e3 * (time.perf_counter() - t0))
        return {"latency_ms_median": statistics.median(times), "latency_ms_p90": float(np.percentile(times, 90))}


#: sha256 of the shipped model files (``models/MODEL_CARD.md``), by file name.
SHIPPED_MODEL_SHA256: dict[str, str] = {
    "flyanchor_yolo11n_320.onnx": "ce5beb402bfe132709db6c43f8dc673ad26b83c7158a4847b4230c2ee0e2627a",
    "flyanchor_yolo11n_320x192.onnx": "bad9c72c78be3dd21e34e553f040a89a82f30b09567a2ba47f6f594a9749a8a6",
}


def check_shipped_model(path: str | Path) -> Path:
    """``path`` if its file is the shipped model of that name, byte for byte (its sha256 is in
    :data:`SHIPPED_MODEL_SHA256`); else ``ValueError`` naming the file and both digests (a modified or
    damaged file is run only when passed as the user's own model path)."""
    p = Path(path)
    want = SHIPPED_MODEL_SHA256.get(p.name)
    if want is None:
        raise ValueError(f"{p}: not one of the shipped models {sorted(SHIPPED_MODEL_SHA256)}")
    got = hashlib.sha256(p.read_bytes()).hexdigest()
    if got != want:
        raise ValueError(f"{p}: sha256 {got[:16]}… is not the shipped model's {want[:16]}… (modified or damaged); "
                         f"pass --detector {p} to run it as your own model")
    return p


def square_model_path() -> Path:
    """The trained export, 320 × 320 input: ``<repo>/models/flyanchor_yolo11n_320.onnx`` (for frames
    other than 16:9, which it takes at the scale of their longer side without cutting anything)."""
    return Path(__file__).resolve().parents[2] / "models" / "flyanchor_yolo11n_320.onnx"


def rect_model_path() -> Path:
    """The trained network with a 192 × 320 (h × w) input, the letterbox padding of a 16:9 frame cut off
    (``scripts/rect_model.py``): ``<repo>/models/flyanchor_yolo11n_320x192.onnx``. A D455 frame of
    848 × 480 lands in it at the same pixels as in :func:`square_model_path`'s input."""
    return square_model_path().with_name("flyanchor_yolo11n_320x192.onnx")


def default_model_path() -> Path:
    """The shipped detector (``--detector yolo``): :func:`rect_model_path`, for the D455's 16:9 frames."""
    return rect_model_path()


def detector_benchmark(model_path: str | Path | None = None, repeats: int = 30, width: int = 848, height: int = 480,
                       seed: int = 0) -> dict[str, Any]:
    """For ``flyanchor bench``: median latency [ms] of the shipped detector on one ``width`` × ``height``
    frame (pre- and post-processing included). Uses a shipped sample render when present, else noise."""
    path = Path(model_path) if model_path is not None else default_model_path()
    det = YoloOnnxDetector(path)
    sample = path.parent / "samples" / "images" / "test"
    rgb: NDArray[np.uint8] | None = None
    pngs = sorted(p for p in sample.iterdir() if p.suffix in (".jpg", ".png")) if sample.is_dir() else []
    if pngs:
        try:
            from flyanchor.detector.dataset import load_image

            rgb = load_image(pngs[0])
            if (rgb.shape[1], rgb.shape[0]) != (width, height):
                from PIL import Image

                rgb = np.asarray(Image.fromarray(rgb).resize((width, height), Image.BILINEAR))
        except ImportError:
            rgb = None
    if rgb is None:
        rgb = np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)
    lat = det.latency_ms(rgb, repeats=repeats)
    return {"detector_ms_median": lat["latency_ms_median"], "detector_input_px": det.input_size,
            "detector_image_px": [int(rgb.shape[1]), int(rgb.shape[0])]}
