"""Position controller of one flying anchor: world-frame PID → body-frame velocity → Tello rc.

Following the paper, the fused anchor position ``p_world`` is driven to the waypoint and the fused
velocity to zero: per world axis

    u = Kp·(p_ref - p) + I - Kd·ṗ,        I = Ki·∫(p_ref - p) dt        [m/s; world]

The derivative term acts on the fused velocity (never on a differentiated position error, so a
waypoint switch causes no derivative kick). The integral is stored as its contribution to ``u``
[m/s], clamped per axis to ``integral_limit_mps``, and protected against wind-up while ``u``
saturates (conditional integration or back-calculation). The command vector is limited in norm to
``max_speed_mps``, rotated into the drone's body frame by its fused yaw (body x forward, y left,
z up; roll and pitch assumed ≈ 0), and only then converted to Tello rc units by
:func:`velocity_body_to_rc`. Yaw is held by a P loop on the wrapped yaw error.

One :class:`AnchorPid` per drone: all state lives in the instance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator

from flyanchor.frames import yaw_matrix
from flyanchor.validate import check_positive, check_vector, vector3_as_floats

#: Largest Tello rc magnitude.
RC_MAX = 100

Gain3 = tuple[float, float, float]


class PidConfig(BaseModel):
    """Gains and limits of :class:`AnchorPid`. Gains are per world axis (x, y, z)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kp_xyz: Gain3 = Field((1.0, 1.0, 1.2), description="Proportional gain [(m/s)/m = 1/s] per world axis.")
    ki_xyz: Gain3 = Field((0.15, 0.15, 0.2), description="Integral gain [(m/s)/(m·s) = 1/s²] per world axis.")
    kd_xyz: Gain3 = Field((0.2, 0.2, 0.2), description="Velocity-damping gain [(m/s)/(m/s) = 1] per world axis; D = -Kd·ṗ.")
    integral_limit_mps: float = Field(0.2, ge=0.0, description="Clamp of each axis' integral contribution |I| [m/s].")
    anti_windup: Literal["conditional", "back_calculation", "none"] = Field(
        "conditional",
        description="While the command saturates: 'conditional' stops integrating axes that push further into "
        "saturation, 'back_calculation' bleeds the integral by kaw·(u_sat - u), 'none' only clamps.",
    )
    kaw_per_s: float = Field(2.0, ge=0.0, description="Back-calculation gain [1/s] (used with anti_windup='back_calculation').")
    max_speed_mps: float = Field(0.5, gt=0.0, description="Limit on the norm of the world velocity command [m/s].")
    v_at_rc100_mps: float = Field(1.0, gt=0.0, description="Body velocity [m/s] the drone flies at rc = ±100 (calibration).")
    kp_yaw_per_s: float = Field(1.0, ge=0.0, description="Yaw P gain [(rad/s)/rad].")
    max_yaw_rate_rad_s: float = Field(1.0, gt=0.0, description="Limit on the yaw-rate command [rad/s].")
    yaw_rate_at_rc100_rad_s: float = Field(
        math.radians(100.0), gt=0.0, description="Yaw rate [rad/s] at rc d = ±100 (calibration)."
    )

    @model_validator(mode="after")
    def _check(self) -> "PidConfig":
        for name in ("kp_xyz", "ki_xyz", "kd_xyz"):
            g = getattr(self, name)
            if not all(math.isfinite(v) and v >= 0.0 for v in g):
                raise ValueError(f"{name} must be finite and >= 0, got {g!r}")
        if self.max_speed_mps > self.v_at_rc100_mps:
            raise ValueError(
                f"max_speed_mps must not exceed v_at_rc100_mps ({self.v_at_rc100_mps!r}) so rc never clips "
                f"behind the controller's back, got {self.max_speed_mps!r}"
            )
        if self.max_yaw_rate_rad_s > self.yaw_rate_at_rc100_rad_s:
            raise ValueError(
                f"max_yaw_rate_rad_s must not exceed yaw_rate_at_rc100_rad_s ({self.yaw_rate_at_rc100_rad_s!r}), "
                f"got {self.max_yaw_rate_rad_s!r}"
            )
        return self


