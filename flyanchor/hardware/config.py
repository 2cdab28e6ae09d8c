"""Hardware registry: which drones, camera, helipads, winch exits and limits a real robot has.

A YAML file (see ``config/hardware.example.yaml``) validated by :class:`HardwareConfig`
(``extra="forbid"`` everywhere; :func:`load_hardware_config` errors name the file, the field and the
value). Poses are ``T_cubix_<thing>``: the thing's frame in CubiX's body frame, given as ``xyz`` [m]
plus exactly one of ``quat_xyzw`` (scipy order, unit norm) or ``rpy_deg`` (roll, pitch, yaw [deg];
extrinsic x-y-z, i.e. ``Rotation.from_euler("xyz", rpy, degrees=True)``).

The sections ``head``, ``helipad_drive`` and ``pose_source`` are optional here (``check-hardware``
does not need them) and required by ``flyanchor run --hardware`` (:class:`flyanchor.mission.hardware_rig.HardwareRig`).
"""

from __future__ import annotations

import ipaddress
import math
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from scipy.spatial.transform import Rotation

from flyanchor.config_loader import load_model
from flyanchor.frames import make_transform
from flyanchor.hardware.winch import WinchLimits

__all__ = [
    "CameraEntry",
    "DroneEntry",
    "Geofence",
    "GeofenceViolation",
    "HardwareConfig",
    "HardwareLimits",
    "HeadSettings",
    "HelipadDriveSettings",
    "NetworkSettings",
    "Pose",
    "PoseSourceSettings",
    "WinchExit",
    "WinchSettings",
    "load_hardware_config",
]

_STRICT = ConfigDict(extra="forbid", frozen=True)


class Pose(BaseModel):
    """A rigid pose: ``xyz`` [m] and one of ``quat_xyzw`` (x, y, z, w) or ``rpy_deg`` [deg]."""

    model_config = _STRICT

    xyz: tuple[float, float, float] = Field(description="origin [m] in the parent frame")
    quat_xyzw: tuple[float, float, float, float] | None = Field(None, description="orientation, scipy order (x, y, z, w), unit norm")
    rpy_deg: tuple[float, float, float] | None = Field(None, description="orientation as roll, pitch, yaw [deg] (extrinsic x-y-z)")

    @field_validator("xyz", "rpy_deg")
    @classmethod
    def _finite(cls, v: tuple[float, ...] | None) -> tuple[float, ...] | None:
        if v is not None and not all(math.isfinite(x) for x in v):
            raise ValueError(f"must be finite, got {list(v)}")
        return v

    @field_validator("quat_xyzw")
    @classmethod
    def _unit(cls, v: tuple[float, float, float, float] | None) -> tuple[float, float, float, float] | None:
        if v is None:
            return v
        n = math.sqrt(sum(x * x for x in v)) if all(math.isfinite(x) for x in v) else float("nan")
        if not abs(n - 1.0) <= 1e-3:
            raise ValueError(f"must be a unit quaternion (x, y, z, w), got norm {n:.6g}")
        return v

    @model_validator(mode="after")
    def _one_orientation(self) -> "Pose":
        if (self.quat_xyzw is None) == (self.rpy_deg is None):
            raise ValueError("give exactly one of quat_xyzw or rpy_deg")
        return self

    def rotation(self) -> Rotation:
        """The orientation as a scipy Rotation."""
        if self.quat_xyzw is not None:
            q = np.asarray(self.quat_xyzw, dtype=np.float64)
            return Rotation.from_quat(q / np.linalg.norm(q))
        return Rotation.from_euler("xyz", self.rpy_deg, degrees=True)

    def transform(self) -> NDArray[np.float64]:
        """``T_parent_child`` (4, 4)."""
        return make_transform(self.rotation(), self.xyz)


