"""Closed-loop demonstration of the core library in the analytic world.

Sequence (after the paper's multiple-wire experiment): scan front and back with the pan-tilt camera
until the targets manager converges → assign one drone to each target (nearest, no crossing) → for
each side, launch the drones one by one, recognise each right after take-off (init-frame gating) and
re-observe it while it hovers at rest → fly the tying waypoints with both drones of the side in
parallel (EKF + sequencer + PID, rc commands) → tension statics for lifting CubiX and for commanded
moves with the four wires → land.

The stack sees only: ray-cast depth, oracle boxes, drone odometry, the camera pose. Truth (bars,
drone states) is read only to score the run afterwards. This is a kinematic point-mass world, not
the MuJoCo simulator: wires are not simulated, so "wrap" is scored from the drone's true flown path.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field
from scipy.optimize import linear_sum_assignment

from flyanchor.anchor_control.ekf import AnchorEkf, assign_observations
from flyanchor.anchor_control.pid import AnchorPid
from flyanchor.config import StackConfig
from flyanchor.demo.oracle import oracle_detections
from flyanchor.demo.world import DemoWorld, DemoWorldConfig
from flyanchor.frames import distance_to_line, look_at_camera, make_transform
from flyanchor.planner.sequencer import WaypointSequencer
from flyanchor.planner.tying import (
    check_wire_budget,
    choose_mirror,
    path_world_to_target,
    plan_tying_path_world,
    winding_number_world,
)
from flyanchor.recognition.anchor_observation import AnchorObservation
from flyanchor.recognition.pipeline import recognise_anchors, recognise_targets
from flyanchor.recognition.target_frame import TargetObservation
from flyanchor.synthetic.pointmass_drone import PointMassDroneParams
from flyanchor.synthetic.raycast import render_depth
from flyanchor.targets.manager import TargetsManager
from flyanchor.wire_drive.statics import tension_distribution, wire_lengths_for_pose


class DemoConfig(BaseModel):
    """Timing and world of the demonstration."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    world: DemoWorldConfig = Field(default_factory=DemoWorldConfig, description="analytic world ranges")
    control_rate_hz: float = Field(30.0, gt=0.0, description="EKF / PID / odometry rate [Hz]")
    scan_frames_per_view: int = Field(8, ge=1, description="camera frames per scan direction")
    hover_height_m: float = Field(0.8, gt=0.0, description="take-off climb above the helipad [m]")
    reobserve_frames: int = Field(8, ge=1, description="accepted camera fixes required while hovering at rest")
    phase_timeout_s: float = Field(60.0, gt=0.0, description="timeout of each phase [s]")
    box_jitter_px: float = Field(2.0, ge=0.0, description="oracle box corner noise [px]")
    min_box_px: int = Field(4, ge=1, description="oracle boxes thinner than this are dropped [px]")
    lift_height_m: float = Field(0.3, ge=0.0, description="CubiX lift used for the tension statics [m]")
    drive_force_n: float = Field(15.0, ge=0.0, description="commanded force of each drive move [N]")
    drone_collision_radius_m: float = Field(0.09, gt=0.0, description="truth: Tello half-size with guards [m]")


class PhaseFailure(RuntimeError):
    """A phase ran out of time or hit a refusal; ``phase``/``anchor`` say where."""

    def __init__(self, phase: str, anchor: int | None, reason: str) -> None:
        super().__init__(f"{phase} (anchor {anchor}): {reason}")
        self.phase, self.anchor, self.reason = phase, anchor, reason


@dataclass
class AnchorSlot:
    """The stack's per-drone state: one EKF, one sequencer, one PID; no shared state."""

    index: int
    ekf: AnchorEkf
    pid: AnchorPid
    exit_name: str
    p_world_exit: NDArray[np.float64]
    target_id: int | None = None
    sequencer: WaypointSequencer | None = None
    state: str = "parked"
    t_tying_start: float | None = None
    t_tying_done: float | None = None
    errors_tying: list[float] = field(default_factory=list)
    truth_path: list[NDArray[np.float64]] = field(default_factory=list)
    planned_path_world: NDArray[np.float64] | None = None


def _segment_distance(p: NDArray[np.float64], a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
    d = b - a
    t = float(np.clip((p - a) @ d / (d @ d), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * d)))


