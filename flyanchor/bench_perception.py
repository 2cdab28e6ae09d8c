"""Perception benchmark: full recognition of 8 boxes (4 bars, 4 drones) on one synthetic D455 frame.

``run_perception_benchmark`` renders one 848×480 frame with the analytic ray caster, takes the
ground-truth boxes of the 4 bars (targets) and 4 drone bodies (anchors) and times
:func:`~flyanchor.recognition.pipeline.recognise_targets` + :func:`~.recognise_anchors` (detector
excluded).

The Open3D reference (:func:`open3d_chain`) does the same per-box work end to end, inside the timed
region, for the same 8 boxes: shrink the box (same :func:`~.cloud.shrink_box` rule), crop the depth
image to the shrunk box and mask it to ``[min_range_m, max_range_m]`` (numpy, a few µs), back-project
the crop with Open3D's own ``PointCloud.create_from_depth_image`` (``PinholeCameraIntrinsic`` with
the principal point shifted by the crop origin, extrinsic = world → camera, so points come out in the
world frame), ``voxel_down_sample``, ``cluster_dbscan(eps=cluster_tolerance_m, min_points=1)``
(= Euclidean clustering), nearest kept cluster by centroid (``min..max_cluster_points`` voxels), and
``compute_mean_and_covariance`` + eigen-decomposition (PCA) of that cluster for bars, its mean for
anchors. Cropping (rather than passing a full-size masked image) is the fastest way to use
Open3D's back-projection, so Open3D is not penalised. Our chain does strictly more work per box: it
maps the cluster back to its raw points and fits the full target frame (axis radius, percentiles,
quaternion) / anchor observation. Our chain runs single-threaded and on a 2-thread
:class:`~flyanchor.recognition.pipeline.Recogniser`; Open3D (TBB) runs with its default thread count
(all cores) and pinned to one thread. All four are timed interleaved in the same loop (same
``repeats``, order rotated every repetition) so machine-load drift hits them alike.

Equivalence is checked once, outside the timed region: for every box both chains must select a
cluster (or both none) whose voxel-centroid mean agrees within one voxel edge (Open3D anchors its
voxel grid at the cloud's minimum bound, ours at the world origin, so voxels — and hence centroids —
can differ slightly). The result is reported as ``open3d_results_match`` /
``open3d_max_centroid_diff_m``; a mismatch is flagged, never raised.
"""

from __future__ import annotations

import math
import os
import pickle
import time
from typing import Any

import numpy as np

from flyanchor.frames import look_at_camera
from flyanchor.recognition.cloud import shrink_box
from flyanchor.recognition.clustering import voxel_downsample
from flyanchor.recognition.detection import Detection
from flyanchor.recognition.pipeline import (
    DEFAULT_RECOGNISER_THREADS, RecognitionConfig, Recogniser, recognise_anchors, recognise_targets, target_shrink,
)
from flyanchor.recognition.segment import segment_boxes
from flyanchor.recognition.target_frame import Rejected
from flyanchor.sensors import CameraIntrinsics
from flyanchor.synthetic.raycast import Box, Cylinder, Plane, Primitive, instance_bbox, render_depth
from flyanchor.validate import check_int_at_least


def build_benchmark_frame(seed: int = 0) -> dict[str, Any]:
    """One synthetic scene: intrinsics, ``T_world_camera``, noisy depth [m], target / anchor detections."""
    rng = np.random.default_rng(seed)
    K = CameraIntrinsics.from_fov()
    p_camera = np.array([0.0, 0.0, 1.2])
    T_world_camera = look_at_camera(p_camera, p_camera + np.array([1.0, 0.0, 0.1]))
    prims: list[Primitive] = [Plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0)), Plane((5.5, 0.0, 0.0), (-1.0, 0.0, 0.0))]
    bars = [(1.6, -0.9, 1.0), (2.2, 0.8, 1.5), (2.8, -0.5, 2.0), (3.4, 0.6, 0.9)]
    for x, y, z in bars:
        yaw = rng.uniform(-0.4, 0.4)
        half = 0.35 * np.array([-math.sin(yaw), math.cos(yaw), rng.uniform(-0.05, 0.05)])
        c = np.array([x, y, z])
        prims.append(Cylinder(tuple(c - half), tuple(c + half), float(rng.uniform(0.015, 0.035))))
    drones = [(1.8, 0.3, 1.9), (2.4, -0.2, 1.3), (3.0, 1.2, 2.3), (3.6, -1.0, 1.6)]
    for x, y, z in drones:
        prims.append(Box((x, y, z), (0.1, 0.1, 0.04)))
    render = render_depth(K, T_world_camera, prims, rng=rng)
    n_bg = 2
    targets = [Detection(instance_bbox(render.instance_id, n_bg + 1 + i), "bar") for i in range(len(bars))]
    anchors = [Detection(instance_bbox(render.instance_id, n_bg + 1 + len(bars) + i), "anchor") for i in range(len(drones))]
    return {"intrinsics": K, "T_world_camera": T_world_camera, "depth_m": render.depth_m,
            "targets": targets, "anchors": anchors, "primitives": prims}


