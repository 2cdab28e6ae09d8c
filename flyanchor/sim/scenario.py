"""Scenario schema of the simulator: CubiX, helipads, drones, the environment, sensor noise, randomisation.

A scenario is a YAML file (``scenarios/<name>.yaml``, or any path) validated by :class:`Scenario`
(pydantic, unknown keys rejected, frozen). Errors name the file, the field and the value
(:class:`flyanchor.config_loader.ConfigError`). The full schema, with units, is documented field by
field below and summarised in ``scenarios/README.md``.

World frame: z up, metres, the ground is z = 0. Angles in files are degrees (``*_deg``); the
simulator converts to radians. Colours are RGBA in [0, 1]; ``null`` (the default) means "drawn from
the seed".

Randomisation (:func:`resolve_scenario`): a seed perturbs poses uniformly within the ± ranges of
:class:`RandomizationSpec`, draws colours, textures and light directions, and places the random
clutter. The result is again a :class:`Scenario`, fully concrete (every colour set, random clutter
turned into explicit items, ``resolved: true``), so building it twice gives the same model. With
``seed=None`` poses stay nominal and colours come from a fixed stream (seed 0).
"""

from __future__ import annotations

import colorsys
import math
import re
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from flyanchor.config_loader import ConfigError, load_model
from flyanchor.limits import CUBIX_MAX_TENSION_N

Finite = Annotated[float, Field(allow_inf_nan=False)]
Unit = Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]
Vec2 = tuple[Finite, Finite]
Vec3 = tuple[Finite, Finite, Finite]
RGBA = tuple[Unit, Unit, Unit, Unit]
RGB = tuple[Unit, Unit, Unit]
Name = Annotated[str, Field(pattern=r"^[A-Za-z][A-Za-z0-9_]{0,47}$")]

#: Gravity magnitude used for the mass limit [m/s²].
G_MPS2: float = 9.81
#: Continuous tension limit of one CubiX winch [N] (paper: 180 N).
WINCH_MAX_TENSION_N: float = CUBIX_MAX_TENSION_N
#: Heaviest CubiX one winch can lift [kg]: 180 N / g ≈ 18.35 kg.
MAX_LIFTABLE_MASS_KG: float = WINCH_MAX_TENSION_N / G_MPS2
#: Helipad indices: 0 = +y face front (+x), 1 = +y face rear, 2 = −y face front, 3 = −y face rear.
HELIPAD_LAYOUT: tuple[tuple[int, int], ...] = ((+1, +1), (+1, -1), (-1, +1), (-1, -1))  # (side sign y, end sign x)


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _ordered(name: str, lim: tuple[float, float]) -> tuple[float, float]:
    if not lim[0] < lim[1]:
        raise ValueError(f"{name} must be (low, high) with low < high, got {lim}")
    return lim


# --- robot ------------------------------------------------------------------------------------------------


class CameraMountSpec(_Spec):
    """Pan-tilt head of the D455 on CubiX's top face. Pan = yaw about CubiX's z; tilt = elevation of
    the optical axis above CubiX's xy plane (positive looks up). At pan = tilt = 0 the camera looks
    along CubiX's +x ("front")."""

    height_m: float = Field(0.10, ge=0.02, le=0.5, description="height of the tilt axis above CubiX's top face [m]")
    forward_m: float = Field(0.0, ge=-0.2, le=0.2, description="offset of the pan axis from the top-face centre along CubiX +x [m]")
    pan_limits_deg: Vec2 = Field((-170.0, 170.0), description="pan joint range (low, high) [deg]")
    tilt_limits_deg: Vec2 = Field((-60.0, 80.0), description="tilt joint range (low, high) [deg]; positive = looking up")
    pan_init_deg: Finite = Field(0.0, description="initial pan [deg]")
    tilt_init_deg: Finite = Field(15.0, description="initial tilt [deg]")
    kp_nm_per_rad: float = Field(5.0, gt=0, le=500, description="position-servo stiffness of pan and tilt [N·m/rad]")

    @model_validator(mode="after")
    def _limits(self) -> "CameraMountSpec":
        for which in ("pan", "tilt"):
            lo, hi = _ordered(f"{which}_limits_deg", getattr(self, f"{which}_limits_deg"))
            init = getattr(self, f"{which}_init_deg")
            if not lo <= init <= hi:
                raise ValueError(f"{which}_init_deg must lie in {which}_limits_deg [{lo}, {hi}], got {init}")
        return self


