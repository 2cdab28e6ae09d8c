"""The real robot as the mission sees it: :class:`HardwareRig` implements
:class:`flyanchor.mission.rig.Rig` over devices named by a hardware registry
(:class:`~flyanchor.hardware.config.HardwareConfig`).

Devices
-------
* camera — :class:`~flyanchor.hardware.realsense.RealSenseD455Source` (``camera`` entry), polled
  without blocking the control loop; every frame's ``T_world_camera`` is
  ``T_world_cubix · T_cubix_camera(pan, tilt)`` (:func:`T_cubix_camera_at`) at the head's current angles.
* drones — one :class:`~flyanchor.hardware.tello.TelloLink` per ``drones`` entry, each wrapped in a
  :class:`GuardedDroneLink` (rc speed limits, take-off bookkeeping, odometry-based position estimate).
  TelloLink re-sends the latest rc command at ``network.rc_rate_hz`` (≥ 10 Hz) from its own thread and
  replaces a command older than 1 s by hover, so :meth:`HardwareRig.wait` only sleeps.
* winches — one :class:`~flyanchor.hardware.winch.LimitedWinch` per drone (its ``winch_exit``), from the
  configured back-end; CubiX's winch protocol is not public, so without an installed back-end the rig
  refuses with "no winch driver configured".
* pan-tilt head, helipad drive, pose source — the small protocols
  :class:`~flyanchor.hardware.protocols.PanTiltHead`, :class:`~flyanchor.hardware.protocols.HelipadDrive`,
  :class:`~flyanchor.hardware.protocols.PoseSource`, made by the back-ends the config names
  (:mod:`flyanchor.hardware.backends`); built in: ``helipad_drive: manual``
  (:class:`~flyanchor.hardware.backends.ManualHelipads`) and ``pose_source: static``
  (:class:`~flyanchor.hardware.backends.StaticPose`). Tests and integrators may inject any of them.

Geometry (all from the config, CubiX body frame): ``T_cubix_init(i)`` = pose of drone i's helipad,
``p_cubix_exit(i)`` = its winch exit, ``p_cubix_head()`` = ``head.pivot_xyz``.

Safety
------
* Every :meth:`HardwareRig.wait` (and every command that moves something: head, helipads, take-off)
  checks each airborne drone's position estimate ``T_world_init · p_odom`` [m; world] (its helipad
  frame at take-off times its odometry) against ``limits.geofence_world``, the age of its state
  stream, and the callables in :attr:`HardwareRig.guards` (e.g. the mission's EKF estimates and
  planned waypoints); a violation raises :class:`SafetyAbort`, which ends the mission through the
  runner's ``finally`` (:meth:`HardwareRig.safe_stop`: every drone lands) and becomes the run's failure.
* :meth:`HardwareRig.safe_stop` holds every winch, then lands every drone that was sent a take-off
  (all in parallel), with Ctrl-C deferred meanwhile (main thread).
"""

from __future__ import annotations

import contextlib
import logging
import math
import signal
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from flyanchor.anchor_control.pid import PidConfig
from flyanchor.frames import make_transform
from flyanchor.hardware.backends import ManualHelipads, StaticPose, make_device
from flyanchor.hardware.config import HardwareConfig
from flyanchor.hardware.protocols import (DroneLink, DroneLinkError, HelipadDrive, PanTiltHead, PoseSource, RgbdSource,
                                          TakeoffRefused, WinchDrive, check_rc)
from flyanchor.hardware.winch import LimitedWinch, hold_all, make_winch_drives
from flyanchor.mission.errors import PhaseFailure
from flyanchor.sensors import OdomReading
from flyanchor.validate import check_positive, check_transform

__all__ = [
    "GuardedDroneLink",
    "SafetyAbort",
    "HardwareRig",
    "T_cubix_camera_at",
    "rc_limits_from_config",
]

LOG = logging.getLogger(__name__)


