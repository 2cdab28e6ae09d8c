"""Typed device protocols shared by the simulator adapters and the real-hardware drivers.

The mission talks to the robot only through three small protocols:

* :class:`RgbdSource` — an aligned RGB-D camera (the D455 on CubiX's head);
* :class:`DroneLink` — one flying anchor (a Tello EDU), rc units only at this boundary;
* :class:`WinchDrive` — one of CubiX's winches.

CubiX's own body devices besides the winches have smaller protocols, made by the back-ends of
:mod:`flyanchor.hardware.backends`: :class:`PanTiltHead`, :class:`HelipadDrive`, :class:`PoseSource`.

Each protocol is ``runtime_checkable`` (``isinstance`` checks that the members exist) and comes with
a *conformance check* (:func:`check_rgbd_source`, :func:`check_drone_link`,
:func:`check_winch_drive`, or :func:`check_conformance` for any of them) that exercises an instance
the way the mission will — types, shapes, units, argument validation — in the spirit of an
environment checker. The checks never make a drone fly or a winch move beyond holding its length.

Units and frames: SI inside (m, s, rad, N). ``DroneLink.odometry`` is in the drone's own *odom*
frame (x forward, y left, z up at take-off; origin at the take-off point), the frame
:class:`flyanchor.anchor_control.ekf.AnchorEkf` expects. ``RgbdFrame.T_world_camera`` is the optical
frame (x right, y down, z forward) in whatever frame the source was given (world for the mission).
"""

from __future__ import annotations

import math
import time
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from flyanchor.sensors import CameraIntrinsics, OdomReading, RgbdFrame, WinchState

__all__ = [
    "ConformanceError",
    "DroneLink",
    "DroneLinkError",
    "HelipadDrive",
    "OdomReading",
    "PanTiltHead",
    "PoseSource",
    "RgbdSource",
    "TakeoffRefused",
    "WinchDrive",
    "WinchState",
    "check_conformance",
    "check_drone_link",
    "check_rgbd_source",
    "check_winch_drive",
    "check_rc",
]


class DroneLinkError(RuntimeError):
    """A drone did not answer, answered ``error``, or its link is not usable."""


class TakeoffRefused(DroneLinkError):
    """Take-off was refused (battery below the configured minimum, or the drone said ``error``)."""


class ConformanceError(AssertionError):
    """An implementation does not conform to its protocol; the message lists every problem found."""


_RC_CHANNELS = ("a (right)", "b (forward)", "c (up)", "d (clockwise yaw)")


