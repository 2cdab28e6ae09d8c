"""Waypoint sequencing: which waypoint the anchor controller should head for.

The paper's anchor visits the waypoints ``j = 0..N-1`` in ascending order, heading from its current
position to waypoint ``j`` until it gets there, then to ``j + 1``. :class:`WaypointSequencer` keeps
only the index; it has no clock, so it is pure given the sequence of (position, velocity) updates.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flyanchor.validate import check_points, check_positive, check_vector, vector3_as_floats





class WaypointSequencer:
    """Ordered waypoint follower over ``path_world`` (N, 3) [m; world].

    A waypoint counts as reached when the fused anchor position lies within ``reach_radius_m`` [m]
    of it and, if ``max_reach_speed_mps`` [m/s] is given, the fused speed is below that too. Only the
    *current* waypoint is ever tested, and the index advances by at most one per :meth:`update`, so
    being close to a later waypoint never skips the ones before it. After the last waypoint is
    reached :attr:`done` is True and :meth:`update` keeps returning the last waypoint (hover there).
    """

    def __init__(
        self,
        path_world: ArrayLike,
        reach_radius_m: float,
        max_reach_speed_mps: float | None = None,
    ) -> None:
        pts = check_points("path_world", path_world)
        if len(pts) == 0:
            raise ValueError("path_world must contain at least one waypoint, got shape (0, 3)")
        self._path_world: NDArray[np.float64] = pts.copy()
        self._path_world.setflags(write=False)
        self._path_floats: list[list[float]] = self._path_world.tolist()  # same values, for the hot path
        self._reach_radius_m = check_positive("reach_radius_m", reach_radius_m)
        self._max_reach_speed_mps = (
            None if max_reach_speed_mps is None else check_positive("max_reach_speed_mps", max_reach_speed_mps)
        )
        self._index = 0
        self._done = False

    @property
    def path_world(self) -> NDArray[np.float64]:
        """Waypoints (N, 3) [m; world], read-only."""
        return self._path_world

    @property
    def index(self) -> int:
        """Index j of the waypoint currently headed for (stays N-1 once done)."""
        return self._index

    @property
    def done(self) -> bool:
        """True once the last waypoint has been reached."""
        return self._done

    @property
    def n_waypoints(self) -> int:
        """Number N of waypoints."""
        return len(self._path_world)

    @property
    def current_waypoint(self) -> NDArray[np.float64]:
        """Waypoint (3,) [m; world] currently headed for (a copy)."""
        return self._path_world[self._index].copy()

    def is_reached(self, p_world: ArrayLike, v_world: ArrayLike | None = None) -> bool:
        """Whether the current waypoint counts as reached from ``p_world`` (3,) [m; world] and
        ``v_world`` (3,) [m/s; world]; the velocity is required when a speed threshold is set."""
        p0, p1, p2 = vector3_as_floats("p_world", p_world)
        w0, w1, w2 = self._path_floats[self._index]
        d0, d1, d2 = p0 - w0, p1 - w1, p2 - w2
        if math.sqrt(d0 * d0 + d1 * d1 + d2 * d2) > self._reach_radius_m:  # ‖p − waypoint‖
            return False
        if self._max_reach_speed_mps is None:
            return True
        if v_world is None:
            raise ValueError("v_world is required when max_reach_speed_mps is set, got None")
        v0, v1, v2 = vector3_as_floats("v_world", v_world)
        return math.sqrt(v0 * v0 + v1 * v1 + v2 * v2) <= self._max_reach_speed_mps

    def update(self, p_world: ArrayLike, v_world: ArrayLike | None = None) -> NDArray[np.float64]:
        """Advance if the current waypoint is reached; return the waypoint (3,) [m; world] to head for."""
        if not self._done and self.is_reached(p_world, v_world):
            if self._index + 1 < len(self._path_world):
                self._index += 1
            else:
                self._done = True
        return self.current_waypoint

    def reset(self) -> None:
        """Start over at waypoint 0."""
        self._index = 0
        self._done = False


class ApproachMonitor:
    """Watches a drone's approach to one waypoint ``p_world_goal`` (3,) [m; world] for a stall.

    The approach has stalled when the fused position has not come ``progress_m`` [m] closer than its
    best so far for ``stall_s`` [s] — the wire holds the drone short of the waypoint, or the drone
    flew past it too fast to count as reached and is moving away. :attr:`p_world_closest` is where it
    was at its best (within ``progress_m`` of the closest approach): the point to hold in either case,
    not the point the drone happens to be at when the stall is noticed. Pure: no clock of its own.
    """

    def __init__(self, p_world_goal: ArrayLike, stall_s: float, progress_m: float) -> None:
        self._goal = check_vector("p_world_goal", p_world_goal, 3).copy()
        self._stall_s = check_positive("stall_s", stall_s)
        self._progress_m = check_positive("progress_m", progress_m)
        self._best_m = math.inf
        self._t_best_s: float | None = None
        self._p_best: NDArray[np.float64] | None = None

    @property
    def closest_m(self) -> float:
        """Best distance [m] to the goal so far (inf before the first update)."""
        return self._best_m

    @property
    def p_world_closest(self) -> NDArray[np.float64] | None:
        """Position (3,) [m; world] at the best approach so far (a copy), None before the first update."""
        return None if self._p_best is None else self._p_best.copy()

    def update(self, p_world: ArrayLike, t_s: float) -> bool:
        """Record the fused position ``p_world`` (3,) [m; world] at time ``t_s`` [s]; True once stalled."""
        p = check_vector("p_world", p_world, 3)
        t = float(t_s)
        if not math.isfinite(t):
            raise ValueError(f"t_s must be finite, got {t_s!r}")
        dist = float(np.linalg.norm(p - self._goal))
        if dist < self._best_m - self._progress_m:
            self._best_m, self._t_best_s, self._p_best = dist, t, p.copy()
            return False
        assert self._t_best_s is not None
        return t - self._t_best_s >= self._stall_s


__all__ = ["ApproachMonitor", "WaypointSequencer"]
