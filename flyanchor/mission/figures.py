"""Trajectory figures of a run, like the paper's experiment plots (PNG, matplotlib's Agg canvas).

:func:`write_figures` draws a :class:`~flyanchor.mission.recorder.MissionTrace` into ``out_dir``:

* ``trajectory_top.png`` (x–y) and ``trajectory_side.png`` (x–z), world frame [m]: CubiX's path
  (truth), each anchor's path — truth solid, the stack's fused estimate dashed — its planned tying
  waypoints (markers), the true bars and branches (grey, the tying targets darker) and the
  estimated target frames (origin, x red, y green along the bar, z blue);
* ``anchor_error.png``: |estimate − truth| [m] of each anchor over time, with the phases marked;
* ``winches.png``: paid-out length [m] and wire tension [N] of each winch over time.

Figures are built on :class:`matplotlib.figure.Figure` with the Agg canvas directly (no pyplot, no
global backend switch, safe in threads); text uses matplotlib's bundled DejaVu Sans, so nothing is
downloaded.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flyanchor.mission.recorder import ANCHOR_COLORS, MissionTrace

__all__ = ["FIGURE_NAMES", "write_figures"]

#: File names :func:`write_figures` writes.
FIGURE_NAMES: tuple[str, ...] = ("trajectory_top.png", "trajectory_side.png", "anchor_error.png", "winches.png")

_VIEWS = {"top": (0, 1, "x [m]", "y [m]"), "side": (0, 2, "x [m]", "z [m]")}


def _figure(width_in: float, height_in: float) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=110)
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Any, path: Path) -> Path:
    fig.savefig(path, format="png")
    return path


def _trajectory(trace: MissionTrace, view: str, path: Path) -> Path:
    i, j, xl, yl = _VIEWS[view]
    arr = trace.arrays()
    fig = _figure(7.5, 6.0)
    ax = fig.add_subplot(1, 1, 1)
    for g in trace.targets_truth:
        p0, p1 = g["p0_world"], g["p1_world"]
        col = "0.35" if g["is_target"] else "0.75"
        label = "bar / branch (truth)" if g is trace.targets_truth[0] else None
        if np.hypot(p1[i] - p0[i], p1[j] - p0[j]) < 0.05:  # seen end-on in this view: its cross-section
            ax.plot([0.5 * (p0[i] + p1[i])], [0.5 * (p0[j] + p1[j])], "o", color=col, ms=9, zorder=1, label=label)
        else:
            ax.plot([p0[i], p1[i]], [p0[j], p1[j]], color=col, lw=4 if g["is_target"] else 2.5,
                    solid_capstyle="round", zorder=1, label=label)
    for k, tgt in enumerate(trace.targets_est):
        T = np.asarray(tgt["T_world_target"], float)
        o = T[:3, 3]
        for axis, col in ((0, "tab:red"), (1, "tab:green"), (2, "tab:blue")):
            d = T[:3, axis] * 0.25
            ax.annotate("", xy=(o[i] + d[i], o[j] + d[j]), xytext=(o[i], o[j]),
                        arrowprops={"arrowstyle": "->", "color": col, "lw": 1.5, "alpha": 1.0 if tgt["converged"] else 0.4})
        ax.plot([o[i]], [o[j]], "k+", ms=8, zorder=4, label="target frame (estimate)" if k == 0 else None)
        ax.text(o[i], o[j], f"  T{tgt['id']}", fontsize=7, va="bottom")
    c = arr["p_world_cubix"]
    if len(c):
        ax.plot(c[:, i], c[:, j], color="k", lw=2.0, label="CubiX (truth)", zorder=3)
        ax.plot(c[:1, i], c[:1, j], "ks", ms=7, zorder=3)
    tr, es = arr["p_world_anchor_truth"], arr["p_world_anchor_est"]
    for a in range(trace.n_anchors):
        col = ANCHOR_COLORS[a % len(ANCHOR_COLORS)]
        if len(tr):
            ax.plot(tr[:, a, i], tr[:, a, j], color=col, lw=1.4, label=f"anchor {a} truth", zorder=2)
            ax.plot(tr[:1, a, i], tr[:1, a, j], "o", color=col, ms=5, zorder=2)
        if len(es) and np.isfinite(es[:, a, 0]).any():
            ax.plot(es[:, a, i], es[:, a, j], color=col, lw=1.0, ls="--", label=f"anchor {a} estimate", zorder=2)
        wp = trace.tying_paths.get(a)
        if wp is not None:
            ax.plot(wp[:, i], wp[:, j], ls="none", marker="x", color=col, ms=6, zorder=3)
            for n, p in enumerate(wp):
                ax.text(p[i], p[j], f" {n}", fontsize=6, color=col)
    ax.set_xlabel(xl)
    ax.set_ylabel(yl)
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, lw=0.4, alpha=0.5)
    ax.set_title(f"{trace.scenario}: {view} view (world frame; × = tying waypoints)")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    return _save(fig, path)


def _phase_marks(ax: Any, trace: MissionTrace) -> None:
    """A dotted line at each phase start; labels staggered in height so that close phases stay legible."""
    marks = [(name, t) for name, t in trace.phase_log if name != "init"]
    for k, (name, t) in enumerate(marks):
        ax.axvline(t, color="0.6", lw=0.6, ls=":")
        ax.text(t, (0.99, 0.66, 0.33)[k % 3], f" {name}", rotation=90, fontsize=6, va="top", ha="left", color="0.4",
                transform=ax.get_xaxis_transform())


def _anchor_error(trace: MissionTrace, path: Path) -> Path:
    arr = trace.arrays()
    fig = _figure(8.0, 4.0)
    ax = fig.add_subplot(1, 1, 1)
    err: NDArray[np.float64] = np.linalg.norm(arr["p_world_anchor_est"] - arr["p_world_anchor_truth"], axis=-1) \
        if len(arr["t_s"]) else np.zeros((0, trace.n_anchors))
    for a in range(trace.n_anchors):
        if np.isfinite(err[:, a]).any():
            ax.plot(arr["t_s"], err[:, a] * 100.0, color=ANCHOR_COLORS[a % len(ANCHOR_COLORS)], lw=1.0, label=f"anchor {a}")
    _phase_marks(ax, trace)
    ax.set_xlabel("simulated time [s]")
    ax.set_ylabel("fused position error [cm]")
    ax.set_title(f"{trace.scenario}: anchor estimate against truth")
    ax.grid(True, lw=0.4, alpha=0.5)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, path)


def _winches(trace: MissionTrace, path: Path) -> Path:
    arr = trace.arrays()
    fig = _figure(8.0, 5.0)
    ax1 = fig.add_subplot(2, 1, 1)
    ax2 = fig.add_subplot(2, 1, 2, sharex=ax1)
    for a in range(trace.n_anchors):
        col = ANCHOR_COLORS[a % len(ANCHOR_COLORS)]
        ax1.plot(arr["t_s"], arr["paid_out_m"][:, a], color=col, lw=1.0, label=f"winch {a}")
        ax2.plot(arr["t_s"], arr["tension_n"][:, a], color=col, lw=1.0)
    for ax in (ax1, ax2):
        _phase_marks(ax, trace)
        ax.grid(True, lw=0.4, alpha=0.5)
    ax1.set_ylabel("paid out [m]")
    ax2.set_ylabel("tension [N]")
    ax2.set_xlabel("simulated time [s]")
    ax1.set_title(f"{trace.scenario}: winches")
    if trace.n_anchors:
        ax1.legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, path)


def write_figures(trace: MissionTrace, out_dir: str | Path) -> list[Path]:
    """Write :data:`FIGURE_NAMES` for ``trace`` into ``out_dir`` (created); returns their paths."""
    if not isinstance(trace, MissionTrace):
        raise ValueError(f"trace must be a MissionTrace, got {type(trace).__name__}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return [_trajectory(trace, "top", out / FIGURE_NAMES[0]), _trajectory(trace, "side", out / FIGURE_NAMES[1]),
            _anchor_error(trace, out / FIGURE_NAMES[2]), _winches(trace, out / FIGURE_NAMES[3])]
