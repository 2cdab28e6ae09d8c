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
from flyanchor.sim.step_timing import STEP_TIMING_PARTS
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
SIM_STEP_PHASES: tuple[str, ...] = STEP_TIMING_PARTS

#: The loops :func:`sim_benchmark` times: the mission's pipelined loop (physics on a second thread) and
#: the same loop with everything on one thread, one part after another.
SIM_LOOPS: tuple[str, ...] = ("pipelined", "serial")


def _flying_world(scenario: str, seed: int, wire_threads: int | None = None) -> Any:
    """``scenario``'s world with every drone just taken off and every winch paying out to 3 m
    (``wire_threads``: :attr:`~flyanchor.sim.world.SimWorldConfig.wire_threads`, None = its default)."""
    from flyanchor.sim.world import SimWorld, SimWorldConfig

    world = SimWorld(scenario, seed, SimWorldConfig(wire_threads=wire_threads))
    world.set_helipads(True)
    for i in range(len(world.drones)):
        world.winch_command(i, 3.0)
    world.advance(1.0)
    for i in range(len(world.drones)):
        world.takeoff(i)
    return world


def _timed_loop(scenario: str, seed: int, sim_s: float, detector: Any | None, parallel: bool,
                period_s: float) -> dict[str, float]:
    """The mission's loop for ``sim_s`` [s]: every ``period_s`` [s] the rig waits (the physics), the due
    D455 frame is read (rendered) and, with a ``detector``, detected; every drone gets an rc. Returns the
    wall time [s] of the whole loop (``wall``), of each :data:`SIM_STEP_PHASES` phase (in the physics,
    wherever it ran), of the stack's waits for the physics (``wait``: the whole physics when serial),
    of the reads (``render``) and of the detector (``detector``), and the number of frames."""
    from flyanchor.mission.pipelined_rig import PipelinedSimRig

    world = _flying_world(scenario, seed, None if parallel else 1)  # serial: the wires on this thread too
    rig = PipelinedSimRig(world, period_s, parallel=parallel)
    try:
        first = None
        while first is None:  # warm up: the renderer, the detector's ONNX Runtime graph and thread pool
            rig.wait(period_s)
            first = rig.camera.read()
        if detector is not None:
            detector.detect(first.rgb)
        rig.sync()
        timing: dict[str, float] = {}
        world.step_timing = timing
        wait = render = det = 0.0
        frames = 0
        n = max(1, round(sim_s / period_s))
        t0 = time.perf_counter()
        for _ in range(n):
            t1 = time.perf_counter()
            rig.wait(period_s)
            t2 = time.perf_counter()
            frame = rig.camera.read()
            t3 = time.perf_counter()
            if frame is not None:
                frames += 1
                if detector is not None:
                    detector.detect(frame.rgb)
                    det += time.perf_counter() - t3
            for link in rig.drones:
                link.send_rc(0, 0, 0, 0)
            wait += t2 - t1
            render += t3 - t2
        rig.sync()
        wall = time.perf_counter() - t0
        world.step_timing = None
        sim = n * rig.lookahead_steps * world.dt
        ahead = float(rig.frames_rendered_ahead)
    finally:
        rig.close()
        world.close()
    out = {k: timing.get(k, 0.0) for k in SIM_STEP_PHASES}
    out.update(wall=wall, sim=sim, wait=wait, render=render, detector=det, frames=float(frames), ahead=ahead)
    return out


