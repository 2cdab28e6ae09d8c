"""MCAP recording with JSON-encoded Foxglove messages (opens in Foxglove / Lichtblick and any MCAP reader).

:class:`FoxgloveMcapWriter` wraps :class:`mcap.writer.Writer`: every channel carries JSON messages
(``message_encoding="json"``) described by a JSON schema (``encoding="jsonschema"``) whose name is the
Foxglove message type (``foxglove.CompressedImage``, ``foxglove.RawImage``, ``foxglove.PointCloud``,
``foxglove.FrameTransforms``, ``foxglove.SceneUpdate``, ``foxglove.ImageAnnotations``,
``foxglove.CameraCalibration``, ``foxglove.Log``), so a viewer shows them in its image, 3D, plot and
log panels; bytes fields (image data, packed points) are base64 strings, as Foxglove's JSON encoding
requires. Custom messages (``flyanchor.*``) carry a schema of their own.

Timestamps are the simulator's clock [s] → ``log_time`` / ``publish_time`` [ns]. The file is only
valid once :meth:`FoxgloveMcapWriter.close` wrote the footer: use it as a context manager (or in
``try/finally``) so that an exception or Ctrl-C still leaves a readable file.

Conventions: positions [m], quaternions (x, y, z, w) as in scipy, frames are Foxglove frame ids
(``world`` is the root; the camera frame is optical: x right, y down, z forward).
"""

from __future__ import annotations

import base64
import io
import json
import math
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

__all__ = ["FoxgloveMcapWriter", "SCHEMAS", "entity", "pose", "quat_xyzw", "rgba", "stamp", "vec3"]

