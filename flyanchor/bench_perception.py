"""Perception benchmark: full recognition of 8 boxes (4 bars, 4 drones) on one synthetic D455 frame.

``run_perception_benchmark`` renders one 848×480 frame with the analytic ray caster, takes the
ground-truth boxes of the 4 bars (targets) and 4 drone bodies (anchors) and times
:func:`~flyanchor.recognition.pipeline.recognise_targets` + :func:`~.recognise_anchors` (detector
excluded). The Open3D reference runs the *same per-box clouds* (back-projected once, outside the
timed region, so the comparison is conservative) through ``voxel_down_sample`` +
``cluster_dbscan(eps=tolerance, min_points=1)`` + nearest cluster + centroid (and PCA for bars).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from flyanchor.frames import look_at_camera
from flyanchor.recognition.camera_model import CameraIntrinsics
from flyanchor.recognition.cloud import box_to_points
from flyanchor.recognition.detection import Detection
from flyanchor.recognition.pipeline import RecognitionConfig, recognise_anchors, recognise_targets, target_shrink
from flyanchor.recognition.target_frame import Rejected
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


def _open3d_box(o3d: Any, points_world: np.ndarray, p_camera: np.ndarray, cfg: RecognitionConfig, pca: bool) -> np.ndarray:
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points_world))
    down = pcd.voxel_down_sample(cfg.voxel_size_m)
    labels = np.asarray(down.cluster_dbscan(eps=cfg.cluster_tolerance_m, min_points=1))
    pts = np.asarray(down.points)
    n = int(labels.max()) + 1
    counts = np.bincount(labels, minlength=n)
    cent = np.stack([np.bincount(labels, weights=pts[:, k], minlength=n) for k in range(3)], axis=1) / counts[:, None]
    keep = counts >= cfg.min_cluster_points
    d = np.where(keep, np.linalg.norm(cent - p_camera, axis=1), np.inf)
    best = int(np.argmin(d))
    cluster = pts[labels == best]
    c = cluster.mean(axis=0)
    if pca:
        rel = cluster - c
        np.linalg.eigh(rel.T @ rel / cluster.shape[0])
    return c


def run_perception_benchmark(repeats: int = 30, seed: int = 0) -> dict[str, Any]:
    """Time full recognition of 4 target + 4 anchor boxes over ``repeats`` runs [ms]; compare with Open3D.

    Returns ``perception_ms_median``, ``perception_ms_p90``, ``open3d_ms_median``, ``ratio_vs_open3d``
    (ours / Open3D), ``open3d_version`` (Open3D keys are None, plus ``open3d_error``, if it is missing)
    and ``n_targets_ok`` / ``n_anchors_ok`` (non-rejected results).
    """
    n_rep = check_int_at_least("repeats", repeats, 1)
    frame = build_benchmark_frame(seed)
    K, T, depth = frame["intrinsics"], frame["T_world_camera"], frame["depth_m"]
    cfg = RecognitionConfig()
    targets, anchors = frame["targets"], frame["anchors"]

    def ours() -> tuple[list, list]:
        return recognise_targets(depth, targets, K, T, cfg), recognise_anchors(depth, anchors, K, T, cfg)

    res_t, res_a = ours()  # warm-up
    times = []
    for _ in range(n_rep):
        t0 = time.perf_counter()
        ours()
        times.append(1e3 * (time.perf_counter() - t0))
    out: dict[str, Any] = {
        "perception_ms_median": float(np.median(times)),
        "perception_ms_p90": float(np.percentile(times, 90)),
        "n_boxes": len(targets) + len(anchors),
        "n_targets_ok": sum(not isinstance(r, Rejected) for r in res_t),
        "n_anchors_ok": sum(not isinstance(r, Rejected) for r in res_a),
    }
    try:
        import open3d as o3d  # lazy: optional dependency
    except Exception as exc:  # noqa: BLE001 - any import failure (missing libusb, wheel) is reported
        out.update(open3d_ms_median=None, ratio_vs_open3d=None, open3d_version=None, open3d_error=str(exc))
        return out
    p_camera = T[:3, 3]
    clouds = [(box_to_points(depth, K, d.box_xyxy, T, shrink_ratio=target_shrink(d.box_xyxy, cfg),
                             min_range_m=cfg.min_range_m, max_range_m=cfg.max_range_m), True) for d in targets]
    clouds += [(box_to_points(depth, K, d.box_xyxy, T, shrink_ratio=cfg.anchor_shrink_ratio,
                              min_range_m=cfg.min_range_m, max_range_m=cfg.max_range_m), False) for d in anchors]
    for pts, pca in clouds:
        _open3d_box(o3d, pts, p_camera, cfg, pca)  # warm-up
    o3d_times = []
    for _ in range(n_rep):
        t0 = time.perf_counter()
        for pts, pca in clouds:
            _open3d_box(o3d, pts, p_camera, cfg, pca)
        o3d_times.append(1e3 * (time.perf_counter() - t0))
    o3d_med = float(np.median(o3d_times))
    out.update(open3d_ms_median=o3d_med, ratio_vs_open3d=out["perception_ms_median"] / o3d_med,
               open3d_version=str(o3d.__version__))
    return out


if __name__ == "__main__":  # pragma: no cover
    import json

    print(json.dumps(run_perception_benchmark(), indent=2))
