"""Software-enforced winch limits and the winch back-end factory.

:class:`LimitedWinch` wraps any :class:`~flyanchor.hardware.protocols.WinchDrive` and enforces
:class:`WinchLimits` (CubiX: ≤ 180 N continuous tension, ≤ 5.3 m of wire, ≤ 242 mm/s) *before*
anything reaches the motor:

* a command beyond a limit raises ``ValueError`` naming the value and the limit; nothing is sent;
* a reading whose tension exceeds the limit makes the wrapper *hold* the winch at once, record a
  fault (:attr:`LimitedWinch.fault`) and refuse further winding (shortening) until
  :meth:`LimitedWinch.clear_fault`; paying out (which relieves the tension) and holding stay allowed.

Back-ends (:func:`make_winch_drives`): ``sim`` (the simulator's winches, built by
:func:`flyanchor.sim.devices.make_sim_winch_drives` over a ``SimWorld``), ``none``
(no winches, e.g. a drones-only session), or a real back-end registered with
:func:`register_winch_backend` or through the ``flyanchor.winch_backends`` entry-point group. CubiX's
winch-module protocol is not public, so no real back-end ships with flyanchor; see
``flyanchor/hardware/README.md`` ("Adding the CubiX winch driver").
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from importlib import metadata
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from flyanchor.hardware.protocols import WinchDrive
# CubiX's winch limits (flyanchor.limits), exported here under this module's names
from flyanchor.limits import CUBIX_MAX_TENSION_N
from flyanchor.limits import CUBIX_MAX_WINCH_SPEED_MPS as CUBIX_MAX_SPEED_MPS
from flyanchor.limits import CUBIX_MAX_WIRE_LENGTH_M as CUBIX_MAX_LENGTH_M
from flyanchor.sensors import WinchState

__all__ = [
    "CUBIX_MAX_LENGTH_M",
    "CUBIX_MAX_SPEED_MPS",
    "CUBIX_MAX_TENSION_N",
    "LimitedWinch",
    "WinchFault",
    "WinchLimits",
    "make_winch_drive",
    "make_winch_drives",
    "hold_all",
    "register_winch_backend",
    "winch_backends",
]


ENTRY_POINT_GROUP = "flyanchor.winch_backends"


class WinchFault(RuntimeError):
    """A winch was stopped by a limit (tension above the limit) and refuses to wind until cleared."""


class WinchLimits(BaseModel):
    """Software limits of one winch (defaults: CubiX's hardware limits, which they may not exceed)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    max_tension_n: float = Field(CUBIX_MAX_TENSION_N, gt=0.0, le=CUBIX_MAX_TENSION_N,
                                 description="largest tension [N]; a reading above it holds the winch")
    max_length_m: float = Field(CUBIX_MAX_LENGTH_M, gt=0.0, le=CUBIX_MAX_LENGTH_M,
                                description="largest paid-out length [m] a command may ask for")
    max_speed_mps: float = Field(CUBIX_MAX_SPEED_MPS, gt=0.0, le=CUBIX_MAX_SPEED_MPS,
                                 description="largest pay-out / winding speed [m/s] a command may ask for")


class LimitedWinch:
    """A :class:`~flyanchor.hardware.protocols.WinchDrive` that enforces ``limits`` around ``inner``.

    ``name`` labels messages (e.g. the winch exit). Thread-compatible, not thread-safe: one caller.
    """

    def __init__(self, inner: WinchDrive, limits: WinchLimits | None = None, name: str = "winch") -> None:
        if not isinstance(inner, WinchDrive):
            raise TypeError(f"inner must implement WinchDrive (command_length, hold, read), got {type(inner).__name__}")
        self.inner = inner
        self.limits = limits or WinchLimits()
        self.name = name
        self.fault: str | None = None
        self.faults: list[str] = []
        self._last: WinchState | None = None

    def command_length(self, target_m: float, speed_mps: float) -> None:
        """Pay out / wind to ``target_m`` [m] at ``speed_mps`` [m/s], after checking both limits.

        ValueError (nothing sent) if ``target_m`` is outside [0, max_length_m] or ``speed_mps`` outside
        (0, max_speed_mps]; :class:`WinchFault` if a tension fault is active and the command would wind.
        """
        L = self.limits
        try:
            t, v = float(target_m), float(speed_mps)
        except (TypeError, ValueError):
            raise ValueError(f"{self.name}: target_m and speed_mps must be numbers, got {target_m!r}, {speed_mps!r}") from None
        if not (math.isfinite(t) and 0.0 <= t <= L.max_length_m):
            raise ValueError(f"{self.name}: target_m = {target_m!r} m is outside the limit [0, {L.max_length_m:g}] m")
        if not (math.isfinite(v) and 0.0 < v <= L.max_speed_mps + 1e-12):
            raise ValueError(f"{self.name}: speed_mps = {speed_mps!r} m/s is outside the limit (0, {L.max_speed_mps:g}] m/s")
        if self.fault is not None:
            paid = self.read().paid_out_m
            if t < paid - 1e-6:
                raise WinchFault(f"{self.name}: refusing to wind to {t:g} m (now {paid:.3f} m) while faulted: {self.fault}")
        self.inner.command_length(t, v)

    def hold(self) -> None:
        """Hold the current length (always allowed)."""
        self.inner.hold()

    def read(self) -> WinchState:
        """Read the winch; a tension above ``max_tension_n`` holds the winch and records a fault."""
        paid, tension = self.inner.read()
        state = WinchState(float(paid), float(tension))
        self._last = state
        if not math.isfinite(state.tension_n) or state.tension_n > self.limits.max_tension_n:
            self.inner.hold()
            msg = (f"{self.name}: tension {state.tension_n:.1f} N exceeds the limit {self.limits.max_tension_n:g} N "
                   f"at {state.paid_out_m:.3f} m paid out; holding")
            if self.fault is None:
                self.faults.append(msg)
            self.fault = msg
        return state

    def clear_fault(self) -> None:
        """Allow winding again after a tension fault (the fault stays in :attr:`faults`)."""
        self.fault = None