# --------------------------------------------------------------------------------------------- schemas
_NUM = {"type": "number"}
_INT = {"type": "integer"}
_STR = {"type": "string"}
_B64 = {"type": "string", "contentEncoding": "base64"}
_TIME = {"type": "object", "title": "time", "properties": {"sec": {"type": "integer", "minimum": 0},
                                                             "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}
_DURATION = {"type": "object", "title": "duration", "properties": {"sec": _INT, "nsec": {"type": "integer", "minimum": 0}}}
_VEC2 = {"type": "object", "title": "foxglove.Point2", "properties": {"x": _NUM, "y": _NUM}}
_VEC3 = {"type": "object", "title": "foxglove.Vector3", "properties": {"x": _NUM, "y": _NUM, "z": _NUM}}
_POINT3 = {"type": "object", "title": "foxglove.Point3", "properties": {"x": _NUM, "y": _NUM, "z": _NUM}}
_QUAT = {"type": "object", "title": "foxglove.Quaternion", "properties": {"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM}}
_POSE = {"type": "object", "title": "foxglove.Pose", "properties": {"position": _VEC3, "orientation": _QUAT}}
_COLOR = {"type": "object", "title": "foxglove.Color", "properties": {"r": _NUM, "g": _NUM, "b": _NUM, "a": _NUM}}


def _obj(title: str, description: str, **properties: Any) -> dict[str, Any]:
    return {"title": title, "description": description, "type": "object", "properties": properties}


def _arr(item: dict[str, Any]) -> dict[str, Any]:
    return {"type": "array", "items": item}


_TRANSFORM = _obj("foxglove.FrameTransform", "A transform between two reference frames in 3D space",
                  timestamp=_TIME, parent_frame_id=_STR, child_frame_id=_STR, translation=_VEC3, rotation=_QUAT)
_LINE = _obj("foxglove.LinePrimitive", "A primitive representing a series of points connected by lines",
             type={"type": "integer", "description": "0 LINE_STRIP, 1 LINE_LOOP, 2 LINE_LIST"}, pose=_POSE,
             thickness=_NUM, scale_invariant={"type": "boolean"}, points=_arr(_POINT3), color=_COLOR,
             colors=_arr(_COLOR), indices=_arr(_INT))
_SPHERE = _obj("foxglove.SpherePrimitive", "A primitive representing a sphere or ellipsoid", pose=_POSE, size=_VEC3, color=_COLOR)
_CUBE = _obj("foxglove.CubePrimitive", "A primitive representing a cube or rectangular prism", pose=_POSE, size=_VEC3, color=_COLOR)
_CYLINDER = _obj("foxglove.CylinderPrimitive", "A primitive representing a cylinder (flat faces perpendicular to z)",
                 pose=_POSE, size=_VEC3, bottom_scale=_NUM, top_scale=_NUM, color=_COLOR)
_ARROW = _obj("foxglove.ArrowPrimitive", "A primitive representing an arrow (identity pose points along +x)",
              pose=_POSE, shaft_length=_NUM, shaft_diameter=_NUM, head_length=_NUM, head_diameter=_NUM, color=_COLOR)
_TEXT = _obj("foxglove.TextPrimitive", "A primitive representing a text label", pose=_POSE, billboard={"type": "boolean"},
             font_size=_NUM, scale_invariant={"type": "boolean"}, color=_COLOR, text=_STR)
_ENTITY = _obj("foxglove.SceneEntity", "A visual element in a 3D scene", timestamp=_TIME, frame_id=_STR, id=_STR,
               lifetime=_DURATION, frame_locked={"type": "boolean"},
               metadata=_arr(_obj("foxglove.KeyValuePair", "A key with its associated value", key=_STR, value=_STR)),
               arrows=_arr(_ARROW), cubes=_arr(_CUBE), spheres=_arr(_SPHERE), cylinders=_arr(_CYLINDER),
               lines=_arr(_LINE), triangles=_arr({"type": "object"}), texts=_arr(_TEXT), models=_arr({"type": "object"}))
_FIELD = _obj("foxglove.PackedElementField", "A field present within each element in a byte array of packed elements",
              name=_STR, offset={"type": "integer", "minimum": 0},
              type={"type": "integer", "description": "1 UINT8, 2 INT8, 3 UINT16, 4 INT16, 5 UINT32, 6 INT32, 7 FLOAT32, 8 FLOAT64"})

#: JSON schema per schema name (Foxglove's names for Foxglove types).
SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.CompressedImage": _obj("foxglove.CompressedImage", "A compressed image", timestamp=_TIME, frame_id=_STR,
                                     data=_B64, format=_STR),
    "foxglove.RawImage": _obj("foxglove.RawImage", "A raw image", timestamp=_TIME, frame_id=_STR, width=_INT, height=_INT,
                              encoding=_STR, step=_INT, data=_B64),
    "foxglove.CameraCalibration": _obj("foxglove.CameraCalibration", "Camera calibration parameters", timestamp=_TIME,
                                       frame_id=_STR, width=_INT, height=_INT, distortion_model=_STR, D=_arr(_NUM),
                                       K=_arr(_NUM), R=_arr(_NUM), P=_arr(_NUM)),
    "foxglove.ImageAnnotations": _obj(
        "foxglove.ImageAnnotations", "Array of annotations for a 2D image",
        circles=_arr({"type": "object"}),
        points=_arr(_obj("foxglove.PointsAnnotation", "An array of points on a 2D image", timestamp=_TIME,
                         type={"type": "integer", "description": "1 POINTS, 2 LINE_LOOP, 3 LINE_STRIP, 4 LINE_LIST"},
                         points=_arr(_VEC2), outline_color=_COLOR, outline_colors=_arr(_COLOR), fill_color=_COLOR,
                         thickness=_NUM)),
        texts=_arr(_obj("foxglove.TextAnnotation", "A text label on a 2D image", timestamp=_TIME, position=_VEC2,
                        text=_STR, font_size=_NUM, text_color=_COLOR, background_color=_COLOR))),
    "foxglove.PointCloud": _obj("foxglove.PointCloud", "A collection of N-dimensional points", timestamp=_TIME,
                                frame_id=_STR, pose=_POSE, point_stride={"type": "integer", "minimum": 0},
                                fields=_arr(_FIELD), data=_B64),
    "foxglove.FrameTransforms": _obj("foxglove.FrameTransforms", "An array of FrameTransform messages",
                                     transforms=_arr(_TRANSFORM)),
    "foxglove.SceneUpdate": _obj("foxglove.SceneUpdate", "An update to the entities displayed in a 3D scene",
                                 deletions=_arr({"type": "object"}), entities=_arr(_ENTITY)),
    "foxglove.Log": _obj("foxglove.Log", "A log message", timestamp=_TIME,
                         level={"type": "integer", "description": "1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL"},
                         message=_STR, name=_STR, file=_STR, line={"type": "integer", "minimum": 0}),
}

#: Foxglove packed-field type ids.
FLOAT32 = 7


# --------------------------------------------------------------------------------------------- helpers
def stamp(t_s: float) -> dict[str, int]:
    """Foxglove time {sec, nsec} of ``t_s`` [s] (≥ 0)."""
    ns = _ns(t_s)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _ns(t_s: float) -> int:
    if not (isinstance(t_s, (int, float, np.floating)) and math.isfinite(t_s) and t_s >= 0.0):
        raise ValueError(f"t_s must be a finite time >= 0 [s], got {t_s!r}")
    return int(round(float(t_s) * 1e9))


def vec3(p: ArrayLike) -> dict[str, float]:
    """{x, y, z} of a (3,) vector."""
    v = np.asarray(p, dtype=np.float64).reshape(3)
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def quat_xyzw(q: ArrayLike) -> dict[str, float]:
    """{x, y, z, w} of a scipy-order (x, y, z, w) quaternion (4,)."""
    v = np.asarray(q, dtype=np.float64).reshape(4)
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2]), "w": float(v[3])}


