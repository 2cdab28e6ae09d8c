"""Live progress display of a mission run (rich): the phase, the clocks and each anchor's state.

:class:`MissionProgress` is a context manager around :class:`rich.live.Live`. :meth:`attach` hooks it
to a rig's ``on_wait`` callbacks; it redraws at most every ``refresh_s`` of wall time from what the
stack itself knows (anchor states, EKF fixes, waypoints, winch readings), never from simulator truth.
On a console that is not a terminal, rich prints only the final table; :meth:`message` lines (the
runner's phase messages) are printed above the table either way.
"""

from __future__ import annotations

import time
from typing import Any

from rich.console import Console
from rich.live import Live
from rich.table import Table

__all__ = ["MissionProgress"]

_STATE_STYLE = {"parked": "dim", "takeoff": "yellow", "hold": "cyan", "tying": "magenta", "flown": "magenta", "winding": "magenta", "seating": "blue", "tension": "blue", "hanging": "blue", "locked": "green", "landed": "dim"}


class MissionProgress:
    """Live table for ``title`` on ``console``; redraws at most every ``refresh_s`` [s] of wall time."""

    def __init__(self, console: Console, title: str, refresh_s: float = 0.25) -> None:
        if not refresh_s > 0:
            raise ValueError(f"refresh_s must be > 0 [s], got {refresh_s!r}")
        self.console = console
        self.title = title
        self.refresh_s = float(refresh_s)
        self.rig: Any = None
        self.runner: Any = None
        self._wall0 = time.perf_counter()
        self._last_draw = -1e9
        self._live = Live(self._table(), console=console, refresh_per_second=4, transient=False, auto_refresh=False)

    def __enter__(self) -> "MissionProgress":
        self._wall0 = time.perf_counter()
        self._live.start()
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            self.update(force=True)
        finally:
            self._live.stop()

    def attach(self, rig: Any, runner: Any) -> None:
        """Follow ``runner`` on ``rig`` (redraw after each ``rig.wait``)."""
        self.rig, self.runner = rig, runner
        rig.on_wait.append(self.update)

    def message(self, text: str) -> None:
        """Print one line above the live table."""
        self._live.console.print(f"  {text}", highlight=False)

    def update(self, force: bool = False) -> None:
        """Redraw if ``refresh_s`` has passed (or ``force``)."""
        now = time.perf_counter()
        if not force and now - self._last_draw < self.refresh_s:
            return
        self._last_draw = now
        self._live.update(self._table(), refresh=True)

    def _table(self) -> Table:
        r, rig = self.runner, self.rig
        sim_t = float(rig.time_s) if rig is not None else 0.0
        phase = getattr(r, "phase", "init") if r is not None else "init"
        t = Table(title=f"{self.title} — phase [bold]{phase}[/bold] — sim {sim_t:.1f} s, wall "
                        f"{time.perf_counter() - self._wall0:.0f} s", title_justify="left")
        for col in ("anchor", "state", "target", "waypoint", "camera fixes", "paid out [m]", "tension [N]"):
            t.add_column(col)
        if r is None:
            return t
        for a in r.anchors:
            seq = a.sequencer
            wp = "-" if seq is None else ("done" if seq.done else f"{seq.index}/{seq.n_waypoints}")
            try:
                w = rig.winches[a.index].read()
                paid, tension = f"{w.paid_out_m:.2f}", f"{w.tension_n:.1f}"
            except Exception:  # noqa: BLE001 - a display must never stop the mission
                paid = tension = "?"
            style = _STATE_STYLE.get(a.state, "")
            t.add_row(str(a.index), f"[{style}]{a.state}[/{style}]" if style else a.state,
                      "-" if a.target_id is None else str(a.target_id), wp, str(a.ekf.n_camera_accepted), paid, tension)
        return t