class DroneEntry(BaseModel):
    """One Tello EDU anchor."""

    model_config = _STRICT

    name: str = Field(min_length=1, max_length=40, pattern=r"^[A-Za-z0-9_.-]+$", description="unique name")
    address: str = Field(description="IPv4 address of the drone on the robot's access point (station mode)")
    helipad: int = Field(ge=0, description="index into helipads: where this drone takes off and lands")
    winch_exit: str | None = Field(None, description="name of the winch exit its wire leaves from (winches.exits)")

    @field_validator("address")
    @classmethod
    def _ipv4(cls, v: str) -> str:
        try:
            addr = ipaddress.IPv4Address(v)
        except (ipaddress.AddressValueError, ValueError):
            raise ValueError("must be an IPv4 address such as 192.168.50.11") from None
        if addr.is_unspecified or addr.is_multicast or addr.is_reserved or addr == ipaddress.IPv4Address("255.255.255.255"):
            raise ValueError("must be one drone's unicast IPv4 address such as 192.168.50.11, not an "
                             "unspecified, broadcast, multicast or reserved one")
        return str(addr)


class CameraEntry(BaseModel):
    """The RealSense D455 on CubiX's head."""

    model_config = _STRICT

    serial: str | None = Field(None, pattern=r"^[0-9A-Za-z_-]{4,32}$", description="device serial number; null = the only D455 connected")
    width: int = Field(848, gt=0, le=1280, description="stream width [px]")
    height: int = Field(480, gt=0, le=800, description="stream height [px]")
    fps: int = Field(30, gt=0, le=90, description="stream rate [Hz]")
    align_to: Literal["color", "depth"] = Field("color", description="pixel grid both images are aligned to")
    T_cubix_camera: Pose = Field(description="D455 colour optical frame (x right, y down, z forward) in CubiX's body frame, head at zero pan/tilt")


class WinchExit(BaseModel):
    """Where one winch's wire leaves CubiX."""

    model_config = _STRICT

    name: str = Field(min_length=1, max_length=40, pattern=r"^[A-Za-z0-9_.-]+$", description="unique name, e.g. exit_top_0")
    xyz: tuple[float, float, float] = Field(description="exit point [m; CubiX body frame]")


class WinchSettings(BaseModel):
    """CubiX's winches."""

    model_config = _STRICT

    backend: str = Field("cubix", min_length=1, description="'cubix' (a driver must be installed, see README), 'sim' or 'none'")
    exits: list[WinchExit] = Field(default_factory=list, max_length=8, description="winch exits (CubiX has 8)")

    @field_validator("exits")
    @classmethod
    def _unique(cls, v: list[WinchExit]) -> list[WinchExit]:
        names = [e.name for e in v]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"exit names must be unique, repeated: {dup}")
        return v


def _check_range(name: str, v: tuple[float, float], lo: float, hi: float) -> tuple[float, float]:
    if not (all(math.isfinite(x) for x in v) and lo <= v[0] < v[1] <= hi):
        raise ValueError(f"{name} must be finite, increasing and within [{lo:g}, {hi:g}], got {list(v)}")
    return v


