"""COCO-style average precision in numpy: AP at IoU 0.50 and AP averaged over IoU 0.50:0.05:0.95.

Per class and IoU threshold: detections of all images are ranked by score; within an image each
detection (in score order) is matched to the not-yet-matched ground-truth box of its class with the
highest IoU, if that IoU ≥ the threshold (true positive), else it is a false positive. Precision is
made monotone (running maximum from the high-recall end) and sampled at the 101 recall points
0, 0.01, …, 1 (the value at the first rank reaching each recall; 0 past the last reached recall).
AP is their mean. A class with no ground truth gets NaN.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from flyanchor.detector.onnx_detector import box_iou

#: IoU thresholds 0.50, 0.55, …, 0.95 (10).
IOU_THRESHOLDS: NDArray[np.float64] = np.round(np.linspace(0.5, 0.95, 10), 2)
#: Recall sampling points of the 101-point interpolation.
RECALL_POINTS: NDArray[np.float64] = np.linspace(0.0, 1.0, 101)


def interpolated_ap(tp: NDArray[np.bool_], scores: NDArray[np.floating], n_gt: int) -> float:
    """101-point interpolated AP of ranked detections: ``tp`` (N,) true-positive flags, ``scores`` (N,),
    ``n_gt`` ground-truth boxes. NaN when ``n_gt`` is 0."""
    if n_gt <= 0:
        return float("nan")
    if tp.size == 0:
        return 0.0
    order = np.argsort(-np.asarray(scores), kind="stable")
    t = np.asarray(tp, dtype=np.float64)[order]
    ctp = np.cumsum(t)
    cfp = np.cumsum(1.0 - t)
    recall = ctp / n_gt
    precision = ctp / np.maximum(ctp + cfp, np.finfo(np.float64).eps)
    precision = np.maximum.accumulate(precision[::-1])[::-1]
    idx = np.searchsorted(recall, RECALL_POINTS, side="left")
    sampled = np.where(idx < recall.size, precision[np.minimum(idx, recall.size - 1)], 0.0)
    return float(np.mean(sampled))


def match_image(det_boxes: NDArray[np.floating], det_scores: NDArray[np.floating], gt_boxes: NDArray[np.floating],
                iou_thresholds: NDArray[np.floating] = IOU_THRESHOLDS) -> NDArray[np.bool_]:
    """Greedy matching in one image for one class: true-positive flags (T, D) per IoU threshold for
    the detections ``det_boxes`` (D, 4) / ``det_scores`` (D,) against ``gt_boxes`` (G, 4)."""
    d = np.asarray(det_boxes, dtype=np.float64).reshape(-1, 4)
    g = np.asarray(gt_boxes, dtype=np.float64).reshape(-1, 4)
    thr = np.asarray(iou_thresholds, dtype=np.float64)
    tp = np.zeros((thr.size, d.shape[0]), dtype=bool)
    if d.shape[0] == 0 or g.shape[0] == 0:
        return tp
    iou = box_iou(d, g)
    order = np.argsort(-np.asarray(det_scores), kind="stable")
    for ti, t in enumerate(thr):
        taken = np.zeros(g.shape[0], dtype=bool)
        for di in order:
            cand = np.where(taken, -1.0, iou[di])
            j = int(np.argmax(cand))
            if cand[j] >= t:
                taken[j] = True
                tp[ti, di] = True
    return tp


@dataclass
class APAccumulator:
    """Collects per-image detections and ground truth of ``num_classes`` classes; :meth:`compute` gives AP."""

    num_classes: int
    _tp: list[list[NDArray[np.bool_]]] = field(default_factory=list)
    _scores: list[list[NDArray[np.float64]]] = field(default_factory=list)
    _n_gt: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    n_images: int = 0

    def __post_init__(self) -> None:
        self._tp = [[] for _ in range(self.num_classes)]
        self._scores = [[] for _ in range(self.num_classes)]
        self._n_gt = np.zeros(self.num_classes, dtype=np.int64)

    def add(self, det_boxes: NDArray[np.floating], det_scores: NDArray[np.floating], det_classes: NDArray[np.integer],
            gt_boxes: NDArray[np.floating], gt_classes: NDArray[np.integer]) -> None:
        """Add one image: detections (D, 4) xyxy / (D,) / (D,) and ground truth (G, 4) xyxy / (G,), same pixel frame."""
        db = np.asarray(det_boxes, dtype=np.float64).reshape(-1, 4)
        ds = np.asarray(det_scores, dtype=np.float64).reshape(-1)
        dc = np.asarray(det_classes).reshape(-1)
        gb = np.asarray(gt_boxes, dtype=np.float64).reshape(-1, 4)
        gc = np.asarray(gt_classes).reshape(-1)
        for c in range(self.num_classes):
            dm, gm = dc == c, gc == c
            self._n_gt[c] += int(gm.sum())
            if dm.any():
                self._tp[c].append(match_image(db[dm], ds[dm], gb[gm]))
                self._scores[c].append(ds[dm])
        self.n_images += 1

    def compute(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(AP per class and IoU threshold (C, T), number of ground-truth boxes per class (C,))."""
        ap = np.full((self.num_classes, IOU_THRESHOLDS.size), np.nan)
        for c in range(self.num_classes):
            tp = np.concatenate(self._tp[c], axis=1) if self._tp[c] else np.zeros((IOU_THRESHOLDS.size, 0), dtype=bool)
            sc = np.concatenate(self._scores[c]) if self._scores[c] else np.zeros(0)
            for ti in range(IOU_THRESHOLDS.size):
                ap[c, ti] = interpolated_ap(tp[ti], sc, int(self._n_gt[c]))
        return ap, self._n_gt.copy()