class RobotSpec(_Spec):
    """CubiX: a rigid cube on a free joint resting on the ground. 8 winch exits at its corners."""

    size_m: float = Field(0.4, ge=0.2, le=1.0, description="edge length of the cube [m] (CubiX ≈ 0.4)")
    mass_kg: float = Field(
        8.0, gt=1.0, lt=MAX_LIFTABLE_MASS_KG,
        description="total mass incl. camera head and helipads [kg]; below 180 N / g ≈ 18.35 kg so one winch can lift it",
    )
    xy_m: Vec2 = Field((0.0, 0.0), description="initial position of the cube centre on the ground [m; world]")
    yaw_deg: Finite = Field(0.0, description="initial heading of CubiX +x about world z [deg]")
    friction: float = Field(0.8, ge=0.05, le=2.0, description="sliding friction coefficient with the ground [-]")
    winch_inset_m: float = Field(0.03, ge=0.0, le=0.1, description="inset of each winch exit from its cube corner along every axis [m]")
    rgba: RGBA | None = Field(None, description="body colour; null = drawn from the seed")
    camera_mount: CameraMountSpec = Field(default_factory=CameraMountSpec, description="pan-tilt D455 head")

    @model_validator(mode="after")
    def _inset(self) -> "RobotSpec":
        if self.winch_inset_m >= 0.25 * self.size_m:
            raise ValueError(f"winch_inset_m must be < size_m / 4 = {0.25 * self.size_m}, got {self.winch_inset_m}")
        return self


class HelipadSpec(_Spec):
    """Four helipads, two on each ±y side face, hinged at the face's top edge about CubiX's x axis.

    Index 0: +y face, front (+x) end; 1: +y rear; 2: −y front; 3: −y rear. Hinge angle 0 = unfolded
    (plate horizontal, sticking out sideways just above the top face), 90° = folded (plate flat
    against the side face). The paper folds them with 4 of the 8 wires; here each hinge has its own
    position servo instead (documented simplification)."""

    size_m: float = Field(0.18, ge=0.12, le=0.3, description="side of the square plate [m]")
    thickness_m: float = Field(0.01, ge=0.003, le=0.03, description="plate thickness [m]")
    offset_x_m: float = Field(0.10, ge=0.0, le=0.3, description="|x| of each plate centre on its face, from the face centre [m]")
    initial: Literal["folded", "unfolded"] = Field("folded", description="state at t = 0")
    mass_kg: float = Field(0.05, gt=0.0, le=0.5, description="mass of one plate [kg]")
    kp_nm_per_rad: float = Field(20.0, gt=0, le=1000, description="hinge position-servo stiffness [N·m/rad]")


class DronesSpec(_Spec):
    """Tello EDU flying anchors. Drone ``i`` starts docked (welded) on helipad ``pads[i]``."""

    pads: list[Annotated[int, Field(ge=0, le=3)]] = Field(default_factory=lambda: [0], max_length=4, description="helipad index of each drone; the count is its length")
    mass_kg: float = Field(0.092, gt=0.03, le=0.3, description="mass of one drone incl. its 5 g anchor [kg] (Tello EDU 87 g + 5 g)")

    @field_validator("pads")
    @classmethod
    def _unique(cls, v: list[int]) -> list[int]:
        if len(set(v)) != len(v):
            raise ValueError(f"pads must be distinct helipads, got {v}")
        return v


# --- environment ------------------------------------------------------------------------------------------


class PostsUnderBarSpec(_Spec):
    """Two vertical posts carrying a bar, one under each end, from ``base_z_m`` up to the bar."""

    base_z_m: float = Field(0.0, ge=0.0, le=10.0, description="height the posts stand on [m; world] (0 = ground, or a wall top)")
    radius_m: float = Field(0.03, gt=0.005, le=0.2, description="post radius [m]")
    rgba: RGBA | None = Field(None, description="post colour; null = drawn from the seed")


