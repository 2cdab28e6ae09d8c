"""Observe a simulated mission (never part of the stack): a trace for the figures and an MCAP recording.

:class:`MissionRecorder` watches a :class:`~flyanchor.mission.runner.MissionRunner` on a
:class:`~flyanchor.mission.sim_rig.SimRig` from the outside:

* :meth:`MissionRecorder.attach` wraps the rig's camera (:class:`TappedCamera`) and the runner's
  detector (:class:`TappedDetector`) so it sees every frame the stack reads and every set of boxes it
  gets, and appends :meth:`MissionRecorder.on_wait` to ``rig.on_wait`` (after every control period);
* it samples the :class:`MissionTrace` (truth and the stack's estimates, at ``state_rate_hz`` of
  simulated time) used by :mod:`flyanchor.mission.figures`;
* with a :class:`~flyanchor.mission.mcap_writer.FoxgloveMcapWriter` it also writes the recording:
  RGB (JPEG), depth, calibration, detections, the nearest cluster of each box and a downsampled cloud
  at ``camera_rate_hz``; transforms, anchor estimates against truth and the mission state at
  ``state_rate_hz``; wire shapes, targets (estimated frames and true bars), anchors and CubiX at
  ``scene_rate_hz``; the runner's phase changes as log lines.

It reads simulator truth (``world.truth``, ``world.index``) and the stack's state, but calls nothing
that draws random numbers or advances the world, so a run is the same with and without it.

Topics: ``/camera/rgb`` (foxglove.CompressedImage), ``/camera/depth`` (foxglove.RawImage, 16UC1 mm),
``/camera/calibration``, ``/camera/detections`` (foxglove.ImageAnnotations), ``/perception/clusters``,
``/perception/cloud`` and ``/perception/obstacles`` (the scan's obstacle map, once as the scan ends)
(foxglove.PointCloud, world frame), ``/tf`` (foxglove.FrameTransforms:
``world`` → ``camera`` (the stack's pose of the optical frame), ``cubix`` (truth), ``target_<id>``
(estimates), ``anchor_<i>_est`` / ``anchor_<i>_truth``), ``/scene/wires``, ``/scene/targets``,
``/scene/anchors`` (foxglove.SceneUpdate), ``/mission/state`` (flyanchor.MissionState), ``/mission/log``
(foxglove.Log).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field
from scipy.spatial.transform import Rotation

from flyanchor.mission.mcap_writer import FoxgloveMcapWriter, entity, pose, rgba, vec3
from flyanchor.recognition.cloud import strided_depth_to_points

__all__ = ["MISSION_STATE_SCHEMA", "MissionRecorder", "MissionTrace", "RecordingConfig", "TappedCamera", "TappedDetector"]

#: One colour per anchor (matplotlib's tab10), RGB in [0, 1].
ANCHOR_COLORS: tuple[tuple[float, float, float], ...] = (
    (0.122, 0.467, 0.706), (1.000, 0.498, 0.055), (0.173, 0.627, 0.173), (0.839, 0.153, 0.157),
    (0.580, 0.404, 0.741), (0.549, 0.337, 0.294), (0.890, 0.467, 0.761), (0.498, 0.498, 0.498),
)
LABEL_COLORS: dict[str, tuple[float, float, float]] = {"bar": (0.1, 0.9, 0.1), "branch": (0.9, 0.6, 0.1), "anchor": (0.2, 0.6, 1.0)}

_P = {"type": ["object", "null"], "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}}
#: JSON schema of ``/mission/state``.
MISSION_STATE_SCHEMA: dict[str, Any] = {
    "title": "flyanchor.MissionState", "type": "object",
    "description": "Mission phase and each anchor's state: stack estimate against simulator truth [m; world]",
    "properties": {
        "t_s": {"type": "number", "description": "simulated time [s]"},
        "phase": {"type": "string"},
        "cubix_truth": _P,
        "anchors": {"type": "array", "items": {"type": "object", "properties": {
            "id": {"type": "integer"}, "state": {"type": "string"}, "target": {"type": ["integer", "null"]},
            "waypoint": {"type": ["integer", "null"]}, "n_waypoints": {"type": ["integer", "null"]},
            "camera_fixes": {"type": "integer"}, "p_est": _P, "p_truth": _P,
            "error_m": {"type": ["number", "null"], "description": "|estimate − truth| [m]"},
            "paid_out_m": {"type": "number"}, "tension_n": {"type": "number"}}}},
    },
}


class RecordingConfig(BaseModel):
    """What is recorded and how often (simulated time). Modest rates keep a run fast and the file small."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    camera_rate_hz: float = Field(2.0, gt=0.0, le=30.0, description="RGB, depth, detections, clusters and cloud written at most this often [Hz]")
    state_rate_hz: float = Field(10.0, gt=0.0, le=100.0, description="trace samples, transforms and mission state [Hz]")
    scene_rate_hz: float = Field(5.0, gt=0.0, le=100.0, description="wire shapes and scene entities [Hz]")
    jpeg_quality: int = Field(75, ge=1, le=95, description="JPEG quality of the RGB frames [-]")
    depth_stride: int = Field(4, ge=1, le=16, description="every n-th depth pixel along each axis is recorded [-]")
    record_depth: bool = Field(True, description="write /camera/depth")
    record_cloud: bool = Field(True, description="write /perception/cloud (whole depth frame, voxel-downsampled)")
    cloud_voxel_m: float = Field(0.05, gt=0.0, le=1.0, description="voxel edge of /perception/cloud [m]")
    max_cluster_points: int = Field(3000, ge=1, description="points kept per box in /perception/clusters (evenly subsampled)")
    compression: Literal["zstd", "lz4", "none"] = Field("zstd", description="MCAP chunk compression")


