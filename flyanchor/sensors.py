"""Sensor data types shared by the stack, the simulator and the hardware drivers.

Importing this module loads numpy and pydantic only (no simulator, no device driver), so every layer
can use it.

* :class:`CameraIntrinsics` — pinhole intrinsics of the RGB-D depth stream;
* :class:`RgbdFrame` — one aligned RGB-D frame (the D455 on CubiX's head, simulated or real);
* :class:`OdomReading` — one odometry reading of a flying anchor in its odom frame;
* :class:`WinchState` — one winch reading.

Camera frames: optical (x right, y down, z forward). Pixel convention (OpenCV): the centre of pixel
column ``u`` / row ``v`` (integer indices into the image array) has image coordinates ``(u, v)``, so a
camera-frame point ``(x, y, z)`` projects to ``u = fx·x/z + cx``, ``v = fy·y/z + cy``. Detection boxes
elsewhere in this package use pixel-edge (slicing) coordinates ``(x1, y1, x2, y2)``: the box covers
``image[y1:y2, x1:x2]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field

from flyanchor.validate import check_in_range, check_int_at_least

__all__ = [
    "D455_HEIGHT",
    "D455_HFOV_DEG",
    "D455_VFOV_DEG",
    "D455_WIDTH",
    "CameraIntrinsics",
    "OdomReading",
    "RgbdFrame",
    "WinchState",
]

#: RealSense D455 depth field of view [deg] (horizontal, vertical), from the datasheet (≈ 87° × 58°).
D455_HFOV_DEG: float = 87.0
D455_VFOV_DEG: float = 58.0
#: Default D455 depth stream resolution [px].
D455_WIDTH: int = 848
D455_HEIGHT: int = 480


class CameraIntrinsics(BaseModel):
    """Pinhole intrinsics [px] of an undistorted depth image of ``width`` × ``height`` pixels."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    width: int = Field(gt=0, description="image width [px]")
    height: int = Field(gt=0, description="image height [px]")
    fx: float = Field(gt=0, allow_inf_nan=False, description="focal length along x [px]")
    fy: float = Field(gt=0, allow_inf_nan=False, description="focal length along y [px]")
    cx: float = Field(allow_inf_nan=False, description="principal point column [px]")
    cy: float = Field(allow_inf_nan=False, description="principal point row [px]")

    @classmethod
    def from_fov(
        cls,
        width: int = D455_WIDTH,
        height: int = D455_HEIGHT,
        hfov_deg: float = D455_HFOV_DEG,
        vfov_deg: float = D455_VFOV_DEG,
    ) -> "CameraIntrinsics":
        """Intrinsics of a centred pinhole with the given full fields of view [deg] (defaults: D455 848×480)."""
        w = check_int_at_least("width", width, 1)
        h = check_int_at_least("height", height, 1)
        hfov = check_in_range("hfov_deg", hfov_deg, 1e-3, 179.0)
        vfov = check_in_range("vfov_deg", vfov_deg, 1e-3, 179.0)
        fx = 0.5 * w / math.tan(math.radians(hfov) / 2.0)
        fy = 0.5 * h / math.tan(math.radians(vfov) / 2.0)
        return cls(width=w, height=h, fx=fx, fy=fy, cx=(w - 1) / 2.0, cy=(h - 1) / 2.0)

    @property
    def shape(self) -> tuple[int, int]:
        """Image array shape (height, width)."""
        return (self.height, self.width)

    def matrix(self) -> NDArray[np.float64]:
        """Camera matrix K (3, 3) [px]."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def project(self, points_camera: ArrayLike) -> NDArray[np.float64]:
        """Project points (N, 3) [m; camera optical frame], z > 0, to pixel coordinates (N, 2) [px] (u, v)."""
        pts = np.asarray(points_camera, dtype=np.float64).reshape(-1, 3)
        z = pts[:, 2]
        return np.column_stack([self.fx * pts[:, 0] / z + self.cx, self.fy * pts[:, 1] / z + self.cy])

    def pixel_footprint_m(self, depth_m: float) -> float:
        """Lateral size [m] of one pixel (mean of x and y) at z-depth ``depth_m`` [m]."""
        return float(depth_m) * 0.5 * (1.0 / self.fx + 1.0 / self.fy)


@dataclass(frozen=True)
class RgbdFrame:
    """One aligned D455 frame.

    ``rgb`` (H, W, 3) uint8; ``depth_m`` (H, W) float32 z-depth [m], 0 = invalid; ``timestamp_s``
    simulation time [s]; ``T_world_camera`` (4, 4) optical camera frame → world; ``intrinsics`` of
    both images (they are aligned: same pixel grid)."""

    rgb: NDArray[np.uint8]
    depth_m: NDArray[np.float32]
    timestamp_s: float
    T_world_camera: NDArray[np.float64]
    intrinsics: CameraIntrinsics


class OdomReading(NamedTuple):
    """One odometry reading of a drone, in its odom frame (satisfies the EKF's ``OdometryLike``).

    Unpacks as ``p_odom, v_odom, yaw_odom, t_s = link.odometry()``.
    """

    p_odom: NDArray[np.float64]
    """Position (3,) [m; odom frame: x forward, y left, z up at take-off]."""
    v_odom: NDArray[np.float64]
    """Velocity (3,) [m/s; odom frame]."""
    yaw_odom: float
    """Yaw [rad; odom frame, counter-clockwise about +z]."""
    t_s: float = math.nan
    """When the reading was made [s; the link's clock]: a link that has nothing newer returns the same
    stamp again (NaN: the link does not say)."""


class WinchState(NamedTuple):
    """One winch reading; unpacks as ``paid_out_m, tension_n = winch.read()``."""

    paid_out_m: float
    """Wire paid out from the drum [m]."""
    tension_n: float
    """Measured wire tension [N]."""
