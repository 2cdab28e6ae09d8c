"""The robot as the mission sees it: devices behind the hardware protocols plus CubiX's own body.

:class:`Rig` is what :mod:`flyanchor.mission.runner` needs: the RGB-D camera, one drone link and one
winch per anchor (:mod:`flyanchor.hardware.protocols`), the pan-tilt head, the helipads, CubiX's
V-SLAM pose, the robot's own geometry (helipad init frames and wire exits in its body frame, as its
CAD says) and a clock. :class:`~flyanchor.mission.sim_rig.SimRig` implements it over
:class:`~flyanchor.sim.world.SimWorld` in lock-step simulated time;
:class:`~flyanchor.mission.hardware_rig.HardwareRig` implements the same protocol over real devices.
This module imports no simulator and no device driver.
"""

from __future__ import annotations

import math
from typing import Protocol, Sequence

import numpy as np
from numpy.typing import NDArray

from flyanchor.frames import invert_transform
from flyanchor.hardware.protocols import DroneLink, RgbdSource, WinchDrive


class Rig(Protocol):
    """Everything the mission may use. Poses: ``T_world_cubix`` from V-SLAM, geometry in CubiX's body frame."""

    camera: RgbdSource
    drones: Sequence[DroneLink]
    winches: Sequence[WinchDrive]

    @property
    def time_s(self) -> float: ...

    def wait(self, dt_s: float) -> None:
        """Let ``dt_s`` [s] pass (lock-step: advance the simulation; hardware: sleep)."""

    def T_world_cubix(self) -> NDArray[np.float64]:
        """CubiX's pose (4, 4) [world] as its V-SLAM camera reports it."""

    def point_head(self, pan_rad: float, tilt_rad: float) -> None:
        """Command the pan-tilt head [rad] (tilt positive = looking up)."""

    def p_cubix_head(self) -> NDArray[np.float64]:
        """Pan/tilt axes intersection (3,) [m; CubiX body frame]."""

    def set_helipads(self, unfolded: bool) -> None:
        """Fold the helipads out (True) or in."""

    def T_cubix_init(self, i: int) -> NDArray[np.float64]:
        """Drone ``i``'s init frame on its unfolded helipad (4, 4) [CubiX body frame]."""

    def p_cubix_exit(self, i: int) -> NDArray[np.float64]:
        """Exit point (3,) [m; CubiX body frame] of drone ``i``'s wire."""

    def safe_stop(self) -> None:
        """Drones land, winches hold."""


def head_angles_to(T_world_cubix: NDArray[np.float64], p_cubix_head: NDArray[np.float64],
                   p_world_aim: NDArray[np.float64]) -> tuple[float, float]:
    """(pan, tilt) [rad] that point the head at ``p_world_aim`` (3,) [m; world], from CubiX's pose (4, 4)
    and its head position (3,) [m; CubiX frame]. Pan about CubiX z from its +x; tilt = elevation."""
    p = (invert_transform(T_world_cubix) @ np.append(p_world_aim, 1.0))[:3] - p_cubix_head
    return math.atan2(p[1], p[0]), math.atan2(p[2], math.hypot(p[0], p[1]))