@dataclass
class MissionTrace:
    """Sampled history of one run (figures, tests). Arrays via :meth:`arrays`; all positions [m; world].

    ``targets_truth``: per scene bar/branch {name, label, p0_world (3,), p1_world (3,), radius_m, is_target};
    ``targets_est``: the targets manager's final estimates {id, label, converged, p_world (3,),
    T_world_target (4, 4), diameter_m}; ``tying_paths``: anchor index → planned waypoints (6, 3);
    ``phase_log``: [(phase, t_s)].
    """

    scenario: str
    n_anchors: int
    t_s: list[float] = field(default_factory=list)
    phase: list[str] = field(default_factory=list)
    p_world_cubix: list[NDArray[np.float64]] = field(default_factory=list)
    p_world_anchor_truth: list[NDArray[np.float64]] = field(default_factory=list)
    p_world_anchor_est: list[NDArray[np.float64]] = field(default_factory=list)
    anchor_state: list[list[str]] = field(default_factory=list)
    paid_out_m: list[NDArray[np.float64]] = field(default_factory=list)
    tension_n: list[NDArray[np.float64]] = field(default_factory=list)
    targets_truth: list[dict[str, Any]] = field(default_factory=list)
    targets_est: list[dict[str, Any]] = field(default_factory=list)
    tying_paths: dict[int, NDArray[np.float64]] = field(default_factory=dict)
    phase_log: list[tuple[str, float]] = field(default_factory=list)

    def append(self, t_s: float, phase: str, p_cubix: NDArray[np.float64], p_truth: NDArray[np.float64],
               p_est: NDArray[np.float64], states: list[str], paid_out_m: NDArray[np.float64],
               tension_n: NDArray[np.float64]) -> None:
        """Add one sample: CubiX (3,), anchors truth / estimate (n, 3) (NaN rows = no estimate), states (n,),
        winch paid-out [m] and tension [N] (n,)."""
        n = self.n_anchors
        for name, a, shape in (("p_cubix", p_cubix, (3,)), ("p_truth", p_truth, (n, 3)), ("p_est", p_est, (n, 3)),
                               ("paid_out_m", paid_out_m, (n,)), ("tension_n", tension_n, (n,))):
            if np.shape(a) != shape:
                raise ValueError(f"{name} must have shape {shape}, got {np.shape(a)}")
        if len(states) != n:
            raise ValueError(f"states must have {n} entries, got {len(states)}")
        self.t_s.append(float(t_s))
        self.phase.append(phase)
        self.p_world_cubix.append(np.asarray(p_cubix, float).copy())
        self.p_world_anchor_truth.append(np.asarray(p_truth, float).copy())
        self.p_world_anchor_est.append(np.asarray(p_est, float).copy())
        self.anchor_state.append(list(states))
        self.paid_out_m.append(np.asarray(paid_out_m, float).copy())
        self.tension_n.append(np.asarray(tension_n, float).copy())

    def arrays(self) -> dict[str, NDArray[np.float64]]:
        """``t_s`` (T,), ``p_world_cubix`` (T, 3), ``p_world_anchor_truth`` / ``_est`` (T, n, 3),
        ``paid_out_m`` / ``tension_n`` (T, n)."""
        n = self.n_anchors
        T = len(self.t_s)
        def stack(v: list, shape: tuple[int, ...]) -> NDArray[np.float64]:
            return np.array(v, dtype=np.float64).reshape((T, *shape)) if T else np.zeros((0, *shape))
        return {"t_s": np.asarray(self.t_s, dtype=np.float64), "p_world_cubix": stack(self.p_world_cubix, (3,)),
                "p_world_anchor_truth": stack(self.p_world_anchor_truth, (n, 3)),
                "p_world_anchor_est": stack(self.p_world_anchor_est, (n, 3)),
                "paid_out_m": stack(self.paid_out_m, (n,)), "tension_n": stack(self.tension_n, (n,))}

    def save_npz(self, path: str | Path) -> Path:
        """Write the sampled arrays (and phase names) to ``path`` (.npz)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, **self.arrays(), phase=np.asarray(self.phase, dtype=str),
                            anchor_state=np.asarray(self.anchor_state, dtype=str).reshape(len(self.t_s), self.n_anchors))
        return path


class TappedCamera:
    """An :class:`~flyanchor.hardware.protocols.RgbdSource` that hands every frame it delivers to ``on_frame``."""

    def __init__(self, source: Any, on_frame: Callable[[Any], None]) -> None:
        self._source = source
        self._on_frame = on_frame

    def read(self) -> Any:
        """The wrapped source's frame (or None); a frame is shown to ``on_frame`` first."""
        frame = self._source.read()
        if frame is not None:
            self._on_frame(frame)
        return frame

    def __getattr__(self, name: str) -> Any:
        return getattr(self._source, name)


