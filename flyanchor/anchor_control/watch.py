"""Whether a flying anchor is still a live, airborne drone, from the data the stack sees.

:class:`DroneWatch` looks at one drone's link, once per control period while the stack expects the
drone in the air with its motors on, and names the first sign that it is not:

* ``not_flying`` — the link says the drone no longer flies (it landed by itself, or its motors
  stopped);
* ``odometry_frozen`` — no new odometry reading for ``frozen_after_s``: the reading's stamp
  (:attr:`~flyanchor.sensors.OdomReading.t_s`) has not advanced, or, from a link that stamps nothing,
  the same reading bit for bit (the stream stopped or froze; a hovering Tello's quantised state can
  repeat its values, never its stamp);
* ``falling`` — its odometry has sunk faster than ``fall_speed_mps`` for ``fall_time_s`` (faster
  than any descent the controller commands: the motors stopped).

Pure logic over readings; the mission decides what to do (it fails safe, naming the drone).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from flyanchor.sensors import OdomReading

__all__ = ["DroneFault", "DroneFaultKind", "DroneWatch", "DroneWatchConfig"]


class DroneWatchConfig(BaseModel):
    """Thresholds of :class:`DroneWatch`."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    frozen_after_s: float = Field(1.0, gt=0.0, le=10.0, description="no new odometry reading (its stamp, or unstamped its values, unchanged) this long is frozen [s]; a Tello sends 10 readings a second")
    fall_speed_mps: float = Field(1.5, gt=0.0, le=20.0, description="sinking faster than this is falling [m/s]; above the fastest descent the PID commands (its velocity at rc 100)")
    fall_time_s: float = Field(0.2, ge=0.0, le=5.0, description="... for at least this long [s]")


class DroneFaultKind(str, Enum):
    """What :class:`DroneWatch` found."""

    NOT_FLYING = "not_flying"
    ODOMETRY_FROZEN = "odometry_frozen"
    FALLING = "falling"


@dataclass(frozen=True)
class DroneFault:
    """A drone found lost: ``kind``, when [s; rig clock] and a sentence naming the evidence."""

    kind: DroneFaultKind
    t_s: float
    reason: str


class DroneWatch:
    """One drone's watch (see the module docstring). Call :meth:`update` every control period while the
    drone should fly, :meth:`reset` whenever it is not expected to (parked, hanging, landed)."""

    def __init__(self, config: DroneWatchConfig | None = None) -> None:
        self.config = config or DroneWatchConfig()
        self.reset()

    def reset(self) -> None:
        """Forget the readings seen so far."""
        self._last: OdomReading | None = None
        self._same_since_s: float | None = None
        self._sinking_since_s: float | None = None

    def update(self, t_s: float, odometry: OdomReading, is_flying: bool) -> DroneFault | None:
        """Look at the link's state at ``t_s`` [s]: its latest ``odometry`` reading [odom frame] and
        whether it says the drone flies. Returns the fault found, or None while all is well."""
        c = self.config
        if not is_flying:
            return DroneFault(DroneFaultKind.NOT_FLYING, t_s, "the drone's link reports it no longer flies "
                                                              "(it landed by itself or its motors stopped)")
        last = self._last
        if last is not None and _no_newer(last, odometry):
            if self._same_since_s is None:
                self._same_since_s = t_s
        else:
            self._same_since_s = None
        self._last = OdomReading(np.array(odometry.p_odom, dtype=np.float64), np.array(odometry.v_odom, dtype=np.float64),
                                 float(odometry.yaw_odom), float(odometry.t_s))
        if self._same_since_s is not None:
            frozen_s = t_s - self._same_since_s
            if frozen_s + 1e-9 >= c.frozen_after_s:
                return DroneFault(DroneFaultKind.ODOMETRY_FROZEN, t_s,
                                  f"no new odometry reading for {frozen_s:.1f} s (stream stopped or frozen)")
        vz = float(np.asarray(odometry.v_odom, dtype=np.float64)[2])
        if vz < -c.fall_speed_mps:
            if self._sinking_since_s is None:
                self._sinking_since_s = t_s
            if t_s - self._sinking_since_s + 1e-9 >= c.fall_time_s:
                return DroneFault(DroneFaultKind.FALLING, t_s, f"its odometry sinks at {-vz:.1f} m/s, faster than "
                                                                f"{c.fall_speed_mps:g} m/s (falling)")
        else:
            self._sinking_since_s = None
        return None


def _no_newer(a: OdomReading, b: OdomReading) -> bool:
    """Whether ``b`` is no newer than ``a``: the same stamp, or (unstamped) the same values."""
    ta, tb = float(a.t_s), float(b.t_s)
    if math.isfinite(ta) and math.isfinite(tb):
        return tb <= ta
    return (float(a.yaw_odom) == float(b.yaw_odom) and np.array_equal(a.p_odom, b.p_odom)
            and np.array_equal(a.v_odom, b.v_odom))
