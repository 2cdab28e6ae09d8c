"""``flyanchor bench``: speed figures written as JSON (never asserted in tests)."""

from __future__ import annotations

import platform
import time
from typing import Any

import numpy as np

from flyanchor.anchor_control.ekf import AnchorEkf
from flyanchor.anchor_control.pid import AnchorPid
from flyanchor.config import StackConfig
from flyanchor.frames import make_transform
from flyanchor.planner.sequencer import WaypointSequencer
from flyanchor.planner.tying import plan_tying_path_world
from flyanchor.synthetic.pointmass_drone import PointMassDrone, PointMassDroneParams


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


def sim_benchmark(scenario: str = "four_frames", seed: int = 0, sim_s: float = 3.0) -> dict[str, float]:
    """Simulator speed: four anchors flying on their wires, the D455 rendering at its configured rate.

    ``sim_real_time_factor`` = simulated seconds per wall second (physics + Tello controllers + wires +
    winches + RGB-D rendering; no detector yet). ``render_ms_median``: one 848×480 RGB-D frame.
    """
    from flyanchor.sim.camera import measure_render_ms
    from flyanchor.sim.world import SimWorld

    world = SimWorld(scenario, seed)
    try:
        world.set_helipads(True)
        for i in range(len(world.drones)):
            world.winch_command(i, 3.0)
        world.advance(1.0)
        for i in range(len(world.drones)):
            world.takeoff(i)
        frames = 0
        t0 = time.perf_counter()
        n = int(round(sim_s / world.dt))
        for _ in range(n):
            world.step()
            if world.camera_frame() is not None:
                frames += 1
        wall = time.perf_counter() - t0
    finally:
        world.close()
    render = measure_render_ms(scenario=scenario, seed=seed, frames=20)
    return {"sim_real_time_factor": sim_s / wall, "sim_camera_rate_hz": frames / sim_s,
            "render_ms_median": float(render.get("rgbd_ms_median", render.get("rgbd_ms", float("nan"))))}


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
