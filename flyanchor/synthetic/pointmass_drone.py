"""A point-mass Tello stand-in for the core-library demonstration and tests.

Not the simulator (that is MuJoCo, a later issue): a velocity-tracking point mass that answers rc
commands, with the drone's visual odometry modelled as the real one behaves — expressed in an odom
frame whose origin and heading are the take-off pose (unknown to the stack), with velocity noise
integrated into a random-walk position drift.

Frame chain: ``p_odom = T(φ) p_world + u`` with ``φ = -yaw_takeoff`` and ``u = -T(φ) p_takeoff``;
``yaw_odom = yaw_world + φ``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from flyanchor.frames import wrap_angle, yaw_matrix
from flyanchor.validate import check_positive, check_vector


@dataclass(frozen=True)
class PointMassDroneParams:
    """Parameters of :class:`PointMassDrone`."""

    v_at_rc100_mps: float = 1.0
    """Body velocity set-point at rc = 100 [m/s]."""
    yaw_rate_at_rc100_rps: float = 1.5
    """Yaw rate set-point at rc d = 100 [rad/s], clockwise positive as on the Tello."""
    tau_s: float = 0.25
    """First-order lag of the velocity tracking [s]."""
    odom_velocity_noise_mps: float = 0.02
    """White noise on the reported odom velocity [m/s]."""
    odom_drift_mps_per_sqrt_s: float = 0.01
    """Random-walk density of the odom position drift [m/sqrt(s)]."""
    odom_yaw_noise_rad: float = 0.005
    """White noise on the reported odom yaw [rad]."""

    def __post_init__(self) -> None:
        check_positive("v_at_rc100_mps", self.v_at_rc100_mps)
        check_positive("yaw_rate_at_rc100_rps", self.yaw_rate_at_rc100_rps)
        check_positive("tau_s", self.tau_s)
        check_positive("odom_velocity_noise_mps", self.odom_velocity_noise_mps, allow_zero=True)
        check_positive("odom_drift_mps_per_sqrt_s", self.odom_drift_mps_per_sqrt_s, allow_zero=True)
        check_positive("odom_yaw_noise_rad", self.odom_yaw_noise_rad, allow_zero=True)


@dataclass
class OdomReading:
    """One odometry message, all in the drone's odom frame."""

    p_odom: NDArray[np.float64]
    """Position (3,) [m; odom frame]."""
    v_odom: NDArray[np.float64]
    """Velocity (3,) [m/s; odom frame]."""
    yaw_odom: float
    """Yaw [rad; odom frame]."""


@dataclass
class PointMassDrone:
    """Truth state of one simulated drone. ``p_world``/``v_world``/``yaw_world`` are hidden from the stack."""

    p_world: NDArray[np.float64]
    yaw_world: float
    params: PointMassDroneParams
    rng: np.random.Generator
    v_world: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    _rc: NDArray[np.float64] = field(default_factory=lambda: np.zeros(4))
    _drift_odom: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        self.p_world = check_vector("p_world", self.p_world, 3).copy()
        self.phi = -float(self.yaw_world)
        self.u = -yaw_matrix(self.phi) @ self.p_world

    def send_rc(self, a: int, b: int, c: int, d: int) -> None:
        """Tello rc: a = right, b = forward, c = up, d = clockwise yaw, each in -100..100."""
        rc = np.array([a, b, c, d], dtype=np.float64)
        if rc.shape != (4,) or np.any(np.abs(rc) > 100):
            raise ValueError(f"rc values must lie in -100..100, got {[a, b, c, d]}")
        self._rc = rc

    def step(self, dt_s: float) -> None:
        """Advance the truth by ``dt_s`` [s] under the last rc command."""
        check_positive("dt_s", dt_s)
        a, b, c, d = self._rc / 100.0
        v_body = self.params.v_at_rc100_mps * np.array([b, -a, c])
        v_sp_world = yaw_matrix(self.yaw_world) @ v_body
        alpha = 1.0 - math.exp(-dt_s / self.params.tau_s)
        self.v_world = self.v_world + alpha * (v_sp_world - self.v_world)
        self.p_world = self.p_world + self.v_world * dt_s
        self.p_world[2] = max(self.p_world[2], 0.0)
        self.yaw_world = float(wrap_angle(self.yaw_world - d * self.params.yaw_rate_at_rc100_rps * dt_s))
        self._drift_odom += self.rng.normal(0.0, self.params.odom_drift_mps_per_sqrt_s * math.sqrt(dt_s), 3)

    def odometry(self) -> OdomReading:
        """The drone's own visual odometry [odom frame], with drift and noise."""
        T = yaw_matrix(self.phi)
        p_odom = T @ self.p_world + self.u + self._drift_odom
        v_odom = T @ self.v_world + self.rng.normal(0.0, self.params.odom_velocity_noise_mps, 3)
        yaw_odom = float(wrap_angle(self.yaw_world + self.phi + self.rng.normal(0.0, self.params.odom_yaw_noise_rad)))
        return OdomReading(p_odom=p_odom, v_odom=v_odom, yaw_odom=yaw_odom)