def check_rc(a: Any, b: Any, c: Any, d: Any) -> tuple[int, int, int, int]:
    """Validate a Tello rc command: four integers in -100..100 (a right, b forward, c up, d clockwise yaw).

    ValueError names the channel and the value. Floats are refused (no silent truncation).
    """
    out = []
    for label, v in zip(_RC_CHANNELS, (a, b, c, d)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not -100 <= int(v) <= 100:
            raise ValueError(f"rc {label} must be an integer in -100..100, got {v!r}")
        out.append(int(v))
    return out[0], out[1], out[2], out[3]


@runtime_checkable
class RgbdSource(Protocol):
    """An aligned RGB-D camera.

    ``read()`` returns the next frame if one is available (else None, at once or after a short
    bounded wait): ``rgb`` (H, W, 3) uint8, ``depth_m`` (H, W) float32 z-depth [m] (0 = invalid) on
    the same pixel grid, ``timestamp_s`` [s] (device clock, monotonic within a stream),
    ``T_world_camera`` (4, 4). ``intrinsics`` describe both images (valid after ``start()``).
    ``depth_scale_m`` is the device's depth unit [m per raw unit] (D455: 0.001), i.e. the
    quantisation of ``depth_m``; None when the depth is not quantised (simulator).
    """

    def start(self) -> None: ...

    def stop(self) -> None: ...

    def read(self) -> RgbdFrame | None: ...

    @property
    def intrinsics(self) -> CameraIntrinsics: ...

    @property
    def depth_scale_m(self) -> float | None: ...


@runtime_checkable
class DroneLink(Protocol):
    """One flying anchor.

    * ``connect()`` — reach the drone (raises :class:`DroneLinkError`); moves nothing.
    * ``battery_pct()`` — charge [%], 0..100.
    * ``takeoff()`` — refuses (:class:`TakeoffRefused`) below the configured battery minimum; returns
      once the link has accepted the take-off (a real link blocks until the drone reports it done;
      the simulated link returns at once, the caller steps the world).
    * ``land()``, ``emergency()`` (motors off at once: the drone falls).
    * ``send_rc(a, b, c, d)`` — integers -100..100: right, forward, up, clockwise yaw (Tello rc units,
      the only non-SI values in the stack). A real link keeps re-sending the latest command.
    * ``odometry()`` → :class:`OdomReading` ``(p_odom [m], v_odom [m/s], yaw_odom [rad], t_s [s])`` in the
      drone's odom frame.
    * ``is_flying`` — True between a successful take-off and a landing / emergency.
    * ``close()`` — lands first if flying, then releases the link.
    """

    name: str

    def connect(self) -> None: ...

    def battery_pct(self) -> float: ...

    def takeoff(self) -> None: ...

    def land(self) -> None: ...

    def emergency(self) -> None: ...

    def send_rc(self, a: int, b: int, c: int, d: int) -> None: ...

    def odometry(self) -> OdomReading: ...

    @property
    def is_flying(self) -> bool: ...

    def close(self) -> None: ...


@runtime_checkable
class WinchDrive(Protocol):
    """One winch: ``command_length(target_m [m], speed_mps [m/s])`` pays out or winds toward a
    paid-out length, ``hold()`` keeps the current length, ``read()`` → :class:`WinchState`
    ``(paid_out_m [m], tension_n [N])``."""

    def command_length(self, target_m: float, speed_mps: float) -> None: ...

    def hold(self) -> None: ...

    def read(self) -> WinchState: ...


# ---------------------------------------------------------------------------------- CubiX's body devices
@runtime_checkable
class PanTiltHead(Protocol):
    """CubiX's pan-tilt head. ``point(pan_rad, tilt_rad)`` commands the servos [rad] (pan about CubiX z
    from +x, tilt positive = looking up) and returns at once; ``angles()`` → ``(pan_rad, tilt_rad)``,
    the measured angles if the head reports them, else the last commanded ones."""

    def point(self, pan_rad: float, tilt_rad: float) -> None: ...

    def angles(self) -> tuple[float, float]: ...


@runtime_checkable
class HelipadDrive(Protocol):
    """What folds the helipads: ``set_unfolded(True)`` unfolds them (returns once commanded)."""

    def set_unfolded(self, unfolded: bool) -> None: ...


@runtime_checkable
class PoseSource(Protocol):
    """CubiX's pose: ``T_world_cubix()`` → (4, 4) body frame → world, the latest estimate."""

    def T_world_cubix(self) -> NDArray[np.float64]: ...


# ---------------------------------------------------------------------------------- conformance
def _finite_vector(x: Any, n: int) -> bool:
    a = np.asarray(x, dtype=np.float64)
    return a.shape == (n,) and bool(np.all(np.isfinite(a)))


def _raise(kind: str, obj: object, problems: list[str]) -> None:
    if problems:
        raise ConformanceError(f"{type(obj).__name__} does not conform to {kind}:\n  - " + "\n  - ".join(problems))


def check_rgbd_source(source: object, *, frames: int = 2, timeout_s: float = 5.0, max_reads: int = 10_000,
                      step: Any = None, started: bool = False) -> list[RgbdFrame]:
    """Check that ``source`` conforms to :class:`RgbdSource`; returns the frames it read.

    Starts the source (unless ``started``), reads until ``frames`` frames arrived (at most
    ``max_reads`` calls and ``timeout_s`` [s] wall time; ``step()``, if given, is called between
    reads — e.g. ``world.step`` for a simulated source), checks every frame, stops the source.
    Raises :class:`ConformanceError` listing all problems.
    """
    problems: list[str] = []
    for m in ("start", "stop", "read"):
        if not callable(getattr(source, m, None)):
            _raise("RgbdSource", source, [f"missing method {m}()"])
    src: RgbdSource = source  # type: ignore[assignment]
    got: list[RgbdFrame] = []
    if not started:
        src.start()
    try:
        if not isinstance(source, RgbdSource):  # properties may need a started device
            missing = [m for m in ("intrinsics", "depth_scale_m") if not hasattr(source, m)]
            problems.append(f"missing members {missing} after start()")
            _raise("RgbdSource", source, problems)
        K = src.intrinsics
        if not isinstance(K, CameraIntrinsics):
            problems.append(f"intrinsics must be a CameraIntrinsics, got {type(K).__name__}")
        scale = src.depth_scale_m
        if scale is not None and not (isinstance(scale, (int, float)) and math.isfinite(scale) and 0 < scale < 1):
            problems.append(f"depth_scale_m must be None or a metre-per-unit value in (0, 1), got {scale!r}")
        t_end = time.monotonic() + timeout_s
        reads = 0
        while len(got) < frames and reads < max_reads and time.monotonic() < t_end:
            reads += 1
            f = src.read()
            if f is None:
                if step is not None:
                    step()
                continue
            if not isinstance(f, RgbdFrame):
                problems.append(f"read() must return an RgbdFrame or None, got {type(f).__name__}")
                break
            got.append(f)
        if len(got) < frames:
            problems.append(f"read() gave {len(got)} of {frames} frames in {reads} reads / {timeout_s:g} s")
        for k, f in enumerate(got):
            p = f"frame {k}: "
            if not (isinstance(f.rgb, np.ndarray) and f.rgb.dtype == np.uint8 and f.rgb.ndim == 3 and f.rgb.shape[2] == 3):
                problems.append(p + f"rgb must be (H, W, 3) uint8, got {getattr(f.rgb, 'shape', None)} {getattr(f.rgb, 'dtype', None)}")
            d = f.depth_m
            if not (isinstance(d, np.ndarray) and d.dtype == np.float32 and d.ndim == 2):
                problems.append(p + f"depth_m must be (H, W) float32, got {getattr(d, 'shape', None)} {getattr(d, 'dtype', None)}")
            else:
                if isinstance(K, CameraIntrinsics) and d.shape != K.shape:
                    problems.append(p + f"depth_m shape {d.shape} differs from the intrinsics {K.shape}")
                if f.rgb.shape[:2] != d.shape:
                    problems.append(p + f"rgb {f.rgb.shape[:2]} and depth {d.shape} are not on the same pixel grid")
                if not np.all(np.isfinite(d)) or float(d.min(initial=0.0)) < 0:
                    problems.append(p + "depth_m must be finite and >= 0 (0 = invalid)")
            if not (isinstance(f.timestamp_s, (int, float)) and math.isfinite(f.timestamp_s)):
                problems.append(p + f"timestamp_s must be a finite number [s], got {f.timestamp_s!r}")
            T = np.asarray(f.T_world_camera, dtype=np.float64)
            if T.shape != (4, 4) or not np.allclose(T[3], [0, 0, 0, 1]) or not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6):
                problems.append(p + "T_world_camera must be a (4, 4) rigid transform")
        for k in range(1, len(got)):
            if got[k].timestamp_s < got[k - 1].timestamp_s:
                problems.append(f"timestamps go backwards: {got[k - 1].timestamp_s} then {got[k].timestamp_s}")
    finally:
        if not started:
            src.stop()
    _raise("RgbdSource", source, problems)
    return got