# ---------------------------------------------------------------------------------- back-ends
#: A back-end factory: (winch settings of the hardware config, exit index, **context) → WinchDrive.
WinchFactory = Callable[..., WinchDrive]
_BACKENDS: dict[str, WinchFactory] = {}


def register_winch_backend(name: str, factory: WinchFactory) -> None:
    """Register a real winch back-end ``name`` (e.g. ``"cubix"``): ``factory(config, index)`` returns
    the :class:`WinchDrive` of winch exit ``index``."""
    if not name or name in ("sim", "none"):
        raise ValueError(f"backend name must be a non-empty name other than 'sim' and 'none', got {name!r}")
    _BACKENDS[name] = factory


def winch_backends() -> dict[str, WinchFactory]:
    """Real back-ends available: those registered in-process plus the ``flyanchor.winch_backends`` entry points."""
    found = dict(_BACKENDS)
    try:
        for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
            found.setdefault(ep.name, ep.load())
    except Exception:  # a broken plug-in must not hide the others' errors
        pass
    return found


def make_winch_drives(config: Any) -> list[LimitedWinch]:
    """The limited winch drives of a hardware config (:class:`~flyanchor.hardware.config.HardwareConfig`),
    one per configured exit, in the order of ``config.winches.exits``.

    ``none`` returns []; ``sim`` raises ValueError (the simulator's winches are built by
    :func:`flyanchor.sim.devices.make_sim_winch_drives` over a ``SimWorld``); any other name must be a
    registered back-end, else ValueError explaining that none is installed.
    """
    w = config.winches
    limits = config.limits.winch
    backend = w.backend
    if backend == "none":
        return []
    if backend == "sim":
        raise ValueError("winches.backend = 'sim' needs a SimWorld: build the simulator's winch drives with "
                         "flyanchor.sim.devices.make_sim_winch_drives(config, world)")
    factories = winch_backends()
    if backend not in factories:
        raise ValueError(
            f"winches.backend = {backend!r} is configured but no such winch back-end is installed "
            f"(installed: {sorted(factories) or 'none'}). CubiX's winch-module protocol is not public, so flyanchor "
            f"ships no driver for it: implement a WinchDrive (command_length, hold, read) and register it with "
            f"flyanchor.hardware.winch.register_winch_backend({backend!r}, factory) or the "
            f"'{ENTRY_POINT_GROUP}' entry point; see flyanchor/hardware/README.md"
        )
    factory = factories[backend]
    return [LimitedWinch(factory(w, i), limits, e.name) for i, e in enumerate(w.exits)]


def hold_all(winches: Sequence[WinchDrive]) -> list[str]:
    """Hold every winch; returns the errors (one line each) of those that failed."""
    errors = []
    for k, w in enumerate(winches):
        try:
            w.hold()
        except Exception as exc:  # keep holding the others
            errors.append(f"winch {getattr(w, 'name', k)}: hold failed: {exc}")
    return errors


def make_winch_drive(config: Any, index: int = 0) -> LimitedWinch:
    """The limited drive of winch exit ``index`` of a hardware config (see :func:`make_winch_drives`).

    ValueError when the back-end is ``none``, not installed, or ``index`` is not a configured exit.
    """
    drives = make_winch_drives(config)
    if not drives:
        raise ValueError(f"winches.backend = {config.winches.backend!r}: no winch drives are configured")
    if not 0 <= index < len(drives):
        raise ValueError(f"index must lie in 0..{len(drives) - 1} (winches.exits), got {index!r}")
    return drives[index]
