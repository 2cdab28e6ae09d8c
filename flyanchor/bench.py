"""``flyanchor bench``: speed figures written as JSON (never asserted in tests)."""

from __future__ import annotations

import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from flyanchor.anchor_control.ekf import AnchorEkf
from flyanchor.anchor_control.pid import AnchorPid
from flyanchor.config import StackConfig
from flyanchor.frames import make_transform
from flyanchor.planner.sequencer import WaypointSequencer
from flyanchor.planner.tying import plan_tying_path_world
from flyanchor.synthetic.pointmass_drone import PointMassDrone, PointMassDroneParams
from flyanchor.validate import check_int_at_least, check_positive


def control_tick_benchmark(n_ticks: int = 3000, seed: int = 0, config: StackConfig | None = None) -> dict[str, float]:
    """Time one anchor's control tick: EKF predict + update (camera and odometry), sequencer, PID.

    A point-mass drone flies a tying path in closed loop so the numbers come from realistic states;
    only the stack's calls are timed. Returns ``control_tick_ms_per_anchor`` (median) and its p90.
    """
    cfg = config or StackConfig()
    rng = np.random.default_rng(seed)
    T_world_init = make_transform(np.eye(3), [0.0, 0.5, 0.25])
    drone = PointMassDrone(p_world=np.array([0.0, 0.5, 0.27]), yaw_world=0.0, params=PointMassDroneParams(), rng=rng)
    ekf = AnchorEkf(T_world_init, cfg.anchor_ekf)
    pid = AnchorPid(cfg.pid)
    path = plan_tying_path_world(make_transform(np.eye(3), [1.5, 0.5, 1.2]), 0.04, cfg.planner)
    seq = WaypointSequencer(path, cfg.sequencer.reach_radius_m, cfg.sequencer.max_reach_speed_mps)
    dt = 1.0 / 30.0
    ekf.update(drone.p_world + rng.normal(0, 0.01, 3), drone.odometry())
    times = np.empty(n_ticks)
    for k in range(n_ticks):
        drone.step(dt)
        odom = drone.odometry()
        cam = drone.p_world + rng.normal(0.0, 0.01, 3)
        t0 = time.perf_counter()
        ekf.predict(dt)
        ekf.update(cam, odom)
        p_ref = seq.update(ekf.p_world, ekf.v_world)
        cmd = pid.step(ekf.p_world, ekf.v_world, p_ref, ekf.yaw_world, dt)
        times[k] = time.perf_counter() - t0
        drone.send_rc(*cmd.rc)
    ms = times * 1e3
    return {"control_tick_ms_per_anchor": float(np.median(ms)), "control_tick_ms_p90": float(np.percentile(ms, 90))}


#: Phases of :meth:`flyanchor.sim.world.SimWorld.step` reported by :func:`sim_benchmark`.
SIM_STEP_PHASES: tuple[str, ...] = ("drones", "coupling", "mujoco", "wires", "sensors")


def _timed_sim_run(world: Any, sim_s: float, detector: Any | None) -> dict[str, float]:
    """Step ``world`` for ``sim_s`` [s] of simulated time, taking every due D455 frame (and, with a
    ``detector``, running it on every frame's RGB image). Returns the wall time [s] of the whole run
    (``wall``), of each :data:`SIM_STEP_PHASES` phase, of rendering (``render``: ``camera_frame``)
    and of the detector (``detector``), and the number of frames (``frames``)."""
    timing: dict[str, float] = {}
    world.step_timing = timing
    render = det = 0.0
    frames = 0
    n = int(round(sim_s / world.dt))
    t0 = time.perf_counter()
    try:
        for _ in range(n):
            world.step()
            t1 = time.perf_counter()
            frame = world.camera_frame()
            t2 = time.perf_counter()
            render += t2 - t1
            if frame is not None:
                frames += 1
                if detector is not None:
                    detector.detect(frame.rgb)
                    det += time.perf_counter() - t2
        wall = time.perf_counter() - t0
    finally:
        world.step_timing = None
    out = {k: timing.get(k, 0.0) for k in SIM_STEP_PHASES}
    out.update(wall=wall, render=render, detector=det, frames=float(frames))
    return out