def check_drone_link(link: object, *, connect: bool = True) -> None:
    """Check that ``link`` conforms to :class:`DroneLink` without flying it.

    Connects (unless ``connect=False``), reads the battery and the odometry, checks that rc
    validation refuses out-of-range and non-integer values, and sends one neutral ``rc 0 0 0 0``.
    Raises :class:`ConformanceError` listing all problems.
    """
    problems: list[str] = []
    if not isinstance(link, DroneLink):
        missing = [m for m in ("name", "connect", "battery_pct", "takeoff", "land", "emergency", "send_rc",
                               "odometry", "is_flying", "close") if not hasattr(link, m)]
        _raise("DroneLink", link, [f"missing members {missing}"])
    dl: DroneLink = link  # type: ignore[assignment]
    if connect:
        dl.connect()
    bat = dl.battery_pct()
    if not (isinstance(bat, (int, float)) and 0.0 <= float(bat) <= 100.0):
        problems.append(f"battery_pct() must be a number in 0..100, got {bat!r}")
    odo = dl.odometry()
    if not (hasattr(odo, "p_odom") and hasattr(odo, "v_odom") and hasattr(odo, "yaw_odom")):
        problems.append(f"odometry() must return p_odom, v_odom, yaw_odom, got {odo!r}")
    else:
        if not _finite_vector(odo.p_odom, 3):
            problems.append(f"odometry().p_odom must be a finite (3,) vector [m], got {odo.p_odom!r}")
        if not _finite_vector(odo.v_odom, 3):
            problems.append(f"odometry().v_odom must be a finite (3,) vector [m/s], got {odo.v_odom!r}")
        if not (isinstance(odo.yaw_odom, (int, float)) and -math.pi - 1e-9 <= float(odo.yaw_odom) <= math.pi + 1e-9):
            problems.append(f"odometry().yaw_odom must be an angle in [-pi, pi] [rad], got {odo.yaw_odom!r}")
    for bad in ((101, 0, 0, 0), (0, -101, 0, 0), (0, 0, 0.5, 0), (0, 0, 0, True)):
        try:
            dl.send_rc(*bad)  # type: ignore[arg-type]
        except ValueError:
            continue
        problems.append(f"send_rc{bad} must raise ValueError")
    dl.send_rc(0, 0, 0, 0)
    if not isinstance(dl.is_flying, bool):
        problems.append(f"is_flying must be a bool, got {dl.is_flying!r}")
    if not isinstance(getattr(dl, "name", None), str):
        problems.append("name must be a str")
    _raise("DroneLink", link, problems)