@dataclass(frozen=True)
class AnchorCommand:
    """One controller output.

    v_world_mps: (3,) velocity command [m/s; world] after the speed limit.
    v_body_mps: (3,) the same in the drone body frame [m/s; body: x forward, y left, z up].
    yaw_rate_rad_s: yaw-rate command [rad/s], + counter-clockwise seen from above (about world z).
    rc: Tello ``(a, b, c, d)`` ints in -100..100 (a +right, b +forward, c +up, d +clockwise).
    saturated: True when the speed limit was active this step.
    """

    v_world_mps: NDArray[np.float64]
    v_body_mps: NDArray[np.float64]
    yaw_rate_rad_s: float
    rc: tuple[int, int, int, int]
    saturated: bool


def _rc_scale(value: float, full_scale: float) -> int:
    return int(max(-RC_MAX, min(RC_MAX, round(value / full_scale * RC_MAX))))


def velocity_body_to_rc(
    v_body_mps: ArrayLike,
    yaw_rate_rad_s: float,
    v_at_rc100_mps: float,
    yaw_rate_at_rc100_rad_s: float,
) -> tuple[int, int, int, int]:
    """Body velocity (3,) [m/s; body: x forward, y left, z up] and yaw rate [rad/s, +CCW] → Tello rc.

    Returns ints ``(a, b, c, d)`` clamped to -100..100: a = left/right (+right, so a ∝ -v_y),
    b = forward/backward (+forward ∝ v_x), c = up/down (+up ∝ v_z), d = yaw (+clockwise ∝ -rate).
    Each is ``round(value / full_scale · 100)``.
    """
    v = check_vector("v_body_mps", v_body_mps, 3)
    rate = float(yaw_rate_rad_s)
    if not math.isfinite(rate):
        raise ValueError(f"yaw_rate_rad_s must be finite, got {yaw_rate_rad_s!r}")
    s = check_positive("v_at_rc100_mps", v_at_rc100_mps)
    sy = check_positive("yaw_rate_at_rc100_rad_s", yaw_rate_at_rc100_rad_s)
    return (_rc_scale(-v[1], s), _rc_scale(v[0], s), _rc_scale(v[2], s), _rc_scale(-rate, sy))


def rc_to_velocity_body(
    rc: tuple[int, int, int, int] | ArrayLike,
    v_at_rc100_mps: float,
    yaw_rate_at_rc100_rad_s: float,
) -> tuple[NDArray[np.float64], float]:
    """Inverse of :func:`velocity_body_to_rc` (up to rounding): rc (a, b, c, d) → (v_body (3,) [m/s], yaw rate [rad/s, +CCW])."""
    r = check_vector("rc", rc, 4)
    if np.any(np.abs(r) > RC_MAX):
        raise ValueError(f"rc values must lie in [-{RC_MAX}, {RC_MAX}], got {r}")
    s = check_positive("v_at_rc100_mps", v_at_rc100_mps) / RC_MAX
    sy = check_positive("yaw_rate_at_rc100_rad_s", yaw_rate_at_rc100_rad_s) / RC_MAX
    return np.array([r[1] * s, -r[0] * s, r[2] * s]), float(-r[3] * sy)


def world_to_body_velocity(v_world_mps: ArrayLike, yaw_world_rad: float) -> NDArray[np.float64]:
    """Rotate a velocity (3,) [m/s; world] into the yaw-only body frame: ``yaw_matrix(yaw).T @ v``."""
    return yaw_matrix(float(yaw_world_rad)).T @ check_vector("v_world_mps", v_world_mps, 3)


_TWO_PI = 2.0 * math.pi




