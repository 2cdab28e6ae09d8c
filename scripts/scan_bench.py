"""Scan-phase bench: run only :meth:`MissionRunner.scan` on a scene over seeds and score every target the
targets manager converged on against the simulator's truth (≈ 10–30 s per seed).

For each seed the world, rig, detector and runner are built as :mod:`flyanchor.mission.simrun` builds
them (one scan aim for scenes with at most two drones, both sides otherwise). After the scan every
converged target is matched to the nearest truth capsule (``world.index.targets``, the formula of
:mod:`flyanchor.mission.score`) and classified

* **true positive** when its origin lies within ``--spurious-m`` of the truth capsule's axis *segment*
  (position / axis / radius errors reported as in :mod:`flyanchor.mission.score`);
* **spurious** otherwise;

and every truth capsule without a true positive counts as **missed** (``is_target`` capsules — the ones
the mission means to tie to — are counted separately). ``usable`` marks what the runner's
``_usable_targets`` hands to the planner. With ``--diagnose`` every bar / branch box of every scan frame
is recorded (label, score, recognition result or rejection, distance of the observation to the nearest
truth, fraction of its cluster's points lying on a truth capsule's surface, the target id it went to),
so one can see why a spurious target converged.

    MUJOCO_GL=egl .venv/bin/python scripts/scan_bench.py cliff --seeds 5 --detector yolo --out /tmp/scan_cliff_yolo.json

Writes one JSON object: per seed the targets / misses, and a summary over seeds.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flyanchor.config import StackConfig, load_stack_config
from flyanchor.frames import distance_to_line
from flyanchor.recognition.detection import Detection
from flyanchor.recognition.pipeline import recognise_targets
from flyanchor.recognition.target_frame import Rejected, TargetObservation


def distance_to_segment(p: NDArray[np.float64], a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
    """Distance [m] from ``p`` (3,) to the segment ``a``–``b`` (3,) [m; one frame]."""
    d = b - a
    s = float(np.clip((p - a) @ d / float(d @ d), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + s * d)))


def nearest_truth(p_world: NDArray[np.float64], truths: list[Any]) -> Any:
    """The truth capsule :func:`flyanchor.mission.score.score` would match ``p_world`` (3,) [m; world] to."""
    return min(truths, key=lambda g: distance_to_line(p_world, g.p0_world, g.p1_world)
               + float(np.linalg.norm(p_world - 0.5 * (g.p0_world + g.p1_world))))


def on_surface_fraction(points_world: NDArray[np.float64], truths: list[Any], tol_m: float = 0.01) -> dict[str, float]:
    """Per truth capsule name: fraction of ``points_world`` (N, 3) within ``tol_m`` [m] of its surface; plus 'other'."""
    if points_world.shape[0] == 0:
        return {}
    best = np.full(points_world.shape[0], np.inf)
    which = np.full(points_world.shape[0], -1)
    for k, g in enumerate(truths):
        d = g.p1_world - g.p0_world
        s = np.clip((points_world - g.p0_world) @ d / float(d @ d), 0.0, 1.0)
        dist = np.abs(np.linalg.norm(points_world - (g.p0_world + s[:, None] * d), axis=1) - g.radius_m)
        closer = dist < best
        best[closer], which[closer] = dist[closer], k
    out: dict[str, float] = {}
    n = float(points_world.shape[0])
    for k, g in enumerate(truths):
        f = float(np.count_nonzero((which == k) & (best <= tol_m))) / n
        if f > 0:
            out[g.name] = round(f, 3)
    out["other"] = round(float(np.count_nonzero(best > tol_m)) / n, 3)
    return out


class _TapCamera:
    """Delegates to the rig's camera; remembers the frames it handed out (for ``--diagnose``)."""

    def __init__(self, camera: Any, keep: bool) -> None:
        self._camera, self._keep = camera, keep
        self.frames: list[Any] = []
        self.n_frames = 0

    def read(self) -> Any:
        frame = self._camera.read()
        if frame is not None:
            self.n_frames += 1
            if self._keep:
                self.frames.append(frame)
        return frame

    def __getattr__(self, name: str) -> Any:
        return getattr(self._camera, name)