class HeadSettings(BaseModel):
    """CubiX's pan-tilt head carrying the D455 (used by ``flyanchor run --hardware``).

    Kinematics: pan about CubiX's z axis, then tilt about the panned −y axis (positive = looking up),
    both through ``pivot_xyz``; at zero pan/tilt the camera sits at ``camera.T_cubix_camera``.
    """

    model_config = _STRICT

    backend: str = Field(min_length=1, description="head driver: a back-end registered under this name "
                         "(none ships: CubiX's head protocol is not public, see flyanchor/hardware/README.md)")
    pivot_xyz: tuple[float, float, float] = Field(description="intersection of the pan and tilt axes [m; CubiX body frame]")
    pan_limits_deg: tuple[float, float] = Field((-170.0, 170.0), description="pan range [deg] about CubiX z from its +x")
    tilt_limits_deg: tuple[float, float] = Field((-30.0, 80.0), description="tilt range [deg], positive = looking up")

    @field_validator("pivot_xyz")
    @classmethod
    def _finite_pivot(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if not all(math.isfinite(x) for x in v):
            raise ValueError(f"must be finite, got {list(v)}")
        return v

    @field_validator("pan_limits_deg")
    @classmethod
    def _pan(cls, v: tuple[float, float]) -> tuple[float, float]:
        return _check_range("pan_limits_deg", v, -180.0, 180.0)

    @field_validator("tilt_limits_deg")
    @classmethod
    def _tilt(cls, v: tuple[float, float]) -> tuple[float, float]:
        return _check_range("tilt_limits_deg", v, -90.0, 90.0)


class HelipadDriveSettings(BaseModel):
    """What folds CubiX's helipads out and in (used by ``flyanchor run --hardware``)."""

    model_config = _STRICT

    backend: str = Field(min_length=1, description="'manual' (the operator unfolds the helipads by hand before "
                         "confirming; nothing is actuated) or a back-end registered under this name")


class PoseSourceSettings(BaseModel):
    """Where CubiX's pose ``T_world_cubix`` comes from (used by ``flyanchor run --hardware``)."""

    model_config = _STRICT

    backend: str = Field(min_length=1, description="'static' (CubiX stands still at T_world_cubix: valid until it "
                         "moves, i.e. before the drive phase) or a V-SLAM back-end registered under this name")
    T_world_cubix: Pose | None = Field(None, description="CubiX's body frame in the world [m] (required for 'static')")

    @model_validator(mode="after")
    def _static_needs_pose(self) -> "PoseSourceSettings":
        if self.backend == "static" and self.T_world_cubix is None:
            raise ValueError("backend 'static' needs T_world_cubix (xyz [m] and quat_xyzw or rpy_deg)")
        return self


class GeofenceViolation(ValueError):
    """A position lies outside the geofence."""


class Geofence(BaseModel):
    """Axis-aligned box in the world frame [m] that drones must stay inside."""

    model_config = _STRICT

    min_xyz: tuple[float, float, float] = Field(description="lower corner [m; world]")
    max_xyz: tuple[float, float, float] = Field(description="upper corner [m; world]")

    @model_validator(mode="after")
    def _ordered(self) -> "Geofence":
        if not all(math.isfinite(v) for v in (*self.min_xyz, *self.max_xyz)):
            raise ValueError(f"geofence corners must be finite, got {self.min_xyz}, {self.max_xyz}")
        if not all(lo < hi for lo, hi in zip(self.min_xyz, self.max_xyz)):
            raise ValueError(f"min_xyz {list(self.min_xyz)} must be below max_xyz {list(self.max_xyz)} on every axis")
        return self

    def contains(self, p_world: NDArray[np.float64] | tuple[float, float, float], margin_m: float = 0.0) -> bool:
        """True if ``p_world`` [m; world] lies inside the box shrunk by ``margin_m`` [m]."""
        p = np.asarray(p_world, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            return False
        return bool(np.all(p >= np.asarray(self.min_xyz) + margin_m) and np.all(p <= np.asarray(self.max_xyz) - margin_m))

    def check(self, name: str, p_world: NDArray[np.float64] | tuple[float, float, float], margin_m: float = 0.0) -> None:
        """:class:`GeofenceViolation` naming ``name`` and the position unless :meth:`contains`."""
        if not self.contains(p_world, margin_m):
            p = np.asarray(p_world, dtype=np.float64)
            raise GeofenceViolation(f"{name} at {np.round(p, 3).tolist()} m [world] is outside the geofence "
                                    f"{list(self.min_xyz)}..{list(self.max_xyz)} m (margin {margin_m:g} m)")


class HardwareLimits(BaseModel):
    """Safety limits."""

    model_config = _STRICT

    battery_min_pct: float = Field(30.0, ge=0.0, le=100.0, description="take-off refused below this battery charge [%]")
    geofence_world: Geofence = Field(description="box [m; world] drones must stay inside; leaving it lands everything")
    max_horizontal_speed_mps: float = Field(1.0, gt=0.0, le=5.0, description="largest horizontal drone speed command [m/s]")
    max_vertical_speed_mps: float = Field(0.5, gt=0.0, le=3.0, description="largest vertical drone speed command [m/s]")
    max_yaw_rate_deg_s: float = Field(60.0, gt=0.0, le=360.0, description="largest yaw-rate command [deg/s]")
    winch: WinchLimits = Field(default_factory=WinchLimits, description="winch limits (≤ CubiX's 180 N, 5.3 m, 0.242 m/s)")


class NetworkSettings(BaseModel):
    """Tello link settings."""

    model_config = _STRICT

    state_port: int = Field(8890, ge=1, le=65535, description="UDP port the drones send state to")
    rc_rate_hz: float = Field(20.0, ge=10.0, le=100.0, description="rc stream rate while flying [Hz] (≥ 10)")
    deadman_s: float = Field(1.0, gt=0.5, le=15.0, description="a drone whose controller gave no command this long is landed by its link [s] (above the link's 0.5-s hover hold, below the drone's own 15-s watchdog)")
    command_timeout_s: float = Field(3.0, gt=0.0, le=30.0, description="reply time-out of a command [s]")
    retries: int = Field(2, ge=0, le=10, description="extra attempts after a time-out")
    connect_timeout_s: float = Field(3.0, gt=0.0, le=30.0, description="wait for the first state packet [s]")


class HardwareConfig(BaseModel):
    """The hardware registry (see the module docstring and ``config/hardware.example.yaml``)."""

    model_config = _STRICT

    drones: list[DroneEntry] = Field(min_length=1, max_length=4, description="flying anchors (CubiX has 4 helipads)")
    camera: CameraEntry | None = Field(None, description="the D455; null = no camera on this session")
    helipads: list[Pose] = Field(min_length=1, max_length=4, description="T_cubix_helipad of each (unfolded) helipad, index = position")
    winches: WinchSettings = Field(default_factory=WinchSettings)
    limits: HardwareLimits
    network: NetworkSettings = Field(default_factory=NetworkSettings)
    head: HeadSettings | None = Field(None, description="pan-tilt head (needed by run --hardware, not by check-hardware)")
    helipad_drive: HelipadDriveSettings | None = Field(None, description="helipad actuator (needed by run --hardware)")
    pose_source: PoseSourceSettings | None = Field(None, description="CubiX's pose source (needed by run --hardware)")

    @model_validator(mode="after")
    def _cross_check(self) -> "HardwareConfig":
        problems = []
        for field_name in ("name", "address", "helipad"):
            seen: dict[object, int] = {}
            for i, d in enumerate(self.drones):
                v = getattr(d, field_name)
                if v in seen:
                    problems.append(f"drones[{i}].{field_name} = {v!r} repeats drones[{seen[v]}].{field_name}")
                seen.setdefault(v, i)
        exits = {e.name for e in self.winches.exits}
        used: dict[str, int] = {}
        for i, d in enumerate(self.drones):
            if d.helipad >= len(self.helipads):
                problems.append(f"drones[{i}].helipad = {d.helipad}: only {len(self.helipads)} helipads are listed")
            if d.winch_exit is not None:
                if d.winch_exit not in exits:
                    problems.append(f"drones[{i}].winch_exit = {d.winch_exit!r} is not one of winches.exits {sorted(exits)}")
                elif d.winch_exit in used:
                    problems.append(f"drones[{i}].winch_exit = {d.winch_exit!r} is already the exit of drones[{used[d.winch_exit]}]")
                used.setdefault(d.winch_exit, i)
        if problems:
            raise ValueError("; ".join(problems))
        return self

    def addresses(self) -> list[str]:
        """The drones' IPv4 addresses, in order."""
        return [d.address for d in self.drones]


def load_hardware_config(path: str | Path) -> HardwareConfig:
    """Read and validate a hardware registry YAML; :class:`~flyanchor.config_loader.ConfigError` names
    the file, the field and the value."""
    return load_model(path, HardwareConfig)
