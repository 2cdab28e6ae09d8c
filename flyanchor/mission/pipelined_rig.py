"""The simulated robot with its physics one control period ahead of the stack, on a second core.

:class:`PipelinedSimRig` is a :class:`~flyanchor.mission.rig.Rig` over a
:class:`~flyanchor.sim.world.SimWorld`, lock-step in simulated time like
:class:`~flyanchor.mission.sim_rig.SimRig`, but pipelined as the real robot is: the stack's commands act
one control period (``period_s``, the stack's 1/30 s) after the sensor readings they were computed
from — as on CubiX, where a D455 frame's transfer, the detector and the Tello's Wi-Fi link take about
that long. So while the stack works on the readings of instant t (rendering and detecting the D455
frame, recognition, the EKFs, the PIDs), the physics can already integrate t → t + period with the
commands it issued before t, on another thread (MuJoCo, the compiled wire and flight-controller
kernels, the renderer and ONNX Runtime run outside Python's GIL for most of their time).

That latency is the loop through the camera and the drones' link (D455, detector, Wi-Fi). CubiX's
own loop — winch tensions in, winch speeds out, on its computer's bus — has none to speak of, and
while no drone flies and the D455 is not read it is the only loop (the tension phases, the drive,
paying out), with little work for the stack. So the physics runs a period ahead only from a snapshot
at which a drone's motors run (taking off, flying or landing) or the stack reads the D455 frames
(it read the last one due); from any other snapshot the stack's commands act at its instant and the
physics waits for them, as in :class:`~flyanchor.mission.sim_rig.SimRig`.

Per :meth:`PipelinedSimRig.wait` of n ≥ one period of physics steps, from snapshot time s (a = one
period when the physics ran ahead of s, else 0):

1. the physics reaches s + a (joining the thread that integrates it);
2. the commands the stack gave at s take effect, in the order given;
3. the physics runs on to s + n;
4. a :class:`~flyanchor.sim.snapshot.WorldSnapshot` of s + n is taken (every reading of the stack
   until the next wait comes from it) and the ``on_wait`` callbacks run (truth recorders);
5. when a drone's motors run at s + n or the stack reads the D455, the integration of
   s + n → s + n + period starts (on the thread, or at once with ``parallel`` False);
   when ``parallel``, the stack read the last D455 frame that was due and a frame will be due at
   s + n + period, that thread then copies the state it reached and a third thread renders that
   frame's image and depth from the copy (:meth:`SimWorld.render_camera_raw`, with a GL context of
   its own: :meth:`D455Camera.twin`) while the physics goes on, so that the stack's next read finds it
   rendered. The stack's work on frame k, the integration towards k + 2 and the render of frame k + 1
   then overlap.

A frame read at snapshot time s is the one rendered from the snapshot's state: the image rendered
ahead is used only when the scene it drew (every geom's and the camera's pose, the lights, the
wires) is that of the snapshot, and otherwise it is rendered again; the D455 noise and the V-SLAM
pose are drawn at the read, from the streams the physics never touches. Nothing the stack reads or
commands therefore depends on whether step 5 runs beside it: ``parallel`` True and False give the
same run bit for bit (only the wall time differs).
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures import wait as wait_futures

import mujoco
import numpy as np
from numpy.typing import NDArray

from flyanchor.hardware.protocols import TakeoffRefused, check_rc
from flyanchor.mission.sim_rig import robot_geometry
from flyanchor.sensors import OdomReading, RgbdFrame, WinchState
from flyanchor.sim.camera import D455Camera, RawRgbd
from flyanchor.sim.devices import SimRgbdSource
from flyanchor.sim.mjcf import set_helipads
from flyanchor.sim.snapshot import WorldSnapshot
from flyanchor.sim.world import SimWorld
from flyanchor.validate import check_in_range, check_positive

__all__ = ["PipelinedSimRig"]

#: A D455 image rendered ahead and the key of the scene it drew (:func:`_scene_key`).
_RenderedAhead = tuple[RawRgbd, tuple[NDArray[np.float64], ...]]

#: Flight modes in which :attr:`SnapshotDroneLink.is_flying`.
_FLYING = ("taking_off", "flying")
#: Drone modes with the motors running: from a snapshot with one, the physics runs a period ahead.
_MOTORS_ON = ("taking_off", "flying", "landing")


class PipelinedSimRig:
    """:class:`~flyanchor.mission.rig.Rig` over ``world`` with commands acting ``period_s`` [s] (whole
    physics steps) after the readings they follow, the physics integrating that period beside the
    stack when ``parallel`` (see the module docstring); ``render_ahead``: whether, with ``parallel``,
    the D455 image is rendered ahead beside them (the same frames either way). Call :meth:`close` when done."""

    def __init__(self, world: SimWorld, period_s: float, parallel: bool = True, seed: int | None = None,
                 render_ahead: bool = True) -> None:
        self.world = world
        self.lookahead_steps = world.steps_in(check_positive("period_s", period_s))
        if self.lookahead_steps < 1:
            raise ValueError(f"period_s must be at least one physics step ({world.dt} s), got {period_s!r}")
        self.parallel = bool(parallel)
        self.render_ahead = bool(render_ahead)
        #: Frames read whose image had been rendered ahead (the others were rendered at the read).
        self.frames_rendered_ahead = 0
        #: Callbacks run after every :meth:`wait` with the physics stopped at the snapshot's instant
        #: (truth recorders for scoring; never the stack).
        self.on_wait: list[Callable[[], None]] = []
        self._mirror = mujoco.MjData(world.model)
        self._rng_t265 = np.random.default_rng([world.seed if seed is None else seed, 0x7265])
        self._pending: list[Callable[[], None]] = []
        self._executor = ThreadPoolExecutor(1, thread_name_prefix="flyanchor-physics") if self.parallel else None
        self._ahead: Future[Future[_RenderedAhead] | None] | None = None
        self.snapshot = WorldSnapshot(world, self._mirror, self._rng_t265)
        #: Whether the physics runs one period ahead of the current snapshot (a drone's motors run at it,
        #: or the stack reads the D455).
        self.runs_ahead = any(d.mode in _MOTORS_ON for d in self.snapshot.drones)  # no frame read yet
        self._world_ahead = not self.runs_ahead  # the world is where the next wait starts from (snapshot + a)
        self._renderer = (ThreadPoolExecutor(1, thread_name_prefix="flyanchor-render")
                          if self.parallel and self.render_ahead else None)
        self._twin: D455Camera | None = None  # renders ahead, made and used on the render thread only
        # two copies of the state to render from, taken in turn by the physics thread, each with its render
        self._render_states = [mujoco.MjData(world.model), mujoco.MjData(world.model)]
        self._render_jobs: list[Future[_RenderedAhead] | None] = [None, None]
        self._render_slot = 0
        self._raw_ahead: Future[_RenderedAhead] | None = None  # rendering for the next snapshot
        self._rendered_ahead: Future[_RenderedAhead] | None = None  # rendered for the current snapshot
        self._wants_frames = False  # the stack read the last D455 frame that was due
        self.camera = SimRgbdSource(world, self._camera_frame)  # the frame due at the snapshot
        self.drones = [SnapshotDroneLink(self, i) for i in range(len(world.drones))]
        self.winches = [SnapshotWinchDrive(self, i) for i in range(len(world.winches))]
        self.camera.start()
        self._T_cubix_init, self._p_cubix_exit, self._p_cubix_head = robot_geometry(world)

    @property
    def mirror_data(self) -> mujoco.MjData:
        """The MuJoCo state of the current snapshot (for simulation-only detectors that render it)."""
        return self._mirror

    # -------------------------------------------------------------------------------- time
    @property
    def time_s(self) -> float:
        return self.snapshot.t_s

    def command(self, action: Callable[[], None]) -> None:
        """Queue ``action`` (a command to the world) to take effect one period after the current snapshot
        while the physics runs ahead (:attr:`runs_ahead`), else at the snapshot's instant (at the next wait)."""
        self._pending.append(action)

    def _loop_through_camera(self) -> bool:
        """Whether a drone's motors run at the current snapshot or the stack read the last D455 frame due."""
        return self._wants_frames or any(d.mode in _MOTORS_ON for d in self.snapshot.drones)

    def sync(self) -> None:
        """Bring the world to the snapshot's instant + one period when the physics runs ahead, else leave it
        at the snapshot's instant (join the integration); commands stay queued."""
        ahead, self._ahead = self._ahead, None
        if self._world_ahead:
            return
        self._world_ahead = True  # also after an error: the world is never integrated twice
        if ahead is None:
            self._raw_ahead = self._advance(False)
            return
        try:
            self._raw_ahead = ahead.result()  # re-raises the physics thread's error (e.g. SimulationDiverged)
        except BaseException:
            wait_futures([ahead])  # on Ctrl-C too: the period in flight ends before anything else touches the world
            raise

    def wait(self, dt_s: float) -> None:
        """Let ``dt_s`` [s] of simulated time pass (at least one period; whole physics steps)."""
        n = self.world.steps_in(dt_s)
        if n < self.lookahead_steps:
            raise ValueError(f"dt_s must be at least one control period ({self.lookahead_steps} physics steps), got {dt_s!r}")
        if self.world.camera.due(self.snapshot.t_s):
            self._wants_frames = False  # the frame due at the last snapshot was not read
        self.sync()
        rendered, self._raw_ahead = self._raw_ahead, None
        pending, self._pending = self._pending, []
        for action in pending:
            action()
        self.world.advance_steps(n - (self.lookahead_steps if self.runs_ahead else 0))
        self.snapshot = WorldSnapshot(self.world, self._mirror, self._rng_t265)
        self._rendered_ahead = rendered
        for callback in self.on_wait:
            callback()
        self.runs_ahead = self._loop_through_camera()
        self._world_ahead = not self.runs_ahead
        if not self.runs_ahead:
            return
        render_ahead = self._renderer is not None and self._wants_frames and self._frame_due_ahead()
        if self._executor is not None:
            self._ahead = self._executor.submit(self._advance, render_ahead)
        else:
            self._world_ahead = True
            self._raw_ahead = self._advance(render_ahead)

    def _frame_due_ahead(self) -> bool:
        """Whether a D455 frame will be due one period after the snapshot, once the stack has read the
        frame due at the snapshot (if one is)."""
        cam = self.world.camera
        t, t_ahead = self.snapshot.t_s, self.snapshot.t_s + self.lookahead_steps * self.world.dt
        if cam.due(t):
            return t_ahead >= (np.floor(t / cam.period_s + 1e-9) + 1.0) * cam.period_s - 1e-9
        return cam.due(t_ahead)

    def _advance(self, render_ahead: bool) -> Future[_RenderedAhead] | None:
        """Integrate one period; with ``render_ahead``, then copy the state reached and start rendering
        its D455 image on the render thread (the render's future)."""
        self.world.advance_steps(self.lookahead_steps)
        if not render_ahead or self._renderer is None:
            return None
        k = self._render_slot
        self._render_slot = 1 - k
        job = self._render_jobs[k]
        if job is not None:
            wait_futures([job])  # that copy's render is done before the copy is overwritten
        state = self._render_states[k]
        mujoco.mj_copyData(state, self.world.model, self.world.data)
        nodes = [w.nodes_world for w in self.world.wires]
        job = self._renderer.submit(self._render, state, nodes)
        self._render_jobs[k] = job
        return job

    def _render(self, data: mujoco.MjData, wire_nodes_world: list[NDArray[np.float64]]) -> _RenderedAhead:
        """The D455 image of ``data`` with the wires (on the render thread, with the twin camera made there)
        and the key of the scene it drew."""
        if self._twin is None:
            self._twin = self.world.camera.twin()
        raw = self.world.render_camera_raw(data, wire_nodes_world, camera=self._twin)
        return raw, _scene_key(data, wire_nodes_world)

    def _camera_frame(self) -> RgbdFrame | None:
        """The D455 frame due at the snapshot's instant (else None): the image rendered ahead when it
        drew the snapshot's scene, else rendered now from the snapshot; noise and pose drawn now."""
        snap = self.snapshot
        if not self.world.camera.due(snap.t_s):
            return None
        job, self._rendered_ahead = self._rendered_ahead, None
        raw = None
        if job is not None:
            ahead = job.result()
            if ahead[0].timestamp_s == float(snap.data.time):
                key = _scene_key(snap.data, snap.wire_nodes_world)
                if all(np.array_equal(a, b) for a, b in zip(ahead[1], key, strict=True)):
                    raw = ahead[0]
        if raw is None:
            raw = self.world.render_camera_raw(snap.data, snap.wire_nodes_world)
        else:
            self.frames_rendered_ahead += 1
        self._wants_frames = True
        return self.world.finish_camera_frame(raw, snap.T_world_cubix_true, snap.T_world_cubix_t265)

    def close(self) -> None:
        """Join the physics thread (the world then stands at the snapshot + one period, or at the snapshot
        when the physics did not run ahead); idempotent."""
        try:
            if self._ahead is not None:
                self.sync()
        finally:
            if self._executor is not None:
                self._executor.shutdown(wait=True)
                self._executor = None
            if self._renderer is not None:
                twin, self._twin = self._twin, None
                if twin is not None:
                    self._renderer.submit(twin.close).result()  # its GL context is current on that thread
                self._renderer.shutdown(wait=True)
                self._renderer = None

    # -------------------------------------------------------------------------------- the robot
    def T_world_cubix(self) -> NDArray[np.float64]:
        return self.snapshot.T_world_cubix_t265()

    def point_head(self, pan_rad: float, tilt_rad: float) -> None:
        self.command(lambda: self.world.set_pan_tilt(pan_rad, tilt_rad))

    def p_cubix_head(self) -> NDArray[np.float64]:
        return self._p_cubix_head.copy()

    def set_helipads(self, unfolded: bool) -> None:
        self.command(lambda: set_helipads(self.world.data, self.world.index, unfolded))

    def T_cubix_init(self, i: int) -> NDArray[np.float64]:
        return self._T_cubix_init[i].copy()

    def p_cubix_exit(self, i: int) -> NDArray[np.float64]:
        return self._p_cubix_exit[i].copy()

    def safe_stop(self) -> None:
        """Leave the world safe at once (after joining the integration): drones land, winches hold; the
        commands still queued are dropped (a take-off given before the stop never happens)."""
        self.sync()
        self._pending.clear()
        self.world.safe_stop()


