"""The simulated world: MuJoCo physics + Tello controllers + XPBD wires + winches + D455 + T265.

:class:`SimWorld` owns the truth. The stack may only use its *sensor* and *command* methods:

* sensors: :meth:`SimWorld.camera_frame` (rendered RGB-D at the camera rate, pose of the optical
  frame as CubiX's own kinematics report it, i.e. built on the noisy T265 pose),
  :meth:`SimWorld.drone_odometry` (each Tello's VO in its own odom frame),
  :meth:`SimWorld.cubix_pose_t265` (CubiX's pose with noise and slow drift),
  :meth:`SimWorld.winch_reading` (paid-out length and tension);
* commands: drones (take-off, land, rc, emergency), winches (length / speed / hold), the pan-tilt
  head and the helipads.

Everything under :attr:`SimWorld.truth` is for scoring and tests only.

Stepping: every MuJoCo step (``physics.timestep``, 2 ms) the drones' flight controllers write
their motor wrenches, the wires' last end forces are applied to the drones (at the anchor site) and
to CubiX (at the winch exit) through ``qfrc_applied``, then ``mj_step``. The wires and winches are
stepped every ``wire_every`` physics steps with their own substeps (see
:mod:`flyanchor.sim.wire`): the winch's paid-out length sets the wire's length, the wire's
tension loads the winch.
"""

from __future__ import annotations

import functools
import itertools
import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402
from pydantic import BaseModel, ConfigDict, Field  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from flyanchor.frames import invert_transform, make_transform  # noqa: E402
from flyanchor.sensors import RgbdFrame  # noqa: E402
from flyanchor.sim.camera import D455Camera, RawRgbd  # noqa: E402
from flyanchor.sim.mjcf import (  # noqa: E402
    T_world_body,
    T_world_camera_optical,
    T_world_site,
    build_model,
    make_data,
    set_helipads,
    set_pan_tilt,
)
from flyanchor.sim.scenario import Scenario, T265Spec, load_scenario  # noqa: E402
from flyanchor.sim.tello import TelloDrone, TelloParams  # noqa: E402
from flyanchor.sim.winch import Winch, WinchParams  # noqa: E402
from flyanchor.sim.wire import Box, Capsule, Plane, Primitive, Wire, WireParams  # noqa: E402
from flyanchor.sim.wire_draw import draw_wires  # noqa: E402


class SimulationDiverged(RuntimeError):
    """The physics blew up (a wire's tension or the MuJoCo state is no longer finite): the run cannot
    go on. The message names the wire or body, the simulated time and the last finite values."""


