"""What a :class:`~flyanchor.sim.world.SimWorld`'s stack-facing sensors report at one instant, frozen.

A :class:`WorldSnapshot` is taken while the physics is stopped. Afterwards the physics may run on (on
another thread) while the stack reads the snapshot: every reading — the D455 frame (rendered from a
copy of the MuJoCo state and of the wires), each drone's odometry, each winch, CubiX's V-SLAM pose —
is the one of the snapshot's instant, whatever the world does meanwhile. Reading draws the sensors'
white noise from streams the physics never touches, so a run reads the same values whether the
physics runs beside it or not.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from flyanchor.sensors import RgbdFrame
from flyanchor.sim.mjcf import T_world_body
from flyanchor.sim.world import SimWorld, WinchReading, t265_reading


@dataclass(frozen=True)
class DroneSnapshot:
    """One Tello at the snapshot's instant: flight mode, battery and its odometry before white noise."""

    mode: str
    """Flight mode (:data:`flyanchor.sim.tello.TelloMode`)."""
    battery_pct: float
    """Battery charge [%]."""
    p_odom: NDArray[np.float64]
    """Position (3,) [m; odom frame], drift included."""
    v_odom: NDArray[np.float64]
    """Velocity (3,) [m/s; odom frame] before its white noise."""
    yaw_odom: float
    """Yaw [rad; odom frame], drift included, before its white noise (not wrapped)."""


class WorldSnapshot:
    """The sensors of ``world`` at ``world.t`` (take it with the physics stopped).

    ``mirror``: an ``MjData`` of ``world.model`` that receives a copy of the state, to render the D455
    frame from (it is overwritten by the next snapshot that uses it). ``rng_t265``: the stream of
    CubiX's V-SLAM white noise, drawn at each :meth:`T_world_cubix_t265` read.
    """

    def __init__(self, world: SimWorld, mirror: mujoco.MjData, rng_t265: np.random.Generator) -> None:
        self.world = world
        self.t_s = float(world.t)
        mujoco.mj_copyData(mirror, world.model, world.data)
        self.data = mirror
        self._rng_t265 = rng_t265
        self.wire_nodes_world = [w.nodes_world for w in world.wires]
        self.drones = []
        for d in world.drones:
            p, v, yaw = d.odometry_clean()
            self.drones.append(DroneSnapshot(d.mode, float(d.battery_pct), p, v, float(yaw)))
        self.winches: list[WinchReading] = [world.winch_reading(i) for i in range(len(world.winches))]
        self.T_world_cubix_true = T_world_body(world.data, world.index.cubix_body_id)
        self._t265_drift = world._t265_drift.copy()
        self._t265_yaw_drift = float(world._t265_yaw_drift)

    def T_world_cubix_t265(self) -> NDArray[np.float64]:
        """CubiX's pose (4, 4) [world] as its V-SLAM camera reports it at the snapshot's instant (fresh white noise per read)."""
        return t265_reading(self.T_world_cubix_true, self._t265_drift, self._t265_yaw_drift, self.world.scenario.sensors.t265,
                            self._rng_t265)

    def odometry(self, i: int) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
        """Drone ``i``'s odometry (p_odom [m], v_odom [m/s], yaw_odom [rad]; odom frame) with fresh white noise."""
        d = self.drones[i]
        v, yaw = self.world.drones[i].odometry_noise(d.v_odom, d.yaw_odom)
        return d.p_odom.copy(), v, yaw

    def camera_frame(self) -> RgbdFrame | None:
        """The D455 frame due at the snapshot's instant (rendered from its state), else None; as
        :meth:`SimWorld.camera_frame`."""
        return self.world.render_camera_frame(self.data, self.wire_nodes_world, self.t_s, self.T_world_cubix_true,
                                              self.T_world_cubix_t265)