class AnchorPid:
    """World-frame PID for one drone; see the module docstring. Not thread-shared: one per drone.

    The hot path works on Python floats: the gains and limits are copied out of :attr:`config` when
    it is set (assigning a new config refreshes them), and the integral is kept as three floats.
    Every value is computed with the same per-axis operations as the vector formulation in the
    module docstring (the norm and the yaw rotation may round differently from numpy's BLAS kernels
    in the last bit).
    """

    def __init__(self, config: PidConfig | None = None) -> None:
        self.config = config if config is not None else PidConfig()
        self._i0 = self._i1 = self._i2 = 0.0

    @property
    def config(self) -> PidConfig:
        """Gains and limits (frozen); assigning a new one keeps the integral."""
        return self._config

    @config.setter
    def config(self, config: PidConfig) -> None:
        self._config = config
        self._kp = tuple(float(g) for g in config.kp_xyz)
        self._ki = tuple(float(g) for g in config.ki_xyz)
        self._kd = tuple(float(g) for g in config.kd_xyz)
        self._ilim = float(config.integral_limit_mps)
        self._aw = config.anti_windup
        self._kaw = float(config.kaw_per_s)
        self._vmax = float(config.max_speed_mps)
        self._v_rc = float(config.v_at_rc100_mps)
        self._kp_yaw = float(config.kp_yaw_per_s)
        self._rate_max = float(config.max_yaw_rate_rad_s)
        self._rate_rc = float(config.yaw_rate_at_rc100_rad_s)

    @property
    def integral_mps(self) -> NDArray[np.float64]:
        """Current integral contribution (3,) [m/s; world] (a copy)."""
        return np.array([self._i0, self._i1, self._i2])

    def reset(self) -> None:
        """Clear the integral (e.g. on a new flight or after a long pause)."""
        self._i0 = self._i1 = self._i2 = 0.0

    def step(
        self,
        p_world: ArrayLike,
        v_world: ArrayLike,
        p_world_ref: ArrayLike,
        yaw_world_rad: float,
        dt_s: float,
        yaw_world_ref_rad: float | None = None,
    ) -> AnchorCommand:
        """One control step.

        p_world (3,) [m; world] and v_world (3,) [m/s; world]: fused anchor state; p_world_ref (3,)
        [m; world]: waypoint; yaw_world_rad [rad]: fused yaw; dt_s [s]: time since the last step;
        yaw_world_ref_rad [rad]: yaw to hold, or None for no yaw command.
        """
        p0, p1, p2 = vector3_as_floats("p_world", p_world)
        v0, v1, v2 = vector3_as_floats("v_world", v_world)
        r0, r1, r2 = vector3_as_floats("p_world_ref", p_world_ref)
        yaw = float(yaw_world_rad)
        if not math.isfinite(yaw):
            raise ValueError(f"yaw_world_rad must be finite, got {yaw_world_rad!r}")
        dt = check_positive("dt_s", dt_s)
        kp0, kp1, kp2 = self._kp
        ki0, ki1, ki2 = self._ki
        kd0, kd1, kd2 = self._kd

        # e = ref - p;  u = Kp e + I - Kd v  (per axis)
        e0, e1, e2 = r0 - p0, r1 - p1, r2 - p2
        u0 = kp0 * e0 + self._i0 - kd0 * v0
        u1 = kp1 * e1 + self._i1 - kd1 * v1
        u2 = kp2 * e2 + self._i2 - kd2 * v2
        speed = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
        vmax = self._vmax
        saturated = speed > vmax
        if saturated:
            scale = vmax / speed
            s0, s1, s2 = u0 * scale, u1 * scale, u2 * scale
        else:
            s0, s1, s2 = u0, u1, u2

        i0, i1, i2 = self._i0, self._i1, self._i2
        aw = self._aw
        if aw == "back_calculation":
            kaw = self._kaw
            i0 += dt * (ki0 * e0 + kaw * (s0 - u0))
            i1 += dt * (ki1 * e1 + kaw * (s1 - u1))
            i2 += dt * (ki2 * e2 + kaw * (s2 - u2))
        elif aw == "conditional" and saturated:
            # Axes where e·u > 0 would be pushed deeper into saturation: they do not integrate.
            i0 += 0.0 if e0 * u0 > 0.0 else dt * ki0 * e0
            i1 += 0.0 if e1 * u1 > 0.0 else dt * ki1 * e1
            i2 += 0.0 if e2 * u2 > 0.0 else dt * ki2 * e2
        else:
            i0 += dt * ki0 * e0
            i1 += dt * ki1 * e1
            i2 += dt * ki2 * e2
        lim = self._ilim
        nlim = -lim
        self._i0 = min(max(i0, nlim), lim)
        self._i1 = min(max(i1, nlim), lim)
        self._i2 = min(max(i2, nlim), lim)

        if yaw_world_ref_rad is None:
            rate = 0.0
        else:
            yaw_ref = float(yaw_world_ref_rad)
            if not math.isfinite(yaw_ref):
                raise ValueError(f"yaw_world_ref_rad must be finite, got {yaw_world_ref_rad!r}")
            rate = self._kp_yaw * ((yaw_ref - yaw + math.pi) % _TWO_PI - math.pi)  # wrap_angle
            rate = max(-self._rate_max, min(self._rate_max, rate))

        # v_body = yaw_matrix(yaw)ᵀ u_sat
        c, s = math.cos(yaw), math.sin(yaw)
        b0 = c * s0 + s * s1
        b1 = c * s1 - s * s0
        # Tello rc as velocity_body_to_rc: round(value / full_scale · 100), clamped to ±100.
        vs = self._v_rc
        a = round(-b1 / vs * RC_MAX)
        b = round(b0 / vs * RC_MAX)
        cz = round(s2 / vs * RC_MAX)
        d = round(-rate / self._rate_rc * RC_MAX)
        rc = (
            a if -RC_MAX <= a <= RC_MAX else (RC_MAX if a > 0 else -RC_MAX),
            b if -RC_MAX <= b <= RC_MAX else (RC_MAX if b > 0 else -RC_MAX),
            cz if -RC_MAX <= cz <= RC_MAX else (RC_MAX if cz > 0 else -RC_MAX),
            d if -RC_MAX <= d <= RC_MAX else (RC_MAX if d > 0 else -RC_MAX),
        )
        return AnchorCommand(
            v_world_mps=np.array((s0, s1, s2)),
            v_body_mps=np.array((b0, b1, s2)),
            yaw_rate_rad_s=rate,
            rc=rc,
            saturated=saturated,
        )

    def velocity_command(self, v_world_ref: ArrayLike, yaw_world_rad: float) -> AnchorCommand:
        """A velocity set-point (3,) [m/s; world] flown as it is (no position loop; e.g. a drone winding
        its wire while the wire holds it): limited to ``max_speed_mps``, turned into the body frame by
        the fused yaw [rad] and into rc; no yaw command. The integral is cleared (the position loop
        starts afresh when it takes over again)."""
        v = check_vector("v_world_ref", v_world_ref, 3).copy()
        yaw = float(yaw_world_rad)
        if not math.isfinite(yaw):
            raise ValueError(f"yaw_world_rad must be finite, got {yaw_world_rad!r}")
        speed = float(np.linalg.norm(v))
        saturated = speed > self._vmax
        if saturated:
            v *= self._vmax / speed
        self.reset()
        v_body = world_to_body_velocity(v, yaw)
        rc = velocity_body_to_rc(v_body, 0.0, self._v_rc, self._rate_rc)
        return AnchorCommand(v_world_mps=v, v_body_mps=v_body, yaw_rate_rad_s=0.0, rc=rc, saturated=saturated)


__all__ = [
    "RC_MAX",
    "AnchorCommand",
    "AnchorPid",
    "PidConfig",
    "rc_to_velocity_body",
    "velocity_body_to_rc",
    "world_to_body_velocity",
]
