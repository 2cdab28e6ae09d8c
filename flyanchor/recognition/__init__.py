"""Recognition room: depth + detection boxes → target frames and flying-anchor positions [world].

numpy / scipy cores with numba kernels for the per-box chain (no I/O, no global state):

* :class:`CameraIntrinsics` — re-exported from :mod:`flyanchor.sensors`.
* :mod:`.detection` — :class:`Detection`, :class:`Detector` protocol.
* :mod:`.cloud` — depth / box → points.
* :mod:`.clustering` — voxel downsampling, Euclidean clustering, nearest cluster.
* :mod:`.segment` — the shared per-box chain (all boxes of a call batched).
* :mod:`.kernels` — numba kernels of the chain and of the target-frame steps (identical results to
  their numpy references, selected with ``compiled=False``).
* :mod:`.target_frame` — bar target frame (:class:`TargetObservation`, :class:`Rejected`).
* :mod:`.anchor_observation` — flying-anchor position (:class:`AnchorObservation`).
* :mod:`.pipeline` — :class:`RecognitionConfig`, :func:`recognise_targets`, :func:`recognise_anchors`,
  :class:`Recogniser` (the same with a caller-owned 2-thread pool; identical results).
"""

from flyanchor.recognition.anchor_observation import AnchorObservation, estimate_anchor_position
from flyanchor.recognition.cloud import box_to_points, depth_to_points, shrink_box
from flyanchor.recognition.clustering import euclidean_cluster_labels, euclidean_clusters, nearest_cluster, voxel_downsample
from flyanchor.recognition.detection import Detection, Detector
from flyanchor.recognition.pipeline import (RecognitionConfig, Recogniser, recognise_anchor_candidates, recognise_anchors,
                                            recognise_targets)
from flyanchor.recognition.target_frame import Rejected, TargetObservation, estimate_target_frame
from flyanchor.sensors import CameraIntrinsics

__all__ = [
    "AnchorObservation", "CameraIntrinsics", "Detection", "Detector", "RecognitionConfig", "Recogniser", "Rejected",
    "TargetObservation", "box_to_points", "depth_to_points", "estimate_anchor_position", "estimate_target_frame",
    "euclidean_cluster_labels", "euclidean_clusters", "nearest_cluster", "recognise_anchor_candidates", "recognise_anchors", "recognise_targets",
    "shrink_box", "voxel_downsample",
]