def check_winch_drive(winch: object) -> None:
    """Check that ``winch`` conforms to :class:`WinchDrive`, moving nothing.

    Reads it, commands its current length at a slow speed, holds, reads again. Raises
    :class:`ConformanceError` listing all problems.
    """
    problems: list[str] = []
    if not isinstance(winch, WinchDrive):
        missing = [m for m in ("command_length", "hold", "read") if not hasattr(winch, m)]
        _raise("WinchDrive", winch, [f"missing members {missing}"])
    w: WinchDrive = winch  # type: ignore[assignment]
    r = w.read()
    try:
        paid, tension = r
    except (TypeError, ValueError):
        _raise("WinchDrive", winch, [f"read() must return (paid_out_m, tension_n), got {r!r}"])
    for label, v in (("paid_out_m", paid), ("tension_n", tension)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            problems.append(f"read().{label} must be a finite number >= 0, got {v!r}")
    if not problems:
        w.command_length(float(paid), 0.01)
        w.hold()
        r2 = w.read()
        if abs(float(r2[0]) - float(paid)) > 0.05:
            problems.append(f"commanding the current length moved the winch: {paid} m → {r2[0]} m")
    _raise("WinchDrive", winch, problems)


def check_conformance(obj: object, **kwargs: Any) -> None:
    """Run the conformance check matching ``obj``'s protocol (winch, drone link or RGB-D source)."""
    if isinstance(obj, WinchDrive):
        check_winch_drive(obj, **kwargs)
    elif isinstance(obj, DroneLink):
        check_drone_link(obj, **kwargs)
    elif isinstance(obj, RgbdSource):
        check_rgbd_source(obj, **kwargs)
    else:
        raise ConformanceError(f"{type(obj).__name__} implements none of RgbdSource, DroneLink, WinchDrive")