class SimWorldConfig(BaseModel):
    """Simulator settings that are not part of a scene."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    wire_every: int = Field(1, ge=1, description="physics steps per wire/winch step [-] (wire dt = wire_every × timestep). The wire's pull on a 92 g drone is coupled explicitly: stability needs (EA / L)·dt² / m_drone < 1, so keep 1 unless the wires are long and soft")
    wire: WireParams = Field(default_factory=lambda: WireParams(axial_stiffness_n=6000.0, friction_static=0.15, friction_dynamic=0.1),
                             description="wire physics; EA 6 kN = 3 % stretch at the winch's 180 N, soft enough for stable coupling with the drones; "
                                         "Coulomb μ 0.15 static / 0.1 dynamic on the bars, branches, walls and ground: a 1.5 mm Dyneema (UHMWPE) braid is "
                                         "slippery (rope-on-host coefficients measured for polyester braids: 0.14–0.25 on aluminium and steel, 0.36 on wood; "
                                         "bare UHMWPE lower still), so the winch draws a hanging anchor in along its tail until its hook catches at the "
                                         "crossing (WireParams.hook_catch), the paper's lock; on a grippier wire its own weight holds the tail through the turns and the winch cannot draw the anchor in")
    wire_threads: int | None = Field(None, ge=1, le=8, description="threads that step the wires side by side within a physics step [-]: each wire's step depends on its own exit, anchor and winch only, and its compiled kernel runs without the GIL, so the results do not depend on the count; None = one per core (NUMBA_NUM_THREADS when set, as in `flyanchor eval`'s workers), at most the number of wires")
    wire_force_tau_s: float = Field(0.02, gt=0.0, le=1.0, description="time constant of the wire pull applied to a drone [s] (explicit coupling: see SimWorld.step)")
    hanging_drone_on_wire: bool = Field(True, description="a drone whose motors are off in the air (emergency, or landed once it hangs still) is integrated as its wire's end mass inside the rope solve and its body follows it (the explicit drone-wire coupling is unstable for a 92 g body on a short taut tail)")
    diverged_tension_n: float = Field(1.0e4, gt=0.0, description="a wire tension above this (or not finite) means the wire solve has blown up: SimulationDiverged [N] (the winches' limit is 180 N)")
    hanging_min_height_m: float = Field(0.05, ge=0.0, description="below this height of its anchor a motors-off drone is left to MuJoCo (it lies on the ground) [m]")
    wire_force_max_n: float = Field(20.0, gt=0.0, le=500.0, description="largest wire pull applied to a drone [N] (≈ 20× a Tello's weight; a tied drone is dragged along anyway)")
    wire_segment_m: float = Field(0.02, gt=0.0, le=0.5, description="wire segment length at start [m]; ≲ the bar radius, so that a wrap has enough contact nodes for its friction (the cost hardly depends on the node count)")
    initial_slack_m: float = Field(0.3, ge=0.0, description="wire paid out beyond the exit→anchor distance at start [m]")
    render_wires: bool = Field(True, description="draw the wires into the D455 images (thin capsules)")
    wire_render_radius_m: float = Field(0.002, gt=0.0, description="radius the wires are drawn with [m]")
    wire_render_merge_m: float = Field(1.0e-4, ge=0.0, le=0.005, description="nodes within this distance of a chord of their wire are drawn as one capsule along it [m] (flyanchor.sim.wire_draw; 0: one capsule per segment): a capsule costs its tessellation whatever its length, and 0.1 mm is 0.04 px of the D455 at 1 m")


@dataclass(frozen=True)
class OdomMessage:
    """One Tello VO message, all in that drone's odom frame (origin and heading at take-off)."""

    p_odom: NDArray[np.float64]
    """Position (3,) [m; odom frame]."""
    v_odom: NDArray[np.float64]
    """Velocity (3,) [m/s; odom frame]."""
    yaw_odom: float
    """Yaw [rad; odom frame]."""
    t_s: float
    """Simulation time of the message [s]."""


@dataclass(frozen=True)
class WinchReading:
    """What a winch module reports."""

    paid_out_m: float
    """Wire paid out from the drum [m]."""
    tension_n: float
    """Measured wire tension [N]."""
    stalled: bool
    """True while the tension limit stops winding."""


def _obstacles_from_model(model: mujoco.MjModel, data: mujoco.MjData, group: int = 0) -> list[Primitive]:
    """Static environment geoms of ``group`` as wire collision primitives [world]."""
    out: list[Primitive] = []
    for g in range(model.ngeom):
        if model.geom_group[g] != group or model.geom_bodyid[g] != 0:
            continue
        t = int(model.geom_type[g])  # numpy ints do not compare equal to mjtGeom members inside `in`
        p = data.geom_xpos[g].copy()
        R = data.geom_xmat[g].reshape(3, 3).copy()
        size = model.geom_size[g]
        if t in (int(mujoco.mjtGeom.mjGEOM_CAPSULE), int(mujoco.mjtGeom.mjGEOM_CYLINDER)):
            half = float(size[1]) * R[:, 2]
            out.append(Capsule(p - half, p + half, float(size[0])))
        elif t == int(mujoco.mjtGeom.mjGEOM_BOX):
            out.append(Box(p, R, size[:3].copy()))
        elif t == int(mujoco.mjtGeom.mjGEOM_PLANE):
            n = R[:, 2]
            out.append(Plane(n, float(n @ p)))
    return out


