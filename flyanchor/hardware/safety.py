"""Leave the robot safe whatever happens: every drone lands, every winch holds.

:class:`SafetyGuard` is a context manager around a hardware session. On leaving the ``with`` block
— normally, by any exception, by Ctrl-C (``KeyboardInterrupt``) or by SIGTERM (turned into
:class:`SafetyStop` while the guard is active in the main thread) — it first holds every winch (fast,
local), then lands every drone that is flying (each independently: one failure does not stop the
others), and records what it did in :attr:`SafetyGuard.actions` / :attr:`SafetyGuard.errors`. The
exception is never swallowed.

:func:`check_geofence` (or :meth:`SafetyGuard.check_geofence`) raises
:class:`~flyanchor.hardware.config.GeofenceViolation` for a position outside the box; raised inside
the guard it lands everything.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Sequence
from types import FrameType, TracebackType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from flyanchor.hardware.config import Geofence, GeofenceViolation
from flyanchor.hardware.protocols import DroneLink, WinchDrive

__all__ = ["GeofenceViolation", "SafetyGuard", "SafetyStop", "check_geofence"]


class SafetyStop(BaseException):
    """Raised in the main thread when SIGTERM arrives inside a :class:`SafetyGuard`."""


def check_geofence(geofence: Geofence, name: str, p_world: ArrayLike, margin_m: float = 0.0) -> None:
    """:class:`GeofenceViolation` naming ``name`` unless ``p_world`` [m; world] is inside ``geofence``
    shrunk by ``margin_m`` [m]."""
    geofence.check(name, np.asarray(p_world, dtype=np.float64), margin_m)


class SafetyGuard:
    """Context manager: on exit, winches hold and flying drones land (see the module docstring).

    ``links``: drone links; ``winches``: winch drives; ``geofence``: optional box for
    :meth:`check_geofence`; ``handle_sigterm``: install a SIGTERM handler while active (main thread only).
    """

    def __init__(self, links: Sequence[DroneLink], winches: Sequence[WinchDrive] = (), *,
                 geofence: Geofence | None = None, handle_sigterm: bool = True) -> None:
        self.links = list(links)
        self.winches = list(winches)
        self.geofence = geofence
        self.handle_sigterm = handle_sigterm
        self.actions: list[str] = []
        self.errors: list[str] = []
        self.exit_reason: str | None = None
        self._old_sigterm: Any = None
        self._installed = False

    def __enter__(self) -> "SafetyGuard":
        if self.handle_sigterm and threading.current_thread() is threading.main_thread():
            self._old_sigterm = signal.signal(signal.SIGTERM, self._on_sigterm)
            self._installed = True
        return self

    def _on_sigterm(self, signum: int, frame: FrameType | None) -> None:
        raise SafetyStop(f"signal {signal.Signals(signum).name}")

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> bool:
        self.exit_reason = "normal exit" if exc_type is None else f"{exc_type.__name__}: {exc}"
        try:
            self.stop_all()
        finally:
            if self._installed:
                signal.signal(signal.SIGTERM, self._old_sigterm)
                self._installed = False
        return False

    def stop_all(self) -> None:
        """Hold every winch, then land every flying drone; failures are collected, never raised."""
        for k, w in enumerate(self.winches):
            label = getattr(w, "name", f"winch {k}")
            try:
                w.hold()
                self.actions.append(f"{label}: hold")
            except Exception as exc:
                self.errors.append(f"{label}: hold failed: {exc}")
        for k, link in enumerate(self.links):
            label = getattr(link, "name", f"drone {k}")
            try:
                if link.is_flying:
                    link.land()
                    self.actions.append(f"{label}: landed")
            except Exception as exc:
                self.errors.append(f"{label}: land failed: {exc}")

    def check_geofence(self, name: str, p_world: ArrayLike, margin_m: float = 0.0) -> None:
        """:class:`GeofenceViolation` if ``p_world`` [m; world] leaves the guard's geofence (no-op without one)."""
        if self.geofence is not None:
            check_geofence(self.geofence, name, p_world, margin_m)

