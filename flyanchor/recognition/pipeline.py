"""Recognition pipelines: detection boxes + depth image → target frames / anchor positions [world].

``recognise_targets`` implements the paper's Environmental Recognition (bars, branches) and
``recognise_anchors`` its Flying Anchor Recognition; both share :func:`.segment.segment_boxes`
(shrunk box → cloud → voxel grid → Euclidean clustering → nearest cluster). The detector is not
part of this module (see :class:`.detection.Detector`). Every box yields exactly one result, in
order: an observation or a :class:`.target_frame.Rejected` carrying the reason.

**Which cluster of a target box** (``RecognitionConfig.cluster_selection``). The paper takes the
cluster nearest to the camera. That fails whenever something nearer than the bar intrudes into its
box without being in front of it: the cliff face just below a bar seen from below, a crossing limb
in a tree, a small clump at the box edge (measured with ``scripts/scan_bench.py``: a converged
"bar" 0.56 m off the real one, target limbs rejected as "too few points" or replaced by a piece of
their neighbour). A detector's box is the bounding box of its object, so the object's cluster spans
the (shrunk) box along its long side, up to occlusion gaps, while an intruder spans only part of
it. ``"coverage"`` (default) therefore fits a target frame to each of the nearest
``max_candidate_clusters`` clusters and keeps those that pass the cylinder checks (points, dominant
axis, tilt, ``min_diameter_m`` ≤ diameter ≤ ``max_diameter_m``, and a depth profile across the axis
curved like a cylinder rather than straight like a strip of a wall: ``max_cylinder_line_rms_ratio``;
and a cluster that ends inside the box: the surface just outside the box's long sides must not join it,
``max_connected_outside_fraction`` — a false box on a wall, the ground or a trunk cuts a strip out of
a larger surface).
It measures each one's *coverage* = pixel extent along the box's long side / that side of the
shrunk box [-] and takes the nearest of those within ``coverage_tolerance`` of the best coverage (so
a bar still wins over a wall that spans the box behind it); a box whose best coverage is below
``min_box_coverage`` is rejected (nothing in it looks like the boxed object). ``"nearest"`` is the paper's rule (with the same plausibility checks).
"""

from __future__ import annotations

import itertools
import math
from concurrent.futures import Executor, ThreadPoolExecutor
from typing import Any, Callable, Literal, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator
from scipy.spatial import cKDTree

from flyanchor.recognition.anchor_observation import AnchorObservation, _estimate_anchor_position
from flyanchor.recognition.cloud import backproject_window, check_depth_image
from flyanchor.recognition.detection import Detection, check_box
from flyanchor.recognition.kernels import backproject_windows, count_within, projected_extent
from flyanchor.recognition.segment import BoxSegment, kernel_depth_supported, start_segment_boxes
from flyanchor.recognition.target_frame import UP_WORLD_UNIT, Rejected, TargetObservation, _estimate_target_frame
from flyanchor.sensors import CameraIntrinsics
from flyanchor.validate import check_positive, check_transform


