"""One live progress line per evaluation: runs done / failed / running, elapsed, estimated time left.

On a terminal the line is redrawn in place (:class:`rich.live.Live`, once a second, so the clocks
move between runs); elsewhere (a log file, CI) the same line is printed as plain text after each run.
Each finished run also gets its own line above it (seed, outcome, wires tied, wall time).

The estimate is the throughput so far: (elapsed wall time / runs finished in this call) × runs left;
runs taken from an earlier call (``--runs-dir`` resume) count as done but not in the throughput.
``running`` is min(worker slots, runs not finished): the runs the workers hold.
"""

from __future__ import annotations

import time
from typing import Any, Self

from rich.console import Console
from rich.live import Live
from rich.markup import escape
from rich.text import Text

__all__ = ["EvalProgress", "format_duration"]


def format_duration(seconds: float | None) -> str:
    """``H:MM:SS`` of ``seconds`` [s] (``?`` for None)."""
    if seconds is None:
        return "?"
    s = round(max(0.0, seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


class EvalProgress:
    """Progress of ``total`` runs (``resumed`` of them already done) titled ``title`` on ``console``,
    with ``slots`` runs at a time. Use as a context manager; call :meth:`finished` after each run."""

    def __init__(self, console: Console, title: str, total: int, *, resumed: int = 0, slots: int = 1) -> None:
        if total < 0 or not 0 <= resumed <= total:
            raise ValueError(f"need 0 <= resumed <= total, got resumed={resumed!r}, total={total!r}")
        if slots < 1:
            raise ValueError(f"slots must be >= 1, got {slots!r}")
        self.console, self.title, self.total = console, title, int(total)
        self.resumed, self.slots = int(resumed), int(slots)
        self.done, self.failed, self.errors = int(resumed), 0, 0
        self._t0 = time.perf_counter()
        self._live: Live | None = None

    def __enter__(self) -> Self:
        self._t0 = time.perf_counter()
        if self.console.is_terminal:
            self._live = Live(get_renderable=lambda: Text(self.line()), console=self.console,
                              refresh_per_second=1, transient=False)
            self._live.start()
        else:
            self.console.print(self.line(), highlight=False, markup=False, soft_wrap=True)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._live is not None:
            self._live.stop()
            self._live = None

    def set_slots(self, slots: int) -> None:
        """The number of runs the workers hold at a time (the cluster's worker threads)."""
        self.slots = max(1, int(slots))

    @property
    def running(self) -> int:
        """Runs on the workers now: min(slots, runs not finished)."""
        return min(self.slots, self.total - self.done)

    def eta_s(self) -> float | None:
        """Estimated wall time left [s], None before the first run of this call has finished."""
        ran = self.done - self.resumed
        if self.done >= self.total:
            return 0.0
        if ran <= 0:
            return None
        return (time.perf_counter() - self._t0) / ran * (self.total - self.done)

    def line(self) -> str:
        """The progress line."""
        resumed = f" ({self.resumed} resumed)" if self.resumed else ""
        errors = f" ({self.errors} errors)" if self.errors else ""
        return (f"{self.title}: {self.done}/{self.total} done{resumed}, {self.failed} failed{errors}, "
                f"{self.running} running, elapsed {format_duration(time.perf_counter() - self._t0)}, "
                f"left ~{format_duration(self.eta_s())}")

    def finished(self, scene: str, seed: int, report: dict[str, Any]) -> None:
        """Count one finished run and print its line (and, off a terminal, the progress line)."""
        self.done += 1
        ok = bool(report.get("success"))
        failure = report.get("failure") or {}
        if not ok:
            self.failed += 1
            self.errors += failure.get("phase") == "error"
        wires = report.get("wires") or []
        tied = sum(bool(w.get("tied")) for w in wires)
        outcome = "[green]ok[/green]" if ok else f"[red]failed[/red] {escape(str(failure.get('phase')))}: {escape(str(failure.get('reason')))}"
        target = self._live.console if self._live is not None else self.console
        target.print(f"{escape(scene)} seed {seed}: {outcome}; wires tied {tied}/{len(wires)}, wall "
                     f"{float(report.get('wall_time_s') or 0.0):.0f} s", highlight=False, soft_wrap=True)
        if self._live is None:
            self.console.print(self.line(), highlight=False, markup=False, soft_wrap=True)
        else:
            self._live.refresh()