class _TapDetector:
    """Delegates to a detector; remembers every frame's detections."""

    def __init__(self, detector: Any) -> None:
        self._detector = detector
        self.detections: list[list[Detection]] = []

    def detect(self, rgb: NDArray[np.uint8]) -> list[Detection]:
        dets = self._detector.detect(rgb)
        self.detections.append(list(dets))
        return dets


class _FalseBoxes:
    """Delegates to a detector and adds ``n`` persistent false bar / branch boxes (stress test).

    A weak detector's false positives on a static scene come back in every frame at the same place: the
    boxes are drawn once (seeded; long side 60–300 px, short side 8–40 px, mostly wide, label bar or
    branch, score 0.3) and each frame only jitters their edges by ``jitter_px`` [px] (Gaussian σ).
    """

    def __init__(self, detector: Any, n: int, seed: int, width: int, height: int, jitter_px: float = 2.0) -> None:
        self._detector, self._rng, self._jitter = detector, np.random.default_rng(10_000 + seed), jitter_px
        self._w, self._h = width, height
        self.boxes: list[tuple[NDArray[np.float64], str]] = []
        for _ in range(n):
            long, short = self._rng.uniform(60.0, 300.0), self._rng.uniform(8.0, 40.0)
            bw, bh = (long, short) if self._rng.random() < 0.8 else (short, long)
            x1, y1 = self._rng.uniform(5.0, width - bw - 5.0), self._rng.uniform(5.0, height - bh - 5.0)
            self.boxes.append((np.array([x1, y1, x1 + bw, y1 + bh]), str(self._rng.choice(["bar", "branch"]))))

    def detect(self, rgb: NDArray[np.uint8]) -> list[Detection]:
        out = list(self._detector.detect(rgb))
        for box, label in self.boxes:
            b = box + self._rng.normal(0.0, self._jitter, 4)
            b[0::2] = np.clip(b[0::2], 0.0, self._w)
            b[1::2] = np.clip(b[1::2], 0.0, self._h)
            if b[2] - b[0] >= 2.0 and b[3] - b[1] >= 2.0:
                out.append(Detection(tuple(float(v) for v in b), label, 0.3))  # type: ignore[arg-type]
        return out


def paper_config(stack: StackConfig) -> StackConfig:
    """``stack`` with the recognition / association of the paper (and of this stack before the scan bench):
    nearest cluster of every box, no diameter / plane-profile / isolation checks, no axis gate and strict labels
    in the association."""
    rec = stack.recognition.model_copy(update={"cluster_selection": "nearest", "min_diameter_m": 1e-6,
                                                "max_diameter_m": 1e6, "max_cylinder_line_rms_ratio": None,
                                                "max_connected_outside_fraction": None})
    targets = stack.targets.model_copy(update={"c_axis_deg": None, "label_association": "strict"})
    return stack.model_copy(update={"recognition": rec, "targets": targets})


class _TapTargets:
    """Delegates to the runner's :class:`TargetsManager`; remembers which id each observation went to."""

    def __init__(self, manager: Any) -> None:
        self._manager = manager
        self.ids: list[int] = []

    def observe(self, obs: Any) -> int:
        tid = self._manager.observe(obs)
        self.ids.append(tid)
        return tid

    def __getattr__(self, name: str) -> Any:
        return getattr(self._manager, name)