class SimTruth:
    """Ground truth of a :class:`SimWorld` — for scoring and tests, never for the stack."""

    def __init__(self, world: "SimWorld") -> None:
        self._w = world

    def T_world_cubix(self) -> NDArray[np.float64]:
        """CubiX's true pose (4, 4)."""
        return T_world_body(self._w.data, self._w.index.cubix_body_id)

    def p_world_drone(self, i: int) -> NDArray[np.float64]:
        """Drone ``i``'s true body position (3,) [m; world]."""
        return self._w.data.xpos[self._w.index.drone_body_ids[i]].copy()

    def yaw_world_drone(self, i: int) -> float:
        """Drone ``i``'s true yaw [rad; world]."""
        R = self._w.data.xmat[self._w.index.drone_body_ids[i]].reshape(3, 3)
        return math.atan2(R[1, 0], R[0, 0])

    def T_world_camera(self) -> NDArray[np.float64]:
        """The D455's true optical-frame pose (4, 4)."""
        return T_world_camera_optical(self._w.model, self._w.data, self._w.index.camera_id)

    def wire_nodes(self, i: int) -> NDArray[np.float64]:
        """Wire ``i``'s node polyline (N, 3) [m; world]."""
        return self._w.wires[i].nodes_world

    def wire_tension_n(self, i: int) -> float:
        """Wire ``i``'s true tension at the winch [N]."""
        return float(self._w.wires[i].tension_at_exit_n)

    def anchor_caught(self, i: int) -> bool:
        """Whether anchor ``i``'s hook is caught on its wire's crossing (:attr:`Wire.anchor_caught`)."""
        return bool(self._w.wires[i].anchor_caught)

    def vslam_drift_m(self) -> NDArray[np.float64]:
        """The slow drift (3,) [m; world] in CubiX's V-SLAM position now (its white noise excluded)."""
        return self._w._t265_drift.copy()


def default_wire_threads() -> int:
    """Wire threads when :attr:`SimWorldConfig.wire_threads` is None: ``NUMBA_NUM_THREADS`` when it is
    set to a positive integer (a process pinned to fewer threads, as `flyanchor eval`'s workers are),
    else one per core."""
    pinned = os.environ.get("NUMBA_NUM_THREADS", "")
    if pinned.isdigit() and int(pinned) >= 1:
        return int(pinned)
    return os.cpu_count() or 1