def sim_benchmark(scenario: str = "four_frames", seed: int = 0, sim_s: float = 3.0, detector: bool = True,
                  model_path: str | Path | None = None, render_frames: int = 20, repeats: int = 3,
                  period_s: float = 1.0 / 30.0) -> dict[str, float]:
    """Simulator speed: four anchors flying on their wires, the D455 rendering every frame at its rate.

    The loop is the mission's (:class:`~flyanchor.mission.pipelined_rig.PipelinedSimRig`, control
    period ``period_s`` [s]): each period the physics advances while the due frame is rendered and, with
    ``detector``, the shipped YOLO ONNX model (``model_path``, default
    :func:`~flyanchor.detector.onnx_detector.default_model_path`) runs on it, pre- and post-processing
    included. Each figure is the median over ``repeats`` runs of ``sim_s`` [s] each from the same start
    (drones just taken off, winches paying out):

    * ``sim_real_time_factor_yolo``: simulated seconds per wall second of that loop, the physics on a
      second thread (``pipelined``); ``sim_real_time_factor``: the same without the detector;
    * ``sim_real_time_factor_yolo_serial``: the same loop with everything on one thread, one part after
      another (the detector on one intra-op thread), and ``sim_speedup_vs_serial``, the ratio of the
      two from the same runs (the machine's own speed cancels out);
    * ``sim_ms_per_sim_s_<part>``: wall milliseconds per simulated second of the serial run spent in
      the Tello controllers (``drones``), the drone–wire force coupling (``coupling``), ``mj_step``
      (``mujoco``), wires + winches (``wires``), the T265 model (``sensors``), rendering (``render``),
      the detector (``detector``) and the rest (``rest``: snapshots, loop); ``sim_pipelined_ms_per_sim_s_<part>``:
      the pipelined run's stack thread: waiting for the physics (``wait``), reading the frame
      (``render``: waiting for the image rendered ahead on the render thread, the D455 noise; the
      whole render for a frame not rendered ahead), the detector; ``sim_pipelined_frames_rendered_ahead``:
      the fraction of its frames whose image had been rendered ahead;
    * ``sim_camera_rate_hz``: frames per simulated second; ``render_ms_median``: one 848×480 RGB-D
      frame (median of ``render_frames``, separate measurement); ``sim_detector_ms_per_frame``: the
      detector's mean wall time per frame in the pipelined loop.
    """
    from flyanchor.sim.camera import measure_render_ms

    check_positive("sim_s", sim_s)
    check_int_at_least("render_frames", render_frames, 1)
    check_int_at_least("repeats", repeats, 1)
    dets: dict[str, Any] = {"pipelined": None, "serial": None}
    if detector:
        from flyanchor.detector.onnx_detector import YoloOnnxConfig, YoloOnnxDetector, default_model_path

        path = Path(model_path) if model_path is not None else default_model_path()
        dets = {"pipelined": YoloOnnxDetector(path, config=YoloOnnxConfig(spin_wait=False)),  # as run_simulated_mission
                "serial": YoloOnnxDetector(path, config=YoloOnnxConfig(num_threads=1))}
    runs: dict[str, list[dict[str, float]]] = {"plain": [], "pipelined": [], "serial": []}
    for _ in range(repeats):
        runs["plain"].append(_timed_loop(scenario, seed, sim_s, None, True, period_s))
        if detector:
            for loop in SIM_LOOPS:
                runs[loop].append(_timed_loop(scenario, seed, sim_s, dets[loop], loop == "pipelined", period_s))
    render = measure_render_ms(scenario=scenario, seed=seed, frames=render_frames)

    def rtf(r: dict[str, float]) -> float:
        return r["sim"] / r["wall"]

    plain = runs["plain"]
    out: dict[str, float] = {"sim_real_time_factor": float(np.median([rtf(r) for r in plain])),
                             "sim_camera_rate_hz": plain[0]["frames"] / plain[0]["sim"],
                             "render_ms_median": float(render.get("rgbd_ms_median", render.get("rgbd_ms", float("nan"))))}
    if detector:
        pipe, ser = runs["pipelined"], runs["serial"]
        out["sim_real_time_factor_yolo"] = float(np.median([rtf(r) for r in pipe]))
        out["sim_real_time_factor_yolo_serial"] = float(np.median([rtf(r) for r in ser]))
        out["sim_speedup_vs_serial"] = float(np.median([rtf(a) / rtf(b) for a, b in zip(pipe, ser)]))
        out["sim_detector_ms_per_frame"] = float(np.median([1e3 * r["detector"] / max(r["frames"], 1.0) for r in pipe]))
        for k in ("wait", "render", "detector"):
            out[f"sim_pipelined_ms_per_sim_s_{k}"] = float(np.median([1e3 * r[k] / r["sim"] for r in pipe]))
        out["sim_pipelined_frames_rendered_ahead"] = float(np.median([r["ahead"] / max(r["frames"], 1.0) for r in pipe]))
        ref = ser
    else:
        ref = plain
    r = sorted(ref, key=lambda x: x["wall"] / x["sim"])[len(ref) // 2]  # the median run
    parts = (*SIM_STEP_PHASES, "render", "detector")
    for k in parts:
        out[f"sim_ms_per_sim_s_{k}"] = 1e3 * r[k] / r["sim"]
    out["sim_ms_per_sim_s_rest"] = 1e3 * (r["wall"] - sum(r[k] for k in parts)) / r["sim"]
    return out


def stack_frame_benchmark(scenario: str = "four_frames", seed: int = 0, repeats: int = 30,
                          model_path: str | Path | None = None) -> dict[str, float]:
    """The stack's work on one D455 frame of ``scenario`` with its front drones hovering in view (the
    mission's tying view): the shipped YOLO (``model_path``), recognition of every bar / branch box, the
    anchor boxes with the recognised bars masked out (every box's nearest clusters), then every anchor's
    control tick (EKF predict + update with its nearest candidate and its odometry, waypoint sequencer,
    PID), as :meth:`flyanchor.mission.runner.MissionRunner._tick` does.

    Returns ``stack_ms_per_frame_median`` / ``_p90`` [ms] over ``repeats`` runs on the same frame, the
    medians of its parts (``stack_detector_ms``, ``stack_targets_ms``, ``stack_anchors_ms``,
    ``stack_control_ms``) and what the frame held (``stack_bar_boxes``, ``stack_anchor_boxes``,
    ``stack_anchor_candidates``).
    """
    from flyanchor.anchor_control.ekf import AnchorEkf, assign_observations
    from flyanchor.anchor_control.pid import AnchorPid
    from flyanchor.detector.onnx_detector import YoloOnnxDetector, default_model_path
    from flyanchor.mission.rig import head_angles_to
    from flyanchor.mission.sim_rig import robot_geometry
    from flyanchor.planner.sequencer import WaypointSequencer
    from flyanchor.planner.tying import plan_tying_path_world
    from flyanchor.recognition.known_targets import KnownCapsule, mask_known_targets
    from flyanchor.recognition.pipeline import recognise_anchor_candidates, recognise_targets
    from flyanchor.recognition.target_frame import TargetObservation

    check_int_at_least("repeats", repeats, 1)
    cfg = StackConfig()
    det = YoloOnnxDetector(Path(model_path) if model_path is not None else default_model_path())
    world = _flying_world(scenario, seed)
    try:
        world.advance(3.0)  # the drones climb to their hover height
        T_cubix_init, _, p_cubix_head = robot_geometry(world)
        T_wc = world.truth.T_world_cubix()
        front = [i for i in range(len(world.drones)) if (T_wc @ T_cubix_init[i])[0, 3] >= T_wc[0, 3]] or [0]
        p_aim = np.mean([world.truth.p_world_drone(i) for i in front], axis=0)  # set-up only: where the head looks
        world.set_pan_tilt(*head_angles_to(T_wc, p_cubix_head, p_aim))
        world.advance(1.0)
        frame = None
        while frame is None:
            world.step()
            frame = world.camera_frame()
        odoms = [world.drone_odometry(i) for i in range(len(world.drones))]
        ekfs = [AnchorEkf(T_wc @ T_cubix_init[i], cfg.anchor_ekf) for i in range(len(world.drones))]
        pids = [AnchorPid(cfg.pid) for _ in ekfs]
        path = plan_tying_path_world(make_transform(np.eye(3), p_aim + np.array([0.5, 0.0, 0.5])), 0.04, cfg.planner)
        seqs = [WaypointSequencer(path, cfg.sequencer.reach_radius_m, cfg.sequencer.max_reach_speed_mps) for _ in ekfs]
    finally:
        world.close()
    rc = cfg.recognition
    dt = 1.0 / 30.0
    det.detect(frame.rgb)  # warm up
    parts: dict[str, list[float]] = {"detector": [], "targets": [], "anchors": [], "control": [], "total": []}
    counts = (0, 0, 0)
    for _ in range(repeats):
        t0 = time.perf_counter()
        dets = det.detect(frame.rgb)
        t1 = time.perf_counter()
        bars = [d for d in dets if d.label in ("bar", "branch")]
        obs = recognise_targets(frame.depth_m, bars, frame.intrinsics, frame.T_world_camera, rc) if bars else []
        known = [KnownCapsule.from_frame(o.T_world_target, o.diameter_m, o.visible_length_m) for o in obs
                 if isinstance(o, TargetObservation) and o.diameter_m and o.visible_length_m]
        t2 = time.perf_counter()
        anchors = [d for d in dets if d.label == "anchor"]
        cands = np.zeros((0, 3))
        if anchors:
            depth = frame.depth_m
            if known:
                depth = mask_known_targets(depth, frame.intrinsics, frame.T_world_camera, [d.box_xyxy for d in anchors], known,
                                           0.05)
            per_box = recognise_anchor_candidates(depth, anchors, frame.intrinsics, frame.T_world_camera, rc)
            cands = np.array([o.p_world for ob in per_box for o in ob]).reshape(-1, 3)
        t3 = time.perf_counter()
        assigned = assign_observations(ekfs, cands) if len(cands) else [None] * len(ekfs)
        for ekf, pid, seq, odom, j in zip(ekfs, pids, seqs, odoms, assigned):
            if ekf.initialized:
                ekf.predict(dt)
            ekf.update(None if j is None else cands[j], odom)
            p_ref = seq.update(ekf.p_world, ekf.v_world) if ekf.initialized else ekf.p_world
            pid.step(ekf.p_world, ekf.v_world, p_ref, ekf.yaw_world, dt)
        t4 = time.perf_counter()
        for k, v in zip(("detector", "targets", "anchors", "control", "total"), (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t4 - t0)):
            parts[k].append(1e3 * v)
        counts = (len(bars), len(anchors), len(cands))
    out = {"stack_ms_per_frame_median": float(np.median(parts["total"])),
           "stack_ms_per_frame_p90": float(np.percentile(parts["total"], 90))}
    for k in ("detector", "targets", "anchors", "control"):
        out[f"stack_{k}_ms"] = float(np.median(parts[k]))
    out.update(stack_bar_boxes=float(counts[0]), stack_anchor_boxes=float(counts[1]), stack_anchor_candidates=float(counts[2]))
    return out


def mission_benchmark(scenario: str = "cliff", seed: int = 0, sim_loop: str | None = None) -> dict[str, float | str]:
    """A whole simulated mission with its defaults (the shipped YOLO, no outputs) in ``sim_loop``
    (:data:`flyanchor.mission.simrun.SIM_LOOP_CHOICES`; None: the default loop): ``mission_wall_per_sim_s``
    wall seconds per simulated second, ``mission_sim_time_s`` [s], ``mission_success`` (1 or 0) and
    ``mission_sim_loop``; in the lock-step loop also ``mission_ms_per_sim_s_<part>``, the whole mission's
    wall milliseconds per simulated second in each part of :data:`flyanchor.mission.profiling.PROFILE_PARTS`
    and ``stack`` (the rest: the detector, recognition, control, the loop; ``flyanchor run --profile``)."""
    from flyanchor.mission.simrun import resolve_sim_loop, run_simulated_mission

    sim_loop = resolve_sim_loop(sim_loop)
    profile = sim_loop == "lockstep"
    report = run_simulated_mission(scenario, seed, figures=False, sim_loop=sim_loop, profile=profile)
    out = {"mission_wall_per_sim_s": report["wall_time_s"] / report["sim_time_s"],
           "mission_sim_time_s": float(report["sim_time_s"]), "mission_success": float(bool(report["success"])),
           "mission_sim_loop": sim_loop}
    if profile:
        total = report["profile"]["total"]
        out.update({f"mission_{k}": float(v) for k, v in total.items() if k.startswith("ms_per_sim_s_")})
    return out


def run_benchmarks(repeats: int = 30, seed: int = 0, mission: bool = True) -> dict[str, Any]:
    """All benchmark keys of the stack, plus the machine they were measured on (``mission``: also
    :func:`mission_benchmark`, a whole cliff mission)."""
    from flyanchor.bench_perception import run_perception_benchmark

    out: dict[str, Any] = {"machine": platform.machine(), "python": platform.python_version(), "numpy": np.__version__}
    out.update(run_perception_benchmark(repeats=repeats, seed=seed))
    out.update(control_tick_benchmark(seed=seed))
    out.update(sim_benchmark(seed=seed))
    out.update(stack_frame_benchmark(seed=seed, repeats=repeats))
    from flyanchor.detector.onnx_detector import detector_benchmark

    out.update(detector_benchmark())
    from flyanchor.detector.onnx_detector import square_model_path

    square = detector_benchmark(square_model_path(), repeats=repeats)
    out["detector_square_ms_median"] = square["detector_ms_median"]  # the same network with the 320 × 320 letterbox
    if mission:
        out.update(mission_benchmark())
    return out