def _scene_key(data: mujoco.MjData, wire_nodes_world: list[NDArray[np.float64]]) -> tuple[NDArray[np.float64], ...]:
    """What a D455 render draws of a state: every geom's, camera's and light's pose and the wires' nodes."""
    return (data.geom_xpos.copy(), data.geom_xmat.copy(), data.cam_xpos.copy(), data.cam_xmat.copy(),
            data.light_xpos.copy(), data.light_xdir.copy(), *[np.array(n, dtype=np.float64) for n in wire_nodes_world])


class SnapshotDroneLink:
    """:class:`~flyanchor.hardware.protocols.DroneLink` for drone ``index``: readings from the rig's
    snapshot, commands queued on the rig. ``min_battery_pct`` [%]: take-off is refused below it."""

    def __init__(self, rig: PipelinedSimRig, index: int, *, min_battery_pct: float = 20.0) -> None:
        if not 0 <= index < len(rig.world.drones):
            raise ValueError(f"index must lie in 0..{len(rig.world.drones) - 1} (drones of the world), got {index!r}")
        self._rig = rig
        self.index = int(index)
        self.name = f"sim{index}"
        self.min_battery_pct = check_in_range("min_battery_pct", min_battery_pct, 0.0, 100.0)

    def connect(self) -> None:
        """Nothing to reach in the simulator."""

    def battery_pct(self) -> float:
        """Battery charge [%] at the snapshot."""
        return self._rig.snapshot.drones[self.index].battery_pct

    def takeoff(self) -> None:
        """Queue the take-off; :class:`TakeoffRefused` (nothing queued) below ``min_battery_pct`` or when
        the drone is not landed."""
        d = self._rig.snapshot.drones[self.index]
        if d.battery_pct < self.min_battery_pct:
            raise TakeoffRefused(f"{self.name}: battery {d.battery_pct:.0f} % is below the configured minimum {self.min_battery_pct:g} %")
        if d.mode != "landed":
            raise TakeoffRefused(f"{self.name}: the simulated drone refused take-off (mode {d.mode})")
        self._rig.command(lambda: self._rig.world.takeoff(self.index))

    def land(self) -> None:
        """Queue a landing where it is (no-op when not flying)."""
        self._rig.command(lambda: self._rig.world.land(self.index))

    def emergency(self) -> None:
        """Queue motors off."""
        self._rig.command(lambda: self._rig.world.drones[self.index].emergency())

    def send_rc(self, a: int, b: int, c: int, d: int) -> None:
        """Queue a Tello rc (a right, b forward, c up, d clockwise yaw; integers -100..100, checked now)."""
        rc = check_rc(a, b, c, d)
        self._rig.command(lambda: self._rig.world.rc(self.index, *rc))

    def odometry(self) -> OdomReading:
        """The drone's VO at the snapshot, in its odom frame, with fresh white noise."""
        p, v, yaw = self._rig.snapshot.odometry(self.index)
        return OdomReading(p, np.asarray(v, dtype=np.float64), float(yaw), self._rig.snapshot.t_s)

    @property
    def is_flying(self) -> bool:
        """True while taking off or flying at the snapshot."""
        return self._rig.snapshot.drones[self.index].mode in _FLYING

    def close(self) -> None:
        """Queue a landing if flying."""
        if self.is_flying:
            self.land()


class SnapshotWinchDrive:
    """:class:`~flyanchor.hardware.protocols.WinchDrive` for winch ``index``: the reading of the rig's
    snapshot, commands queued on the rig."""

    def __init__(self, rig: PipelinedSimRig, index: int) -> None:
        if not 0 <= index < len(rig.world.winches):
            raise ValueError(f"index must lie in 0..{len(rig.world.winches) - 1} (winches of the world), got {index!r}")
        self._rig = rig
        self.index = int(index)

    def command_length(self, target_m: float, speed_mps: float) -> None:
        """Queue: go to paid-out length ``target_m`` [m] at ≤ ``speed_mps`` [m/s]."""
        self._rig.command(lambda: self._rig.world.winch_command(self.index, target_m, speed_mps))

    def hold(self) -> None:
        """Queue: hold the length."""
        self._rig.command(lambda: self._rig.world.winch_hold(self.index))

    def read(self) -> WinchState:
        """(paid_out_m [m], tension_n [N]) at the snapshot."""
        r = self._rig.snapshot.winches[self.index]
        return WinchState(float(r.paid_out_m), float(r.tension_n))