def open3d_chain(o3d: Any, depth: np.ndarray, K: CameraIntrinsics, T_world_camera: np.ndarray,
                 boxes: list[tuple[tuple[float, float, float, float], Any, bool]],
                 cfg: RecognitionConfig) -> list[np.ndarray | None]:
    """Open3D reference for one frame: per box (box_xyxy, shrink_ratio, pca) → cluster mean (3,) [m; world] or None.

    See the module docstring for the steps. ``depth`` (H, W) float [m].
    """
    T_camera_world = np.linalg.inv(T_world_camera)
    p_camera = T_world_camera[:3, 3]
    lo, hi = cfg.min_range_m, cfg.max_range_m
    out: list[np.ndarray | None] = []
    for box, shrink, pca in boxes:
        u0, v0, u1, v1 = shrink_box(box, shrink, K.width, K.height)
        patch = depth[v0:v1, u0:u1]
        z = np.where((patch >= lo) & (patch <= hi), patch, 0.0).astype(np.float32)  # NaN / inf → 0 (dropped)
        intr = o3d.camera.PinholeCameraIntrinsic(u1 - u0, v1 - v0, K.fx, K.fy, K.cx - u0, K.cy - v0)
        pcd = o3d.geometry.PointCloud.create_from_depth_image(
            o3d.geometry.Image(z), intr, T_camera_world, depth_scale=1.0, depth_trunc=hi)
        down = pcd.voxel_down_sample(cfg.voxel_size_m)
        labels = np.asarray(down.cluster_dbscan(eps=cfg.cluster_tolerance_m, min_points=1))
        if labels.size == 0:
            out.append(None)
            continue
        pts = np.asarray(down.points)
        n = int(labels.max()) + 1
        counts = np.bincount(labels, minlength=n)
        cent = np.stack([np.bincount(labels, weights=pts[:, k], minlength=n) for k in range(3)], axis=1) / counts[:, None]
        keep = (counts >= cfg.min_cluster_points) & (counts <= cfg.max_cluster_points)
        if not keep.any():
            out.append(None)
            continue
        best = int(np.argmin(np.where(keep, np.linalg.norm(cent - p_camera, axis=1), np.inf)))
        cluster = down.select_by_index(np.flatnonzero(labels == best))
        mean, cov = cluster.compute_mean_and_covariance()
        if pca:
            np.linalg.eigh(cov)
        out.append(np.asarray(mean))
    return out


def _our_cluster_means(depth: np.ndarray, K: CameraIntrinsics, T: np.ndarray,
                       boxes: list[tuple[tuple[float, float, float, float], Any, bool]],
                       cfg: RecognitionConfig) -> list[np.ndarray | None]:
    """Voxel-centroid mean (3,) [m; world] of the cluster our chain selects per box (None if none)."""
    segs = segment_boxes(
        depth, K, [np.asarray(b) for b, _, _ in boxes], T, shrink_ratios=[s for _, s, _ in boxes],
        voxel_size_m=cfg.voxel_size_m, cluster_tolerance_m=cfg.cluster_tolerance_m,
        min_cluster_points=cfg.min_cluster_points, max_cluster_points=cfg.max_cluster_points,
        min_range_m=cfg.min_range_m, max_range_m=cfg.max_range_m, nearest_mode=cfg.nearest_mode)
    return [None if s.reason else voxel_downsample(s.points_world, cfg.voxel_size_m).mean(axis=0) for s in segs]


def open3d_threads(o3d: Any) -> int:
    """Threads Open3D uses by default (its TBB limit; ``OMP_NUM_THREADS`` has no effect on it)."""
    return int(o3d.utility.get_max_threads())