def pose(T: ArrayLike | None = None, *, p: ArrayLike | None = None, R: ArrayLike | None = None) -> dict[str, Any]:
    """Foxglove pose of a transform ``T`` (4, 4), or of position ``p`` (3,) [m] and rotation matrix ``R`` (3, 3)."""
    if T is not None:
        M = np.asarray(T, dtype=np.float64).reshape(4, 4)
        p, R = M[:3, 3], M[:3, :3]
    p = np.zeros(3) if p is None else p
    q = np.array([0.0, 0.0, 0.0, 1.0]) if R is None else Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_quat()
    return {"position": vec3(p), "orientation": quat_xyzw(q)}


def rgba(r: float, g: float, b: float, a: float = 1.0) -> dict[str, float]:
    """Foxglove colour, components in [0, 1]."""
    return {"r": float(r), "g": float(g), "b": float(b), "a": float(a)}


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")


def _finite(x: Any) -> Any:
    """JSON-safe copy: non-finite floats → None, numpy scalars/arrays → Python."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, np.ndarray):
        return _finite(x.tolist())
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


# --------------------------------------------------------------------------------------------- writer
class FoxgloveMcapWriter:
    """Writes an MCAP file of JSON Foxglove messages to ``path`` (parent folders are created).

    ``compression``: ``"zstd"`` (default), ``"lz4"`` or ``"none"``. Channels are registered on first use
    of a topic; a topic keeps the schema it was first written with (:class:`ValueError` otherwise).
    ``message_count`` counts messages per topic. Close it (context manager) to write the footer.
    """

    def __init__(self, path: str | Path, *, compression: str = "zstd", profile: str = "") -> None:
        from mcap.writer import CompressionType, Writer

        kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        if compression not in kinds:
            raise ValueError(f"compression must be one of {sorted(kinds)}, got {compression!r}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        try:
            self._writer = Writer(self._file, compression=kinds[compression])
            self._writer.start(profile=profile, library="flyanchor")
        except BaseException:
            self._file.close()
            raise
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}
        self.message_count: dict[str, int] = {}
        self.closed = False

    # -- plumbing -----------------------------------------------------------------------------------
    def __enter__(self) -> "FoxgloveMcapWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Write the summary and footer and close the file; idempotent."""
        if self.closed:
            return
        self.closed = True
        try:
            self._writer.finish()
        finally:
            self._file.close()

    def _schema_id(self, name: str, schema: dict[str, Any] | None) -> int:
        if name not in self._schemas:
            body = schema if schema is not None else SCHEMAS.get(name)
            if body is None:
                raise ValueError(f"schema {name!r} is not a known Foxglove schema; pass its JSON schema")
            self._schemas[name] = self._writer.register_schema(name=name, encoding="jsonschema",
                                                               data=json.dumps(body).encode("utf-8"))
        return self._schemas[name]

    def write(self, topic: str, schema_name: str, t_s: float, message: dict[str, Any],
              schema: dict[str, Any] | None = None) -> None:
        """Write one JSON ``message`` on ``topic`` at simulated time ``t_s`` [s]. ``schema`` (a JSON schema)
        is required for names outside :data:`SCHEMAS`."""
        if self.closed:
            raise ValueError(f"{self.path}: the recording is closed; cannot write {topic!r}")
        if topic not in self._channels:
            sid = self._schema_id(schema_name, schema)
            self._channels[topic] = (self._writer.register_channel(topic=topic, message_encoding="json", schema_id=sid), schema_name)
        cid, name = self._channels[topic]
        if name != schema_name:
            raise ValueError(f"topic {topic!r} carries {name!r}, cannot write a {schema_name!r} on it")
        ns = _ns(t_s)
        self.message_count[topic] = self.message_count.get(topic, 0) + 1
        data = json.dumps(_finite(message), separators=(",", ":"), allow_nan=False).encode("utf-8")
        self._writer.add_message(channel_id=cid, log_time=ns, publish_time=ns, data=data,
                                 sequence=self.message_count[topic])

    # -- typed messages -----------------------------------------------------------------------------
    def compressed_image(self, topic: str, t_s: float, rgb: NDArray[np.uint8], frame_id: str, quality: int = 80) -> None:
        """RGB image (H, W, 3) uint8 as JPEG (Pillow) → ``foxglove.CompressedImage``."""
        from PIL import Image

        img = np.asarray(rgb)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise ValueError(f"rgb must be an (H, W, 3) uint8 image, got shape {img.shape} dtype {img.dtype}")
        if not 1 <= int(quality) <= 95:
            raise ValueError(f"quality must lie in 1..95, got {quality!r}")
        buf = io.BytesIO()
        Image.fromarray(np.ascontiguousarray(img)).save(buf, format="JPEG", quality=int(quality))
        self.write(topic, "foxglove.CompressedImage", t_s,
                   {"timestamp": stamp(t_s), "frame_id": frame_id, "format": "jpeg", "data": _b64(buf.getvalue())})

    def depth_image(self, topic: str, t_s: float, depth_m: NDArray[np.floating], frame_id: str, stride: int = 1) -> None:
        """Depth (H, W) [m] (0 / non-finite = no return) every ``stride``-th pixel → ``foxglove.RawImage``
        ``16UC1`` in millimetres (0 = invalid, clipped at 65.535 m)."""
        d = np.asarray(depth_m, dtype=np.float64)
        if d.ndim != 2:
            raise ValueError(f"depth_m must be an (H, W) image, got shape {d.shape}")
        if isinstance(stride, bool) or not isinstance(stride, (int, np.integer)) or stride < 1:
            raise ValueError(f"stride must be an integer >= 1, got {stride!r}")
        d = d[::stride, ::stride]
        mm = np.where(np.isfinite(d) & (d > 0), np.clip(np.rint(d * 1000.0), 0, 65535), 0).astype("<u2")
        h, w = mm.shape
        self.write(topic, "foxglove.RawImage", t_s, {"timestamp": stamp(t_s), "frame_id": frame_id, "width": w, "height": h,
                                                      "encoding": "16UC1", "step": 2 * w, "data": _b64(mm.tobytes())})

    def camera_calibration(self, topic: str, t_s: float, frame_id: str, width: int, height: int,
                           fx: float, fy: float, cx: float, cy: float) -> None:
        """Pinhole intrinsics [px] (no distortion) → ``foxglove.CameraCalibration``."""
        K = [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]
        P = [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]
        self.write(topic, "foxglove.CameraCalibration", t_s,
                   {"timestamp": stamp(t_s), "frame_id": frame_id, "width": int(width), "height": int(height),
                    "distortion_model": "plumb_bob", "D": [0.0] * 5, "K": K, "R": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], "P": P})

    def box_annotations(self, topic: str, t_s: float, boxes: Sequence[tuple[tuple[float, float, float, float], str, float]],
                        colors: dict[str, tuple[float, float, float]] | None = None) -> None:
        """Boxes [(x1, y1, x2, y2) px pixel-edge, label, score] → ``foxglove.ImageAnnotations`` (outlines + labels)."""
        colors = colors or {}
        points, texts = [], []
        for (x1, y1, x2, y2), label, score in boxes:
            c = rgba(*colors.get(label, (1.0, 1.0, 0.0)))
            points.append({"timestamp": stamp(t_s), "type": 2, "thickness": 2.0, "outline_color": c,
                           "points": [{"x": x1, "y": y1}, {"x": x2, "y": y1}, {"x": x2, "y": y2}, {"x": x1, "y": y2}],
                           "outline_colors": [], "fill_color": rgba(0, 0, 0, 0)})
            texts.append({"timestamp": stamp(t_s), "position": {"x": x1, "y": max(0.0, y1 - 2.0)}, "text": f"{label} {score:.2f}",
                          "font_size": 12.0, "text_color": c, "background_color": rgba(0, 0, 0, 0.5)})
        self.write(topic, "foxglove.ImageAnnotations", t_s, {"circles": [], "points": points, "texts": texts})

    def point_cloud(self, topic: str, t_s: float, points: ArrayLike, frame_id: str,
                    extra: dict[str, ArrayLike] | None = None) -> None:
        """Points (N, 3) [m; ``frame_id``] plus optional per-point float fields (N,) → ``foxglove.PointCloud``
        (little-endian float32 x, y, z, then the extra fields in order)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        cols = [pts[:, 0], pts[:, 1], pts[:, 2]]
        names = ["x", "y", "z"]
        for name, values in (extra or {}).items():
            v = np.asarray(values, dtype=np.float64).reshape(-1)
            if v.shape[0] != pts.shape[0]:
                raise ValueError(f"field {name!r} has {v.shape[0]} values for {pts.shape[0]} points")
            cols.append(v)
            names.append(name)
        packed = np.stack(cols, axis=1).astype("<f4") if pts.shape[0] else np.zeros((0, len(cols)), "<f4")
        fields = [{"name": n, "offset": 4 * k, "type": FLOAT32} for k, n in enumerate(names)]
        self.write(topic, "foxglove.PointCloud", t_s, {"timestamp": stamp(t_s), "frame_id": frame_id, "pose": pose(),
                                                        "point_stride": 4 * len(names), "fields": fields,
                                                        "data": _b64(packed.tobytes())})

    def frame_transforms(self, topic: str, t_s: float, transforms: Iterable[tuple[str, str, ArrayLike]]) -> None:
        """[(parent, child, T_parent_child (4, 4))] → ``foxglove.FrameTransforms``."""
        out = []
        for parent, child, T in transforms:
            pz = pose(T)
            out.append({"timestamp": stamp(t_s), "parent_frame_id": parent, "child_frame_id": child,
                        "translation": pz["position"], "rotation": pz["orientation"]})
        self.write(topic, "foxglove.FrameTransforms", t_s, {"transforms": out})

    def scene_update(self, topic: str, t_s: float, entities: list[dict[str, Any]]) -> None:
        """Scene entities (see :func:`entity`) → ``foxglove.SceneUpdate`` (each replaces the entity of the same id)."""
        self.write(topic, "foxglove.SceneUpdate", t_s, {"deletions": [], "entities": entities})

    def log(self, topic: str, t_s: float, message: str, level: int = 2, name: str = "flyanchor") -> None:
        """A text line → ``foxglove.Log`` (level 2 INFO, 3 WARNING, 4 ERROR)."""
        self.write(topic, "foxglove.Log", t_s, {"timestamp": stamp(t_s), "level": int(level), "message": message,
                                                 "name": name, "file": "", "line": 0})


def entity(t_s: float, entity_id: str, frame_id: str = "world", **primitives: list[dict[str, Any]]) -> dict[str, Any]:
    """One ``foxglove.SceneEntity`` with the given primitive lists (``lines``, ``spheres``, ``cubes``,
    ``cylinders``, ``arrows``, ``texts``); lifetime 0 = until replaced."""
    e: dict[str, Any] = {"timestamp": stamp(t_s), "frame_id": frame_id, "id": entity_id, "lifetime": {"sec": 0, "nsec": 0},
                         "frame_locked": False, "metadata": [], "arrows": [], "cubes": [], "spheres": [], "cylinders": [],
                         "lines": [], "triangles": [], "texts": [], "models": []}
    for k, v in primitives.items():
        if k not in e:
            raise ValueError(f"unknown scene primitive list {k!r}")
        e[k] = v
    return e