class RecognitionConfig(BaseModel):
    """Parameters of both recognisers. Units are in the field names / descriptions."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    shrink_ratio: float = Field(0.6, gt=0.0, le=1.0, description="target boxes are shrunk about their centre to this fraction of their long side [-] (paper: keep only the object)")
    short_side_shrink_ratio: float | None = Field(1.0, gt=0.0, le=1.0, description="fraction kept of a target box's short side [-]; None = shrink_ratio (both sides alike). 1.0 keeps the bar's full cross-section, needed for its diameter and axis")
    anchor_shrink_ratio: float = Field(0.8, gt=0.0, le=1.0, description="same for anchor boxes [-] (the paper does not shrink them; 0.8 trims background at the border)")
    voxel_size_m: float = Field(0.01, gt=0.0, allow_inf_nan=False, description="voxel grid edge for downsampling [m]")
    cluster_tolerance_m: float = Field(0.03, gt=0.0, allow_inf_nan=False, description="Euclidean clustering neighbour distance [m]")
    min_cluster_points: int = Field(5, ge=1, description="clusters with fewer voxels are discarded [voxels]")
    max_cluster_points: int = Field(200_000, ge=1, description="clusters with more voxels are discarded [voxels]")
    min_range_m: float = Field(0.4, ge=0.0, allow_inf_nan=False, description="nearest valid z-depth [m] (D455 minimum)")
    max_range_m: float = Field(6.0, gt=0.0, allow_inf_nan=False, description="farthest used z-depth [m]")
    nearest_mode: Literal["centroid", "point"] = Field("centroid", description="cluster-to-camera distance: centroid or closest point")
    min_target_points: int = Field(30, ge=3, description="fewest raw points in a target cluster [points]")
    max_axis_tilt_deg: float = Field(75.0, ge=0.0, le=90.0, description="largest target-axis angle above the horizontal [deg]; 75 rejects axes within 15 deg of vertical")
    min_eigen_ratio: float = Field(3.0, ge=1.0, allow_inf_nan=False, description="required ratio of the two largest PCA eigenvalues [-]")
    use_circle_fit: bool = Field(False, description="try a Kasa circle fit of the bar cross-section before the silhouette model (off: on synthetic D455 data the silhouette model is more accurate, Kasa is biased low on a noisy half arc)")
    min_anchor_points: int = Field(10, ge=1, description="fewest raw points in an anchor cluster [points]")
    border_margin_px: int | None = Field(2, ge=0, description="target boxes within this many pixels of the image border are rejected as truncated (their centre and length along the bar would be biased) [px]; null = keep them (paper)")
    anchor_candidate_clusters: int = Field(3, ge=1, le=16, description="recognise_anchor_candidates: clusters of an anchor box kept as candidates, nearest first [clusters]; the anchor EKFs' gates pick among them, because a drone just behind its target shares the box with the target and the wire wrapped on it, whose cluster is nearer than the drone's")
    anchor_surface_offset_m: float = Field(0.03, ge=0.0, allow_inf_nan=False, description="shift of the anchor centroid away from the camera to undo the visible-surface bias [m]; 0 = paper, 0.03 ≈ the depth of a Tello's visible surface centroid in front of its body centre")
    cluster_selection: Literal["nearest", "coverage"] = Field("coverage", description="which cluster of a target box is the target: 'nearest' = nearest to the camera (paper); 'coverage' = the nearest of the plausible cylinders that span the box about as well as the best one (see min_box_coverage, coverage_tolerance)")
    max_candidate_clusters: int = Field(6, ge=1, le=64, description="'coverage' selection: clusters of a target box tried, nearest first [clusters]")
    min_box_coverage: float = Field(0.35, ge=0.0, le=1.0, description="'coverage' selection: a target cluster must span at least this fraction of the shrunk box's long side (its pixel extent along it) [-]; a box where no plausible cluster does is rejected")
    coverage_tolerance: float = Field(0.15, ge=0.0, le=1.0, description="'coverage' selection: clusters whose coverage is within this of the best plausible one compete, the nearest wins [-]")
    min_diameter_m: float = Field(0.008, gt=0.0, allow_inf_nan=False, description="recognised target cylinders thinner than this are rejected [m]")
    max_diameter_m: float = Field(0.25, gt=0.0, allow_inf_nan=False, description="recognised target cylinders thicker than this are rejected [m] (a strip of a wall or the ground seen across a box)")
    max_connected_outside_fraction: float | None = Field(0.3, ge=0.0, le=1.0, description="a target cluster is rejected when, in each of the two bands just outside its box's long sides (along the middle of the box), more than this fraction of the valid depth pixels join it (lie within cluster_tolerance_m plus the band's offset in pixels at its depth): the surface goes on past the box (a strip of a wall, the ground or a trunk cut out by a false box), a bar does not [-]; null = no check")
    outside_band_gap_px: int = Field(3, ge=1, le=50, description="gap between a target box's long side and the band just outside it checked by max_connected_outside_fraction (at least this, at least a quarter of the box's short side) [px]")
    outside_band_px: int = Field(3, ge=1, le=50, description="thickness of each band checked by max_connected_outside_fraction [px]")
    max_cylinder_line_rms_ratio: float | None = Field(1.5, ge=1.0, allow_inf_nan=False, description="a target cluster whose depth profile across the axis fits a straight line better than the cylinder by more than this (cylinder RMS / line RMS) is a strip of a plane (wall, ground), not a bar [-]; the default lies between the ratios of bars and branches and those of wall and ground strips under D455 depth noise; null = no check")

    @model_validator(mode="after")
    def _check_bounds(self) -> "RecognitionConfig":
        if self.max_range_m <= self.min_range_m:
            raise ValueError(f"max_range_m must exceed min_range_m={self.min_range_m}, got {self.max_range_m}")
        if self.max_cluster_points < self.min_cluster_points:
            raise ValueError(f"max_cluster_points must be >= min_cluster_points={self.min_cluster_points}, got {self.max_cluster_points}")
        if self.max_diameter_m <= self.min_diameter_m:
            raise ValueError(f"max_diameter_m must exceed min_diameter_m={self.min_diameter_m}, got {self.max_diameter_m}")
        return self


_DEFAULT_CONFIG = RecognitionConfig()

#: Threads of the recogniser the stack / benchmark uses by default (1: the plain single-threaded
#: functions; 2: a :class:`Recogniser` with its own 1-worker pool). Chosen by measurement, see
#: :mod:`flyanchor.bench_perception`.
DEFAULT_RECOGNISER_THREADS = 1


def _as_detections(boxes: Sequence[Detection] | ArrayLike, labels: Sequence[str] | None, default_label: str) -> list[Detection]:
    if isinstance(boxes, Sequence) and len(boxes) > 0 and all(isinstance(b, Detection) for b in boxes):
        if labels is not None:
            raise ValueError(f"labels must be None when boxes are Detection objects, got {labels!r}")
        return list(boxes)  # type: ignore[arg-type]
    arr = np.asarray(boxes, dtype=np.float64)
    if arr.size == 0:
        return []
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise ValueError(f"boxes must be Detection objects or an (M, 4) array (x1, y1, x2, y2) [px], got shape {arr.shape}")
    names = [default_label] * arr.shape[0] if labels is None else list(labels)
    if len(names) != arr.shape[0]:
        raise ValueError(f"labels must have one entry per box ({arr.shape[0]}), got {len(names)}: {labels!r}")
    return [Detection(tuple(check_box(f"boxes[{i}]", b)), str(names[i])) for i, b in enumerate(arr)]  # type: ignore[arg-type]


def _prepare(depth: ArrayLike, intrinsics: CameraIntrinsics, T_world_camera: ArrayLike, depth_scale: float | None) -> tuple[NDArray, NDArray[np.float64], float | None]:
    arr = check_depth_image(depth, intrinsics)
    T = check_transform("T_world_camera", T_world_camera)
    scale = None if depth_scale is None else check_positive("depth_scale", depth_scale)
    if scale is None and np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"depth_scale [m per unit] is required for integer depth of dtype {arr.dtype}")
    return arr, T, scale


def target_shrink(box_xyxy: Sequence[float], cfg: RecognitionConfig) -> tuple[float, float]:
    """(width ratio, height ratio) for a target box: ``shrink_ratio`` on its long side, ``short_side_shrink_ratio`` on the other."""
    short = cfg.shrink_ratio if cfg.short_side_shrink_ratio is None else cfg.short_side_shrink_ratio
    wide = (box_xyxy[2] - box_xyxy[0]) >= (box_xyxy[3] - box_xyxy[1])
    return (cfg.shrink_ratio, short) if wide else (short, cfg.shrink_ratio)


def _start_segment(arr: NDArray, intrinsics: CameraIntrinsics, dets: list[Detection], T: NDArray[np.float64],
                   shrinks: list[float | tuple[float, float]], cfg: RecognitionConfig, scale: float | None,
                   executor: Executor | None = None, offload_whole: bool = False,
                   split: bool = True, n_candidates: int = 1, compiled: bool = True) -> Callable[[], list[BoxSegment]]:
    return start_segment_boxes(
        arr, intrinsics, [np.asarray(d.box_xyxy) for d in dets], T, shrink_ratios=shrinks,
        voxel_size_m=cfg.voxel_size_m, cluster_tolerance_m=cfg.cluster_tolerance_m,
        min_cluster_points=cfg.min_cluster_points, max_cluster_points=cfg.max_cluster_points,
        min_range_m=cfg.min_range_m, max_range_m=cfg.max_range_m, depth_scale=scale, nearest_mode=cfg.nearest_mode,
        executor=executor, offload_whole=offload_whole, split=split, n_candidates=n_candidates, compiled=compiled,
    )


def recognise_targets(
    depth: ArrayLike,
    boxes: Sequence[Detection] | ArrayLike,
    intrinsics: CameraIntrinsics,
    T_world_camera: ArrayLike,
    config: RecognitionConfig = _DEFAULT_CONFIG,
    *,
    labels: Sequence[str] | None = None,
    depth_scale: float | None = None,
    executor: Executor | None = None,
    compiled: bool = True,
) -> list[TargetObservation | Rejected]:
    """Target frames [world] of bar / branch boxes. One result per box, in order.

    ``depth`` (H, W): float [m] or integer raw units × ``depth_scale`` [m per unit]. ``boxes``: a list of
    :class:`Detection` or an (M, 4) array of (x1, y1, x2, y2) [px; pixel-edge] with optional ``labels``.
    ``T_world_camera`` (4, 4): camera optical frame → world at the depth timestamp. ``executor``
    (optional, caller-owned): lets the numpy chain of :func:`.segment.segment_boxes` split its k-d tree
    work in two threads (identical results); without it everything runs in the calling thread.
    ``compiled`` (default): the numba kernels of :mod:`.kernels` for the cloud, clustering, coverage,
    isolation and target-frame steps; False: their numpy / scipy references (identical results, slower).
    """
    return _start_targets(depth, boxes, intrinsics, T_world_camera, config, labels, depth_scale, executor,
                          compiled=compiled)()


def _start_targets(depth: ArrayLike, boxes: Sequence[Detection] | ArrayLike, intrinsics: CameraIntrinsics,
                   T_world_camera: ArrayLike, config: RecognitionConfig, labels: Sequence[str] | None,
                   depth_scale: float | None, executor: Executor | None, offload_whole: bool = False,
                   split: bool = True, compiled: bool = True) -> Callable[[], list[TargetObservation | Rejected]]:
    """:func:`recognise_targets` in two steps: validation, cloud and voxel grid now (k-d tree work handed to
    ``executor``), the rest in the returned ``finish()``."""
    arr, T, scale = _prepare(depth, intrinsics, T_world_camera, depth_scale)
    dets = _as_detections(boxes, labels, "target")
    n_candidates = config.max_candidate_clusters if config.cluster_selection == "coverage" else 1
    finish_segments = _start_segment(arr, intrinsics, dets, T, [target_shrink(d.box_xyxy, config) for d in dets],
                                     config, scale, executor, offload_whole, split, n_candidates, compiled)
    return lambda: _finish_targets(finish_segments(), dets, intrinsics, T, config, arr, scale, compiled)


def _finish_targets(segments: list[BoxSegment], dets: list[Detection], intrinsics: CameraIntrinsics,
                    T: NDArray[np.float64], config: RecognitionConfig, depth: NDArray | None = None,
                    depth_scale: float | None = None, compiled: bool = True) -> list[TargetObservation | Rejected]:
    out: list[TargetObservation | Rejected] = []
    margin = config.border_margin_px
    for det, seg in zip(dets, segments):
        x1, y1, x2, y2 = det.box_xyxy
        if margin is not None and (x1 <= margin or y1 <= margin or x2 >= intrinsics.width - margin or y2 >= intrinsics.height - margin):
            out.append(Rejected(f"box {tuple(round(v, 1) for v in det.box_xyxy)} touches the image border "
                                f"(margin {margin} px): target truncated", det.label, 0))
            continue
        if seg.reason:
            out.append(Rejected(seg.reason, det.label, 0))
            continue
        outside = _outside_bands(depth, depth_scale, det, seg.window, intrinsics, T, config, compiled)
        if config.cluster_selection == "nearest":
            z_mean = _mean_depth(seg.points_world, T)
            ob = _plausible_frame(seg.points_world, det.label, intrinsics, T, config, z_mean, compiled)
            out.append(_check_isolated(ob, seg.points_world, outside, intrinsics, T, config, compiled, z_mean))
        else:
            out.append(_select_by_coverage(seg, det, intrinsics, T, config, outside, compiled))
    return out


def _outside_bands(depth: NDArray | None, depth_scale: float | None, det: Detection, window: tuple[int, int, int, int],
                   intrinsics: CameraIntrinsics, T: NDArray[np.float64], config: RecognitionConfig,
                   compiled: bool = True) -> tuple[list[NDArray[np.float64]], int] | None:
    """Points (N_k, 3) [m; world] of the valid depth pixels in each of the two bands just outside ``det``'s long
    sides, over the shrunk ``window``'s extent along them, and the bands' outer offset from the box [px]
    (see ``max_connected_outside_fraction``); None = no check."""
    if depth is None or config.max_connected_outside_fraction is None:
        return None
    x1, y1, x2, y2 = det.box_xyxy
    u0, v0, u1, v1 = window
    wide = (x2 - x1) >= (y2 - y1)
    gap = max(config.outside_band_gap_px, int(math.ceil(0.25 * min(x2 - x1, y2 - y1))))
    t = config.outside_band_px
    lo_edge, hi_edge, limit = (y1, y2, intrinsics.height) if wide else (x1, x2, intrinsics.width)
    windows = []
    for a, b in ((math.floor(lo_edge) - gap - t, math.floor(lo_edge) - gap), (math.ceil(hi_edge) + gap, math.ceil(hi_edge) + gap + t)):
        a, b = max(a, 0), min(b, limit)
        if b > a:
            windows.append((u0, a, u1, b) if wide else (a, v0, b, v1))
    R, p_camera = T[:3, :3], T[:3, 3]
    if compiled and windows and kernel_depth_supported(depth, depth_scale):
        pts, counts = backproject_windows(
            depth, np.array(windows, dtype=np.int64), float(intrinsics.cx), float(intrinsics.cy), float(intrinsics.fx),
            float(intrinsics.fy), 1.0 if depth_scale is None else float(depth_scale), float(config.min_range_m),
            float(config.max_range_m))
        pts = pts.view(np.float64)  # numpy's own float64 dtype instance, as the reference's arrays
        ends = np.cumsum(counts).tolist()
        # One product per band, as below (the kernel only replaces the per-band back-projection).
        return [pts[e - c:e] @ R.T + p_camera for c, e in zip(counts.tolist(), ends)], gap + t
    bands = []
    for w in windows:
        pts = backproject_window(depth, intrinsics, w, depth_scale=depth_scale, min_range_m=config.min_range_m,
                                 max_range_m=config.max_range_m)
        bands.append(pts @ R.T + p_camera)
    return bands, gap + t


def connected_outside_fraction(points_world: NDArray[np.float64], outside_world: NDArray[np.float64], tol_m: float) -> float:
    """Fraction [-] of ``outside_world`` (M, 3) [m] within ``tol_m`` [m] of some point of ``points_world`` (N, 3)
    [m; same frame] (0 when there are none): how much of the surface just outside a box joins the cluster."""
    return connected_outside_fractions(points_world, [outside_world], tol_m)[0]


def connected_outside_fractions(points_world: NDArray[np.float64], outside_world: Sequence[NDArray[np.float64]],
                                tol_m: float, *, compiled: bool = True) -> list[float]:
    """:func:`connected_outside_fraction` of each of several point sets (M_k, 3) [m] against ``points_world``
    (N, 3) [m; same frame]: with :func:`.kernels.count_within` (``compiled``: ``points_world`` binned
    into cells one tolerance wide) or its reference, one KD-tree of ``points_world`` (identical fractions)."""
    if points_world.shape[0] == 0 or not any(o.shape[0] for o in outside_world):
        return [0.0] * len(outside_world)
    if compiled:
        sizes = [o.shape[0] for o in outside_world]
        queries = outside_world[0] if len(sizes) == 1 else np.concatenate(outside_world)
        ok, hits = count_within(np.asarray(points_world, dtype=np.float64), np.asarray(queries, dtype=np.float64),
                                np.array([0, *itertools.accumulate(sizes)], dtype=np.int64), float(tol_m))
        if ok:
            return [float(h) / float(n) if n else 0.0 for h, n in zip(hits.tolist(), sizes)]
    tree = cKDTree(points_world)
    out = []
    for o in outside_world:
        if o.shape[0] == 0:
            out.append(0.0)
            continue
        d, _ = tree.query(o, k=1, distance_upper_bound=tol_m)
        out.append(float(np.count_nonzero(np.isfinite(d))) / float(o.shape[0]))
    return out


def _mean_depth(pts: NDArray[np.float64], T: NDArray[np.float64]) -> float:
    """Mean z-depth [m] of points (N, 3) [m; world] in the camera at ``T`` (4, 4) [world] (1.0 for no points)."""
    return float(np.mean((pts - T[:3, 3]) @ T[:3, 2])) if pts.shape[0] else 1.0


def _check_isolated(ob: TargetObservation | Rejected, pts: NDArray[np.float64],
                    outside: tuple[list[NDArray[np.float64]], int] | None, intrinsics: CameraIntrinsics,
                    T: NDArray[np.float64], config: RecognitionConfig, compiled: bool = True,
                    z_mean: float | None = None) -> TargetObservation | Rejected:
    """``ob``, or Rejected when its cluster continues past *both* long sides of the box
    (``max_connected_outside_fraction``). A band joins the cluster when its points lie within
    ``cluster_tolerance_m`` + the band's offset from the box [px] × the pixel footprint at the cluster of it.
    Both sides, because a box cut a little too tight on one side (detector jitter) lets a real bar
    reach into one band; a false box on a larger surface has it on both. ``z_mean``: :func:`_mean_depth` of
    ``pts`` if the caller has it."""
    if isinstance(ob, Rejected) or outside is None or config.max_connected_outside_fraction is None:
        return ob
    bands, offset_px = outside
    if not bands:
        return ob
    z = _mean_depth(pts, T) if z_mean is None else z_mean
    tol = config.cluster_tolerance_m + offset_px * intrinsics.pixel_footprint_m(max(z, 0.0))
    fracs = connected_outside_fractions(pts, bands, tol, compiled=compiled)
    if min(fracs) > config.max_connected_outside_fraction:
        return Rejected(f"the surface continues past the box: {min(fracs):.2f} of the depth just outside each long side "
                        f"joins the cluster > max_connected_outside_fraction={config.max_connected_outside_fraction} "
                        f"(a strip of a larger surface, not a bar)", ob.label, ob.n_points)
    return ob


def _plausible_frame(pts: NDArray[np.float64], label: str, intrinsics: CameraIntrinsics, T: NDArray[np.float64],
                     config: RecognitionConfig, z_mean: float | None = None,
                     compiled: bool = True) -> TargetObservation | Rejected:
    """Target frame of one cluster (N, 3) [m; world] seen by the camera at ``T`` (4, 4) [world], or why it
    is not a plausible target (the checks of :func:`.target_frame.estimate_target_frame` + the diameter range).
    ``z_mean``: :func:`_mean_depth` of ``pts`` if the caller has it."""
    p_camera = T[:3, 3]
    if z_mean is None:
        z_mean = _mean_depth(pts, T)
    # Config fields are validated by pydantic and the points are finite: skip re-validation per box.
    ob = _estimate_target_frame(
        pts, p_camera, label, config.min_target_points, float(config.max_axis_tilt_deg),
        float(config.min_eigen_ratio), intrinsics.pixel_footprint_m(max(z_mean, 0.0)),
        config.use_circle_fit, UP_WORLD_UNIT, compiled,
    )
    if isinstance(ob, Rejected):
        return ob
    if not config.min_diameter_m <= ob.diameter_m <= config.max_diameter_m:
        return Rejected(f"diameter {ob.diameter_m:.4f} m outside [min_diameter_m={config.min_diameter_m}, "
                        f"max_diameter_m={config.max_diameter_m}]", label, ob.n_points)
    ratio = config.max_cylinder_line_rms_ratio
    if ratio is not None and ob.cylinder_rms_m > ratio * ob.line_rms_m:
        return Rejected(f"not a cylinder: depth residual about the cylinder {ob.cylinder_rms_m * 1e3:.1f} mm > "
                        f"max_cylinder_line_rms_ratio={ratio} x {ob.line_rms_m * 1e3:.1f} mm about a plane strip",
                        label, ob.n_points)
    return ob


def box_coverage(points_world: NDArray[np.float64], window: tuple[int, int, int, int], along_u: bool,
                 intrinsics: CameraIntrinsics, T_world_camera: NDArray[np.float64], *, compiled: bool = True) -> float:
    """Fraction [-] of the pixel window ``window`` = (u0, v0, u1, v1) [px] that the points (N, 3) [m; world],
    projected into the camera at ``T_world_camera`` (4, 4), span along u (``along_u``) or v:
    (max − min + 1 px) / window side, at most 1.

    Measured along the detection box's long side (the side :func:`target_shrink` shrinks): an object
    crossing its bounding box spans that side of the shrunk window whole, even diagonally; something
    that only intrudes into the box does not. ``compiled``: the extent by :func:`.kernels.projected_extent`
    (identical), else by numpy.
    """
    if points_world.shape[0] == 0:
        return 0.0
    u0, v0, u1, v1 = window
    p_cam = (points_world - T_world_camera[:3, 3]) @ T_world_camera[:3, :3]
    if compiled:
        f, axis, side = (intrinsics.fx, 0, u1 - u0) if along_u else (intrinsics.fy, 1, v1 - v0)
        return min(1.0, (projected_extent(p_cam, float(f), axis) + 1.0) / float(side))
    if along_u:
        c, side = intrinsics.fx * p_cam[:, 0] / p_cam[:, 2], u1 - u0
    else:
        c, side = intrinsics.fy * p_cam[:, 1] / p_cam[:, 2], v1 - v0
    return min(1.0, (float(c.max() - c.min()) + 1.0) / float(side))


def _select_by_coverage(seg: BoxSegment, det: Detection, intrinsics: CameraIntrinsics, T: NDArray[np.float64],
                        config: RecognitionConfig, outside: tuple[list[NDArray[np.float64]], int] | None = None,
                        compiled: bool = True) -> TargetObservation | Rejected:
    """The ``"coverage"`` rule of the module docstring over ``seg.candidates`` (nearest first): of the
    plausible candidates, the nearest whose box coverage is within ``coverage_tolerance`` of the best.
    A candidate's plausibility (its target frame and isolation) is worked out only when the rule needs
    it: first down the candidates by coverage until one is plausible (that is the best), then along
    them nearest first."""
    label = det.label
    x1, y1, x2, y2 = det.box_xyxy
    along_u = (x2 - x1) >= (y2 - y1)
    cands = seg.candidates
    assert cands  # segments without a reason have at least one candidate
    checked: dict[int, TargetObservation | Rejected] = {}

    def check(i: int) -> TargetObservation | Rejected:
        if i not in checked:
            pts = cands[i]
            z_mean = _mean_depth(pts, T)
            checked[i] = _check_isolated(_plausible_frame(pts, label, intrinsics, T, config, z_mean, compiled), pts,
                                         outside, intrinsics, T, config, compiled, z_mean)
        return checked[i]

    cover = [box_coverage(pts, seg.window, along_u, intrinsics, T, compiled=compiled) for pts in cands]
    best = next((cover[i] for i in sorted(range(len(cands)), key=lambda i: -cover[i])
                 if not isinstance(check(i), Rejected)), None)
    if best is None:
        nearest = check(0)
        assert isinstance(nearest, Rejected)
        if len(cands) > 1:
            return Rejected(f"none of the {len(cands)} nearest clusters is a plausible target; nearest: "
                            f"{nearest.reason}", label, nearest.n_points)
        return nearest
    if best < config.min_box_coverage:
        plausible = next(ob for i in range(len(cands)) if not isinstance(ob := check(i), Rejected))
        return Rejected(f"no plausible cluster spans the box: best coverage {best:.2f} < min_box_coverage="
                        f"{config.min_box_coverage}", label, plausible.n_points)
    return next(ob for i in range(len(cands))
                if cover[i] >= best - config.coverage_tolerance and not isinstance(ob := check(i), Rejected))


def _anchor_segments(depth: ArrayLike, boxes: Sequence[Detection] | ArrayLike, intrinsics: CameraIntrinsics,
                     T_world_camera: ArrayLike, config: RecognitionConfig, labels: Sequence[str] | None,
                     depth_scale: float | None, executor: Executor | None, n_candidates: int,
                     compiled: bool = True) -> tuple[list[Detection], list[BoxSegment], NDArray[np.float64]]:
    """Anchor boxes → (detections, their segments with up to ``n_candidates`` clusters, camera position (3,) [m; world])."""
    arr, T, scale = _prepare(depth, intrinsics, T_world_camera, depth_scale)
    dets = _as_detections(boxes, labels, "anchor")
    segments = _start_segment(arr, intrinsics, dets, T, [config.anchor_shrink_ratio] * len(dets), config, scale,
                              executor, n_candidates=n_candidates, compiled=compiled)()
    return dets, segments, T[:3, 3]


def recognise_anchors(
    depth: ArrayLike,
    boxes: Sequence[Detection] | ArrayLike,
    intrinsics: CameraIntrinsics,
    T_world_camera: ArrayLike,
    config: RecognitionConfig = _DEFAULT_CONFIG,
    *,
    labels: Sequence[str] | None = None,
    depth_scale: float | None = None,
    executor: Executor | None = None,
    compiled: bool = True,
) -> list[AnchorObservation | Rejected]:
    """Flying-anchor positions [m; world] of drone boxes (same arguments as :func:`recognise_targets`)."""
    dets, segments, p_camera = _anchor_segments(depth, boxes, intrinsics, T_world_camera, config, labels, depth_scale,
                                                executor, 1, compiled)
    out: list[AnchorObservation | Rejected] = []
    for det, seg in zip(dets, segments):
        if seg.reason:
            out.append(Rejected(seg.reason, det.label, 0))
            continue
        out.append(
            _estimate_anchor_position(
                seg.points_world, p_camera, det.label, config.min_anchor_points, float(config.anchor_surface_offset_m),
                compiled,
            )
        )
    return out


def recognise_anchor_candidates(
    depth: ArrayLike,
    boxes: Sequence[Detection] | ArrayLike,
    intrinsics: CameraIntrinsics,
    T_world_camera: ArrayLike,
    config: RecognitionConfig = _DEFAULT_CONFIG,
    *,
    labels: Sequence[str] | None = None,
    depth_scale: float | None = None,
    executor: Executor | None = None,
    compiled: bool = True,
) -> list[list[AnchorObservation]]:
    """Per anchor box (in order), positions [m; world] of up to ``anchor_candidate_clusters`` of its
    clusters, nearest first (those with at least ``min_anchor_points``; empty when none): the caller
    picks by its own prediction (e.g. :func:`~flyanchor.anchor_control.ekf.assign_observations`).
    ``[0]`` is what :func:`recognise_anchors` returns. Arguments as :func:`recognise_targets`."""
    dets, segments, p_camera = _anchor_segments(depth, boxes, intrinsics, T_world_camera, config, labels, depth_scale,
                                                executor, config.anchor_candidate_clusters, compiled)
    out: list[list[AnchorObservation]] = []
    for det, seg in zip(dets, segments):
        obs = [] if seg.reason else [
            _estimate_anchor_position(pts, p_camera, det.label, config.min_anchor_points,
                                      float(config.anchor_surface_offset_m), compiled)
            for pts in seg.candidates]
        out.append([o for o in obs if isinstance(o, AnchorObservation)])
    return out


class Recogniser:
    """Both recognisers with a caller-owned 2-thread pool (no global state).

    ``Recogniser(config, threads=2)`` owns a :class:`~concurrent.futures.ThreadPoolExecutor` of
    ``threads - 1`` workers (the calling thread is the other one; the work is cut in at most two, so
    ``threads > 2`` gains nothing); ``threads=1`` owns none and runs exactly :func:`recognise_targets`
    / :func:`recognise_anchors`. Results are bit-identical for any ``threads``. Use as a context
    manager or call :meth:`close`. Measured on the 2-vCPU dev machine with a training job on the other
    core it is ≈ 2 % slower than the plain functions (no free core to use), hence
    :data:`DEFAULT_RECOGNISER_THREADS` = 1; re-measure with :mod:`flyanchor.bench_perception`, whose
    ``parallel_capacity_2threads_*`` keys say whether a second core was actually free.
    ``compiled`` is passed to the recognisers (numba kernels, default, or their numpy references).
    """

    def __init__(self, config: RecognitionConfig = _DEFAULT_CONFIG, *, threads: int = 2, compiled: bool = True) -> None:
        if not isinstance(threads, int) or isinstance(threads, bool) or threads < 1:
            raise ValueError(f"threads must be an integer >= 1, got {threads!r}")
        if not isinstance(compiled, bool):
            raise ValueError(f"compiled must be a bool, got {compiled!r}")
        self.config = config
        self.threads = threads
        self.compiled = compiled
        self._pool: ThreadPoolExecutor | None = (
            ThreadPoolExecutor(max_workers=threads - 1, thread_name_prefix="recogniser") if threads > 1 else None
        )

    def targets(self, depth: ArrayLike, boxes: Sequence[Detection] | ArrayLike, intrinsics: CameraIntrinsics,
                T_world_camera: ArrayLike, **kwargs: Any) -> list[TargetObservation | Rejected]:
        """:func:`recognise_targets` with this object's config and pool."""
        return recognise_targets(depth, boxes, intrinsics, T_world_camera, self.config, executor=self._pool,
                                 compiled=self.compiled, **kwargs)

    def anchors(self, depth: ArrayLike, boxes: Sequence[Detection] | ArrayLike, intrinsics: CameraIntrinsics,
                T_world_camera: ArrayLike, **kwargs: Any) -> list[AnchorObservation | Rejected]:
        """:func:`recognise_anchors` with this object's config and pool."""
        return recognise_anchors(depth, boxes, intrinsics, T_world_camera, self.config, executor=self._pool,
                                 compiled=self.compiled, **kwargs)

    def recognise(self, depth: ArrayLike, targets: Sequence[Detection] | ArrayLike, anchors: Sequence[Detection] | ArrayLike,
                  intrinsics: CameraIntrinsics, T_world_camera: ArrayLike, *, depth_scale: float | None = None,
                  ) -> tuple[list[TargetObservation | Rejected], list[AnchorObservation | Rejected]]:
        """(target results, anchor results) of one frame; identical to the two functions called in turn.

        With a pool, the target boxes' clustering (:func:`.kernels.segment_clusters`, or the k-d tree
        build + ``query_pairs`` of the numpy chain; GIL released, the largest GIL-free job of the frame)
        runs whole on the worker while this thread does the whole anchor chain (not split: overlapping
        it with the anchors balances about as well, with one hand-off).
        """
        finish_targets = _start_targets(depth, targets, intrinsics, T_world_camera, self.config, None, depth_scale,
                                        self._pool, offload_whole=True, split=False, compiled=self.compiled)
        anchor_results = recognise_anchors(depth, anchors, intrinsics, T_world_camera, self.config,
                                           depth_scale=depth_scale, compiled=self.compiled)
        return finish_targets(), anchor_results

    def close(self) -> None:
        """Shut the pool down (idempotent)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def __enter__(self) -> "Recogniser":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
