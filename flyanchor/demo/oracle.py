"""Oracle detections for the demonstration: boxes from the ray-caster's instance-id image.

Simulation only, a stand-in until the YOLO detector lands: each visible instance becomes a
:class:`~flyanchor.recognition.detection.Detection` with seeded pixel jitter; tiny boxes are dropped.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from flyanchor.recognition.detection import Detection
from flyanchor.validate import check_int_at_least, check_positive


def oracle_detections(
    instance_id: NDArray[np.int32],
    labels: dict[int, tuple[str, int]],
    rng: np.random.Generator,
    *,
    jitter_px: float = 2.0,
    min_size_px: int = 6,
    miss_prob: float = 0.0,
) -> list[tuple[Detection, int]]:
    """(detection, truth index) for every labelled instance visible in ``instance_id`` (H, W).

    ``labels`` maps instance id → (class label, truth index). Box corners get N(0, ``jitter_px``²)
    noise [px]; a box narrower than ``min_size_px`` on either side is dropped, and each detection is
    missed with probability ``miss_prob``.
    """
    check_positive("jitter_px", jitter_px, allow_zero=True)
    check_int_at_least("min_size_px", min_size_px, 1)
    H, W = instance_id.shape
    present = np.unique(instance_id)
    out: list[tuple[Detection, int]] = []
    for iid in present:
        if int(iid) not in labels:
            continue
        label, index = labels[int(iid)]
        mask = instance_id == iid
        cols = np.flatnonzero(mask.any(axis=0))
        rows = np.flatnonzero(mask.any(axis=1))
        box = np.array([cols[0], rows[0], cols[-1] + 1, rows[-1] + 1], dtype=np.float64)
        box += rng.normal(0.0, jitter_px, 4) if jitter_px > 0 else 0.0
        box = np.clip(box, [0, 0, 0, 0], [W, H, W, H])
        if box[2] - box[0] < min_size_px or box[3] - box[1] < min_size_px:
            continue
        if miss_prob > 0 and rng.random() < miss_prob:
            continue
        out.append((Detection(tuple(float(v) for v in box), label, 1.0), index))
    return out