def sim_benchmark(scenario: str = "four_frames", seed: int = 0, sim_s: float = 3.0, detector: bool = True,
                  model_path: str | Path | None = None, render_frames: int = 20) -> dict[str, float]:
    """Simulator speed: four anchors flying on their wires, the D455 rendering at its configured rate.

    Two runs from the same start (drones just taken off, winches paying out), ``sim_s`` [s] each:

    * ``sim_real_time_factor``: simulated seconds per wall second of physics + Tello controllers +
      wires + winches + RGB-D rendering;
    * ``sim_real_time_factor_yolo`` (``detector``): the same with the shipped YOLO ONNX detector
      (``model_path``, default :func:`~flyanchor.detector.onnx_detector.default_model_path`) run on
      every rendered frame, as the mission does (pre- and post-processing included).

    Breakdown of the detector run, ``sim_ms_per_sim_s_<phase>``: wall milliseconds per simulated
    second spent in the Tello controllers (``drones``), the drone–wire force coupling (``coupling``),
    ``mj_step`` (``mujoco``), wires + winches (``wires``), the T265 model (``sensors``), rendering
    (``render``: ``SimWorld.camera_frame``), the detector (``detector``) and everything else
    (``rest``: loop overhead). ``sim_camera_rate_hz``: frames per simulated second;
    ``render_ms_median``: one 848×480 RGB-D frame (median of ``render_frames``, separate measurement);
    ``sim_detector_ms_per_frame``:
    the detector's mean wall time per frame in the loop.
    """
    from flyanchor.sim.camera import measure_render_ms
    from flyanchor.sim.world import SimWorld

    check_positive("sim_s", sim_s)
    check_int_at_least("render_frames", render_frames, 1)
    det = None
    if detector:
        from flyanchor.detector.onnx_detector import YoloOnnxDetector, default_model_path

        det = YoloOnnxDetector(Path(model_path) if model_path is not None else default_model_path())
    runs: dict[str, dict[str, float]] = {}
    for key, d in (("plain", None), ("yolo", det)):
        if key == "yolo" and d is None:
            continue
        world = SimWorld(scenario, seed)
        try:
            world.set_helipads(True)
            for i in range(len(world.drones)):
                world.winch_command(i, 3.0)
            world.advance(1.0)
            for i in range(len(world.drones)):
                world.takeoff(i)
            if d is not None:
                first = None
                while first is None:  # warm the detector up on this scene (session, thread pool)
                    world.step()
                    first = world.camera_frame()
                d.detect(first.rgb)
            runs[key] = _timed_sim_run(world, sim_s, d)
        finally:
            world.close()
    render = measure_render_ms(scenario=scenario, seed=seed, frames=render_frames)
    plain = runs["plain"]
    out: dict[str, float] = {"sim_real_time_factor": sim_s / plain["wall"], "sim_camera_rate_hz": plain["frames"] / sim_s,
                             "render_ms_median": float(render.get("rgbd_ms_median", render.get("rgbd_ms", float("nan"))))}
    if "yolo" in runs:
        r = runs["yolo"]
        out["sim_real_time_factor_yolo"] = sim_s / r["wall"]
        out["sim_detector_ms_per_frame"] = 1e3 * r["detector"] / max(r["frames"], 1.0)
    else:
        r = plain
    parts = (*SIM_STEP_PHASES, "render", "detector")
    for k in parts:
        out[f"sim_ms_per_sim_s_{k}"] = 1e3 * r[k] / sim_s
    out["sim_ms_per_sim_s_rest"] = 1e3 * (r["wall"] - sum(r[k] for k in parts)) / sim_s
    return out


def run_benchmarks(repeats: int = 30, seed: int = 0) -> dict[str, Any]:
    """All benchmark keys of the stack, plus the machine they were measured on."""
    from flyanchor.bench_perception import run_perception_benchmark

    out: dict[str, Any] = {"machine": platform.machine(), "python": platform.python_version(), "numpy": np.__version__}
    out.update(run_perception_benchmark(repeats=repeats, seed=seed))
    out.update(control_tick_benchmark(seed=seed))
    out.update(sim_benchmark(seed=seed))
    from flyanchor.detector.onnx_detector import detector_benchmark

    out.update(detector_benchmark())
    return out
