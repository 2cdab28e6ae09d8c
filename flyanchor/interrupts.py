"""SIGINT and SIGTERM as one interrupt, acted on where the program can stop cleanly.

Every ``flyanchor`` command turns both signals into :class:`Interrupted` (a ``KeyboardInterrupt``,
so code that stops safely on Ctrl-C stops the same way on SIGTERM); its exit code is 128 + the
signal's number (130 for SIGINT, 143 for SIGTERM).

Inside :class:`DeferredInterrupts` a signal is only noted, and :meth:`DeferredInterrupts.check`
raises it at a point chosen by the caller (a simulated mission checks once per control period,
between two physics advances, never inside compiled code, a render or a file write). A second
signal while one is pending raises at once, so a stuck program still stops. Outside the main
thread (a worker of ``flyanchor eval``) nothing is installed and nothing is deferred.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from types import FrameType, TracebackType
from typing import Any, Self

__all__ = ["HANDLED_SIGNALS", "DeferredInterrupts", "Interrupted", "raising_interrupts"]

#: the signals handled as an interrupt
HANDLED_SIGNALS: tuple[signal.Signals, ...] = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """The program was asked to stop by signal ``signum`` (SIGINT or SIGTERM)."""

    def __init__(self, signum: int) -> None:
        self.signum = int(signum)
        super().__init__(f"interrupted ({signal.Signals(self.signum).name})")

    @property
    def exit_code(self) -> int:
        """The shell's exit status for that signal: 128 + its number."""
        return 128 + self.signum


def _raise_interrupted(signum: int, frame: FrameType | None) -> None:
    raise Interrupted(signum)


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextlib.contextmanager
def raising_interrupts() -> Iterator[None]:
    """Within the block, SIGINT and SIGTERM raise :class:`Interrupted` where they arrive (main thread
    only; the previous handlers are restored after it)."""
    old: dict[int, Any] = {}
    if _in_main_thread():
        for sig in HANDLED_SIGNALS:
            old[sig] = signal.signal(sig, _raise_interrupted)
    try:
        yield
    finally:
        _restore(old)


def _restore(old: dict[int, Any]) -> None:
    for sig, handler in old.items():
        signal.signal(sig, handler if handler is not None else signal.SIG_DFL)


class DeferredInterrupts:
    """Context manager: SIGINT / SIGTERM are noted and raised by :meth:`check` (or at exit).

    On exit the previous handlers are restored; a signal still pending then is raised as
    :class:`Interrupted`, unless the block is already leaving with an exception."""

    def __init__(self) -> None:
        self.pending: int | None = None
        #: the last signal raised by :meth:`check` (None: none yet)
        self.raised: int | None = None
        self._old: dict[int, Any] = {}

    def _note(self, signum: int, frame: FrameType | None) -> None:
        if self.pending is not None:  # asked twice: stop now
            self.pending = None
            raise Interrupted(signum)
        self.pending = signum

    def __enter__(self) -> Self:
        if _in_main_thread():
            for sig in HANDLED_SIGNALS:
                self._old[sig] = signal.signal(sig, self._note)
        return self

    def check(self) -> None:
        """Raise :class:`Interrupted` if a signal arrived since the last check."""
        if self.pending is not None:
            signum, self.pending = self.pending, None
            self.raised = signum
            raise Interrupted(signum)

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        _restore(self._old)
        self._old.clear()
        if exc_type is None:
            self.check()
