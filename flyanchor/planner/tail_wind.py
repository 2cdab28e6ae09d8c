r"""Winding the tail: after the tying path, the drone orbits the bar so that its free wire winds on.

When the tying flight ends, the wire's end between its last contact with the bar and the anchor
(the *tail*) is as long as the drone is far from the bar: ≈ 0.3–0.4 m on the tying tube. Once the
wire is taut the turns grip it by friction (the capstan), so winding at the winch cannot shorten
it: the anchor then hangs that far below the bar instead of being held at it (measured in the cliff
mission: a 0.41 m tail through the whole tensioning, the anchor 0.47 m from the axis after it).

The drone shortens the tail itself, as a tetherball winds onto its pole: it flies round the bar in
the sense of the wrap (``+θ``, over the top from the near side toward the far side; the mirror
image only flips ``y``) while pushing slightly outward, so the tail stays taut and every radian
flown lays ``radius`` of it onto the bar; the drone's distance from the axis shrinks along the
tail's involute. The tail the tying flight leaves is slack, so the drone first only pulls away from the
axis for ``pull_time_s``; then the law is a velocity set-point (tangential speed plus an outward
push), flown without a position loop: the wire is the constraint that brings the drone in, and a position
reference the wire will not let the drone reach would only wind up an integral and make it bounce
on its wire (measured in the cliff mission: 0.16–0.34 m swings, the tail never wound on). The
winding stops with the drone within ``stop_gap_m`` of the target's surface, behind and below it;
when its motors go off it hangs on that short tail.

Status: experimental, off by default (``enabled``). On the simulated wire with a point-mass drone
(``tests/test_sim_tail_wind.py``) a 0.32 m tail winds down to 0.06 m in 1.5 turns and the anchor
then hangs 2 cm from the bar. In the MuJoCo missions (seed 0, oracle) the Tello on its tail is
yanked about and the result is mixed: cliff anchor 0.26–0.29 m from the axis after the climb
(0.44–0.46 m without), four_frames 0.40 / 0.32 / 0.48 / 0.17 m (≈ 0.3 m without).

Target frame as in :mod:`flyanchor.planner.tying`: ``y`` along the bar, ``z`` up in the vertical
plane, ``x`` toward the robot; angles are ``atan2(z, x)`` [rad].
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator

from flyanchor.validate import check_vector

__all__ = ["TailWindConfig", "TailWinder", "tail_wind_velocity"]


class TailWindConfig(BaseModel):
    """How the drone winds its tail onto the bar after the tying path. Lengths [m], speeds [m/s], angles [deg]."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    enabled: bool = Field(False, description="Wind the tail after the tying path (False: the tying flight ends at the path's last waypoint). Off by default: on a slippery wire (the simulated μ 0.15) the winch draws the hanging drone in along its tail until its hook catches at the crossing, which leaves no tail to wind; kept for wires that grip their tail (rough branches).")
    pull_time_s: float = Field(3.0, ge=0.0, le=30.0, description="First the drone only pulls away from the axis for this long, at pull_speed_mps: the tail the tying flight left slack is pulled straight before the orbit starts [s].")
    pull_speed_mps: float = Field(0.06, gt=0.0, le=1.0, description="See pull_time_s [m/s].")
    tangential_speed_mps: float = Field(0.15, gt=0.0, le=2.0, description="Then: speed round the bar, in the wrap's sense [m/s]; slow, because a faster drone hits the end of its tail and rebounds.")
    outward_speed_mps: float = Field(0.03, ge=0.0, le=1.0, description="... plus this push away from the axis that keeps the tail taut; the wire stops it [m/s].")
    y_gain_per_s: float = Field(1.0, ge=0.0, le=10.0, description="Gain holding the drone at the y where the winding started [1/s].")
    stop_gap_m: float = Field(0.09, gt=0.0, le=1.0, description="Winding stops once the drone's centre is this close to the target's surface (its tail is about as long) while it is in the stop sector [m].")
    stop_sector_deg: tuple[float, float] = Field((-180.0, -80.0), description="Angles θ = atan2(z, x) [deg; target frame] where the winding may stop: behind and below the target, so that the drone, its motors off, falls on in the wrap's sense (stopped above the near side it falls back and unwinds ≈ r·Δθ).")
    touch_gap_m: float = Field(0.055, gt=0.0, le=1.0, description="Winding stops anywhere once the drone's centre is this close to the target's surface (its rotor guards touch it: the tail is wound in) [m].")
    max_turns: float = Field(3.0, gt=0.0, le=10.0, description="Winding also stops after this many turns round the bar (the tail would not wind on) [-].")

    @model_validator(mode="after")
    def _check(self) -> "TailWindConfig":
        lo, hi = self.stop_sector_deg
        if not (math.isfinite(lo) and math.isfinite(hi) and -360.0 <= lo < hi <= 360.0 and hi - lo < 360.0):
            raise ValueError(f"stop_sector_deg must be (lo, hi) with -360 <= lo < hi <= 360 and hi - lo < 360, got {self.stop_sector_deg!r}")
        if not self.touch_gap_m <= self.stop_gap_m:
            raise ValueError(f"touch_gap_m must be <= stop_gap_m ({self.stop_gap_m!r}), got {self.touch_gap_m!r}")
        return self


def tail_wind_velocity(p_target_drone: ArrayLike, y_hold_m: float, config: TailWindConfig | None = None,
                       pulling: bool = False) -> NDArray[np.float64]:
    """Velocity set-point (3,) [m/s; target frame] for a drone at ``p_target_drone`` (3,) [m; target
    frame] winding its tail: ``tangential_speed_mps`` round the axis in ``+θ``, ``outward_speed_mps``
    away from it, and back toward ``y = y_hold_m`` [m] with ``y_gain_per_s``. ``pulling``: only
    ``pull_speed_mps`` away from the axis (and the y hold)."""
    cfg = config if config is not None else TailWindConfig()
    p = check_vector("p_target_drone", p_target_drone, 3)
    if not math.isfinite(y_hold_m):
        raise ValueError(f"y_hold_m must be finite, got {y_hold_m!r}")
    rho = math.hypot(p[0], p[2])
    if rho < 1e-9:
        raise ValueError(f"p_target_drone lies on the bar axis: {p}")
    c, s = p[0] / rho, p[2] / rho  # radial unit vector in x-z; the tangent (+θ) is (-s, c)
    vt, vr = (0.0, cfg.pull_speed_mps) if pulling else (cfg.tangential_speed_mps, cfg.outward_speed_mps)
    return np.array([vr * c - vt * s, cfg.y_gain_per_s * (y_hold_m - p[1]), vr * s + vt * c])


class TailWinder:
    """Per-drone state of one tail winding: the angle swept round the axis so far and whether it is over.

    :meth:`update` takes the drone's position estimate in the target frame each control period and
    returns the velocity set-point; :attr:`done` once the drone is within ``stop_gap_m`` of the
    target's surface (``target_radius_m`` [m] from its axis, e.g. the recognised diameter / 2) in the
    stop sector, within ``touch_gap_m`` anywhere, or after ``max_turns``; :attr:`reached` tells which (True = wound in, False =
    gave up on the turns). The drone's ``y`` when the winding starts is held.
    """

    def __init__(self, target_radius_m: float, config: TailWindConfig | None = None) -> None:
        if not (math.isfinite(target_radius_m) and target_radius_m >= 0.0):
            raise ValueError(f"target_radius_m must be finite and >= 0, got {target_radius_m!r}")
        self._cfg = config if config is not None else TailWindConfig()
        self.stop_radius_m = float(target_radius_m) + self._cfg.stop_gap_m
        self.touch_radius_m = float(target_radius_m) + self._cfg.touch_gap_m
        self._y: float | None = None
        self._theta_prev: float | None = None
        self.swept_rad = 0.0
        self.t_s = 0.0
        self.done = False
        self.reached = False
        self.radius_m = math.inf

    @property
    def turns(self) -> float:
        """Turns flown round the axis so far (signed, + in the wrap's sense) [-]."""
        return self.swept_rad / (2.0 * math.pi)

    def update(self, p_target_drone: ArrayLike, dt_s: float) -> NDArray[np.float64]:
        """Velocity set-point (3,) [m/s; target frame] for the drone at ``p_target_drone`` (3,) [m; target
        frame], ``dt_s`` [s] after the previous call; zeros once :attr:`done`."""
        p = check_vector("p_target_drone", p_target_drone, 3)
        if not (math.isfinite(dt_s) and dt_s >= 0.0):
            raise ValueError(f"dt_s must be finite and >= 0, got {dt_s!r}")
        self.t_s += dt_s
        if self.done:
            return np.zeros(3)
        if self._y is None:
            self._y = float(p[1])
        theta = math.atan2(p[2], p[0])
        if self._theta_prev is not None:
            self.swept_rad += (theta - self._theta_prev + math.pi) % (2.0 * math.pi) - math.pi
        self._theta_prev = theta
        self.radius_m = math.hypot(p[0], p[2])
        lo, hi = (math.radians(a) for a in self._cfg.stop_sector_deg)
        in_sector = (theta - lo) % (2.0 * math.pi) <= (hi - lo) % (2.0 * math.pi)
        if (self.radius_m <= self.stop_radius_m and in_sector) or self.radius_m <= self.touch_radius_m:
            self.done, self.reached = True, True
        elif self.swept_rad >= 2.0 * math.pi * self._cfg.max_turns:
            self.done = True
        return np.zeros(3) if self.done else tail_wind_velocity(p, self._y, self._cfg, pulling=self.t_s < self._cfg.pull_time_s)