class SafetyAbort(RuntimeError):
    """A safety check stopped the mission (``phase`` "geofence" or "link", ``anchor`` index, ``reason``).

    Deliberately not a :class:`~flyanchor.mission.errors.PhaseFailure`: it leaves the runner through its
    ``finally`` (safe stop) without any phase reinterpreting it, and
    :func:`flyanchor.mission.hardware_run.run_hardware_mission` reports it as the run's failure."""

    def __init__(self, phase: str, anchor: int | None, reason: str) -> None:
        super().__init__(f"{phase} (anchor {anchor}): {reason}")
        self.phase, self.anchor, self.reason = phase, anchor, reason


def T_cubix_camera_at(T_cubix_camera0: NDArray[np.float64], p_cubix_pivot: NDArray[np.float64],
                      pan_rad: float, tilt_rad: float) -> NDArray[np.float64]:
    """Camera optical frame in CubiX's body frame (4, 4) at head angles ``pan_rad``, ``tilt_rad`` [rad].

    ``T_cubix_camera0`` (4, 4): the mount at zero pan/tilt; ``p_cubix_pivot`` (3,) [m]: the pan/tilt
    axes intersection. The head rotates the mount about the pivot by ``Rz(pan) · Ry(−tilt)`` (pan about
    CubiX z, then tilt about the panned −y axis: positive tilt raises a camera looking along +x).
    """
    p = np.asarray(p_cubix_pivot, dtype=np.float64)
    R = Rotation.from_euler("z", float(pan_rad)) * Rotation.from_euler("y", -float(tilt_rad))
    return make_transform(R, p - R.apply(p)) @ np.asarray(T_cubix_camera0, dtype=np.float64)


def rc_limits_from_config(config: HardwareConfig, pid: PidConfig) -> tuple[int, int, int]:
    """Largest rc magnitudes ``(horizontal (a, b) norm, vertical c, yaw d)`` [rc units] that keep the
    drone within ``limits.max_horizontal_speed_mps`` / ``max_vertical_speed_mps`` / ``max_yaw_rate_deg_s``
    given the PID's rc calibration (``v_at_rc100_mps``, ``yaw_rate_at_rc100_rad_s``). ValueError naming
    the limit if it allows less than rc 1."""
    lim = config.limits
    out = []
    for name, value, full in (("limits.max_horizontal_speed_mps", lim.max_horizontal_speed_mps, pid.v_at_rc100_mps),
                              ("limits.max_vertical_speed_mps", lim.max_vertical_speed_mps, pid.v_at_rc100_mps),
                              ("limits.max_yaw_rate_deg_s", math.radians(lim.max_yaw_rate_deg_s), pid.yaw_rate_at_rc100_rad_s)):
        rc = min(100, int(math.floor(100.0 * value / full + 1e-9)))
        if rc < 1:
            raise ValueError(f"{name} = {value!r} is below rc 1 at the PID calibration (rc 100 = {full:g})")
        out.append(rc)
    return out[0], out[1], out[2]


