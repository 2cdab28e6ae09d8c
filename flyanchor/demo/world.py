"""The demonstration's analytic world: CubiX, four bars on posts, helipads, point-mass drones.

Everything here is *truth*: the stack only ever receives the ray-cast depth image, detection boxes,
drone odometry and the camera pose. Layout follows the paper's multiple-wire experiment: two frames in
front of CubiX (+x) and two behind, a helipad pair on each of CubiX's ±y faces.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field
from scipy.spatial.transform import Rotation

from flyanchor.frames import make_transform
from flyanchor.synthetic.pointmass_drone import PointMassDrone, PointMassDroneParams
from flyanchor.synthetic.raycast import Box, Cylinder, Plane, Primitive


class DemoWorldConfig(BaseModel):
    """Ranges the seed draws the world from. Lengths [m], angles [deg]."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    robot_size_m: float = Field(0.4, gt=0.0, description="CubiX cube edge [m]")
    camera_height_m: float = Field(0.5, gt=0.0, description="D455 optical centre above ground [m]")
    bar_distance_m: tuple[float, float] = Field((1.7, 2.1), description="|x| of the bars' centres [m]")
    bar_lateral_m: tuple[float, float] = Field((0.8, 1.0), description="|y| of the bars' centres [m]")
    bar_height_m: tuple[float, float] = Field((1.4, 1.7), description="bar axis height [m]")
    bar_radius_m: tuple[float, float] = Field((0.012, 0.025), description="bar radius [m]")
    bar_length_m: float = Field(1.0, gt=0.0, description="bar length between its posts [m]")
    bar_yaw_jitter_deg: float = Field(10.0, ge=0.0, description="bar yaw about the world y direction [deg]")
    post_radius_m: float = Field(0.03, gt=0.0, description="post radius [m]")
    pad_offset_m: tuple[float, float, float] = Field((0.12, 0.5, 0.25), description="helipad (|x|, |y|, z) [m; robot frame]")
    drone_size_m: tuple[float, float, float] = Field((0.10, 0.10, 0.045), description="Tello body box [m]")


@dataclass(frozen=True)
class BarTruth:
    """A bar's true geometry [world]."""

    name: str
    p0_world: NDArray[np.float64]
    p1_world: NDArray[np.float64]
    radius_m: float

    @property
    def center_world(self) -> NDArray[np.float64]:
        return 0.5 * (self.p0_world + self.p1_world)

    @property
    def axis_world(self) -> NDArray[np.float64]:
        d = self.p1_world - self.p0_world
        return d / np.linalg.norm(d)


@dataclass(frozen=True)
class Helipad:
    """A helipad's init frame ``T_world_init`` (4, 4): origin on the pad, z up, x facing out of the face."""

    name: str
    T_world_init: NDArray[np.float64]


class DemoWorld:
    """Truth of the demonstration world, drawn from ``seed``."""

    def __init__(self, config: DemoWorldConfig, seed: int, drone_params: PointMassDroneParams) -> None:
        self.config = config
        rng = np.random.default_rng(seed)
        self.rng = rng
        c = config
        self.bars: list[BarTruth] = []
        self.posts: list[Cylinder] = []
        for name, sx, sy in (("front_left", 1, 1), ("front_right", 1, -1), ("back_left", -1, 1), ("back_right", -1, -1)):
            center = np.array([sx * rng.uniform(*c.bar_distance_m), sy * rng.uniform(*c.bar_lateral_m), rng.uniform(*c.bar_height_m)])
            yaw = math.radians(rng.uniform(-c.bar_yaw_jitter_deg, c.bar_yaw_jitter_deg))
            axis = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
            half = 0.5 * c.bar_length_m * axis
            bar = BarTruth(name, center - half, center + half, float(rng.uniform(*c.bar_radius_m)))
            self.bars.append(bar)
            for end in (bar.p0_world, bar.p1_world):
                self.posts.append(Cylinder((end[0], end[1], 0.0), (end[0], end[1], end[2] + 0.05), c.post_radius_m))
        px, py, pz = c.pad_offset_m
        self.helipads: list[Helipad] = []
        for name, sx, sy in (("pad_front_left", 1, 1), ("pad_front_right", 1, -1), ("pad_back_left", -1, 1), ("pad_back_right", -1, -1)):
            yaw = math.pi / 2 if sy > 0 else -math.pi / 2
            self.helipads.append(Helipad(name, make_transform(Rotation.from_euler("z", yaw), [sx * px, sy * py, pz])))
        self.drones: list[PointMassDrone] = []
        for pad in self.helipads:
            yaw = math.atan2(pad.T_world_init[1, 0], pad.T_world_init[0, 0]) + rng.normal(0.0, math.radians(3.0))
            p = pad.T_world_init[:3, 3] + np.array([rng.normal(0, 0.01), rng.normal(0, 0.01), c.drone_size_m[2] / 2])
            self.drones.append(PointMassDrone(p_world=p, yaw_world=yaw, params=drone_params, rng=np.random.default_rng(rng.integers(2**31))))
        self.robot = Box((0.0, 0.0, c.robot_size_m / 2), (c.robot_size_m,) * 3)

    @property
    def p_world_camera(self) -> NDArray[np.float64]:
        """The pan-tilt camera's optical centre [m; world] (CubiX stands still in this demo)."""
        return np.array([0.0, 0.0, self.config.camera_height_m])

    def primitives(self) -> tuple[list[Primitive], dict[int, tuple[str, int]]]:
        """Primitives to ray-cast now and a map instance id → (label, index) for the oracle boxes."""
        prims: list[Primitive] = [Plane(), self.robot]
        labels: dict[int, tuple[str, int]] = {}
        for i, bar in enumerate(self.bars):
            prims.append(Cylinder(tuple(bar.p0_world), tuple(bar.p1_world), bar.radius_m))
            labels[len(prims)] = ("bar", i)
        prims.extend(self.posts)
        for i, d in enumerate(self.drones):
            q = Rotation.from_euler("z", d.yaw_world).as_quat()
            prims.append(Box(tuple(d.p_world), self.config.drone_size_m, tuple(q)))
            labels[len(prims)] = ("anchor", i)
        return prims, labels