class SimWorld:
    """One simulated scene. See the module docstring for what the stack may touch."""

    def __init__(self, scenario: Scenario | str | Path, seed: int = 0, config: SimWorldConfig | None = None,
                 *, camera_rate_hz: float | None = None, width: int | None = None, height: int | None = None) -> None:
        self.config = config or SimWorldConfig()
        self.scenario = scenario if isinstance(scenario, Scenario) else load_scenario(scenario, seed)
        self.seed = seed
        self.rng = np.random.default_rng(seed + 7919)
        self.model, self.index = build_model(self.scenario)
        self.data = make_data(self.model, self.index)
        self.dt = float(self.model.opt.timestep)
        self.t = 0.0
        self._step_count = 0
        #: Wall time [s] spent per phase of :meth:`step` (:data:`flyanchor.sim.step_timing.STEP_TIMING_PARTS`) and in the D455 renders
        #: of :meth:`render_camera_frame` (``render``; ``frames``: their count), accumulated while this is a
        #: dict (``flyanchor.bench``, :class:`flyanchor.mission.profiling.MissionProfiler`); None: not timed.
        self.step_timing: dict[str, float] | None = None
        cam = self.scenario.sensors.camera
        self.camera = D455Camera(
            self.model, self.index.camera_name, width=width or cam.width_px, height=height or cam.height_px,
            rate_hz=camera_rate_hz or cam.rate_hz, noise=cam.depth, seed=int(self.rng.integers(2**31)),
        )
        if self.config.render_wires:
            self.camera.scene_hook = self._draw_wires
        vo = self.scenario.sensors.drone_vo
        tello = TelloParams(
            body_mass_kg=self.scenario.drones.mass_kg - 0.005, anchor_mass_kg=0.005,
            vo_velocity_noise_mps=vo.velocity_sigma_mps, vo_drift_mps_per_sqrt_s=vo.drift_position_m_per_sqrt_s,
            vo_yaw_noise_rad=math.radians(vo.yaw_sigma_deg), vo_yaw_drift_rad_per_sqrt_s=math.radians(vo.drift_yaw_deg_per_sqrt_s),
        )
        self.drones = [TelloDrone(self.model, self.data, self.model.body(b).name, tello, np.random.default_rng(int(self.rng.integers(2**31))))
                       for b in self.index.drone_body_ids]
        mujoco.mj_forward(self.model, self.data)
        self.obstacles = _obstacles_from_model(self.model, self.data)
        self._cubix_half = Box(np.zeros(3), np.eye(3), self.model.geom_size[self.index.cubix_geom_id][:3].copy()).half_size_m
        self.exit_names = self._assign_exits()
        self.winches: list[Winch] = []
        self.wires: list[Wire] = []
        for i, exit_name in enumerate(self.exit_names):
            pe = self._p_exit(i)
            pa = self._p_anchor(i)
            route = self._initial_wire_route(pe, pa)
            L = float(np.linalg.norm(np.diff(route, axis=0), axis=1).sum()) + self.config.initial_slack_m
            n = max(3, int(math.ceil(L / self.config.wire_segment_m)) + 1)
            s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(route, axis=0), axis=1))])
            nodes = np.stack([np.interp(np.linspace(0.0, s[-1], n), s, route[:, k]) for k in range(3)], axis=1)
            self.winches.append(Winch(WinchParams(), paid_out_m=L))
            self.wires.append(Wire(n, self.config.wire, p_world_exit=pe, p_world_anchor=pa, paid_out_m=L,
                                   nodes_world=nodes, obstacles=self.obstacles))
        self._wire_pool: ThreadPoolExecutor | None = None
        self._scratch_data: mujoco.MjData | None = None
        self._wire_threads = min(len(self.wires), self.config.wire_threads or default_wire_threads())
        self._docked = [True] * len(self.drones)
        self._f_drone = [np.zeros(3) for _ in self.drones]  # wire pull applied to each drone [N; world]
        self.servers: list = []
        self._t265_drift = np.zeros(3)
        self._t265_yaw_drift = 0.0
        self.truth = SimTruth(self)

    # -------------------------------------------------------------------------------- set-up
    def _assign_exits(self) -> list[str]:
        """Each drone's wire leaves from the top winch exit nearest its helipad."""
        names = []
        used: set[str] = set()
        for i, _b in enumerate(self.index.drone_body_ids):
            pa = self._p_anchor(i)
            cands = [(float(np.linalg.norm(T_world_site(self.data, sid)[:3, 3] - pa)), n)
                     for n, sid in self.index.winch_exit_site_ids.items() if n.startswith("exit_top") and n not in used]
            name = min(cands)[1]
            used.add(name)
            names.append(name)
        return names

    def _initial_wire_route(self, pe: NDArray[np.float64], pa: NDArray[np.float64]) -> NDArray[np.float64]:
        """Polyline (3 or 2, 3) [m; world] from the exit over CubiX's edge down to the docked anchor,
        outside CubiX's box (a straight line from a top exit to a side helipad cuts through it)."""
        c = self.data.geom_xpos[self.index.cubix_geom_id]
        R = self.data.geom_xmat[self.index.cubix_geom_id].reshape(3, 3)
        hs = self._cubix_half
        a_l = (pa - c) @ R
        e_l = (pe - c) @ R
        over = np.abs(a_l[:2]) - hs[:2]
        k = int(np.argmax(over))  # the side face the anchor is outside of
        if over[k] <= 0.0:
            return np.vstack([pe, pa])
        up = e_l.copy()
        up[2] = max(e_l[2], hs[2]) + 0.01  # out of the top face through the fairlead
        q = up.copy()
        q[k] = math.copysign(hs[k] + 0.01, a_l[k])  # over the edge
        return np.vstack([pe, c + R @ up, c + R @ q, pa])

    def _hanging(self, i: int) -> bool:
        """Whether drone ``i`` hangs on its wire with the motors off (emergency or, once it has come to rest
        hanging there, landed; undocked; above the ground)."""
        return (self.config.hanging_drone_on_wire and not self._docked[i] and self.drones[i].mode in ("emergency", "landed")
                and float(self._p_anchor(i)[2]) > self.config.hanging_min_height_m)

    def _follow_wire_end(self, i: int) -> None:
        """Put drone ``i``'s body where its wire's free end is (anchor site on the end node), with the
        end node's velocity; its orientation is kept and its spin damped."""
        m, d = self.model, self.data
        wire = self.wires[i]
        b = int(self.index.drone_body_ids[i])
        adr = self.index.drone_qpos_adrs[i]
        dof = int(m.jnt_dofadr[self.index.drone_joint_ids[i]])
        offset = self._p_anchor(i) - d.xpos[b]
        d.qpos[adr:adr + 3] = wire.p_world_anchor - offset
        d.qvel[dof:dof + 3] = wire.velocities_world[-1]
        d.qvel[dof + 3:dof + 6] *= 0.9
        mujoco.mj_kinematics(m, d)

    def _p_exit(self, i: int, data: mujoco.MjData | None = None) -> NDArray[np.float64]:
        """Wire ``i``'s winch exit (3,) [m; world] in ``data`` (default :attr:`data`)."""
        return (self.data if data is None else data).site_xpos[self.index.winch_exit_site_ids[self.exit_names[i]]].copy()

    def _p_anchor(self, i: int, data: mujoco.MjData | None = None) -> NDArray[np.float64]:
        """Drone ``i``'s anchor site (3,) [m; world] in ``data`` (default :attr:`data`)."""
        return (self.data if data is None else data).site_xpos[self.index.anchor_site_ids[i]].copy()

    # -------------------------------------------------------------------------------- stepping
    def step(self) -> None:
        """Advance one physics step (``self.dt``)."""
        tm = self.step_timing
        t0 = time.perf_counter() if tm is not None else 0.0
        m, d = self.model, self.data
        for i, drone in enumerate(self.drones):
            if self._docked[i] and drone.mode != "landed":
                # The drone's take-off (from the stack or from the SDK emulator's thread) releases the dock
                # here, in the stepping thread, so MjData is never written concurrently.
                d.eq_active[self.index.dock_eq_ids[i]] = 0
                self._docked[i] = False
            drone.step(self.dt)
        if tm is not None:
            t1 = time.perf_counter()
            tm["drones"] = tm.get("drones", 0.0) + (t1 - t0)
            t0 = t1
        d.qfrc_applied[:] = 0.0
        a = min(1.0, self.dt / max(self.config.wire_force_tau_s, 1e-9))
        hanging = [self._hanging(i) for i in range(len(self.drones))]
        for i, wire in enumerate(self.wires):
            if hanging[i]:
                # motors off in the air: the drone is the wire's end mass, integrated inside the rope
                # solve (implicit, as the tie judge's free anchor), and its body follows that solution
                self._f_drone[i] = np.zeros(3)
                mujoco.mj_applyFT(m, d, wire.force_on_exit_world, np.zeros(3), self._p_exit(i),
                                  int(self.index.cubix_body_id), d.qfrc_applied)
                continue
            # explicit coupling with a 92 g body: a taut wire's last segment (short once the wire lies on a bar)
            # is a spring too stiff for the step, so the drone feels the pull through a first-order lag and
            # a cap (the hook's compliance); the wire itself keeps the kinematic anchor exact
            f = self._f_drone[i] + a * (wire.force_on_anchor_world - self._f_drone[i])
            nf = float(np.linalg.norm(f))
            if nf > self.config.wire_force_max_n:
                f *= self.config.wire_force_max_n / nf
            self._f_drone[i] = f
            mujoco.mj_applyFT(m, d, f, np.zeros(3), self._p_anchor(i),
                              int(self.index.drone_body_ids[i]), d.qfrc_applied)
            mujoco.mj_applyFT(m, d, wire.force_on_exit_world, np.zeros(3), self._p_exit(i),
                              int(self.index.cubix_body_id), d.qfrc_applied)
        if tm is not None:
            t1 = time.perf_counter()
            tm["coupling"] = tm.get("coupling", 0.0) + (t1 - t0)
            t0 = t1
        mujoco.mj_step(m, d)
        if tm is not None:
            t1 = time.perf_counter()
            tm["mujoco"] = tm.get("mujoco", 0.0) + (t1 - t0)
            t0 = t1
        self._step_count += 1
        self.t += self.dt
        if self._step_count % self.config.wire_every == 0:
            h = self.dt * self.config.wire_every
            # CubiX moves (it climbs on its wires): its box is refreshed as a wire obstacle every wire step.
            cubix = Box.of_rigid_body(d.geom_xpos[self.index.cubix_geom_id].copy(),
                                      d.geom_xmat[self.index.cubix_geom_id].reshape(3, 3).copy(), self._cubix_half)
            for wire in self.wires:
                wire.obstacles = [*self.obstacles, cubix]
            state_finite = bool(np.all(np.isfinite(d.qpos)))
            paid_out: list[float] = []
            for i, (wire, winch) in enumerate(zip(self.wires, self.winches)):
                T_exit = wire.tension_at_exit_n
                if not T_exit <= self.config.diverged_tension_n or not state_finite:  # NaN fails too
                    raise SimulationDiverged(
                        f"simulation diverged at t = {self.t:.3f} s: wire {i} tension {T_exit!r} N, "
                        f"MuJoCo state finite: {state_finite} (paid out {winch.paid_out_m:.3f} m, "
                        f"last winch tension reading {winch.tension_n:.1f} N)")
                L = winch.update(h, T_exit)
                if self._wire_threads < 2:  # one after another
                    wire.step(h, self._p_exit(i), None if hanging[i] else self._p_anchor(i), paid_out_m=L)
                    if hanging[i]:
                        self._follow_wire_end(i)
                else:
                    paid_out.append(L)
            if paid_out:
                self._step_wires_side_by_side(h, paid_out, hanging)
        if tm is not None:
            t1 = time.perf_counter()
            tm["wires"] = tm.get("wires", 0.0) + (t1 - t0)
            t0 = t1
        self._t265_step(self.dt)
        if tm is not None:
            tm["sensors"] = tm.get("sensors", 0.0) + (time.perf_counter() - t0)

    def advance(self, duration_s: float) -> None:
        """Advance by ``duration_s`` [s] of simulated time (the nearest whole number of physics steps)."""
        self.advance_steps(self.steps_in(duration_s))

    def steps_in(self, duration_s: float) -> int:
        """Physics steps [-] that :meth:`advance` takes for ``duration_s`` [s]."""
        return int(round(duration_s / self.dt))

    def advance_steps(self, n: int) -> None:
        """Advance ``n`` physics steps."""
        for _ in range(n):
            self.step()

    def _step_wires_side_by_side(self, dt_s: float, paid_out_m: list[float], hanging: list[bool]) -> None:
        """Step every wire by ``dt_s`` [s] to its winch's paid-out length ``paid_out_m`` [m] (one per
        wire; ``hanging``: whose drone hangs on it) on up to :attr:`SimWorldConfig.wire_threads` threads
        — this one and a pool's, each taking the next wire not yet taken — then let each hanging drone
        follow its wire's end.

        The result is that of the wires stepped one after another: there, a hanging drone's follow
        redoes the kinematics (MuJoCo's positions of the state ``mj_step`` reached), and the wires after
        it read their exits and anchors from those. Here they read them from the same kinematics of
        the same state, done on a scratch MjData."""
        first = next((i for i, hung in enumerate(hanging) if hung), len(hanging))
        after = self.data
        if first + 1 < len(hanging):
            after = self._kinematics_scratch()
            np.copyto(after.qpos, self.data.qpos)
            np.copyto(after.mocap_pos, self.data.mocap_pos)
            np.copyto(after.mocap_quat, self.data.mocap_quat)
            mujoco.mj_kinematics(self.model, after)
        steps = []
        for i, (wire, L) in enumerate(zip(self.wires, paid_out_m)):
            d = self.data if i <= first else after
            p_exit = self._p_exit(i, d)
            steps.append(functools.partial(wire.step, dt_s, p_exit, None if hanging[i] else self._p_anchor(i, d), paid_out_m=L))
        if self._wire_pool is None:
            self._wire_pool = ThreadPoolExecutor(self._wire_threads - 1, thread_name_prefix="flyanchor-wires")
        taken = itertools.count()  # next() is atomic under the GIL

        def work() -> None:
            while (k := next(taken)) < len(steps):
                steps[k]()

        helpers = [self._wire_pool.submit(work) for _ in range(min(self._wire_threads, len(steps)) - 1)]
        try:
            work()
        finally:
            for f in helpers:
                f.result()
        for i, hung in enumerate(hanging):
            if hung:
                self._follow_wire_end(i)

    def _kinematics_scratch(self) -> mujoco.MjData:
        """A second MjData of the model, for kinematics that must not touch :attr:`data`."""
        if self._scratch_data is None:
            self._scratch_data = mujoco.MjData(self.model)
        return self._scratch_data

    # -------------------------------------------------------------------------------- sensors
    def _t265_step(self, dt: float) -> None:
        t265 = self.scenario.sensors.t265
        self._t265_drift += self.rng.normal(0.0, t265.drift_position_m_per_sqrt_s * math.sqrt(dt), 3)
        self._t265_yaw_drift += float(self.rng.normal(0.0, math.radians(t265.drift_yaw_deg_per_sqrt_s) * math.sqrt(dt)))

    def cubix_pose_t265(self) -> NDArray[np.float64]:
        """CubiX's pose ``T_world_cubix`` (4, 4) as its V-SLAM camera reports it: truth + slow drift + noise."""
        return t265_reading(self.truth.T_world_cubix(), self._t265_drift, self._t265_yaw_drift, self.scenario.sensors.t265, self.rng)

    def camera_frame(self) -> RgbdFrame | None:
        """The next D455 frame if one is due at the current time, else None.

        The frame's ``T_world_camera`` is CubiX's T265 pose composed with the head's kinematics (what the
        robot itself knows), not the renderer's truth.
        """
        if not self.camera.due(self.t):  # no copies of the wires and the pose for a frame that is not due
            return None
        return self.render_camera_frame(self.data, [w.nodes_world for w in self.wires], self.t, self.truth.T_world_cubix(),
                                        self.cubix_pose_t265)

    def render_camera_frame(self, data: mujoco.MjData, wire_nodes_world: list[NDArray[np.float64]], t_s: float,
                            T_world_cubix_true: NDArray[np.float64],
                            T_world_cubix_t265: Callable[[], NDArray[np.float64]]) -> RgbdFrame | None:
        """The D455 frame due at ``t_s`` [s] (else None), rendered from the MuJoCo state ``data`` (of this
        world's model) with the wires ``wire_nodes_world`` ((N_i, 3) [m; world] each), its
        ``T_world_camera`` composed with the V-SLAM pose ``T_world_cubix_t265()`` (4, 4) and CubiX's true
        pose ``T_world_cubix_true`` (4, 4) in ``data`` (the head's kinematics)."""
        if not self.camera.due(t_s):
            return None
        tm = self.step_timing
        t0 = time.perf_counter() if tm is not None else 0.0
        frame = self.finish_camera_frame(self.render_camera_raw(data, wire_nodes_world), T_world_cubix_true,
                                         T_world_cubix_t265)
        if tm is not None:
            tm["render"] = tm.get("render", 0.0) + (time.perf_counter() - t0)
            tm["frames"] = tm.get("frames", 0.0) + 1.0
        return frame

    def render_camera_raw(self, data: mujoco.MjData, wire_nodes_world: list[NDArray[np.float64]],
                          camera: D455Camera | None = None) -> RawRgbd:
        """The deterministic part of :meth:`render_camera_frame` (:meth:`D455Camera.render_raw`, the
        wires drawn): rendered by ``camera`` (default the world's D455; or its :meth:`D455Camera.twin`,
        e.g. on another thread)."""
        cam = self.camera if camera is None else camera
        hook = cam.scene_hook
        if self.config.render_wires:
            r, K, merge = self.config.wire_render_radius_m, cam.intrinsics, self.config.wire_render_merge_m
            cam.scene_hook = lambda scene: draw_wires(scene, wire_nodes_world, r, K, merge)
        try:
            return cam.render_raw(data)
        finally:
            cam.scene_hook = hook

    def finish_camera_frame(self, raw: RawRgbd, T_world_cubix_true: NDArray[np.float64],
                            T_world_cubix_t265: Callable[[], NDArray[np.float64]]) -> RgbdFrame:
        """The D455 frame of :meth:`render_camera_raw`'s ``raw``: the world camera's noise
        (:meth:`D455Camera.finish`), and ``T_world_camera`` as CubiX knows it (see
        :meth:`render_camera_frame`)."""
        frame = self.camera.finish(raw)
        T_cubix_camera = invert_transform(T_world_cubix_true) @ frame.T_world_camera
        T_est = T_world_cubix_t265() @ T_cubix_camera
        return RgbdFrame(rgb=frame.rgb, depth_m=frame.depth_m, timestamp_s=frame.timestamp_s,
                         T_world_camera=T_est, intrinsics=frame.intrinsics)

    def drone_odometry(self, i: int) -> OdomMessage:
        """Drone ``i``'s visual odometry [its odom frame]."""
        p, v, yaw = self.drones[i].odometry()
        return OdomMessage(np.asarray(p, float), np.asarray(v, float), float(yaw), self.t)

    def winch_reading(self, i: int) -> WinchReading:
        """Winch ``i`` (drone ``i``'s wire): paid-out length and tension."""
        w = self.winches[i]
        return WinchReading(float(w.paid_out_m), float(w.tension_n), bool(w.stalled))

    # -------------------------------------------------------------------------------- commands
    def takeoff(self, i: int) -> bool:
        """Release drone ``i`` from its helipad and start its take-off. False if the drone refuses."""
        return self.drones[i].takeoff()

    def land(self, i: int) -> bool:
        """Drone ``i`` lands where it is."""
        return self.drones[i].land()

    def rc(self, i: int, a: int, b: int, c: int, d: int) -> None:
        """Tello rc to drone ``i`` (a right, b forward, c up, d clockwise; each -100..100)."""
        self.drones[i].rc(a, b, c, d)

    def set_pan_tilt(self, pan_rad: float, tilt_rad: float) -> None:
        """Command the camera head [rad] (tilt positive = looking up)."""
        set_pan_tilt(self.data, self.index, pan_rad, tilt_rad)

    def set_helipads(self, unfolded: bool) -> None:
        """Fold out (True) or fold in (False) all helipads."""
        set_helipads(self.data, self.index, unfolded)

    def winch_command(self, i: int, length_m: float, speed_mps: float | None = None) -> None:
        """Winch ``i``: go to a paid-out length [m] at ≤ ``speed_mps`` [m/s]."""
        self.winches[i].command_length(length_m, speed_mps)

    def winch_hold(self, i: int) -> None:
        """Winch ``i`` holds its length."""
        self.winches[i].hold()

    def safe_stop(self) -> None:
        """Leave the world safe: every flying drone lands, every winch holds."""
        for i, drone in enumerate(self.drones):
            if drone.mode in ("flying", "taking_off"):
                drone.land()
            self.winches[i].hold()

    def serve_udp(self, first_host: int = 2, state_rate_hz: float = 10.0) -> list[str]:
        """Serve each drone as a Tello SDK 2.0 endpoint at ``127.0.0.<first_host + i>:8889`` (loopback
        only); its take-off/landing timing follows simulated time. Returns the addresses.

        The world must then be stepped by one thread (e.g. :meth:`run_realtime`); the servers only call
        the drones' thread-safe command methods. In the same process as DJITelloPy, call
        :func:`flyanchor.sim.tello_sdk.prepare_djitellopy_loopback` before the first ``Tello(...)``.
        """
        from flyanchor.sim.tello_sdk import TelloSdkServer

        if self.servers:
            raise ValueError(f"serve_udp was already called: serving {[s.host for s in self.servers]}")
        for i, drone in enumerate(self.drones):
            host = f"127.0.0.{first_host + i}"
            self.servers.append(TelloSdkServer(drone, host=host, state_rate_hz=state_rate_hz, clock=lambda: self.t))
        return [s.host for s in self.servers]

    def run_realtime(self, duration_s: float, speed: float = 1.0, stop: Callable[[], bool] | None = None) -> float:
        """Step for ``duration_s`` [s] of simulated time, paced to ``speed`` × wall clock where the
        machine keeps up (it never skips physics). Returns the achieved real-time factor."""
        import time as _time

        t_sim0, t_wall0 = self.t, _time.perf_counter()
        n = int(round(duration_s / self.dt))
        for _ in range(n):
            if stop is not None and stop():
                break
            self.step()
            ahead = (self.t - t_sim0) / speed - (_time.perf_counter() - t_wall0)
            if ahead > 0.002:
                _time.sleep(ahead)
        wall = _time.perf_counter() - t_wall0
        return (self.t - t_sim0) / wall if wall > 0 else float("inf")

    def close(self) -> None:
        """Stop the UDP servers and release the renderer."""
        for server in self.servers:
            server.close()
        self.servers = []
        if self._wire_pool is not None:
            self._wire_pool.shutdown()
            self._wire_pool = None
        self.camera.close()

    # -------------------------------------------------------------------------------- rendering
    def _draw_wires(self, scene: mujoco.MjvScene) -> None:
        """Draw the wires as they are now into ``scene`` (:func:`draw_wires`)."""
        draw_wires(scene, [w.nodes_world for w in self.wires], self.config.wire_render_radius_m, self.camera.intrinsics,
                   self.config.wire_render_merge_m)


def t265_reading(T_world_cubix_true: NDArray[np.float64], drift_m: NDArray[np.float64], yaw_drift_rad: float,
                 spec: T265Spec, rng: np.random.Generator) -> NDArray[np.float64]:
    """CubiX's pose (4, 4) [world] as its T265 reports it: the true pose ``T_world_cubix_true`` (4, 4) with
    the slow drift (position ``drift_m`` (3,) [m; world], yaw ``yaw_drift_rad`` [rad]) and the white noise of
    ``spec``, drawn from ``rng``."""
    T = T_world_cubix_true
    noise = Rotation.from_rotvec(rng.normal(0.0, math.radians(spec.rotation_sigma_deg), 3))
    R = noise * Rotation.from_rotvec([0.0, 0.0, yaw_drift_rad]) * Rotation.from_matrix(T[:3, :3])
    p = T[:3, 3] + drift_m + rng.normal(0.0, spec.position_sigma_m, 3)
    return make_transform(R, p)
