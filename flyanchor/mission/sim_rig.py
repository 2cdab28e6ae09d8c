"""The simulated robot for the mission: :class:`SimRig`, the mission's
:class:`~flyanchor.mission.rig.Rig` over a :class:`~flyanchor.sim.world.SimWorld` in lock-step
simulated time, and :func:`robot_geometry`, the robot's own CAD read from the simulator's model.
"""

from __future__ import annotations

from collections.abc import Callable

import mujoco
import numpy as np
from numpy.typing import NDArray

from flyanchor.frames import invert_transform
from flyanchor.sim.devices import SimDroneLink, SimRgbdSource, SimWinchDrive
from flyanchor.sim.mjcf import T_world_body, T_world_site, set_helipads
from flyanchor.sim.world import SimWorld

__all__ = ["SimRig", "robot_geometry"]


class SimRig:
    """:class:`~flyanchor.mission.rig.Rig` over a :class:`SimWorld` (lock-step: :meth:`wait` advances the physics)."""

    def __init__(self, world: SimWorld) -> None:
        self.world = world
        #: Callbacks run after every :meth:`wait` (e.g. a truth recorder for scoring; never the stack).
        self.on_wait: list[Callable[[], None]] = []
        self.camera = SimRgbdSource(world)
        self.drones = [SimDroneLink(world, i) for i in range(len(world.drones))]
        self.winches = [SimWinchDrive(world, i) for i in range(len(world.winches))]
        self.camera.start()
        self._T_cubix_init, self._p_cubix_exit, self._p_cubix_head = robot_geometry(world)

    @property
    def time_s(self) -> float:
        return self.world.t

    def wait(self, dt_s: float) -> None:
        self.world.advance(dt_s)
        for callback in self.on_wait:
            callback()

    def T_world_cubix(self) -> NDArray[np.float64]:
        return self.world.cubix_pose_t265()

    def point_head(self, pan_rad: float, tilt_rad: float) -> None:
        self.world.set_pan_tilt(pan_rad, tilt_rad)

    def p_cubix_head(self) -> NDArray[np.float64]:
        return self._p_cubix_head.copy()

    def set_helipads(self, unfolded: bool) -> None:
        set_helipads(self.world.data, self.world.index, unfolded)

    def T_cubix_init(self, i: int) -> NDArray[np.float64]:
        return self._T_cubix_init[i].copy()

    def p_cubix_exit(self, i: int) -> NDArray[np.float64]:
        return self._p_cubix_exit[i].copy()

    def safe_stop(self) -> None:
        self.world.safe_stop()


def robot_geometry(world: SimWorld) -> tuple[list[NDArray[np.float64]], list[NDArray[np.float64]], NDArray[np.float64]]:
    """The robot's own CAD, read once from the model at rest with the helipads unfolded (robot geometry,
    not world truth): each drone's helipad init frame (4, 4), each wire's exit (3,) [m] and the head's
    pan/tilt centre (3,) [m], all in CubiX's body frame."""
    m, d = world.model, world.data
    probe = mujoco.MjData(m)
    probe.qpos[:] = d.qpos
    for j in world.index.helipad_joint_ids:
        probe.qpos[m.jnt_qposadr[j]] = 0.0  # unfolded
    mujoco.mj_kinematics(m, probe)
    T_cubix_world = invert_transform(T_world_body(probe, world.index.cubix_body_id))
    T_cubix_init = [T_cubix_world @ T_world_site(probe, world.index.helipad_dock_site_ids[p]) for p in world.index.drone_pads]
    p_cubix_exit = [(T_cubix_world @ np.append(probe.site_xpos[world.index.winch_exit_site_ids[n]], 1.0))[:3]
                    for n in world.exit_names]
    pan_body = m.jnt_bodyid[world.index.tilt_joint_id]
    p_cubix_head = (T_cubix_world @ np.append(probe.xanchor[world.index.tilt_joint_id], 1.0))[:3] if pan_body >= 0 else np.zeros(3)
    return T_cubix_init, p_cubix_exit, p_cubix_head