# ---------------------------------------------------------------------------------- drone wrapper
class GuardedDroneLink:
    """The :class:`~flyanchor.hardware.protocols.DroneLink` the mission gets for drone ``index``: it
    forwards to ``inner`` (a TelloLink) and adds

    * rc speed limits ``rc_limits`` = (horizontal norm of (a, b), |c|, |d|) [rc units]: larger commands
      are scaled down (a, b together, keeping the direction) and counted in :attr:`rc_limited`;
    * ``before_move()`` (the rig's safety checks) before take-off;
    * take-off bookkeeping: :attr:`airborne` is True from the moment a take-off is attempted until a
      landing is acknowledged or the motors are cut, so :meth:`HardwareRig.safe_stop` also lands a drone
      whose take-off was interrupted; :attr:`T_world_init` (4, 4) is its helipad frame at take-off;
    * take-off errors as :class:`~flyanchor.mission.errors.PhaseFailure` ("takeoff", index, reason).
    """

    def __init__(self, inner: DroneLink, index: int, *, T_world_init: Callable[[], NDArray[np.float64]],
                 before_move: Callable[[], None], rc_limits: tuple[int, int, int]) -> None:
        self.inner = inner
        self.index = int(index)
        self._T_world_init = T_world_init
        self._before_move = before_move
        self.rc_limits = tuple(int(v) for v in rc_limits)
        self.rc_limited = 0
        self.airborne = False
        self.motors_off = False
        self.T_world_init: NDArray[np.float64] | None = None

    @property
    def name(self) -> str:
        """The drone's name from the registry."""
        return str(self.inner.name)

    def connect(self) -> None:
        """Reach the drone (moves nothing)."""
        self.inner.connect()

    def battery_pct(self) -> float:
        """Battery charge [%]."""
        return self.inner.battery_pct()

    def takeoff(self) -> None:
        """Safety checks, then take off; PhaseFailure on refusal or a link error."""
        self._before_move()
        self.T_world_init = np.asarray(self._T_world_init(), dtype=np.float64)
        self.airborne, self.motors_off = True, False
        try:
            self.inner.takeoff()
        except TakeoffRefused as exc:
            self.airborne = bool(self.inner.is_flying)
            raise PhaseFailure("takeoff", self.index, str(exc)) from exc
        except DroneLinkError as exc:  # it may be up: stays airborne, safe_stop lands it
            raise PhaseFailure("takeoff", self.index, str(exc)) from exc

    def land(self) -> None:
        """Land; :attr:`airborne` clears once the landing is acknowledged."""
        self.inner.land()
        self.airborne = False

    def emergency(self) -> None:
        """Cut the motors (the mission does this to a locked anchor)."""
        self.inner.emergency()
        self.airborne, self.motors_off = False, True

    def send_rc(self, a: int, b: int, c: int, d: int) -> None:
        """Tello rc (integers −100..100; ValueError names the channel), limited to :attr:`rc_limits`."""
        a, b, c, d = check_rc(a, b, c, d)
        h_max, v_max, y_max = self.rc_limits
        limited = False
        n = math.hypot(a, b)
        if n > h_max:
            s = h_max / n
            a, b = int(a * s), int(b * s)  # truncation keeps the norm within the limit
            limited = True
        if abs(c) > v_max:
            c, limited = int(math.copysign(v_max, c)), True
        if abs(d) > y_max:
            d, limited = int(math.copysign(y_max, d)), True
        self.rc_limited += int(limited)
        self.inner.send_rc(a, b, c, d)

    def odometry(self) -> OdomReading:
        """(p_odom [m], v_odom [m/s], yaw_odom [rad]) in the drone's odom frame."""
        return self.inner.odometry()

    @property
    def is_flying(self) -> bool:
        """True between an acknowledged take-off and a landing / emergency."""
        return bool(self.inner.is_flying)

    def close(self) -> None:
        """Close the link (it lands first if flying)."""
        self.inner.close()

    def p_world_estimate(self) -> NDArray[np.float64] | None:
        """Dead-reckoned position (3,) [m; world]: ``T_world_init · p_odom`` (odometry from the helipad
        frame at take-off; drifts), or None before take-off / without a state."""
        if self.T_world_init is None:
            return None
        try:
            p = np.asarray(self.inner.odometry().p_odom, dtype=np.float64)
        except DroneLinkError:
            return None
        return (self.T_world_init @ np.append(p, 1.0))[:3]


