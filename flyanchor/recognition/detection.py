"""2-D detections (bounding boxes) and the detector interface the recognition pipeline consumes."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray


def check_box(name: str, box_xyxy: ArrayLike) -> NDArray[np.float64]:
    """Return a box as a finite float array (4,) ``(x1, y1, x2, y2)`` [px] with x2 > x1 and y2 > y1.

    Boxes use pixel-edge (slicing) coordinates: the box covers ``image[y1:y2, x1:x2]``.
    """
    box = np.asarray(box_xyxy, dtype=np.float64)
    if box.shape != (4,) or not np.all(np.isfinite(box)):
        raise ValueError(f"{name} must be 4 finite numbers (x1, y1, x2, y2) [px], got {box_xyxy!r}")
    if not (box[2] > box[0] and box[3] > box[1]):
        raise ValueError(f"{name} must satisfy x2 > x1 and y2 > y1, got {box.tolist()}")
    return box


@dataclass(frozen=True)
class Detection:
    """One 2-D detection: ``box_xyxy`` (4,) [px; pixel-edge coordinates], class ``label``, ``score`` in [0, 1]."""

    box_xyxy: tuple[float, float, float, float]
    label: str = "object"
    score: float = 1.0

    def __post_init__(self) -> None:
        box = check_box("box_xyxy", self.box_xyxy)
        object.__setattr__(self, "box_xyxy", tuple(float(b) for b in box))
        if not isinstance(self.label, str):
            raise ValueError(f"label must be a str, got {self.label!r}")
        s = float(self.score)
        if not math.isfinite(s) or not 0.0 <= s <= 1.0:
            raise ValueError(f"score must lie in [0, 1], got {self.score!r}")
        object.__setattr__(self, "score", s)


@runtime_checkable
class Detector(Protocol):
    """Anything that turns an RGB image (H, W, 3) uint8 into a list of :class:`Detection`."""

    def detect(self, rgb: NDArray[np.uint8]) -> list[Detection]:
        """Detect objects in ``rgb`` (H, W, 3) uint8; boxes in pixel-edge coordinates of that image."""
        ...
