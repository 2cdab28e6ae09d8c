r"""Where a drone hangs when its wire locks: the stack's own check of the paper's catch.

After the tying flight the drone's motors go off and the winch draws it in on its tail until its hook
catches at the wire's crossing, on the bar. The wire then holds the lock tension. The tension alone
cannot tell a drone caught on the bar from one whose wraps gripped its tail before it got there (it
then hangs a tail's length below the bar, 0.16 m from the axis in four_frames seed 18). The camera
still sees the hanging drone, so the anchor recognition's fixes tell them apart.

Pure numeric core: numpy in, numpy out, no I/O. Positions in the map frame the targets are in [m].
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike

from flyanchor.frames import distance_to_line
from flyanchor.validate import check_points, check_vector

__all__ = ["hanging_fix_to_axis_m", "hang_to_axis_m"]


def hanging_fix_to_axis_m(candidates_world: ArrayLike, p_world_tie: ArrayLike, p_world_axis: ArrayLike,
                          u_world_axis: ArrayLike, gate_m: float) -> float | None:
    """Distance [m] from the target's axis line (through ``p_world_axis`` (3,) along ``u_world_axis``
    (3,)) of the hanging drone's camera fix: of the anchor candidates (M, 3) [m; world], the one
    nearest the drone's tie point ``p_world_tie`` (3,), if it is within ``gate_m`` [m] of it; else None."""
    if not gate_m > 0.0:
        raise ValueError(f"gate_m must be > 0, got {gate_m!r}")
    c = check_points("candidates_world", candidates_world)
    p_tie = check_vector("p_world_tie", p_world_tie, 3)
    p0 = check_vector("p_world_axis", p_world_axis, 3)
    u = check_vector("u_world_axis", u_world_axis, 3)
    n = float(np.linalg.norm(u))
    if n < 1e-9:
        raise ValueError(f"u_world_axis must be non-zero, got {u!r}")
    if len(c) == 0:
        return None
    d_tie = np.linalg.norm(c - p_tie, axis=1)
    j = int(np.argmin(d_tie))
    if d_tie[j] > gate_m:
        return None
    return distance_to_line(c[j], p0, p0 + u / n)


def hang_to_axis_m(fixes: Sequence[tuple[float, float]], t_now_s: float, window_s: float) -> float | None:
    """Median of the (time [s], distance to the axis [m]) ``fixes`` from the last ``window_s`` [s]
    before ``t_now_s``; None when there is none."""
    if not window_s > 0.0:
        raise ValueError(f"window_s must be > 0, got {window_s!r}")
    d = [float(di) for t, di in fixes if t >= t_now_s - window_s]
    return float(np.median(d)) if d else None
