"""SIGTERM handled like Ctrl-C: :class:`Terminated` is a :class:`KeyboardInterrupt`, so every code path
that stops safely on Ctrl-C (drones land, winches hold, reports and recordings are closed) does so on
SIGTERM too; the command then exits with 143 instead of 130."""

from __future__ import annotations

import signal
import threading
from types import FrameType

__all__ = ["EXIT_SIGINT", "EXIT_SIGTERM", "Terminated", "exit_code", "raise_on_sigterm"]

#: Exit codes of a command stopped by SIGINT (Ctrl-C) and by SIGTERM (128 + the signal number).
EXIT_SIGINT: int = 128 + int(signal.SIGINT)
EXIT_SIGTERM: int = 128 + int(signal.SIGTERM)


class Terminated(KeyboardInterrupt):
    """Raised in the main thread when SIGTERM arrives (after :func:`raise_on_sigterm`)."""


def _raise_terminated(signum: int, frame: FrameType | None) -> None:
    raise Terminated(f"signal {signal.Signals(signum).name}")


def raise_on_sigterm() -> bool:
    """Make SIGTERM raise :class:`Terminated` in the main thread; False (nothing done) elsewhere."""
    if threading.current_thread() is not threading.main_thread():
        return False
    signal.signal(signal.SIGTERM, _raise_terminated)
    return True


def exit_code(exc: KeyboardInterrupt) -> int:
    """The exit code of a command stopped by ``exc``: 143 for SIGTERM, 130 for Ctrl-C."""
    return EXIT_SIGTERM if isinstance(exc, Terminated) else EXIT_SIGINT