def score_targets(targets: list[Any], truths: list[Any], usable_ids: set[int], spurious_m: float) -> dict[str, Any]:
    """Classify the converged ``targets`` (TargetEstimate) against ``truths`` (TargetInfo) → report fields."""
    rows, tp_truths = [], set()
    for t in targets:
        if not t.converged:
            continue
        g = nearest_truth(t.p_world, truths)
        axis = (g.p1_world - g.p0_world) / np.linalg.norm(g.p1_world - g.p0_world)
        d_seg = distance_to_segment(t.p_world, g.p0_world, g.p1_world)
        tp = d_seg <= spurious_m
        if tp:
            tp_truths.add(g.name)
        rows.append({
            "id": t.id, "label": t.label, "truth": g.name, "truth_is_target": bool(g.is_target),
            "true_positive": bool(tp), "usable": t.id in usable_ids, "n_obs": int(t.n_obs),
            "distance_to_truth_segment_m": round(d_seg, 4),
            "position_error_m": round(distance_to_line(t.p_world, g.p0_world, g.p1_world), 4),
            "axis_error_deg": round(math.degrees(math.acos(min(1.0, abs(float(t.T_world_target[:3, 1] @ axis))))), 3),
            "radius_error_m": round(abs((t.diameter_m or 0.0) / 2 - g.radius_m), 4),
            "diameter_m": round(t.diameter_m or 0.0, 4), "visible_length_m": round(t.visible_length_m or 0.0, 3),
            "p_world": [round(float(v), 3) for v in t.p_world],
        })
    return {
        "targets": rows,
        "n_true_positive": sum(r["true_positive"] for r in rows),
        "n_spurious": sum(not r["true_positive"] for r in rows),
        "n_spurious_usable": sum((not r["true_positive"]) and r["usable"] for r in rows),
        "missed": [g.name for g in truths if g.name not in tp_truths],
        "missed_targets": [g.name for g in truths if g.is_target and g.name not in tp_truths],
        "n_unconverged": sum(not t.converged for t in targets),
    }


def _diagnose(frames: list[Any], detections: list[list[Detection]], ids: list[int], truths: list[Any],
              stack: StackConfig) -> list[dict[str, Any]]:
    """One row per bar / branch box of every scan frame (see the module docstring)."""
    rows: list[dict[str, Any]] = []
    k_obs = 0
    for f_idx, (frame, dets) in enumerate(zip(frames, detections)):
        boxes = [d for d in dets if d.label in ("bar", "branch")]
        results = recognise_targets(frame.depth_m, boxes, frame.intrinsics, frame.T_world_camera, stack.recognition)
        for det, res in zip(boxes, results):
            row: dict[str, Any] = {"frame": f_idx, "label": det.label, "score": round(det.score, 3),
                                   "box": [round(v, 1) for v in det.box_xyxy]}
            if isinstance(res, Rejected):
                row["rejected"] = res.reason
            elif isinstance(res, TargetObservation):
                g = nearest_truth(res.p_world, truths)
                axis = (g.p1_world - g.p0_world) / np.linalg.norm(g.p1_world - g.p0_world)
                row.update({
                    "axis_error_deg": round(math.degrees(math.acos(min(1.0, abs(float(res.T_world_target[:3, 1] @ axis))))), 2),
                    "target_id": ids[k_obs] if k_obs < len(ids) else None, "n_points": res.n_points,
                    "truth": g.name, "distance_to_truth_segment_m": round(distance_to_segment(res.p_world, g.p0_world, g.p1_world), 4),
                    "diameter_m": round(res.diameter_m, 4), "visible_length_m": round(res.visible_length_m, 3),
                    "p_world": [round(float(v), 3) for v in res.p_world],
                })
                k_obs += 1
            rows.append(row)
    return rows


def _diagnose_points(frames: list[Any], detections: list[list[Detection]], truths: list[Any], stack: StackConfig,
                     rows: list[dict[str, Any]]) -> None:
    """Add to each accepted row of :func:`_diagnose` where its cluster's points lie (truth surfaces / 'other')."""
    from flyanchor.recognition.pipeline import _prepare, _start_segment, target_shrink

    by_frame: dict[int, list[dict[str, Any]]] = {}
    for r in rows:
        by_frame.setdefault(r["frame"], []).append(r)
    for f_idx, frame_rows in by_frame.items():
        frame = frames[f_idx]
        boxes = [d for d in detections[f_idx] if d.label in ("bar", "branch")]
        arr, T, scale = _prepare(frame.depth_m, frame.intrinsics, frame.T_world_camera, None)
        segs = _start_segment(arr, frame.intrinsics, boxes, T, [target_shrink(d.box_xyxy, stack.recognition) for d in boxes],
                              stack.recognition, scale)()
        for r, seg in zip(frame_rows, segs):
            if "rejected" not in r:
                r["points_on"] = on_surface_fraction(seg.points_world, truths)
                r["n_clusters_in_box"] = seg.n_clusters