@contextlib.contextmanager
def _sigint_deferred(log: Callable[[str], None]) -> Iterator[None]:
    """Ctrl-C is logged, not raised, inside the block (main thread only), so landing is not cut short."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def _note(signum: int, frame: Any) -> None:
        log("Ctrl-C ignored while the robot is being made safe")

    old = signal.signal(signal.SIGINT, _note)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old if old is not None else signal.default_int_handler)


# ---------------------------------------------------------------------------------- the rig
CameraFactory = Callable[[Callable[[float], NDArray[np.float64]]], RgbdSource]


class HardwareRig:
    """:class:`flyanchor.mission.rig.Rig` over the devices of ``config`` (see the module docstring).

    Construction contacts nothing: it validates the config for a mission and builds the device objects
    (ValueError naming the field: a missing ``head`` / ``camera`` / ``helipad_drive`` / ``pose_source``
    section, a drone without ``winch_exit``, "no winch driver configured", "no pan-tilt head driver
    configured", ...). :meth:`open` reaches the devices (still moving nothing), :meth:`close` releases them.

    Injection (tests, integrators): ``camera_factory(pose_provider) -> RgbdSource`` where
    ``pose_provider(t_s) -> T_world_camera`` (4, 4); ``links`` (one DroneLink per ``drones`` entry,
    instead of TelloLinks); ``link_options`` (extra TelloLink keyword arguments, e.g. ``clock``,
    ``bind_host``); ``winch_drives`` (one WinchDrive per ``winches.exits`` entry, instead of the
    back-end); ``head``, ``helipads``, ``pose`` (instead of the configured back-ends). ``pid``: the
    stack's PID settings (its rc calibration converts the speed limits). ``clock`` [s] is the rig's time
    base (default ``time.monotonic``; tests pass the emulator's simulated clock) and ``sleep`` how to
    pass wall time; ``state_timeout_s`` [s]: a flying drone whose state stream is older aborts the phase.
    """

    def __init__(self, config: HardwareConfig, *, pid: PidConfig | None = None,
                 camera_factory: CameraFactory | None = None, links: Sequence[DroneLink] | None = None,
                 link_options: Mapping[str, Any] | None = None, winch_drives: Sequence[WinchDrive] | None = None,
                 head: PanTiltHead | None = None, helipads: HelipadDrive | None = None, pose: PoseSource | None = None,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep,
                 state_timeout_s: float = 2.0, poll_s: float = 0.005) -> None:
        self.config = config
        self.pid = pid or PidConfig()
        self._clock, self._sleep = clock, sleep
        self.state_timeout_s = check_positive("state_timeout_s", state_timeout_s)
        self.poll_s = check_positive("poll_s", poll_s)
        #: Callbacks run after every :meth:`wait` (recording); they may raise to abort.
        self.on_wait: list[Callable[[], None]] = []
        #: Safety checks run after every :meth:`wait` and before every move; raise SafetyAbort to abort.
        self.guards: list[Callable[[], None]] = []
        #: What the rig did for safety, one line each (into the report).
        self.events: list[str] = []
        self.head_clamped = 0
        self._opened = False

        # --- geometry (CubiX body frame) ---------------------------------------------------------
        if config.camera is None:
            raise ValueError("camera: run --hardware needs the camera entry (the D455 and its mount T_cubix_camera); it is null")
        if config.head is None:
            raise ValueError("head: run --hardware needs a 'head' section (backend, pivot_xyz, pan/tilt limits)")
        self._T_cubix_camera0 = config.camera.T_cubix_camera.transform()
        self._p_cubix_head = np.asarray(config.head.pivot_xyz, dtype=np.float64)
        exits = {e.name: k for k, e in enumerate(config.winches.exits)}
        self._exit_index: list[int] = []
        for i, d in enumerate(config.drones):
            if d.winch_exit is None:
                raise ValueError(f"drones[{i}].winch_exit: drone {d.name!r} has no winch exit; the mission needs one wire per drone")
            self._exit_index.append(exits[d.winch_exit])
        self._T_cubix_init = [config.helipads[d.helipad].transform() for d in config.drones]
        self._p_cubix_exit = [np.asarray(config.winches.exits[k].xyz, dtype=np.float64) for k in self._exit_index]
        self._rc_limits = rc_limits_from_config(config, self.pid)
        self.geofence = config.limits.geofence_world

        # --- winches ------------------------------------------------------------------------------
        backend = config.winches.backend
        if winch_drives is not None:
            if len(winch_drives) != len(config.winches.exits):
                raise ValueError(f"winch_drives: one drive per winches.exits entry ({len(config.winches.exits)}), got {len(winch_drives)}")
            self.all_winches = [LimitedWinch(w, config.limits.winch, e.name) for w, e in zip(winch_drives, config.winches.exits)]
        elif backend in ("none", "sim"):
            why = "a session without winches" if backend == "none" else "the simulator's winches, not hardware"
            raise ValueError(f"no winch driver configured: winches.backend = {backend!r} ({why}); the mission needs CubiX's "
                             "winches: install and name a winch back-end (see flyanchor/hardware/README.md)")
        else:
            try:
                self.all_winches = make_winch_drives(config)
            except ValueError as exc:
                raise ValueError(f"no winch driver configured: {exc}") from exc
        self.winches: list[LimitedWinch] = [self.all_winches[k] for k in self._exit_index]

        # --- head, helipads, pose -----------------------------------------------------------------
        self.head: PanTiltHead = head if head is not None else make_device("head", config.head, config)
        if not isinstance(self.head, PanTiltHead):
            raise ValueError(f"head: the driver {type(self.head).__name__} does not implement PanTiltHead (point, angles)")
        if helipads is not None:
            self.helipad_drive: HelipadDrive = helipads
        elif config.helipad_drive is None:
            raise ValueError("helipad_drive: run --hardware needs a 'helipad_drive' section (backend: manual or a driver)")
        elif config.helipad_drive.backend == "manual":
            self.helipad_drive = ManualHelipads()
        else:
            self.helipad_drive = make_device("helipad_drive", config.helipad_drive, config)
        if not isinstance(self.helipad_drive, HelipadDrive):
            raise ValueError(f"helipad_drive: the driver {type(self.helipad_drive).__name__} does not implement HelipadDrive")
        if pose is not None:
            self.pose_source: PoseSource = pose
        elif config.pose_source is None:
            raise ValueError("pose_source: run --hardware needs a 'pose_source' section (backend: static with T_world_cubix, or a V-SLAM driver)")
        elif config.pose_source.backend == "static":
            assert config.pose_source.T_world_cubix is not None  # the config validator requires it
            self.pose_source = StaticPose(config.pose_source.T_world_cubix.transform())
        else:
            self.pose_source = make_device("pose_source", config.pose_source, config)
        if not isinstance(self.pose_source, PoseSource):
            raise ValueError(f"pose_source: the driver {type(self.pose_source).__name__} does not implement PoseSource")
        self._head_cmd = (0.0, 0.0)

        # --- camera -------------------------------------------------------------------------------
        if camera_factory is not None:
            self.camera: RgbdSource = camera_factory(self.T_world_camera_at)
        else:
            from flyanchor.hardware.realsense import RealSenseD455Source

            c = config.camera
            self.camera = RealSenseD455Source(c.serial, c.width, c.height, c.fps, align_to=c.align_to,
                                              pose_provider=self.T_world_camera_at, timeout_ms=5)

        # --- drones -------------------------------------------------------------------------------
        if links is not None:
            if len(links) != len(config.drones):
                raise ValueError(f"links: one DroneLink per drones entry ({len(config.drones)}), got {len(links)}")
            inner = list(links)
        else:
            from flyanchor.hardware.tello import ManoeuvreGate, TelloLink

            net = config.network
            opts = {"gate": ManoeuvreGate(), **(link_options or {})}  # one gate: a take-off pauses every deadman
            inner = [TelloLink(d.address, name=d.name, state_port=net.state_port, allowed_addresses=config.addresses(),
                               rc_rate_hz=net.rc_rate_hz, deadman_s=net.deadman_s,
                               min_battery_pct=config.limits.battery_min_pct,
                               command_timeout_s=net.command_timeout_s, retries=net.retries,
                               connect_timeout_s=net.connect_timeout_s, **opts) for d in config.drones]
        self.drones: list[GuardedDroneLink] = [
            GuardedDroneLink(link, i, T_world_init=lambda i=i: self.T_world_cubix() @ self._T_cubix_init[i],
                             before_move=self._before_move, rc_limits=self._rc_limits)
            for i, link in enumerate(inner)]
        self._t0 = float(self._clock())

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        """Check the helipads against the geofence, connect every drone, start the camera, read every
        winch. Moves nothing. ValueError (helipad outside the geofence), DroneLinkError, RuntimeError."""
        T_wc = self.T_world_cubix()
        for i, d in enumerate(self.config.drones):
            p = (T_wc @ self._T_cubix_init[i])[:3, 3]
            if not self.geofence.contains(p):
                raise ValueError(f"helipads[{d.helipad}] (drone {d.name!r}) at {np.round(p, 3).tolist()} m [world] is outside "
                                 f"limits.geofence_world {list(self.geofence.min_xyz)}..{list(self.geofence.max_xyz)} m")
        for link in self.drones:
            link.connect()
        self.camera.start()
        for w in self.all_winches:
            w.read()
        self._opened = True

    def preflight(self) -> dict[str, Any]:
        """Battery of every drone, every winch's reading and fault, the head angles; ``problems`` lists
        what forbids a start (battery below ``limits.battery_min_pct``, a winch fault)."""
        problems: list[str] = []
        drones = []
        for d in self.drones:
            bat = float(d.battery_pct())
            drones.append({"name": d.name, "battery_pct": bat})
            if bat < self.config.limits.battery_min_pct:
                problems.append(f"drone {d.name}: battery {bat:.0f} % is below limits.battery_min_pct "
                                f"{self.config.limits.battery_min_pct:g} %")
        winches = []
        for w in self.all_winches:
            paid, tension = w.read()
            winches.append({"exit": w.name, "paid_out_m": float(paid), "tension_n": float(tension), "fault": w.fault})
            if w.fault is not None:
                problems.append(w.fault)
        pan, tilt = self.head.angles()
        return {"drones": drones, "winches": winches, "head_rad": [float(pan), float(tilt)], "problems": problems}

    def close(self) -> None:
        """Make safe if anything is airborne, close the links, stop the camera, close the devices that
        have ``close()``; errors are logged in :attr:`events`, never raised."""
        if any(d.airborne or d.is_flying for d in self.drones):
            self.safe_stop()
        for d in self.drones:
            try:
                d.close()
            except Exception as exc:
                self._log(f"{d.name}: close failed: {exc}")
        with contextlib.suppress(Exception):
            self.camera.stop()
        for dev in (self.head, self.helipad_drive, self.pose_source, *self.all_winches):
            close = getattr(dev, "close", None) if not isinstance(dev, LimitedWinch) else getattr(dev.inner, "close", None)
            if callable(close):
                try:
                    close()
                except Exception as exc:
                    self._log(f"{type(dev).__name__}: close failed: {exc}")
        self._opened = False

    def __enter__(self) -> "HardwareRig":
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _log(self, line: str) -> None:
        self.events.append(line)
        LOG.warning("%s", line)

    # ------------------------------------------------------------------ Rig protocol
    @property
    def time_s(self) -> float:
        """Rig time [s] since construction, on ``clock``."""
        return float(self._clock()) - self._t0

    def wait(self, dt_s: float) -> None:
        """Let ``dt_s`` [s] of rig time pass (sleeping; the TelloLinks keep streaming rc meanwhile), then
        run :attr:`on_wait` and the safety checks. RuntimeError if the clock stalls (advances less than
        ``dt_s`` in ``10·dt_s + 2`` s of wall time)."""
        dt = float(dt_s)
        if not (math.isfinite(dt) and dt >= 0.0):
            raise ValueError(f"dt_s must be a finite duration >= 0 [s], got {dt_s!r}")
        t_end = float(self._clock()) + dt
        wall_limit = time.monotonic() + 10.0 * dt + 2.0
        while True:
            remaining = t_end - float(self._clock())
            if remaining <= 0.0:
                break
            if time.monotonic() > wall_limit:
                raise RuntimeError(f"the rig clock advanced less than {dt:g} s in {10.0 * dt + 2.0:g} s of wall time (stalled)")
            self._sleep(min(remaining, self.poll_s))
        for callback in self.on_wait:
            callback()
        self._check()

    def T_world_cubix(self) -> NDArray[np.float64]:
        """CubiX's pose (4, 4) [world] from the pose source; RuntimeError if it is not a rigid transform."""
        T = self.pose_source.T_world_cubix()
        try:
            return check_transform("T_world_cubix", np.asarray(T, dtype=np.float64))
        except ValueError as exc:
            raise RuntimeError(f"pose source {type(self.pose_source).__name__} gave an invalid pose: {exc}") from exc

    def T_world_camera_at(self, t_s: float | None = None) -> NDArray[np.float64]:
        """Camera optical frame (4, 4) [world] at the head's current angles (latest pose; ``t_s`` [s],
        the frame's device time, is accepted for the camera's pose provider and not used)."""
        pan, tilt = self.head.angles()
        return self.T_world_cubix() @ T_cubix_camera_at(self._T_cubix_camera0, self._p_cubix_head, pan, tilt)

    def point_head(self, pan_rad: float, tilt_rad: float) -> None:
        """Command the head [rad], clamped to ``head.pan_limits_deg`` / ``tilt_limits_deg`` (counted in
        :attr:`head_clamped`); ValueError for a non-finite angle."""
        pan, tilt = float(pan_rad), float(tilt_rad)
        if not (math.isfinite(pan) and math.isfinite(tilt)):
            raise ValueError(f"pan_rad and tilt_rad must be finite, got {pan_rad!r}, {tilt_rad!r}")
        self._before_move()
        h = self.config.head
        assert h is not None
        pc = min(max(pan, math.radians(h.pan_limits_deg[0])), math.radians(h.pan_limits_deg[1]))
        tc = min(max(tilt, math.radians(h.tilt_limits_deg[0])), math.radians(h.tilt_limits_deg[1]))
        if (pc, tc) != (pan, tilt):
            self.head_clamped += 1
        self._head_cmd = (pc, tc)
        self.head.point(pc, tc)

    def p_cubix_head(self) -> NDArray[np.float64]:
        """Pan/tilt axes intersection (3,) [m; CubiX body frame] (``head.pivot_xyz``)."""
        return self._p_cubix_head.copy()

    def set_helipads(self, unfolded: bool) -> None:
        """Fold the helipads out (True) or in, through the helipad drive."""
        self._before_move()
        self.helipad_drive.set_unfolded(bool(unfolded))

    def T_cubix_init(self, i: int) -> NDArray[np.float64]:
        """Drone ``i``'s init frame (4, 4) [CubiX body frame]: its helipad's pose from the config."""
        return self._T_cubix_init[i].copy()

    def p_cubix_exit(self, i: int) -> NDArray[np.float64]:
        """Exit point (3,) [m; CubiX body frame] of drone ``i``'s wire (its ``winch_exit``)."""
        return self._p_cubix_exit[i].copy()

    def safe_stop(self) -> None:
        """Every winch holds, then every drone sent a take-off lands (in parallel); Ctrl-C is deferred
        meanwhile. Failures are logged in :attr:`events`, never raised."""
        with _sigint_deferred(self._log):
            errors = hold_all(self.all_winches)
            for e in errors:
                self._log(e)
            if self.all_winches:
                self.events.append(f"winches hold ({len(self.all_winches) - len(errors)}/{len(self.all_winches)})")
            todo = [d for d in self.drones if d.airborne or d.is_flying]
            threads = [threading.Thread(target=self._land, args=(d,), name=f"land-{d.name}", daemon=True) for d in todo]
            for t in threads:
                t.start()
            for t in threads:
                t.join(60.0)

    def _land(self, d: GuardedDroneLink) -> None:
        for attempt in range(2):
            try:
                d.land()
                self.events.append(f"{d.name}: landed")
                return
            except Exception as exc:
                self._log(f"{d.name}: land attempt {attempt + 1} failed: {exc}")
                time.sleep(0.5)

    # ------------------------------------------------------------------ safety checks
    def _before_move(self) -> None:
        self._check()

    def _check(self) -> None:
        """Geofence of every airborne drone's dead-reckoned position, state-stream age, then :attr:`guards`."""
        for d in self.drones:
            if not d.airborne or d.motors_off:
                continue
            p = d.p_world_estimate()
            if p is not None and not self.geofence.contains(p):
                msg = (f"drone {d.name} estimate {np.round(p, 3).tolist()} m [world] (odometry from its helipad) is outside "
                       f"the geofence {list(self.geofence.min_xyz)}..{list(self.geofence.max_xyz)} m")
                self._log(msg)
                raise SafetyAbort("geofence", d.index, msg)
            age = getattr(d.inner, "state_age_s", None)
            if d.is_flying and isinstance(age, (int, float)) and age > self.state_timeout_s:
                msg = f"drone {d.name}: no state packet for {age:.1f} s (limit {self.state_timeout_s:g} s)"
                self._log(msg)
                raise SafetyAbort("link", d.index, msg)
        for guard in self.guards:
            guard()
