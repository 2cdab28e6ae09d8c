"""Simulated implementations of the device protocols (:mod:`flyanchor.hardware.protocols`): thin
adapters over :class:`SimWorld`'s stack-facing sensors and commands (never its truth).

The caller steps the world (``world.step()`` / ``world.advance()``); these adapters never block
waiting for simulated time, so ``SimDroneLink.takeoff()`` returns as soon as the drone accepted it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from flyanchor.hardware.protocols import TakeoffRefused, check_rc
from flyanchor.hardware.winch import LimitedWinch
from flyanchor.sensors import CameraIntrinsics, OdomReading, RgbdFrame, WinchState
from flyanchor.sim.world import SimWorld
from flyanchor.validate import check_in_range

__all__ = ["SimDroneLink", "SimRgbdSource", "SimWinchDrive", "make_sim_winch_drives"]


class SimRgbdSource:
    """:class:`~flyanchor.hardware.protocols.RgbdSource` over ``world.camera_frame()`` (or ``frames``, a
    callable with the same contract, e.g. a snapshot's ``camera_frame``).

    ``read()`` returns a frame when one is due at the world's current time (camera rate), else None.
    ``T_world_camera`` is the pose CubiX itself knows (T265-based), as the world reports it. The depth
    is float [m], not quantised: ``depth_scale_m`` is None.
    """

    def __init__(self, world: SimWorld, frames: Callable[[], RgbdFrame | None] | None = None) -> None:
        self.world = world
        self._frames = frames if frames is not None else world.camera_frame
        self._running = False

    def start(self) -> None:
        """Start delivering frames."""
        self._running = True

    def stop(self) -> None:
        """Stop delivering frames (``read()`` returns None)."""
        self._running = False

    def read(self) -> RgbdFrame | None:
        """The frame due at the world's current time, or None."""
        return self._frames() if self._running else None

    @property
    def intrinsics(self) -> CameraIntrinsics:
        """Pinhole intrinsics [px] of the rendered (aligned) images."""
        return self.world.camera.intrinsics

    @property
    def depth_scale_m(self) -> float | None:
        """None: simulated depth is float metres, not raw units."""
        return None


class SimDroneLink:
    """:class:`~flyanchor.hardware.protocols.DroneLink` for drone ``index`` of ``world``.

    ``min_battery_pct`` [%]: take-off is refused below it (the link's own check, before the drone's).
    """

    def __init__(self, world: SimWorld, index: int, *, name: str | None = None, min_battery_pct: float = 20.0) -> None:
        if not 0 <= index < len(world.drones):
            raise ValueError(f"index must lie in 0..{len(world.drones) - 1} (drones of the world), got {index!r}")
        self.world = world
        self.index = int(index)
        self.name = name or f"sim{index}"
        self.min_battery_pct = check_in_range("min_battery_pct", min_battery_pct, 0.0, 100.0)
        self._connected = False
        self._closed = False

    @property
    def _drone(self):  # noqa: ANN202 - the TelloDrone
        return self.world.drones[self.index]

    def connect(self) -> None:
        """Nothing to reach in the simulator; marks the link connected."""
        self._connected = True

    def battery_pct(self) -> float:
        """Battery charge [%]."""
        return float(self._drone.battery_pct)

    def takeoff(self) -> None:
        """Start take-off (releases the helipad dock). :class:`TakeoffRefused` below ``min_battery_pct``
        or when the drone refuses."""
        bat = self.battery_pct()
        if bat < self.min_battery_pct:
            raise TakeoffRefused(f"{self.name}: battery {bat:.0f} % is below the configured minimum {self.min_battery_pct:g} %")
        if not self.world.takeoff(self.index):
            raise TakeoffRefused(f"{self.name}: the simulated drone refused take-off (mode {self._drone.mode})")

    def land(self) -> None:
        """Start landing where it is (no-op when not flying)."""
        self.world.land(self.index)

    def emergency(self) -> None:
        """Motors off at once."""
        self._drone.emergency()

    def send_rc(self, a: int, b: int, c: int, d: int) -> None:
        """Tello rc (a right, b forward, c up, d clockwise yaw; integers -100..100)."""
        self.world.rc(self.index, *check_rc(a, b, c, d))

    def odometry(self) -> OdomReading:
        """The drone's VO in its odom frame: (p_odom [m], v_odom [m/s], yaw_odom [rad], t_s [s; simulated])."""
        m = self.world.drone_odometry(self.index)
        return OdomReading(np.asarray(m.p_odom, dtype=np.float64), np.asarray(m.v_odom, dtype=np.float64), float(m.yaw_odom),
                           float(m.t_s))

    @property
    def is_flying(self) -> bool:
        """True while taking off or flying."""
        return self._drone.mode in ("taking_off", "flying")

    def close(self) -> None:
        """Land if flying; idempotent."""
        if self.is_flying:
            self.land()
        self._closed = True


class SimWinchDrive:
    """:class:`~flyanchor.hardware.protocols.WinchDrive` for winch ``index`` of ``world``.

    Wrap it in :class:`flyanchor.hardware.winch.LimitedWinch` to enforce the software limits.
    """

    def __init__(self, world: SimWorld, index: int) -> None:
        if not 0 <= index < len(world.winches):
            raise ValueError(f"index must lie in 0..{len(world.winches) - 1} (winches of the world), got {index!r}")
        self.world = world
        self.index = int(index)

    def command_length(self, target_m: float, speed_mps: float) -> None:
        """Go to paid-out length ``target_m`` [m] at ≤ ``speed_mps`` [m/s]."""
        self.world.winch_command(self.index, target_m, speed_mps)

    def hold(self) -> None:
        """Hold the current length."""
        self.world.winch_hold(self.index)

    def read(self) -> WinchState:
        """(paid_out_m [m], tension_n [N])."""
        r = self.world.winch_reading(self.index)
        return WinchState(float(r.paid_out_m), float(r.tension_n))


def make_sim_winch_drives(config: Any, world: SimWorld) -> list[LimitedWinch]:
    """The limited winch drives of a hardware config (:class:`~flyanchor.hardware.config.HardwareConfig`)
    whose ``winches.backend`` is ``sim``: ``world``'s winches, one per configured exit, in the order of
    ``config.winches.exits``, each wrapped in :class:`~flyanchor.hardware.winch.LimitedWinch`.

    ValueError for another back-end or more exits than the world has winches.
    """
    w = config.winches
    if w.backend != "sim":
        raise ValueError(f"winches.backend must be 'sim' for the simulator's winches, got {w.backend!r}")
    if len(w.exits) > len(world.winches):
        raise ValueError(f"winches.exits lists {len(w.exits)} exits but the simulated world has {len(world.winches)} winches")
    return [LimitedWinch(SimWinchDrive(world, i), config.limits.winch, e.name) for i, e in enumerate(w.exits)]