class TappedDetector:
    """A :class:`~flyanchor.recognition.detection.Detector` that reports (rgb, detections) to ``on_detections``."""

    def __init__(self, detector: Any, on_detections: Callable[[Any, list], None]) -> None:
        self.detector = detector
        self._on_detections = on_detections

    def detect(self, rgb: NDArray[np.uint8]) -> list:
        """The wrapped detector's boxes for ``rgb`` (H, W, 3) uint8."""
        dets = self.detector.detect(rgb)
        self._on_detections(rgb, dets)
        return dets

    def __getattr__(self, name: str) -> Any:
        return getattr(self.detector, name)


def _q_z_to(axis: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation matrix (3, 3) taking +z to the unit vector ``axis``."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    r, _ = Rotation.align_vectors([a], [[0.0, 0.0, 1.0]])
    return r.as_matrix()


class MissionRecorder:
    """Observer of one simulated run; see the module docstring. ``writer`` None = trace only (no MCAP).

    Call :meth:`attach` after building the runner and before :meth:`~MissionRunner.run`, and
    :meth:`finish` afterwards (it snapshots the final estimates into the trace and writes a last state).
    The writer is owned by the caller (close it in ``finally`` / a ``with`` block).
    """

    def __init__(self, world: Any, config: RecordingConfig | None = None, writer: FoxgloveMcapWriter | None = None) -> None:
        self.world = world
        self.config = config or RecordingConfig()
        self.writer = writer
        self.runner: Any = None
        n = len(world.drones)
        self.trace = MissionTrace(world.scenario.name, n)
        self.trace.targets_truth = [{"name": t.name, "label": t.label, "p0_world": np.asarray(t.p0_world, float).copy(),
                                     "p1_world": np.asarray(t.p1_world, float).copy(), "radius_m": float(t.radius_m),
                                     "is_target": bool(t.is_target)} for t in world.index.targets]
        self._next_state = 0.0
        self._next_scene = 0.0
        self._next_camera = 0.0
        self._pending: Any = None
        self._last_phase: str | None = None
        self._n_log = 0
        self.frames_recorded = 0

    # -------------------------------------------------------------------------------- wiring
    def attach(self, rig: Any, runner: Any) -> None:
        """Tap ``rig.camera`` and ``runner.detector`` and run :meth:`on_wait` after every ``rig.wait``."""
        self.runner = runner
        rig.camera = TappedCamera(rig.camera, self.on_frame)
        runner.detector = TappedDetector(runner.detector, self.on_detections)
        rig.on_wait.append(self.on_wait)
        self.on_wait()  # the state before anything moves (t = 0)

    @staticmethod
    def _due(t: float, next_t: float) -> bool:
        return t >= next_t - 1e-9

    # -------------------------------------------------------------------------------- sampling
    def _anchor_rows(self) -> tuple[NDArray[np.float64], NDArray[np.float64], list[str]]:
        w = self.world
        n = self.trace.n_anchors
        truth = np.array([w.truth.p_world_drone(i) for i in range(n)]).reshape(n, 3)
        est = np.full((n, 3), np.nan)
        states = ["parked"] * n
        if self.runner is not None:
            for a in self.runner.anchors:
                states[a.index] = a.state
                if a.ekf.initialized:
                    est[a.index] = a.ekf.p_world
        return truth, est, states

    def on_wait(self) -> None:
        """After each control period: trace / state / scene when due, phase changes as log lines."""
        t = float(self.world.t)
        phase = getattr(self.runner, "phase", "init")
        if phase != self._last_phase:
            if self._last_phase == "scan" and self.writer is not None and self.runner is not None:
                self._write_obstacles(t)
            self._last_phase = phase
            self.trace.phase_log.append((phase, t))
            if self.writer is not None:
                self.writer.log("/mission/log", t, f"phase {phase}")
        if self._due(t, self._next_state):
            self._next_state = t + 1.0 / self.config.state_rate_hz
            self._sample_state(t, phase)
        if self.writer is not None and self._due(t, self._next_scene):
            self._next_scene = t + 1.0 / self.config.scene_rate_hz
            self._write_scene(t)

    def _write_obstacles(self, t: float) -> None:
        """The scan's obstacle map (what the tying paths were kept clear of), once, as the scan ends."""
        obstacles = getattr(self.runner, "obstacles", None)
        if obstacles is not None:
            self.writer.point_cloud("/perception/obstacles", t, obstacles.points_world(), "world")

    def _sample_state(self, t: float, phase: str) -> None:
        w = self.world
        n = self.trace.n_anchors
        truth, est, states = self._anchor_rows()
        T_cubix = w.truth.T_world_cubix()
        paid = np.array([float(w.winches[i].paid_out_m) for i in range(n)])
        tension = np.array([float(w.truth.wire_tension_n(i)) for i in range(n)])
        self.trace.append(t, phase, T_cubix[:3, 3], truth, est, states, paid, tension)
        if self.writer is None:
            return
        tfs: list[tuple[str, str, NDArray[np.float64]]] = [("world", "cubix", T_cubix)]
        anchors = []
        by_index = {a.index: a for a in self.runner.anchors} if self.runner is not None else {}
        for i in range(n):
            Ti = np.eye(4)
            Ti[:3, 3] = truth[i]
            R = Rotation.from_euler("z", w.truth.yaw_world_drone(i)).as_matrix()
            Ti[:3, :3] = R
            tfs.append(("world", f"anchor_{i}_truth", Ti))
            ok = bool(np.all(np.isfinite(est[i])))
            if ok:
                Te = np.eye(4)
                Te[:3, 3] = est[i]
                a = by_index.get(i)
                if a is not None:
                    Te[:3, :3] = Rotation.from_euler("z", a.ekf.yaw_world).as_matrix()
                tfs.append(("world", f"anchor_{i}_est", Te))
            a = by_index.get(i)
            seq = getattr(a, "sequencer", None)
            anchors.append({"id": i, "state": states[i], "target": getattr(a, "target_id", None),
                            "waypoint": None if seq is None else int(seq.index),
                            "n_waypoints": None if seq is None else int(seq.n_waypoints),
                            "camera_fixes": int(a.ekf.n_camera_accepted) if a is not None else 0,
                            "p_est": vec3(est[i]) if ok else None, "p_truth": vec3(truth[i]),
                            "error_m": float(np.linalg.norm(est[i] - truth[i])) if ok else None,
                            "paid_out_m": float(paid[i]), "tension_n": float(tension[i])})
        for tgt in self._targets_est():
            tfs.append(("world", f"target_{tgt['id']}", tgt["T_world_target"]))
        self.writer.frame_transforms("/tf", t, tfs)
        self.writer.write("/mission/state", "flyanchor.MissionState", t,
                          {"t_s": t, "phase": phase, "cubix_truth": vec3(T_cubix[:3, 3]), "anchors": anchors},
                          schema=MISSION_STATE_SCHEMA)

    def _targets_est(self) -> list[dict[str, Any]]:
        if self.runner is None:
            return []
        out = []
        for t in self.runner.targets.targets:
            out.append({"id": int(t.id), "label": t.label, "converged": bool(t.converged), "p_world": np.asarray(t.p_world, float).copy(),
                        "T_world_target": np.asarray(t.T_world_target, float).copy(),
                        "diameter_m": None if t.diameter_m is None else float(t.diameter_m)})
        return out

    def _write_scene(self, t: float) -> None:
        w, wr = self.world, self.writer
        n = self.trace.n_anchors
        lines = []
        for i in range(len(w.wires)):
            c = ANCHOR_COLORS[i % len(ANCHOR_COLORS)]
            lines.append({"type": 0, "pose": pose(), "thickness": 0.008, "scale_invariant": False,
                          "points": [vec3(p) for p in w.truth.wire_nodes(i)], "color": rgba(*c), "colors": [], "indices": []})
        wr.scene_update("/scene/wires", t, [entity(t, "wires", lines=lines)])
        # CubiX and the anchors: truth solid, estimate translucent.
        T_cubix = w.truth.T_world_cubix()
        half = np.asarray(w.model.geom_size[w.index.cubix_geom_id][:3], float)
        truth, est, states = self._anchor_rows()
        spheres, texts = [], []
        for i in range(n):
            c = ANCHOR_COLORS[i % len(ANCHOR_COLORS)]
            spheres.append({"pose": pose(p=truth[i]), "size": vec3([0.09] * 3), "color": rgba(*c, 1.0)})
            if np.all(np.isfinite(est[i])):
                spheres.append({"pose": pose(p=est[i]), "size": vec3([0.12] * 3), "color": rgba(*c, 0.35)})
            texts.append({"pose": pose(p=truth[i] + np.array([0.0, 0.0, 0.12])), "billboard": True, "font_size": 14.0,
                          "scale_invariant": True, "color": rgba(1, 1, 1), "text": f"anchor {i}: {states[i]}"})
        cube = {"pose": pose(T_cubix), "size": vec3(2 * half), "color": rgba(0.6, 0.6, 0.65, 0.8)}
        paths = []
        if self.runner is not None:
            for a in self.runner.anchors:
                if a.path_world is not None:
                    c = ANCHOR_COLORS[a.index % len(ANCHOR_COLORS)]
                    paths.append({"type": 0, "pose": pose(), "thickness": 0.004, "scale_invariant": False,
                                  "points": [vec3(p) for p in a.path_world], "color": rgba(*c, 0.6), "colors": [], "indices": []})
        wr.scene_update("/scene/anchors", t, [entity(t, "anchors", spheres=spheres, texts=texts, lines=paths),
                                              entity(t, "cubix", cubes=[cube])])
        # Targets: the true bars (grey cylinders) and the estimated frames (x red, y green = bar axis, z blue).
        cyl = []
        for g in self.trace.targets_truth:
            d = g["p1_world"] - g["p0_world"]
            L = float(np.linalg.norm(d))
            cyl.append({"pose": pose(p=0.5 * (g["p0_world"] + g["p1_world"]), R=_q_z_to(d)),
                        "size": vec3([2 * g["radius_m"], 2 * g["radius_m"], L]), "bottom_scale": 1.0, "top_scale": 1.0,
                        "color": rgba(0.5, 0.5, 0.5, 0.5 if g["is_target"] else 0.2)})
        arrows = []
        for tgt in self._targets_est():
            T = tgt["T_world_target"]
            for k, col in enumerate(((1, 0, 0), (0, 1, 0), (0, 0, 1))):
                # Foxglove arrows point along their +x: rotate +x onto the frame's axis k.
                R = Rotation.align_vectors([T[:3, k]], [[1.0, 0.0, 0.0]])[0].as_matrix()
                arrows.append({"pose": pose(p=T[:3, 3], R=R), "shaft_length": 0.15, "shaft_diameter": 0.01,
                               "head_length": 0.04, "head_diameter": 0.025, "color": rgba(*col, 1.0 if tgt["converged"] else 0.4)})
        wr.scene_update("/scene/targets", t, [entity(t, "targets_truth", cylinders=cyl), entity(t, "targets_est", arrows=arrows)])

    # -------------------------------------------------------------------------------- camera
    def on_frame(self, frame: Any) -> None:
        """A frame the stack just read: RGB, depth, calibration and cloud when the camera record is due."""
        t = float(frame.timestamp_s)
        if self.writer is None or not self._due(t, self._next_camera):
            return
        self._next_camera = t + 1.0 / self.config.camera_rate_hz
        c, wr = self.config, self.writer
        K = frame.intrinsics
        wr.frame_transforms("/tf", t, [("world", "camera", frame.T_world_camera)])
        wr.compressed_image("/camera/rgb", t, frame.rgb, "camera", quality=c.jpeg_quality)
        wr.camera_calibration("/camera/calibration", t, "camera", K.width, K.height, K.fx, K.fy, K.cx, K.cy)
        if c.record_depth:
            wr.depth_image("/camera/depth", t, frame.depth_m, "camera", stride=c.depth_stride)
        if c.record_cloud:
            from flyanchor.recognition.clustering import voxel_downsample

            pts = strided_depth_to_points(frame.depth_m, K, frame.T_world_camera, c.depth_stride, min_range_m=0.3, max_range_m=8.0)
            wr.point_cloud("/perception/cloud", t, voxel_downsample(pts, c.cloud_voxel_m) if len(pts) else pts, "world")
        self._pending = frame
        self.frames_recorded += 1

    def on_detections(self, rgb: NDArray[np.uint8], detections: list) -> None:
        """Boxes the detector returned for ``rgb``: annotations and the nearest cluster of each box, if that frame was recorded."""
        frame = self._pending
        if self.writer is None or frame is None or rgb is not frame.rgb:
            return
        self._pending = None
        t = float(frame.timestamp_s)
        self.writer.box_annotations("/camera/detections", t, [(tuple(d.box_xyxy), d.label, float(d.score)) for d in detections],
                                    LABEL_COLORS)
        pts_all, box_id = [], []
        if detections:
            from flyanchor.recognition.pipeline import target_shrink
            from flyanchor.recognition.segment import segment_boxes

            cfg = self.runner.stack.recognition if self.runner is not None else None
            if cfg is None:
                from flyanchor.recognition.pipeline import RecognitionConfig

                cfg = RecognitionConfig()
            shrinks = [cfg.anchor_shrink_ratio if d.label == "anchor" else target_shrink(d.box_xyxy, cfg) for d in detections]
            segs = segment_boxes(np.asarray(frame.depth_m), frame.intrinsics, [np.asarray(d.box_xyxy, float) for d in detections],
                                 np.asarray(frame.T_world_camera, float), shrink_ratios=shrinks, voxel_size_m=cfg.voxel_size_m,
                                 cluster_tolerance_m=cfg.cluster_tolerance_m, min_cluster_points=cfg.min_cluster_points,
                                 max_cluster_points=cfg.max_cluster_points, min_range_m=cfg.min_range_m,
                                 max_range_m=cfg.max_range_m, nearest_mode=cfg.nearest_mode)
            for k, s in enumerate(segs):
                p = s.points_world
                if len(p) > self.config.max_cluster_points:
                    p = p[np.linspace(0, len(p) - 1, self.config.max_cluster_points).astype(int)]
                pts_all.append(p)
                box_id.append(np.full(len(p), float(k)))
        pts = np.concatenate(pts_all) if pts_all else np.zeros((0, 3))
        ids = np.concatenate(box_id) if box_id else np.zeros(0)
        self.writer.point_cloud("/perception/clusters", t, pts, "world", extra={"box": ids})

    # -------------------------------------------------------------------------------- end
    def finish(self) -> MissionTrace:
        """Snapshot the final estimates and tying paths into the trace; write a last state sample."""
        t = float(self.world.t)
        phase = getattr(self.runner, "phase", "init")
        if not self.trace.t_s or self.trace.t_s[-1] < t:
            self._sample_state(t, phase)
        self.trace.targets_est = self._targets_est()
        if self.runner is not None:
            self.trace.tying_paths = {a.index: np.asarray(a.path_world, float).copy() for a in self.runner.anchors
                                      if a.path_world is not None}
        if self.writer is not None and not self.writer.closed:
            self._write_scene(t)
        return self.trace