class BarSpec(_Spec):
    """A straight bar (capsule), label ``bar``. Either ``p0_m`` + ``p1_m``, or ``center_m`` + ``yaw_deg``
    + ``length_m`` (+ ``pitch_deg``, positive raises the ``+`` end)."""

    name: Name = Field(description="unique name")
    p0_m: Vec3 | None = Field(None, description="first end point of the axis [m; world]")
    p1_m: Vec3 | None = Field(None, description="second end point of the axis [m; world]")
    center_m: Vec3 | None = Field(None, description="axis mid point [m; world]")
    yaw_deg: Finite | None = Field(None, description="heading of the axis about world z [deg] (0 = along +x)")
    length_m: float | None = Field(None, gt=0.05, le=20.0, description="axis length [m]")
    pitch_deg: float = Field(0.0, ge=-80.0, le=80.0, description="elevation of the axis [deg]")
    radius_m: float = Field(0.02, ge=0.003, le=0.3, description="bar radius [m]")
    target: bool = Field(True, description="a candidate to tie a wire to (false: obstacle only)")
    posts: PostsUnderBarSpec | None = Field(None, description="posts under the two ends; null = none (bar fixed in space)")
    rgba: RGBA | None = Field(None, description="colour; null = drawn from the seed")

    @model_validator(mode="after")
    def _one_form(self) -> "BarSpec":
        ends = (self.p0_m is not None, self.p1_m is not None)
        polar = (self.center_m is not None, self.yaw_deg is not None, self.length_m is not None)
        if all(ends) and not any(polar):
            if np.linalg.norm(np.subtract(self.p1_m, self.p0_m)) < 0.05:
                raise ValueError(f"p0_m and p1_m must be at least 0.05 m apart, got {self.p0_m} and {self.p1_m}")
            return self
        if all(polar) and not any(ends):
            return self
        raise ValueError(
            f"bar {self.name!r}: give either p0_m and p1_m, or center_m, yaw_deg and length_m (got p0_m={self.p0_m}, "
            f"p1_m={self.p1_m}, center_m={self.center_m}, yaw_deg={self.yaw_deg}, length_m={self.length_m})"
        )

    def endpoints(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Axis end points (p0 (3,), p1 (3,)) [m; world]."""
        if self.p0_m is not None and self.p1_m is not None:
            return np.asarray(self.p0_m, dtype=np.float64), np.asarray(self.p1_m, dtype=np.float64)
        yaw, pitch = math.radians(self.yaw_deg or 0.0), math.radians(self.pitch_deg)
        half = 0.5 * float(self.length_m or 0.0) * np.array([math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), math.sin(pitch)])
        c = np.asarray(self.center_m, dtype=np.float64)
        return c - half, c + half


class BranchSpec(_Spec):
    """One branch of a tree: a capsule from the trunk axis at ``height_m``, heading ``azimuth_deg``,
    rising ``elevation_deg`` above the horizontal. Label ``branch``."""

    name: Name = Field(description="unique name")
    height_m: float = Field(ge=0.2, le=15.0, description="height of the branch root on the trunk [m; above the trunk base]")
    azimuth_deg: Finite = Field(description="heading of the branch about world z [deg] (0 = +x)")
    elevation_deg: float = Field(ge=-60.0, le=85.0, description="angle of the branch above the horizontal [deg]")
    length_m: float = Field(gt=0.1, le=6.0, description="length from the trunk axis [m]")
    radius_m: float = Field(0.04, ge=0.005, le=0.3, description="branch radius [m]")
    target: bool = Field(False, description="the branch to tie to (true) or a neighbouring obstacle (false)")
    rgba: RGBA | None = Field(None, description="colour; null = drawn from the seed (bark-like)")


class TreeSpec(_Spec):
    """A vertical trunk (capsule, label ``trunk``, obstacle) with branches."""

    name: Name = Field(description="unique name")
    base_xy_m: Vec2 = Field(description="trunk position on the ground [m; world]")
    trunk_height_m: float = Field(3.5, gt=0.5, le=20.0, description="trunk height [m]")
    trunk_radius_m: float = Field(0.12, gt=0.02, le=1.0, description="trunk radius [m]")
    rgba: RGBA | None = Field(None, description="trunk colour; null = drawn from the seed")
    branches: list[BranchSpec] = Field(default_factory=list, description="branches (at least one)")

    @model_validator(mode="after")
    def _heights(self) -> "TreeSpec":
        for b in self.branches:
            if b.height_m > self.trunk_height_m:
                raise ValueError(f"branch {b.name!r} height_m {b.height_m} exceeds trunk_height_m {self.trunk_height_m}")
        return self

    def branch_endpoints(self, branch: BranchSpec) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Branch axis (root (3,), tip (3,)) [m; world]; the root is half a trunk radius out of the trunk axis."""
        az, el = math.radians(branch.azimuth_deg), math.radians(branch.elevation_deg)
        d = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        axis_point = np.array([self.base_xy_m[0], self.base_xy_m[1], branch.height_m])
        return axis_point + 0.5 * self.trunk_radius_m * d, axis_point + branch.length_m * d


TextureKind = Literal["checker", "gradient", "flat"]


class BoxSpec(_Spec):
    """A box: a wall / cliff block (``kind: wall``) or any box obstacle."""

    name: Name = Field(description="unique name")
    kind: Literal["wall", "box"] = Field("box", description="label kept in the scene index")
    center_m: Vec3 = Field(description="box centre [m; world]")
    size_m: tuple[Annotated[float, Field(gt=0.01, le=50.0)], ...] = Field(description="full size along the box's own x, y, z [m]")
    yaw_deg: Finite = Field(0.0, description="rotation about world z [deg]")
    texture: TextureKind = Field("checker", description="MuJoCo builtin texture kind")
    texture_tile_m: float = Field(0.25, gt=0.01, le=10.0, description="texture repeat length [m]")
    rgba: RGBA | None = Field(None, description="first texture colour; null = drawn from the seed")
    rgba2: RGBA | None = Field(None, description="second texture colour; null = drawn from the seed")

    @field_validator("size_m")
    @classmethod
    def _three(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if len(v) != 3:
            raise ValueError(f"size_m must have 3 entries (x, y, z), got {list(v)}")
        return v


class PostSpec(_Spec):
    """A free-standing vertical post (cylinder), label ``post``."""

    name: Name = Field(description="unique name")
    xy_m: Vec2 = Field(description="position [m; world]")
    base_z_m: float = Field(0.0, ge=0.0, le=10.0, description="height of the post's foot [m; world]")
    height_m: float = Field(gt=0.05, le=10.0, description="post height [m]")
    radius_m: float = Field(0.03, gt=0.005, le=0.5, description="post radius [m]")
    rgba: RGBA | None = Field(None, description="colour; null = drawn from the seed")


class ClutterSpec(_Spec):
    """A small static object on the ground, label ``clutter``. ``size_m`` is the full bounding size
    (x, y, z) [m]; a sphere uses x as its diameter, a cylinder / capsule x as diameter and z as height."""

    name: Name = Field(description="unique name")
    shape: Literal["box", "sphere", "cylinder", "capsule"] = Field("box", description="primitive")
    center_m: Vec3 = Field(description="centre [m; world]")
    size_m: Vec3 = Field(description="full bounding size [m]")
    yaw_deg: Finite = Field(0.0, description="rotation about world z [deg]")
    rgba: RGBA | None = Field(None, description="colour; null = drawn from the seed (often a target's colour, as a decoy)")

    @field_validator("size_m")
    @classmethod
    def _positive(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if min(v) <= 0.005 or max(v) > 5.0:
            raise ValueError(f"size_m entries must lie in (0.005, 5] m, got {list(v)}")
        return v


class RandomClutterSpec(_Spec):
    """Seeded clutter scattered on the ground in a ring around CubiX's nominal position."""

    count: int = Field(0, ge=0, le=40, description="number of random clutter objects")
    ring_m: Vec2 = Field((1.0, 4.0), description="(min, max) distance from CubiX [m]")
    size_m: Vec2 = Field((0.08, 0.35), description="(min, max) object size [m]")

    @model_validator(mode="after")
    def _ranges(self) -> "RandomClutterSpec":
        _ordered("ring_m", self.ring_m)
        _ordered("size_m", self.size_m)
        if self.ring_m[0] < 0.6:
            raise ValueError(f"ring_m min must be >= 0.6 m (keep CubiX and its helipads clear), got {self.ring_m[0]}")
        if self.size_m[0] <= 0.01:
            raise ValueError(f"size_m min must be > 0.01 m, got {self.size_m[0]}")
        return self


class GroundSpec(_Spec):
    """The ground plane z = 0."""

    half_size_m: float = Field(15.0, ge=3.0, le=200.0, description="half extent of the ground plane [m]")
    texture: Literal["checker", "gradient", "flat", "random"] = Field("random", description="builtin texture; random = drawn from the seed")
    tile_m: float = Field(0.5, gt=0.05, le=10.0, description="texture repeat length [m]")
    rgb1: RGB | None = Field(None, description="first texture colour; null = drawn from the seed")
    rgb2: RGB | None = Field(None, description="second texture colour; null = drawn from the seed")
    friction: float = Field(0.9, ge=0.05, le=2.0, description="sliding friction of the ground [-] (MuJoCo uses the max of the pair)")


class LightSpec(_Spec):
    """One directional light, shining from azimuth/elevation towards the scene (no shadows)."""

    azimuth_deg: Finite = Field(description="direction the light comes from, about world z [deg]")
    elevation_deg: float = Field(ge=5.0, le=90.0, description="elevation of the light source above the horizon [deg]")
    diffuse: float = Field(0.5, ge=0.0, le=1.0, description="diffuse intensity [-]")


class LightingSpec(_Spec):
    """Lights. If ``lights`` is null, ``count`` lights are spread evenly in azimuth at ``elevation_deg``."""

    count: int = Field(2, ge=1, le=6, description="number of directional lights when lights is null")
    elevation_deg: float = Field(55.0, ge=5.0, le=90.0, description="nominal light elevation [deg]")
    diffuse: float = Field(0.5, ge=0.0, le=1.0, description="diffuse intensity of each light [-]")
    ambient: float = Field(0.25, ge=0.0, le=1.0, description="headlight ambient term [-]")
    headlight_diffuse: float = Field(0.15, ge=0.0, le=1.0, description="headlight diffuse term [-]")
    lights: list[LightSpec] | None = Field(None, description="explicit lights (the loader writes them when randomising)")


class EnvironmentSpec(_Spec):
    """Everything static around CubiX."""

    ground: GroundSpec = Field(default_factory=GroundSpec, description="ground plane")
    lighting: LightingSpec = Field(default_factory=LightingSpec, description="lights")
    bars: list[BarSpec] = Field(default_factory=list, description="bars (label bar)")
    trees: list[TreeSpec] = Field(default_factory=list, description="trees: trunk + branches (label branch)")
    boxes: list[BoxSpec] = Field(default_factory=list, description="walls and box obstacles")
    posts: list[PostSpec] = Field(default_factory=list, description="free-standing posts")
    clutter: list[ClutterSpec] = Field(default_factory=list, description="explicit clutter objects")
    random_clutter: RandomClutterSpec = Field(default_factory=RandomClutterSpec, description="seeded clutter")

    @model_validator(mode="after")
    def _unique_names(self) -> "EnvironmentSpec":
        seen: set[str] = set()
        names = [b.name for b in self.bars] + [t.name for t in self.trees] + [br.name for t in self.trees for br in t.branches]
        names += [b.name for b in self.boxes] + [p.name for p in self.posts] + [c.name for c in self.clutter]
        for n in names:
            if n in seen:
                raise ValueError(f"object names must be unique, {n!r} appears twice")
            seen.add(n)
        return self


# --- sensors ----------------------------------------------------------------------------------------------


class DepthNoiseSpec(_Spec):
    """D455 stereo depth: σ_z = z² · subpixel_px / (fx · baseline_m); invalid (0) outside the range
    and, with ``edge_dropout_prob``, on depth edges (4-neighbour jump > ``edge_jump_m``)."""

    enabled: bool = Field(True, description="add noise and dropout (false: exact z-depth, still range-gated)")
    subpixel_px: float = Field(0.08, ge=0.0, le=1.0, description="disparity error σ_sub [px]")
    baseline_m: float = Field(0.095, gt=0.01, le=0.5, description="stereo baseline B [m]")
    min_range_m: float = Field(0.4, ge=0.0, le=5.0, description="nearest valid z-depth [m]")
    max_range_m: float = Field(6.0, gt=0.5, le=50.0, description="farthest valid z-depth [m]")
    edge_dropout_prob: float = Field(0.5, ge=0.0, le=1.0, description="probability that a depth-edge pixel is invalid [-]")
    edge_jump_m: float = Field(0.05, gt=0.0, le=2.0, description="depth jump that marks an edge [m]")

    @model_validator(mode="after")
    def _range(self) -> "DepthNoiseSpec":
        if self.max_range_m <= self.min_range_m:
            raise ValueError(f"max_range_m must exceed min_range_m = {self.min_range_m}, got {self.max_range_m}")
        return self


class CameraSpec(_Spec):
    """Aligned RGB + depth stream of the D455."""

    width_px: int = Field(848, ge=16, le=1920, description="image width [px]")
    height_px: int = Field(480, ge=16, le=1080, description="image height [px]")
    hfov_deg: float = Field(87.0, gt=10.0, lt=170.0, description="horizontal field of view [deg]")
    vfov_deg: float = Field(58.0, gt=10.0, lt=170.0, description="vertical field of view [deg]")
    rate_hz: float = Field(30.0, gt=0.0, le=90.0, description="frame rate [Hz] (D455: 30)")
    depth: DepthNoiseSpec = Field(default_factory=DepthNoiseSpec, description="depth noise model")


class T265Spec(_Spec):
    """CubiX pose as a T265 reports it (world frame): white noise plus random-walk drift."""

    rate_hz: float = Field(200.0, gt=0.0, le=1000.0, description="pose rate [Hz]")
    position_sigma_m: float = Field(0.003, ge=0.0, le=0.5, description="white position noise σ per axis [m]")
    rotation_sigma_deg: float = Field(0.2, ge=0.0, le=10.0, description="white rotation noise σ per axis [deg]")
    drift_position_m_per_sqrt_s: float = Field(0.002, ge=0.0, le=0.5, description="position random-walk density [m/√s]")
    drift_yaw_deg_per_sqrt_s: float = Field(0.02, ge=0.0, le=5.0, description="yaw random-walk density [deg/√s]")


class DroneVOSpec(_Spec):
    """Tello onboard visual odometry in its own odom frame (origin and heading at take-off)."""

    rate_hz: float = Field(10.0, gt=0.0, le=100.0, description="state rate [Hz] (Tello state string ≈ 10 Hz)")
    velocity_sigma_mps: float = Field(0.03, ge=0.0, le=1.0, description="white velocity noise σ per axis [m/s]")
    yaw_sigma_deg: float = Field(0.5, ge=0.0, le=10.0, description="white yaw noise σ [deg]")
    drift_position_m_per_sqrt_s: float = Field(0.01, ge=0.0, le=1.0, description="position random-walk density [m/√s]")
    drift_yaw_deg_per_sqrt_s: float = Field(0.1, ge=0.0, le=10.0, description="yaw random-walk density [deg/√s]")


class SensorsSpec(_Spec):
    """Sensor models (the numbers; the simulator modules that use them read them from here)."""

    camera: CameraSpec = Field(default_factory=CameraSpec, description="D455")
    t265: T265Spec = Field(default_factory=T265Spec, description="CubiX V-SLAM pose")
    drone_vo: DroneVOSpec = Field(default_factory=DroneVOSpec, description="Tello visual odometry")


class PhysicsSpec(_Spec):
    """MuJoCo options."""

    timestep_s: float = Field(0.002, ge=1e-4, le=0.01, description="integration step [s]")
    gravity_mps2: float = Field(G_MPS2, ge=0.0, le=20.0, description="gravity magnitude, along −z [m/s²]")


class RandomizationSpec(_Spec):
    """Half-widths of the uniform perturbations a seed applies (0 disables one), and appearance switches."""

    robot_xy_m: float = Field(0.10, ge=0.0, le=2.0, description="CubiX x and y each ± [m]")
    robot_yaw_deg: float = Field(5.0, ge=0.0, le=180.0, description="CubiX yaw ± [deg]")
    target_xyz_m: float = Field(0.05, ge=0.0, le=1.0, description="each bar translated ± per axis [m] (its posts follow; z only if it has no posts)")
    target_angle_deg: float = Field(5.0, ge=0.0, le=45.0, description="bar yaw and branch azimuth / elevation ± [deg]")
    obstacle_xy_m: float = Field(0.10, ge=0.0, le=2.0, description="walls, boxes, posts, trees translated ± in x and y [m]")
    obstacle_yaw_deg: float = Field(3.0, ge=0.0, le=45.0, description="walls and boxes yaw ± [deg]")
    clutter_xy_m: float = Field(0.30, ge=0.0, le=3.0, description="explicit clutter x and y ± [m]")
    light_elevation_deg: float = Field(15.0, ge=0.0, le=60.0, description="light elevation ± [deg]; azimuths are drawn uniformly")
    colors: bool = Field(True, description="draw unset colours at random (false: a fixed palette)")


class Scenario(_Spec):
    """A complete simulator scene. ``seed`` and ``resolved`` are written by the loader."""

    name: Name = Field(description="scenario name")
    description: str = Field("", max_length=2000, description="free text")
    robot: RobotSpec = Field(default_factory=RobotSpec, description="CubiX")
    helipads: HelipadSpec = Field(default_factory=HelipadSpec, description="the four helipads")
    drones: DronesSpec = Field(default_factory=DronesSpec, description="flying anchors")
    environment: EnvironmentSpec = Field(default_factory=EnvironmentSpec, description="static world")
    sensors: SensorsSpec = Field(default_factory=SensorsSpec, description="sensor models")
    physics: PhysicsSpec = Field(default_factory=PhysicsSpec, description="MuJoCo options")
    randomization: RandomizationSpec = Field(default_factory=RandomizationSpec, description="seeded perturbation ranges")
    seed: int | None = Field(None, ge=0, description="seed the loader applied (null = nominal); others seed their noise from it")
    resolved: bool = Field(False, description="true once randomised / made concrete by the loader; leave unset in files")

    @model_validator(mode="after")
    def _targets(self) -> "Scenario":
        n_targets = sum(b.target for b in self.environment.bars) + sum(br.target for t in self.environment.trees for br in t.branches)
        if n_targets < 1:
            raise ValueError("the environment needs at least one tie target (a bar or branch with target: true), found 0")
        if len(self.drones.pads) > n_targets:
            raise ValueError(f"drones.pads lists {len(self.drones.pads)} drones but there are only {n_targets} tie targets")
        return self


# --- targets view ------------------------------------------------------------------------------------------


class TargetCapsule(BaseModel):
    """A bar or branch as the builder places it: ``target_<index>`` geoms in this order."""

    model_config = ConfigDict(frozen=True, arbitrary_types_allowed=True)

    name: str  # scenario object name
    label: Literal["bar", "branch"]
    p0_world: tuple[float, float, float]  # [m]
    p1_world: tuple[float, float, float]  # [m]
    radius_m: float
    is_target: bool  # tie candidate (else an obstacle that looks the same)
    rgba: tuple[float, float, float, float] | None


def target_capsules(scenario: Scenario) -> list[TargetCapsule]:
    """Bars then branches (tree by tree), in the order the builder names them ``target_0, target_1, …``."""
    out: list[TargetCapsule] = []
    for b in scenario.environment.bars:
        p0, p1 = b.endpoints()
        out.append(TargetCapsule(name=b.name, label="bar", p0_world=tuple(p0), p1_world=tuple(p1), radius_m=b.radius_m, is_target=b.target, rgba=b.rgba))
    for t in scenario.environment.trees:
        for br in t.branches:
            p0, p1 = t.branch_endpoints(br)
            out.append(TargetCapsule(name=br.name, label="branch", p0_world=tuple(p0), p1_world=tuple(p1), radius_m=br.radius_m, is_target=br.target, rgba=br.rgba))
    return out


# --- randomisation ----------------------------------------------------------------------------------------


def _rand_color(rng: np.random.Generator, *, sat: tuple[float, float] = (0.25, 0.9), val: tuple[float, float] = (0.3, 0.95)) -> tuple[float, float, float, float]:
    h, s, v = rng.random(), rng.uniform(*sat), rng.uniform(*val)
    r, g, b = colorsys.hsv_to_rgb(h, s, v)
    return (round(r, 4), round(g, 4), round(b, 4), 1.0)


def _bark(rng: np.random.Generator) -> tuple[float, float, float, float]:
    r, g, b = colorsys.hsv_to_rgb(rng.uniform(0.05, 0.12), rng.uniform(0.3, 0.7), rng.uniform(0.2, 0.55))
    return (round(r, 4), round(g, 4), round(b, 4), 1.0)


def _u(rng: np.random.Generator, half: float, perturb: bool) -> float:
    return float(rng.uniform(-half, half)) if perturb and half > 0 else 0.0


def resolve_scenario(scenario: Scenario, seed: int | None) -> Scenario:
    """Apply ``seed`` (or nominal poses with ``seed=None``) and make every random choice concrete.

    Perturbations (uniform, half-widths from ``scenario.randomization``): CubiX xy / yaw; each bar
    translated (with its posts) and yawed; each tree, wall, box and post translated; walls and boxes
    yawed; branches re-aimed; explicit clutter moved. Colours left null are drawn: bars from a
    small shared palette that clutter also uses (so colour alone never identifies a target), walls
    and ground textures, light azimuths uniform and elevations perturbed. A resolved scenario is
    returned unchanged.
    """
    if scenario.resolved:
        return scenario
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0):
        raise ValueError(f"seed must be a non-negative integer or None, got {seed!r}")
    rng = np.random.default_rng(0 if seed is None else int(seed))
    perturb = seed is not None
    rz = scenario.randomization
    env = scenario.environment
    color_rng = rng if rz.colors else np.random.default_rng(12345)

    def col(c: Any, fn: Any = _rand_color) -> Any:
        return c if c is not None else fn(color_rng)

    palette = [_rand_color(color_rng) for _ in range(max(3, len(env.bars) + 1))]

    robot = scenario.robot.model_copy(update={
        "xy_m": (scenario.robot.xy_m[0] + _u(rng, rz.robot_xy_m, perturb), scenario.robot.xy_m[1] + _u(rng, rz.robot_xy_m, perturb)),
        "yaw_deg": scenario.robot.yaw_deg + _u(rng, rz.robot_yaw_deg, perturb),
        "rgba": col(scenario.robot.rgba, lambda r: _rand_color(r, sat=(0.0, 0.3), val=(0.35, 0.8))),
    })

    bars = []
    bar_colors = []
    for b in env.bars:
        p0, p1 = b.endpoints()
        c = 0.5 * (p0 + p1)
        shift = np.array([_u(rng, rz.target_xyz_m, perturb), _u(rng, rz.target_xyz_m, perturb), _u(rng, rz.target_xyz_m, perturb)])
        if b.posts is not None:
            shift[2] = 0.0
        dyaw = math.radians(_u(rng, rz.target_angle_deg, perturb))
        cy, sy = math.cos(dyaw), math.sin(dyaw)
        Rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
        q0, q1 = c + shift + Rz @ (p0 - c), c + shift + Rz @ (p1 - c)
        rgba = b.rgba if b.rgba is not None else palette[int(color_rng.integers(len(palette)))]
        bar_colors.append(rgba)
        posts = b.posts.model_copy(update={"rgba": col(b.posts.rgba)}) if b.posts is not None else None
        bars.append(b.model_copy(update={
            "p0_m": tuple(float(v) for v in q0), "p1_m": tuple(float(v) for v in q1),
            "center_m": None, "yaw_deg": None, "length_m": None, "pitch_deg": 0.0, "rgba": rgba, "posts": posts,
        }))

    trees = []
    for t in env.trees:
        branches = [br.model_copy(update={
            "azimuth_deg": br.azimuth_deg + _u(rng, rz.target_angle_deg, perturb),
            "elevation_deg": float(np.clip(br.elevation_deg + _u(rng, rz.target_angle_deg, perturb), -60.0, 85.0)),
            "rgba": col(br.rgba, _bark),
        }) for br in t.branches]
        trees.append(t.model_copy(update={
            "base_xy_m": (t.base_xy_m[0] + _u(rng, rz.obstacle_xy_m, perturb), t.base_xy_m[1] + _u(rng, rz.obstacle_xy_m, perturb)),
            "rgba": col(t.rgba, _bark), "branches": branches,
        }))

    boxes = [bx.model_copy(update={
        "center_m": (bx.center_m[0] + _u(rng, rz.obstacle_xy_m, perturb), bx.center_m[1] + _u(rng, rz.obstacle_xy_m, perturb), bx.center_m[2]),
        "yaw_deg": bx.yaw_deg + _u(rng, rz.obstacle_yaw_deg, perturb),
        "rgba": col(bx.rgba), "rgba2": col(bx.rgba2),
    }) for bx in env.boxes]
    posts = [p.model_copy(update={
        "xy_m": (p.xy_m[0] + _u(rng, rz.obstacle_xy_m, perturb), p.xy_m[1] + _u(rng, rz.obstacle_xy_m, perturb)),
        "rgba": col(p.rgba),
    }) for p in env.posts]

    # Clutter: the first ones take the bars' colours (decoys), the rest the palette or fresh colours.
    decoys = list(bar_colors)
    color_rng.shuffle(decoys)
    clutter = []
    for i, cl in enumerate(env.clutter):
        rgba = cl.rgba if cl.rgba is not None else (decoys[i] if i < len(decoys) else palette[int(color_rng.integers(len(palette)))])
        clutter.append(cl.model_copy(update={
            "center_m": (cl.center_m[0] + _u(rng, rz.clutter_xy_m, perturb), cl.center_m[1] + _u(rng, rz.clutter_xy_m, perturb), cl.center_m[2]),
            "rgba": rgba,
        }))
    rc = env.random_clutter
    x0, y0 = scenario.robot.xy_m
    for k in range(rc.count):
        r, phi = rng.uniform(*rc.ring_m), rng.uniform(0.0, 2.0 * math.pi)
        shape = ("box", "sphere", "cylinder", "capsule")[int(rng.integers(4))]
        s = rng.uniform(*rc.size_m, size=3)
        if shape == "sphere":
            s[:] = s[0]
        elif shape in ("cylinder", "capsule"):
            s[1] = s[0]
            s[2] = max(s[2], s[0] * (1.05 if shape == "capsule" else 0.3))
        j = len(env.clutter) + k
        rgba = decoys[j] if j < len(decoys) else (palette[int(color_rng.integers(len(palette)))] if color_rng.random() < 0.5 else _rand_color(color_rng))
        clutter.append(ClutterSpec(
            name=f"clutter_rand_{k}", shape=shape,
            center_m=(x0 + r * math.cos(phi), y0 + r * math.sin(phi), 0.5 * float(s[2])),
            size_m=tuple(float(v) for v in s), yaw_deg=float(rng.uniform(-180, 180)), rgba=rgba,
        ))

    g = env.ground
    kinds: tuple[TextureKind, ...] = ("checker", "gradient", "flat")
    ground = g.model_copy(update={
        "texture": g.texture if g.texture != "random" else kinds[int(color_rng.integers(3))],
        "rgb1": g.rgb1 if g.rgb1 is not None else _rand_color(color_rng, sat=(0.05, 0.5), val=(0.25, 0.7))[:3],
        "rgb2": g.rgb2 if g.rgb2 is not None else _rand_color(color_rng, sat=(0.05, 0.5), val=(0.2, 0.65))[:3],
    })
    lg = env.lighting
    if lg.lights is None:
        az0 = float(rng.uniform(0.0, 360.0)) if perturb else 30.0
        lights = [LightSpec(
            azimuth_deg=az0 + 360.0 * k / lg.count,
            elevation_deg=float(np.clip(lg.elevation_deg + _u(rng, rz.light_elevation_deg, perturb), 5.0, 90.0)),
            diffuse=lg.diffuse,
        ) for k in range(lg.count)]
    else:
        lights = list(lg.lights)
    lighting = lg.model_copy(update={"lights": lights})

    new_env = env.model_copy(update={
        "ground": ground, "lighting": lighting, "bars": bars, "trees": trees, "boxes": boxes, "posts": posts,
        "clutter": clutter, "random_clutter": RandomClutterSpec(count=0, ring_m=rc.ring_m, size_m=rc.size_m),
    })
    out = scenario.model_copy(update={"robot": robot, "environment": new_env, "seed": None if seed is None else int(seed), "resolved": True})
    # Re-validate the whole tree: a perturbation must never produce a value the schema rejects.
    return Scenario.model_validate(out.model_dump())


# --- loading ----------------------------------------------------------------------------------------------


def scenario_dir() -> Path:
    """Folder of the shipped scenes: ``<repo>/scenarios`` (the repo root is the parent of the
    ``flyanchor`` package folder), or ``flyanchor/data/scenarios`` once they ship as package data."""
    pkg = Path(__file__).resolve().parents[1]
    for candidate in (pkg.parent / "scenarios", pkg / "data" / "scenarios"):
        if candidate.is_dir():
            return candidate
    return pkg.parent / "scenarios"


def available_scenarios() -> list[str]:
    """Names of the shipped scenes (``*.yaml`` in :func:`scenario_dir`)."""
    return sorted(p.stem for p in scenario_dir().glob("*.yaml"))


def scenario_path(name_or_path: str | Path) -> Path:
    """A bare name (no folder, no suffix) → ``scenario_dir()/NAME.yaml``; anything else is a path."""
    text = str(name_or_path)
    if isinstance(name_or_path, Path) or "/" in text or "\\" in text or text.endswith((".yaml", ".yml")):
        return Path(name_or_path)
    if not re.fullmatch(r"[A-Za-z0-9_\-]+", text):
        raise ConfigError(f"scenario name {text!r} is neither a scene name nor a .yaml path")
    path = scenario_dir() / f"{text}.yaml"
    if not path.is_file():
        raise ConfigError(f"{path}: no scenario named {text!r}; available: {', '.join(available_scenarios()) or 'none'}")
    return path


def load_scenario(name_or_path: str | Path, seed: int | None = 0) -> Scenario:
    """Load a scene by name (``cliff``, ``tree``, ``four_frames``) or a user's YAML path, validate it
    and resolve it with ``seed`` (see :func:`resolve_scenario`; None = nominal poses).

    Raises :class:`~flyanchor.config_loader.ConfigError` naming the file, the field and the value.
    """
    path = scenario_path(name_or_path)
    scenario = load_model(path, Scenario)
    try:
        return resolve_scenario(scenario, seed)
    except ValueError as exc:  # a perturbation pushed a value out of range: still name the file
        raise ConfigError(f"{path}: randomising with seed={seed!r} failed: {exc}") from None
