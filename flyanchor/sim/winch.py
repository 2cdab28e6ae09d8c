"""One of CubiX's winches: paid-out length, rate-limited length command, torque (tension) limit.

The winch owns the *paid-out length* L [m] of its wire (free wire between the exit and the
anchor, 0 ≤ L ≤ ``max_length_m``); :class:`flyanchor.sim.wire.Wire` realises it. Each
:meth:`Winch.update` moves L toward the commanded target at no more than the commanded speed
(≤ ``max_speed_mps``, 0.242 m/s on CubiX), given the tension [N] the wire reports.

Tension limit (the motor's torque–speed characteristic): while *winding* (L decreasing), the
allowed winding speed falls linearly from full speed at ``knee_fraction · tension_limit_n`` to
zero at ``tension_limit_n``; at or above the limit the winch **stalls** — it holds its length and
:attr:`Winch.stalled` is True. Winding therefore never drives the tension above the limit (up to
one step's stiffness × speed × dt overshoot when the knee is set to 1). Paying out is always
allowed. A stalled winch does *not* pay out backwards unless ``slip`` is configured: then, with a
tension above the limit, the drum slips and pays out at up to ``max_speed_mps`` (full speed at
``(1 + 1 - knee_fraction) · limit``), which bounds the tension from above when an external load
(e.g. CubiX's weight) pulls harder than the motor can hold. Without ``slip``, an external load
above the limit is held (the reading then exceeds the limit; the motor's brake holds it).
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator

from flyanchor.limits import CUBIX_MAX_TENSION_N, CUBIX_MAX_WINCH_SPEED_MPS, CUBIX_MAX_WIRE_LENGTH_M
from flyanchor.validate import check_in_range, check_positive


class WinchParams(BaseModel):
    """Winch limits. SI units."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    max_length_m: float = Field(CUBIX_MAX_WIRE_LENGTH_M, gt=0.0, le=100.0, description="Wire stored on the drum, i.e. the largest paid-out length [m].")
    min_length_m: float = Field(0.02, ge=0.0, le=1.0, description="Shortest paid-out length (wire end stays just outside the exit) [m].")
    max_speed_mps: float = Field(CUBIX_MAX_WINCH_SPEED_MPS, gt=0.0, le=10.0, description="Largest pay-out / winding speed [m/s].")
    tension_limit_n: float = Field(CUBIX_MAX_TENSION_N, gt=0.0, le=10000.0, description="Largest continuous tension; winding stalls here [N].")
    knee_fraction: float = Field(0.8, gt=0.0, le=1.0, description="Fraction of the limit above which the winding speed drops linearly to 0 [-].")
    slip: bool = Field(False, description="Pay out (drum slips) while the tension exceeds the limit.")

    @model_validator(mode="after")
    def _check(self) -> "WinchParams":
        if not self.min_length_m < self.max_length_m:
            raise ValueError(f"min_length_m must be < max_length_m ({self.max_length_m!r}), got {self.min_length_m!r}")
        return self


class Winch:
    """A rate- and tension-limited winch.

    paid_out_m: initial paid-out length [m], within [min_length_m, max_length_m].
    """

    def __init__(self, params: WinchParams | None = None, paid_out_m: float = 0.5) -> None:
        self.params = params if params is not None else WinchParams()
        P = self.params
        self._length_m = check_in_range("paid_out_m", paid_out_m, P.min_length_m, P.max_length_m)
        self._target_m = self._length_m
        self._speed_mps = P.max_speed_mps
        self._tension_n = 0.0
        self._stalled = False
        self._rate_mps = 0.0

    # ------------------------------------------------------------------ commands
    def command_length(self, target_m: float, speed_mps: float | None = None) -> None:
        """Move the paid-out length toward ``target_m`` [m] at ``speed_mps`` [m/s] (default: max)."""
        P = self.params
        self._target_m = check_in_range("target_m", target_m, P.min_length_m, P.max_length_m)
        if speed_mps is not None:
            self._speed_mps = check_in_range("speed_mps", speed_mps, 0.0, P.max_speed_mps)
        else:
            self._speed_mps = P.max_speed_mps

    def wind(self, speed_mps: float | None = None) -> None:
        """Wind in (toward ``min_length_m``) at ``speed_mps`` [m/s] until stalled or empty."""
        self.command_length(self.params.min_length_m, speed_mps)

    def pay_out(self, speed_mps: float | None = None) -> None:
        """Pay out (toward ``max_length_m``) at ``speed_mps`` [m/s]."""
        self.command_length(self.params.max_length_m, speed_mps)

    def hold(self) -> None:
        """Hold the current length."""
        self._target_m = self._length_m

    # ------------------------------------------------------------------ stepping
    def update(self, dt: float, tension_n: float) -> float:
        """Advance by ``dt`` [s] given the wire tension at the exit ``tension_n`` [N]; returns the
        paid-out length [m]."""
        P = self.params
        h = check_positive("dt", dt)
        T = check_positive("tension_n", tension_n, allow_zero=True)
        self._tension_n = T
        lim = P.tension_limit_n
        knee = P.knee_fraction * lim
        err = self._target_m - self._length_m
        v_cmd = max(-self._speed_mps, min(self._speed_mps, err / h))  # m/s, + pays out
        self._stalled = False
        if v_cmd < 0.0:  # winding: torque–speed characteristic
            if T >= lim:
                scale = 0.0
            elif T <= knee or lim <= knee:
                scale = 1.0
            else:
                scale = (lim - T) / (lim - knee)
            v_cmd *= scale
            self._stalled = T >= lim or scale == 0.0
        if P.slip and T > lim:
            band = max(lim - knee, 1e-9)
            v_slip = P.max_speed_mps * min(1.0, (T - lim) / band)
            v_cmd = max(v_cmd, v_slip)
        new = min(P.max_length_m, max(P.min_length_m, self._length_m + v_cmd * h))
        self._rate_mps = (new - self._length_m) / h
        self._length_m = new
        return new

    # ------------------------------------------------------------------ readings
    @property
    def paid_out_m(self) -> float:
        """Paid-out length [m]."""
        return self._length_m

    @property
    def target_m(self) -> float:
        """Commanded length [m]."""
        return self._target_m

    @property
    def tension_n(self) -> float:
        """Last tension reading [N]."""
        return self._tension_n

    @property
    def rate_mps(self) -> float:
        """Length rate of the last update [m/s] (+ paying out, − winding)."""
        return self._rate_mps

    @property
    def stalled(self) -> bool:
        """True when the last update wanted to wind but the tension limit stopped it."""
        return self._stalled


__all__ = ["Winch", "WinchParams"]