def parallel_capacity_probe(n_bytes: int = 1 << 22, rounds: int = 12) -> float:
    """Speed-up of 2 threads over 1 on perfectly parallel, GIL-free work (SHA-256 of ``n_bytes`` buffers).

    ≈ 2 on an idle 2-core machine; ≈ 1 when another process (e.g. a training job) holds a core. It
    bounds what any 2-thread configuration can gain in the same run.
    """
    import hashlib
    import threading

    data = b"\0" * n_bytes

    def work() -> None:
        for _ in range(rounds):
            hashlib.sha256(data).digest()  # releases the GIL for buffers > 2 KiB

    t0 = time.perf_counter()
    work()
    work()
    t_seq = time.perf_counter() - t0
    threads = [threading.Thread(target=work) for _ in range(2)]
    t0 = time.perf_counter()
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    return t_seq / (time.perf_counter() - t0)


def run_perception_benchmark(repeats: int = 30, seed: int = 0, threads: int | None = None) -> dict[str, Any]:
    """Time full recognition of 4 target + 4 anchor boxes over ``repeats`` runs [ms]; compare with Open3D.

    Four configurations are timed interleaved in one loop (order rotated every repetition): our chain
    single-threaded (:func:`recognise_targets` + :func:`recognise_anchors`), our chain on a 2-thread
    :class:`~.pipeline.Recogniser`, Open3D with its default thread count and Open3D pinned to one
    thread (``open3d.utility.set_max_threads(1)``, restored afterwards; Open3D 0.20 threads with TBB,
    so ``OMP_NUM_THREADS`` does not limit it).

    Returns ``perception_ms_median`` / ``perception_ms_p90`` (the configuration the stack uses,
    ``threads`` or :data:`~.pipeline.DEFAULT_RECOGNISER_THREADS`, reported as ``perception_threads``),
    ``perception_1thread_ms_median``, ``perception_2thread_ms_median``, ``threaded_results_identical``
    (the 2-thread results equal the 1-thread ones bit for bit), ``open3d_ms_median`` /
    ``open3d_ms_p90`` (default threads), ``open3d_threads`` (that default), ``open3d_1thread_ms_median``,
    ``ratio_vs_open3d`` (ours as the stack runs it / Open3D with its default threads),
    ``ratio_vs_open3d_same_threads`` (ours / Open3D at the same thread count as ``perception_threads``),
    ``ratio_1thread_vs_open3d_1thread``, ``ratio_2thread_vs_open3d_default`` (when Open3D's default is
    2 threads this is also the 2-vs-2 ratio), ``open3d_version``, ``open3d_results_match`` (both chains
    pick the same clusters: centroids within one voxel), ``open3d_max_centroid_diff_m`` (Open3D keys
    are None, plus ``open3d_error``, if it is missing), ``cpu_count`` and ``n_targets_ok`` /
    ``n_anchors_ok`` (non-rejected results), ``load_average_1min`` and
    ``parallel_capacity_2threads_before`` / ``_after`` (:func:`parallel_capacity_probe`: how much a
    second thread could gain at all during this run; ≈ 1 means the second core was busy elsewhere).
    """
    n_rep = check_int_at_least("repeats", repeats, 1)
    n_threads = DEFAULT_RECOGNISER_THREADS if threads is None else check_int_at_least("threads", threads, 1)
    frame = build_benchmark_frame(seed)
    K, T, depth = frame["intrinsics"], frame["T_world_camera"], frame["depth_m"]
    cfg = RecognitionConfig()
    targets, anchors = frame["targets"], frame["anchors"]
    pooled = Recogniser(cfg, threads=2)

    def ours_1() -> tuple[list, list]:
        return recognise_targets(depth, targets, K, T, cfg), recognise_anchors(depth, anchors, K, T, cfg)

    def ours_2() -> tuple[list, list]:
        return pooled.recognise(depth, targets, anchors, K, T)

    res_t, res_a = ours_1()  # warm-up
    identical = pickle.dumps((res_t, res_a)) == pickle.dumps(ours_2())
    out: dict[str, Any] = {
        "n_boxes": len(targets) + len(anchors),
        "n_targets_ok": sum(not isinstance(r, Rejected) for r in res_t),
        "n_anchors_ok": sum(not isinstance(r, Rejected) for r in res_a),
        "cpu_count": os.cpu_count(),
        "perception_threads": n_threads,
        "threaded_results_identical": bool(identical),
        "load_average_1min": os.getloadavg()[0],
        "parallel_capacity_2threads_before": parallel_capacity_probe(),
    }
    try:
        import open3d as o3d  # lazy: optional dependency
    except Exception as exc:  # noqa: BLE001 - any import failure (missing libusb, wheel) is reported
        o3d = None
        out.update(open3d_ms_median=None, open3d_ms_p90=None, ratio_vs_open3d=None, open3d_version=None,
                   open3d_threads=None, open3d_1thread_ms_median=None, ratio_vs_open3d_same_threads=None,
                   ratio_1thread_vs_open3d_1thread=None, ratio_2thread_vs_open3d_default=None,
                   open3d_results_match=None, open3d_max_centroid_diff_m=None, open3d_error=str(exc))
    boxes = [(d.box_xyxy, target_shrink(d.box_xyxy, cfg), True) for d in targets]
    boxes += [(d.box_xyxy, cfg.anchor_shrink_ratio, False) for d in anchors]

    def theirs() -> list[np.ndarray | None]:
        return open3d_chain(o3d, depth, K, T, boxes, cfg)

    times: dict[str, list[float]] = {"ours_1": [], "ours_2": [], "o3d_default": [], "o3d_1": []}
    configs: list[tuple[str, Any, int | None]] = [("ours_1", ours_1, None), ("ours_2", ours_2, None)]
    o3d_default_threads = None
    if o3d is not None:
        o3d_default_threads = open3d_threads(o3d)
        configs += [("o3d_default", theirs, 0), ("o3d_1", theirs, 1)]
        theirs()  # warm-up
    try:
        for rep in range(n_rep):
            k = rep % len(configs)
            for name, fn, o3d_limit in configs[k:] + configs[:k]:
                if o3d_limit is not None:
                    o3d.utility.set_max_threads(o3d_limit)  # outside the timed region; 0 = default
                t0 = time.perf_counter()
                fn()
                times[name].append(1e3 * (time.perf_counter() - t0))
    finally:
        pooled.close()
        if o3d is not None:
            o3d.utility.set_max_threads(0)
    out["parallel_capacity_2threads_after"] = parallel_capacity_probe()
    med = {name: float(np.median(v)) for name, v in times.items() if v}
    ours_key = "ours_1" if n_threads == 1 else "ours_2"
    out["perception_ms_median"] = med[ours_key]
    out["perception_ms_p90"] = float(np.percentile(times[ours_key], 90))
    out["perception_1thread_ms_median"] = med["ours_1"]
    out["perception_2thread_ms_median"] = med["ours_2"]
    out["perception_2thread_speedup"] = med["ours_1"] / med["ours_2"]
    if o3d is None:
        return out
    # Equivalence (outside the timed region): same cluster per box, centroids within one voxel.
    mine, ref = _our_cluster_means(depth, K, T, boxes, cfg), theirs()
    diffs = [0.0 if a is None and b is None else (np.inf if a is None or b is None else float(np.linalg.norm(a - b)))
             for a, b in zip(mine, ref)]
    max_diff = max(diffs) if diffs else 0.0
    o3d_med = med["o3d_default"]
    same = {1: med["o3d_1"], o3d_default_threads: o3d_med}.get(n_threads)
    out.update(open3d_ms_median=o3d_med, open3d_ms_p90=float(np.percentile(times["o3d_default"], 90)),
               open3d_threads=o3d_default_threads, open3d_threading="TBB (OMP_NUM_THREADS has no effect; "
               "pinned with open3d.utility.set_max_threads)",
               open3d_1thread_ms_median=med["o3d_1"],
               ratio_vs_open3d=out["perception_ms_median"] / o3d_med,
               ratio_vs_open3d_same_threads=None if same is None else out["perception_ms_median"] / same,
               ratio_1thread_vs_open3d_1thread=med["ours_1"] / med["o3d_1"],
               ratio_2thread_vs_open3d_default=med["ours_2"] / o3d_med,
               open3d_version=str(o3d.__version__),
               open3d_results_match=bool(max_diff <= cfg.voxel_size_m), open3d_max_centroid_diff_m=max_diff)
    return out


if __name__ == "__main__":  # pragma: no cover
    import json

    print(json.dumps(run_perception_benchmark(), indent=2))
