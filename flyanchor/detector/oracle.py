"""SIMULATION ONLY — a detector that reads the simulator's segmentation instead of the image.

:class:`OracleDetector` turns a geom segmentation (H, W) into boxes of the visible part of each bar,
branch and drone (the same labelling as the dataset writer), then degrades them on purpose: each
object is missed with ``miss_prob``, and each box edge is jittered by Gaussian noise of
``jitter_frac`` × the box size plus ``jitter_px``. For ablations (detector quality vs. the rest of the
chain) and fast tests. It never looks at the RGB image it is handed.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

from flyanchor.detector import CLASS_NAMES
from flyanchor.recognition.detection import Detection


class OracleConfig(BaseModel):
    """Degradation of :class:`OracleDetector` (0 = perfect boxes)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    miss_prob: float = Field(0.0, ge=0.0, le=1.0, description="probability that an object is not reported [-]")
    jitter_frac: float = Field(0.0, ge=0.0, le=1.0, description="σ of each edge's noise as a fraction of the box width / height [-]")
    jitter_px: float = Field(0.0, ge=0.0, le=100.0, description="σ of each edge's noise added in pixels [px]")
    score: float = Field(0.99, ge=0.0, le=1.0, description="score given to every box [-]")
    min_box_px: float = Field(6.0, ge=0.0, description="objects whose box is smaller than this (shorter side) are not reported [px]")
    min_visible_px: int = Field(30, ge=1, description="objects with fewer visible pixels are not reported")
    seed: int | None = Field(0, ge=0, description="seed of the miss / jitter stream")


class OracleDetector:
    """Boxes from segmentation (simulation only).

    ``segmenter``: callable returning the geom segmentation (H, W) int32 (−1 = nothing) of the frame
    being detected — e.g. ``lambda: camera.render_segmentation(data)``; ``geom_class`` (ngeom,) class
    id per geom (−1 = none) and ``geom_instance`` (ngeom,) object id per geom (−1 = none), see
    :func:`flyanchor.detector.dataset.geom_classes`. Use :meth:`from_scene` for a built scene.
    """

    def __init__(self, segmenter: Callable[[], NDArray[np.int32]], geom_class: NDArray[np.integer],
                 geom_instance: NDArray[np.integer], config: OracleConfig | None = None,
                 names: tuple[str, ...] = CLASS_NAMES) -> None:
        self.segmenter = segmenter
        self.geom_class = np.asarray(geom_class, dtype=np.int64)
        self.geom_instance = np.asarray(geom_instance, dtype=np.int64)
        if self.geom_class.shape != self.geom_instance.shape:
            raise ValueError(f"geom_class {self.geom_class.shape} and geom_instance {self.geom_instance.shape} differ in shape")
        self.config = config or OracleConfig()
        self.names = names
        self._rng = np.random.default_rng(self.config.seed)

    @classmethod
    def from_scene(cls, camera: Any, data: Any, index: Any, config: OracleConfig | None = None) -> "OracleDetector":
        """Oracle for a :class:`~flyanchor.sim.camera.D455Camera` looking at ``data`` of a scene with
        :class:`~flyanchor.sim.mjcf.SceneIndex` ``index`` (segmentation rendered at ``data``'s current state)."""
        from flyanchor.detector.dataset import geom_classes

        gc, gi = geom_classes(camera.model, index)
        return cls(lambda: camera.render_segmentation(data, "geom"), gc, gi, config)

    def detect_from_segmentation(self, seg: NDArray[np.int32]) -> list[Detection]:
        """Degraded boxes from a geom segmentation (H, W) int32."""
        from flyanchor.detector.dataset import boxes_from_segmentation

        c = self.config
        h, w = seg.shape
        out: list[Detection] = []
        for b in boxes_from_segmentation(seg, self.geom_class, self.geom_instance, c.min_box_px, c.min_visible_px):
            if c.miss_prob > 0 and self._rng.random() < c.miss_prob:
                continue
            box = np.asarray(b.box_xyxy, dtype=np.float64)
            if c.jitter_frac > 0 or c.jitter_px > 0:
                size = np.array([box[2] - box[0], box[3] - box[1]] * 2)
                box = box + self._rng.standard_normal(4) * (c.jitter_frac * size + c.jitter_px)
                box[0::2] = np.clip(box[0::2], 0.0, w)
                box[1::2] = np.clip(box[1::2], 0.0, h)
                if box[2] - box[0] < 1.0 or box[3] - box[1] < 1.0:
                    continue
            out.append(Detection(tuple(float(v) for v in box), self.names[b.class_id], c.score))  # type: ignore[arg-type]
        return out

    def detect(self, rgb: NDArray[np.uint8]) -> list[Detection]:
        """Ignore ``rgb`` (H, W, 3) and report degraded ground-truth boxes of the current simulator frame."""
        seg = self.segmenter()
        if rgb is not None and np.asarray(rgb).shape[:2] != seg.shape:
            raise ValueError(f"rgb {np.asarray(rgb).shape[:2]} and segmentation {seg.shape} differ in size")
        return self.detect_from_segmentation(seg)