class DemoMission:
    """Runs one seeded demonstration; :meth:`run` returns the report dict."""

    def __init__(self, stack: StackConfig, demo: DemoConfig, seed: int,
                 progress: Callable[[str], None] | None = None) -> None:
        self.stack, self.demo, self.seed = stack, demo, seed
        self.progress = progress or (lambda _msg: None)
        pid_cfg = stack.pid
        self.world = DemoWorld(demo.world, seed, PointMassDroneParams(v_at_rc100_mps=pid_cfg.v_at_rc100_mps,
                                                                          yaw_rate_at_rc100_rps=pid_cfg.yaw_rate_at_rc100_rad_s))
        self.rng = np.random.default_rng(seed + 1_000_003)
        self.K = stack.camera.intrinsics()
        self.dt = 1.0 / demo.control_rate_hz
        self.camera_every = max(1, int(round(demo.control_rate_hz / stack.camera.rate_hz)))
        self.t = 0.0
        self.tick_count = 0
        self.frames_rendered = 0
        #: what stopped :meth:`run` early (Ctrl-C or SIGTERM), re-raised by the caller after the report is written
        self.interrupted: KeyboardInterrupt | None = None
        self.targets = TargetsManager(stack.targets)
        self.T_world_body = make_transform(np.eye(3), [0.0, 0.0, demo.world.robot_size_m / 2])
        exits_body = stack.wire_drive.exits_body
        names = {"pad_front_left": "top_front_left", "pad_front_right": "top_front_right",
                 "pad_back_left": "top_back_left", "pad_back_right": "top_back_right"}
        self.slots: list[AnchorSlot] = []
        for i, pad in enumerate(self.world.helipads):
            exit_name = names[pad.name]
            p_exit = self.T_world_body[:3, :3] @ np.asarray(exits_body[exit_name]) + self.T_world_body[:3, 3]
            self.slots.append(AnchorSlot(i, AnchorEkf(pad.T_world_init, stack.anchor_ekf), AnchorPid(pid_cfg), exit_name, p_exit))
        self.aim_world = np.array([2.0, 0.0, 1.5])

    # --- the world's clock -------------------------------------------------------------------
    def _camera_pose(self) -> NDArray[np.float64]:
        return look_at_camera(self.world.p_world_camera, self.aim_world)

    def _render(self):
        prims, labels = self.world.primitives()
        T = self._camera_pose()
        frame = render_depth(self.K, T, prims, rng=self.rng)
        self.frames_rendered += 1
        return frame, labels, T

    def _step(self, active: list[AnchorSlot]) -> None:
        """One control tick: drones move, odometry + (every n-th tick) camera → EKFs → PIDs → rc."""
        for d in self.world.drones:
            d.step(self.dt)
        self.t += self.dt
        self.tick_count += 1
        flying = [s for s in self.slots if s.state not in ("parked", "landed")]
        candidates = np.zeros((0, 3))
        if flying and self.tick_count % self.camera_every == 0:
            frame, labels, T = self._render()
            dets = [d for d, _ in oracle_detections(frame.instance_id, labels, self.rng, jitter_px=self.demo.box_jitter_px,
                                                min_size_px=self.demo.min_box_px)
                    if d.label == "anchor"]
            if dets:
                obs = recognise_anchors(frame.depth_m, dets, self.K, T, self.stack.recognition)
                candidates = np.array([o.p_world for o in obs if isinstance(o, AnchorObservation)]).reshape(-1, 3)
        assigned = assign_observations([s.ekf for s in flying], candidates) if len(candidates) else [None] * len(flying)
        for slot, j in zip(flying, assigned):
            drone = self.world.drones[slot.index]
            slot.ekf.predict(self.dt) if slot.ekf.initialized else None
            slot.ekf.update(None if j is None else candidates[j], drone.odometry())
        for slot in flying:
            self._control(slot, slot in active)

    def _control(self, slot: AnchorSlot, active: bool) -> None:
        drone = self.world.drones[slot.index]
        if slot.state == "takeoff":
            odom = drone.odometry()
            drone.send_rc(0, 0, 60 if odom.p_odom[2] < self.demo.hover_height_m else 0, 0)
            if odom.p_odom[2] >= self.demo.hover_height_m:
                slot.state = "acquire"
            return
        if slot.state == "tying" and active and slot.sequencer is not None and slot.ekf.initialized:
            p_ref = slot.sequencer.update(slot.ekf.p_world, slot.ekf.v_world)
            cmd = slot.pid.step(slot.ekf.p_world, slot.ekf.v_world, p_ref, slot.ekf.yaw_world, self.dt)
            drone.send_rc(*cmd.rc)
            slot.errors_tying.append(float(np.linalg.norm(slot.ekf.p_world - drone.p_world)))
            slot.truth_path.append(drone.p_world.copy())
            if slot.sequencer.done and slot.t_tying_done is None:
                slot.t_tying_done = self.t
            return
        if slot.ekf.initialized and slot.state in ("acquire", "hold", "tying"):
            # Hover: velocity-only hold, so an unconverged estimate never drags the drone around.
            cmd = slot.pid.step(slot.ekf.p_world, slot.ekf.v_world, slot.ekf.p_world, slot.ekf.yaw_world, self.dt)
            drone.send_rc(*cmd.rc)
        else:
            drone.send_rc(0, 0, 0, 0)

    def _run_until(self, phase: str, cond: Callable[[], bool], active: list[AnchorSlot], anchor: int | None = None) -> float:
        t0 = self.t
        while not cond():
            if self.t - t0 > self.demo.phase_timeout_s:
                raise PhaseFailure(phase, anchor, f"timeout after {self.demo.phase_timeout_s:.0f} s")
            self._step(active)
        return self.t - t0

    # --- phases -------------------------------------------------------------------------------
    def _observe_targets(self) -> None:
        frame, labels, T = self._render()
        dets = [d for d, _ in oracle_detections(frame.instance_id, labels, self.rng, jitter_px=self.demo.box_jitter_px,
                                                min_size_px=self.demo.min_box_px)
                if d.label in ("bar", "branch")]
        for ob in recognise_targets(frame.depth_m, dets, self.K, T, self.stack.recognition):
            if isinstance(ob, TargetObservation):
                self.targets.observe(ob)
        dt_frame = 1.0 / self.stack.camera.rate_hz
        self.targets.predict(dt_frame)
        self.t += dt_frame

    def scan(self) -> None:
        """Look at both sides, then at each unconverged target, until every target has converged."""
        for aim in (np.array([2.0, 0.0, 1.5]), np.array([-2.0, 0.0, 1.5])):
            self.aim_world = aim
            for _ in range(self.demo.scan_frames_per_view):
                self._observe_targets()
        for _ in range(3):
            pending = [t for t in self.targets.targets if not t.converged]
            for t in pending:
                self.aim_world = t.p_world.copy()
                for _ in range(self.demo.scan_frames_per_view):
                    self._observe_targets()
                    if all(e.converged for e in self.targets.targets if e.id == t.id):
                        break
        unconverged = [t.id for t in self.targets.targets if not t.converged]
        if len(self.targets.targets) < len(self.slots):
            raise PhaseFailure("scan", None, f"found {len(self.targets.targets)} targets, need {len(self.slots)}")
        if unconverged:
            raise PhaseFailure("scan", None, f"targets {unconverged} did not converge")

    def assign(self) -> None:
        """One drone per target: minimum summed helipad→target distance (no crossing for this layout)."""
        est = self.targets.targets
        pads = np.array([p.T_world_init[:3, 3] for p in self.world.helipads])
        cost = np.array([[np.linalg.norm(pads[i, :2] - t.p_world[:2]) for t in est] for i in range(len(pads))])
        rows, cols = linear_sum_assignment(cost)
        for i, j in zip(rows, cols):
            slot = self.slots[int(i)]
            target = est[int(j)]
            slot.target_id = target.id
            T_wt = target.T_world_target
            p_exit_target = path_world_to_target(T_wt, slot.p_world_exit[None, :])[0]
            cfg = self.stack.planner.model_copy(update={"mirror": choose_mirror(p_exit_target)})
            path = plan_tying_path_world(T_wt, target.diameter_m, cfg)
            budget = check_wire_budget(path, slot.p_world_exit, self.stack.wire_drive.max_length_m,
                                       max_wire_m=self.stack.wire_drive.max_length_m,
                                       p_world_bar=target.p_world, bar_diameter_m=target.diameter_m)
            if not budget.ok:
                raise PhaseFailure("plan", slot.index, f"target {target.id} out of wire reach: {budget.message}")
            slot.planned_path_world = path
            slot.sequencer = WaypointSequencer(path, self.stack.sequencer.reach_radius_m, self.stack.sequencer.max_reach_speed_mps)

    def launch_and_tie(self, side: list[AnchorSlot]) -> None:
        """Launch ``side``'s drones one by one, re-observe each at rest, then tie them in parallel."""
        for slot in side:
            pad = self.world.helipads[slot.index]
            self.aim_world = pad.T_world_init[:3, 3] + np.array([0.0, 0.0, self.demo.hover_height_m])
            slot.state = "takeoff"
            self.progress(f"anchor {slot.index}: take-off from {pad.name}")
            self._run_until("takeoff", lambda s=slot: s.state == "acquire", [], slot.index)
            self._run_until("recognise", lambda s=slot: s.ekf.initialized, [], slot.index)
            n0 = slot.ekf.n_camera_accepted
            # Re-observe at rest (the paper's remedy): several accepted fixes while hovering slowly.
            self._run_until("reobserve", lambda s=slot, n0=n0: s.ekf.n_camera_accepted - n0 >= self.demo.reobserve_frames
                            and float(np.linalg.norm(s.ekf.v_world)) < 0.05, [], slot.index)
            slot.state = "hold"
        targets = {t.id: t for t in self.targets.targets}
        self.aim_world = np.mean([targets[s.target_id].p_world for s in side], axis=0)
        for slot in side:
            slot.state = "tying"
            slot.t_tying_start = self.t
            self.progress(f"anchor {slot.index}: tying target {slot.target_id}")
        self._run_until("tying", lambda: all(s.sequencer is not None and s.sequencer.done for s in side), side)
        for slot in side:
            slot.state = "hold"

    def land(self) -> None:
        for slot in self.slots:
            slot.state = "landed"
            self.world.drones[slot.index].send_rc(0, 0, 0, 0)

    # --- scoring ------------------------------------------------------------------------------
    def _target_report(self) -> list[dict[str, Any]]:
        out = []
        for t in self.targets.targets:
            d = [np.linalg.norm(b.center_world - t.p_world) for b in self.world.bars]
            bar = self.world.bars[int(np.argmin(d))]
            y_est = t.T_world_target[:3, 1]
            cosang = abs(float(y_est @ bar.axis_world))
            out.append({
                "id": t.id, "label": t.label, "truth": bar.name,
                "position_error_m": distance_to_line(t.p_world, bar.p0_world, bar.p1_world),
                "axis_error_deg": math.degrees(math.acos(min(1.0, cosang))),
                "radius_error_m": abs(t.diameter_m / 2 - bar.radius_m),
                "n_obs": t.n_obs, "converged": t.converged,
            })
        return out

    def _wire_report(self) -> list[dict[str, Any]]:
        out = []
        targets = {t.id: t for t in self.targets.targets}
        for s in self.slots:
            if s.target_id is None:
                continue
            t = targets[s.target_id]
            d = [np.linalg.norm(b.center_world - t.p_world) for b in self.world.bars]
            bar = self.world.bars[int(np.argmin(d))]
            path = np.array(s.truth_path) if s.truth_path else np.zeros((0, 3))
            # Truth target frame: true axis, z up in the vertical plane, x toward the robot.
            y = bar.axis_world
            z = np.array([0.0, 0.0, 1.0]) - y[2] * y
            z /= np.linalg.norm(z)
            x = np.cross(y, z)
            if x @ (self.world.p_world_camera - bar.center_world) < 0:
                y, x = -y, -x
            T_true = make_transform(np.column_stack([x, y, z]), bar.center_world)
            turns = float(winding_number_world(T_true, path[::3], s.p_world_exit)) if len(path) > 2 else 0.0
            clearance = min((_segment_distance(p, bar.p0_world, bar.p1_world) - bar.radius_m for p in path), default=float("nan"))
            others = [b for b in self.world.bars if b is not bar]
            obstacles = min((_segment_distance(p, b.p0_world, b.p1_world) - b.radius_m for p in path for b in others), default=float("inf"))
            collided = clearance < self.demo.drone_collision_radius_m or obstacles < self.demo.drone_collision_radius_m
            done = s.sequencer is not None and s.sequencer.done
            out.append({
                "anchor": s.index, "target": s.target_id, "truth": bar.name,
                "tied": bool(done and abs(turns) >= 1.0 - 1e-6 and not collided),
                "wrap_turns": turns, "min_clearance_to_bar_m": clearance, "collided": bool(collided),
                "time_to_tie_s": (s.t_tying_done - s.t_tying_start) if (s.t_tying_done and s.t_tying_start) else None,
            })
        return out

    def _anchor_report(self) -> list[dict[str, Any]]:
        out = []
        for s in self.slots:
            e = np.array(s.errors_tying) if s.errors_tying else np.array([np.nan])
            out.append({"id": s.index, "position_rmse_m": float(np.sqrt(np.mean(e**2))), "max_error_m": float(np.max(e)),
                        "camera_fixes_accepted": s.ekf.n_camera_accepted, "camera_fixes_rejected": s.ekf.n_camera_rejected})
        return out

    def _drive_report(self) -> dict[str, Any]:
        """Tension statics with the four estimated tie points (top of each bar)."""
        cfg = self.stack.wire_drive
        targets = {t.id: t for t in self.targets.targets}
        ties = {}
        for s in self.slots:
            t = targets[s.target_id]
            ties[s.exit_name] = t.p_world + t.T_world_target[:3, 2] * t.diameter_m / 2
        T_lift = self.T_world_body.copy()
        T_lift[2, 3] += self.demo.lift_height_m
        lengths = wire_lengths_for_pose(cfg, T_lift, ties)
        f = self.demo.drive_force_n
        moves = {"hold": (0, 0, 0), "up": (0, 0, f), "down": (0, 0, -f), "forward": (f, 0, 0), "back": (-f, 0, 0),
                 "left": (0, f, 0), "right": (0, -f, 0)}
        results = {}
        max_t = 0.0
        for name, force in moves.items():
            r = tension_distribution(cfg, T_lift, ties, f_world_cmd=np.array(force, float), mode="force_only")
            results[name] = {"feasible": bool(r.feasible), "tensions_n": [float(v) for v in r.tensions_n],
                             "reason": r.reason}
            if r.feasible:
                max_t = max(max_t, float(np.max(r.tensions_n)))
        return {"completed": all(v["feasible"] for v in results.values()), "mode": "statics (force balance)",
                "wire_lengths_m": lengths.as_dict(), "lengths_ok": bool(lengths.ok), "moves": results, "max_tension_n": max_t}

    def run(self) -> dict[str, Any]:
        wall0 = time.perf_counter()
        failure = None
        drive: dict[str, Any] = {"completed": False}
        try:
            self.progress("scan: front and back")
            self.scan()
            self.progress(f"scan: {len(self.targets.targets)} targets converged")
            self.assign()
            front = [s for s in self.slots if self.world.helipads[s.index].T_world_init[0, 3] > 0]
            back = [s for s in self.slots if s not in front]
            for side in (front, back):
                self.launch_and_tie(side)
            drive = self._drive_report()
        except PhaseFailure as exc:
            failure = {"phase": exc.phase, "anchor": exc.anchor, "reason": exc.reason}
            self.progress(f"FAILED: {exc}")
        except KeyboardInterrupt as exc:  # Ctrl-C / SIGTERM: the report is written, then the caller re-raises
            self.interrupted = exc
            failure = {"phase": "interrupted", "anchor": None, "reason": str(exc) or "interrupted (Ctrl-C)"}
        finally:
            self.land()
        wires = self._wire_report()
        report = {
            "kind": "core-library demonstration (analytic ray-cast world, point-mass drones, oracle boxes; no wire physics)",
            "seed": self.seed,
            "success": failure is None and len(wires) == len(self.slots) and all(w["tied"] for w in wires) and drive.get("completed", False),
            "sim_time_s": self.t,
            "wall_time_s": time.perf_counter() - wall0,
            "frames_rendered": self.frames_rendered,
            "targets": self._target_report(),
            "wires": wires,
            "anchors": self._anchor_report(),
            "drive": drive,
            "failure": failure,
        }
        if self.interrupted is not None:
            report["interrupted"] = True
        return report