def run_scan(scene: str, seed: int, detector: str, stack: StackConfig, *, spurious_m: float = 0.10,
             diagnose: bool = False, yolo: Any = None, oracle: Any = None, false_boxes: int = 0) -> dict[str, Any]:
    """Build the world of ``scene`` / ``seed``, run the scan phase only and score it (see the module docstring).

    ``oracle``: an :class:`~flyanchor.detector.oracle.OracleConfig` (degraded boxes) for ``detector='oracle'``;
    ``false_boxes``: persistent false boxes added to every frame (:class:`_FalseBoxes`).
    """
    from flyanchor.mission.errors import PhaseFailure
    from flyanchor.mission.runner import MissionConfig, MissionRunner
    from flyanchor.mission.sim_rig import SimRig
    from flyanchor.sim.world import SimWorld

    wall0 = time.perf_counter()
    world = SimWorld(scene, seed)
    try:
        rig = SimRig(world)
        tap_cam = _TapCamera(rig.camera, keep=diagnose)
        rig.camera = tap_cam  # type: ignore[assignment]
        if detector == "oracle":
            from flyanchor.detector.oracle import OracleDetector

            cfg = None if oracle is None else oracle.model_copy(update={"seed": seed})
            base = OracleDetector.from_scene(world.camera, world.data, world.index, cfg)
        else:
            base = yolo
        if false_boxes:
            base = _FalseBoxes(base, false_boxes, seed, world.camera.intrinsics.width, world.camera.intrinsics.height)
        tap_det = _TapDetector(base)
        aims = [(2.0, 0.0, 1.4), (-2.0, 0.0, 1.4)] if len(world.drones) > 2 else [(2.0, 0.0, 1.4)]
        runner = MissionRunner(rig, tap_det, stack, MissionConfig(scan_aims_cubix=aims))
        tap_targets = _TapTargets(runner.targets)
        runner.targets = tap_targets  # type: ignore[assignment]
        failure = None
        try:
            runner.scan()
        except PhaseFailure as exc:
            failure = exc.reason
        truths = list(world.index.targets)
        usable = runner._usable_targets()
        out: dict[str, Any] = {"seed": seed, "scan_failure": failure, "frames": tap_cam.n_frames,
                               "n_usable": len(usable), "n_anchors": len(runner.anchors),
                               "sim_time_s": round(world.t, 2)}
        out.update(score_targets(runner.targets.targets, truths, {t.id for t in usable}, spurious_m))
        # what the planner would get: the usable targets, nearest truth, true positive or not
        out["usable_ok"] = bool(len(usable) >= len(runner.anchors)
                                and all(r["true_positive"] for r in out["targets"] if r["usable"]))
        n_boxes = [sum(d.label in ("bar", "branch") for d in ds) for ds in tap_det.detections]
        out["boxes_per_frame"] = n_boxes
        if diagnose:
            rows = _diagnose(tap_cam.frames, tap_det.detections, tap_targets.ids, truths, stack)
            _diagnose_points(tap_cam.frames, tap_det.detections, truths, stack, rows)
            out["boxes"] = rows
            out["all_targets"] = [{"id": t.id, "label": t.label, "n_obs": t.n_obs, "converged": t.converged,
                                   "p_world": [round(float(v), 3) for v in t.p_world],
                                   "diameter_m": round(t.diameter_m or 0.0, 4)} for t in runner.targets.targets]
        out["wall_time_s"] = round(time.perf_counter() - wall0, 2)
        return out
    finally:
        world.close()


def summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Totals and error statistics over seeds."""
    tps = [t for r in runs for t in r["targets"] if t["true_positive"]]
    tp_target = [t for t in tps if t["truth_is_target"]]

    def stat(key: str, rows: list[dict[str, Any]]) -> dict[str, float] | None:
        v = np.array([t[key] for t in rows], dtype=float)
        return {"mean": round(float(v.mean()), 4), "max": round(float(v.max()), 4)} if v.size else None

    return {
        "seeds": len(runs),
        "true_positives": len(tps), "spurious": sum(r["n_spurious"] for r in runs),
        "spurious_usable": sum(r["n_spurious_usable"] for r in runs),
        "seeds_with_spurious": sum(r["n_spurious"] > 0 for r in runs),
        "missed": sum(len(r["missed"]) for r in runs), "missed_targets": sum(len(r["missed_targets"]) for r in runs),
        "scan_failures": sum(r["scan_failure"] is not None for r in runs),
        "seeds_usable_ok": sum(r["usable_ok"] for r in runs),
        "position_error_m": stat("position_error_m", tps), "axis_error_deg": stat("axis_error_deg", tps),
        "radius_error_m": stat("radius_error_m", tps),
        "target_position_error_m": stat("position_error_m", tp_target),
        "wall_time_s_per_seed": round(float(np.mean([r["wall_time_s"] for r in runs])), 1) if runs else None,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene", help="scenario name (cliff, tree, four_frames) or YAML path")
    ap.add_argument("--seeds", type=int, default=3, help="seeds 0 .. N-1 (or --first-seed ..)")
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--detector", choices=["yolo", "oracle"], default="yolo")
    ap.add_argument("--config", default=None, help="stack YAML (default: the shipped one)")
    ap.add_argument("--spurious-m", type=float, default=0.10,
                    help="a converged target farther than this from every truth axis segment is spurious [m]")
    ap.add_argument("--diagnose", action="store_true", help="record every box of every scan frame")
    ap.add_argument("--paper", action="store_true",
                    help="baseline: the paper's recognition / association (nearest cluster, no cylinder checks, no axis gate)")
    ap.add_argument("--oracle-jitter", type=float, default=0.0, help="oracle: σ of box-edge noise as a fraction of the box size [-]")
    ap.add_argument("--oracle-jitter-px", type=float, default=0.0, help="oracle: σ of box-edge noise [px]")
    ap.add_argument("--oracle-miss", type=float, default=0.0, help="oracle: probability that an object is not reported [-]")
    ap.add_argument("--false-boxes", type=int, default=0, help="persistent false bar / branch boxes added to every frame")
    ap.add_argument("--out", default=None, help="JSON output (default: stdout)")
    a = ap.parse_args(argv)
    if a.seeds < 1 or a.first_seed < 0:
        raise SystemExit(f"--seeds must be >= 1 and --first-seed >= 0, got {a.seeds}, {a.first_seed}")
    stack = load_stack_config(a.config)
    if a.paper:
        stack = paper_config(stack)
    oracle = None
    if a.oracle_jitter or a.oracle_jitter_px or a.oracle_miss:
        from flyanchor.detector.oracle import OracleConfig

        oracle = OracleConfig(jitter_frac=a.oracle_jitter, jitter_px=a.oracle_jitter_px, miss_prob=a.oracle_miss)
    yolo = None
    if a.detector == "yolo":
        from flyanchor.detector.onnx_detector import YoloOnnxDetector, default_model_path

        yolo = YoloOnnxDetector(default_model_path())
    runs = []
    for seed in range(a.first_seed, a.first_seed + a.seeds):
        r = run_scan(a.scene, seed, a.detector, stack, spurious_m=a.spurious_m, diagnose=a.diagnose, yolo=yolo,
                     oracle=oracle, false_boxes=a.false_boxes)
        runs.append(r)
        print(f"seed {seed}: {r['n_true_positive']} TP, {r['n_spurious']} spurious ({r['n_spurious_usable']} usable), "
              f"missed {r['missed_targets']} of the targets, usable_ok={r['usable_ok']}, {r['wall_time_s']} s",
              file=sys.stderr)
    report = {"scene": a.scene, "detector": a.detector, "config": a.config, "paper": a.paper,
              "oracle": None if oracle is None else oracle.model_dump(), "false_boxes": a.false_boxes,
              "spurious_m": a.spurious_m,
              "summary": summarise(runs), "runs": runs}
    text = json.dumps(report, indent=1)
    if a.out:
        Path(a.out).write_text(text + "\n")
    else:
        print(text)
    print(json.dumps(report["summary"]), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
