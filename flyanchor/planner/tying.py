r"""Tying path for a flying anchor: six waypoints that wrap the wire once around a bar and cross it.

Target frame (from recognition): origin on the bar's axis, ``y`` along the bar, ``z`` perpendicular
to the bar in the vertical plane (up), ``x = y × z`` pointing toward the robot. The robot and its
wire exit are on the ``+x`` side, below or level with the bar.

Design
------
All flight happens on a square "tube" of half-side ``a`` around the bar axis, where

    a = diameter/2 + clearance_m + drone_radius_m          [m]

Every straight side of the square lies at distance exactly ``a`` from the axis and every corner at
``a·√2``, so no point of the polyline comes closer than ``diameter/2 + clearance_m`` (plus the
drone's own half-size) to the axis. Side view, seen from -y (x to the right, z up, bar axis out of
the page)::

                  z ^        0   (0 is 4 raised by approach_height_m)
                    |        :
          1, 5  +---|---+  4         0 -> 1  over the top to the far side
                |   |   |            1 -> 2  down the far side (-x)
         -------|---O---|------> x   2 -> 3  under the bar back to the near side (+x)
                |   |   |            3 -> 4  up the near side: one full turn
             2  +---|---+  3         4 -> 5  over the top again, stop behind/above
                            \
                             \  wire from the robot's exit (+x, below)

Front view, seen from the robot (+x looking along -x, y to the right, z up)::

          z ^    0,1 . . . . . . . . . . 4       0, 1, 2, 3 at y = -s/2
            |     :                   .          4 at y = +s/2, 5 at -3s/2
       =====|=====+==============.============  bar (axis along y)
            |     :\        .
            |     : X  .                  X: segment 3 -> 4 passes in front of
            |     3  \                       the first wire segment
            |         \
            |          * exit             first wire: exit -> bar at y = -s/2
            +-----------------------------------> y

Waypoints 0..3 lie at ``y = -s/2`` and 4 at ``y = +s/2`` with ``s = crossing_offset_m``; with the
riding turn (``second_pass``) waypoint 5 lies at ``y = -3s/2``, so the pass 4 → 5 over the top runs
diagonally back across the first turn and rides over it (else 5 is at ``y = +s/2``). The
segment 3 → 4 climbs the near face diagonally along ``y`` and therefore passes *in front of* the
first wire segment (exit → bar), so the wire crosses itself. When the winch then tensions the wire,
the last loop (over the top towards 5) pulls the drone back onto the bar and the anchor hook on top
of the drone catches on that crossing. Where the standing part is steep (the exit far below the
bar: a robot close under a cliff's railing), the climb 3 → 4 passes in front of it without crossing
(the wire only coils round the bar); the riding turn still crosses — the last pass over the top lies
on the first turn (``scripts/tie_bench.py cliff``: crossing formed and tied at 20 N with it, no
crossing without it). Reflecting the whole path ``y → -y`` (``mirror=True``) gives
an equally valid knot; :func:`choose_mirror` picks the side that makes the crossing happen for a
given wire exit (the wire must come from the side the second pass moves toward).

The planner is feed-forward; the paper's multiple-wire failure came from a wire that had not been
paid out far enough to hang freely, which defeated the crossing. :func:`check_wire_budget` therefore
checks the wire needed to follow the path against the paid-out length and the winch capacity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field
from scipy.spatial import cKDTree

from flyanchor.frames import invert_transform, transform_points
from flyanchor.limits import CUBIX_MAX_WIRE_LENGTH_M
from flyanchor.validate import check_in_range, check_points, check_positive, check_transform, check_vector

#: Number of waypoints of the tying path (j = 0..5, as in the paper).
N_WAYPOINTS = 6


class TyingPlanConfig(BaseModel):
    """Parameters of the tying path. All lengths in metres."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    clearance_m: float = Field(0.10, gt=0.0, le=2.0, description="Free gap kept between the bar surface and the drone's hull [m].")
    drone_radius_m: float = Field(0.12, ge=0.0, le=1.0, description="Half-size of the drone including propeller guards [m].")
    crossing_offset_m: float = Field(0.30, gt=0.0, le=3.0, description="Shift along the bar (y) between the first and second pass, which makes the wire cross itself [m].")
    approach_height_m: float = Field(0.15, ge=0.0, le=3.0, description="Extra height of waypoint 0 above the top side of the tube, so the drone approaches from above [m].")
    mirror: bool = Field(False, description="Reflect the path about the target XZ plane (y → -y).")
    extra_turns: int = Field(1, ge=0, le=3, description="Full turns flown round the bar at the first pass's y after the first one (4 waypoints each, between waypoints 3 and 4); one by default, because the tension a wrap holds grows as e^{μθ} with its wrap angle θ (capstan) and each turn adds 2π. 0 = the paper's six waypoints.")
    obstacle_gap_m: float = Field(0.10, ge=0.0, le=2.0, description="Free gap kept between the drone's hull (drone_radius_m) and any other known target (a neighbouring branch or bar) along the tying path [m]; see along_bar_shifts_m.")
    along_bar_shifts_m: tuple[float, ...] = Field((0.0, 0.1, -0.1, 0.2, -0.2, 0.3, -0.3), min_length=1, description="Shifts of the whole path along the bar (target y) tried in this order; the first whose path keeps obstacle_gap_m from every other known target and mapped surface is flown, else the one with the largest gap, see shift_min_gain_m [m]: so that a tying path keeps clear of a neighbouring branch (the paper's outdoor failure). Shifts that would put the turns off the seen part of the bar are skipped.")
    shift_min_gain_m: float = Field(0.02, ge=0.0, le=1.0, description="A shift later in along_bar_shifts_m replaces the best one so far only if its clearance is larger by more than this [m], so that an obstacle running along the whole bar (a wall edge), which no shift clears, leaves the path unshifted.")
    own_target_margin_m: float = Field(0.06, ge=0.0, le=1.0, description="Obstacle-map points within the target's radius plus this of its axis line are the target itself, not obstacles [m] (depth noise ≈ 1.5 cm at 3 m, axis error ≈ 5 mm).")
    second_pass: Literal["auto", "parallel", "riding"] = Field("auto", description="'parallel': waypoint 5 at y = +s/2; 'riding': waypoint 5 back across the first turn at y = -3s/2, so the last pass over the top rides over the first turn; 'auto': riding where the wire exit (when known) makes the standing part pass in front of waypoint 3 (see plan_tying_path_target), else parallel.")


def tube_half_side_m(diameter_m: float, config: TyingPlanConfig) -> float:
    """Half-side ``a`` [m] of the square the drone's centre flies on: diameter/2 + clearance + drone radius."""
    d = check_positive("diameter_m", diameter_m)
    return 0.5 * d + config.clearance_m + config.drone_radius_m


def standing_part_is_steep(p_target_exit: ArrayLike, diameter_m: float, config: TyingPlanConfig | None = None) -> bool:
    """Whether the standing part (the straight wire exit → bar axis) passes *behind* waypoint 3 (+a, -a)
    [target frame], i.e. between it and the bar: then the parallel climb 3 → 4 does not cross it.
    ``p_target_exit`` (3,) [m; target frame]."""
    cfg = config if config is not None else TyingPlanConfig()
    e = check_vector("p_target_exit", p_target_exit, 3)
    a = tube_half_side_m(diameter_m, cfg)
    if e[2] >= -a or e[0] <= 0.0:
        return False
    return bool(e[0] * a / -e[2] < a)  # x of the standing part at z = -a


def plan_tying_path_target(diameter_m: float, config: TyingPlanConfig | None = None,
                           p_target_exit: ArrayLike | None = None) -> NDArray[np.float64]:
    """Waypoints (6 + 4·extra_turns, 3) [m; target frame] for tying the wire around a bar of diameter
    ``diameter_m`` [m]; "waypoint 3" below is the last of the turns (index 3 + 4·extra_turns).

    ``p_target_exit`` (3,) [m; target frame]: the wire exit, when known; ``second_pass='auto'`` uses
    the riding turn when :func:`standing_part_is_steep`, else the parallel pass.
    """
    cfg = config if config is not None else TyingPlanConfig()
    a = tube_half_side_m(diameter_m, cfg)
    s = 0.5 * cfg.crossing_offset_m
    h = cfg.approach_height_m
    riding = cfg.second_pass == "riding" or (
        cfg.second_pass == "auto" and p_target_exit is not None and standing_part_is_steep(p_target_exit, diameter_m, cfg))
    first = np.array(
        [
            [+a, -s, +a + h],  # 0: near side (+x), above, first-pass y
            [-a, -s, +a],  # 1: over the top to the far side
            [-a, -s, -a],  # 2: far side (-x), below
            [+a, -s, -a],  # 3: under the bar back to the near side: one turn
        ]
    )
    turn = np.array([[+a, -s, +a], [-a, -s, +a], [-a, -s, -a], [+a, -s, -a]])  # one more full turn
    last = np.array(
        [
            [+a, +s, +a],  # 4: up the near side, shifted along y: crosses the first wire segment
            [-a, -3 * s if riding else +s, +a],  # 5: over the top again (across the first turn), hover behind
        ]
    )
    path = np.vstack([first] + [turn] * cfg.extra_turns + [last])
    return mirror_path_target(path) if cfg.mirror else path


def path_clearance_m(path_world: ArrayLike, capsules_p0_world: ArrayLike, capsules_p1_world: ArrayLike,
                     capsules_radius_m: ArrayLike, samples_per_segment: int = 20) -> float:
    """Smallest distance [m] from the polyline ``path_world`` (N, 3) [m; world] to the surface of the
    capsules with axes ``capsules_p0_world`` → ``capsules_p1_world`` (K, 3) [m; world] and radii
    ``capsules_radius_m`` (K,) [m]; inf without capsules (negative: the path passes inside one)."""
    pts = sample_polyline(path_world, samples_per_segment)
    p0 = np.asarray(capsules_p0_world, dtype=float).reshape(-1, 3)
    p1 = np.asarray(capsules_p1_world, dtype=float).reshape(-1, 3)
    r = np.asarray(capsules_radius_m, dtype=float).reshape(-1)
    if not (len(p0) == len(p1) == len(r)):
        raise ValueError(f"capsule arrays must have one row each, got {len(p0)}, {len(p1)} and {len(r)}")
    if not (np.isfinite(p0).all() and np.isfinite(p1).all() and np.isfinite(r).all()) or (r < 0).any():
        raise ValueError(f"capsules must be finite with radii >= 0, got radii {r.tolist()}")
    if len(r) == 0:
        return math.inf
    ab = p1 - p0  # (K, 3)
    ab2 = np.maximum(np.einsum("kj,kj->k", ab, ab), 1e-18)
    rel = pts[:, None, :] - p0[None, :, :]  # (M, K, 3)
    t = np.clip(np.einsum("mkj,kj->mk", rel, ab) / ab2, 0.0, 1.0)
    d = np.linalg.norm(rel - t[:, :, None] * ab[None, :, :], axis=2) - r[None, :]
    return float(d.min())


def path_point_clearance_m(path_world: ArrayLike, points_world: ArrayLike, samples_per_segment: int = 20) -> float:
    """Smallest distance [m] from the polyline ``path_world`` (N, 3) [m; world] to the obstacle points
    ``points_world`` (K, 3) [m; world] (surface samples, e.g. :class:`~flyanchor.targets.obstacle_map.ObstacleMap`);
    inf without points."""
    pts = sample_polyline(path_world, samples_per_segment)
    obs = np.asarray(points_world, dtype=float).reshape(-1, 3)
    if not np.isfinite(obs).all():
        raise ValueError("points_world must be finite")
    if len(obs) == 0:
        return math.inf
    d, _ = cKDTree(obs).query(pts, k=1)
    return float(np.min(d))


def points_off_target(points_world: ArrayLike, T_world_target: ArrayLike, diameter_m: float, margin_m: float) -> NDArray[np.float64]:
    """The points (K, 3) [m; world] farther than ``diameter_m``/2 + ``margin_m`` [m] from the target's
    axis line (``T_world_target``'s y axis through its origin): what is not the target itself."""
    obs = np.asarray(points_world, dtype=float).reshape(-1, 3)
    T = check_transform("T_world_target", T_world_target)
    check_positive("diameter_m", diameter_m)
    check_positive("margin_m", margin_m, allow_zero=True)
    rel = obs - T[:3, 3]
    along = rel @ T[:3, 1]
    d = np.linalg.norm(rel - along[:, None] * T[:3, 1][None, :], axis=1)
    return obs[d > 0.5 * diameter_m + margin_m]


@dataclass(frozen=True)
class ClearPath:
    """Outcome of :func:`plan_clear_tying_path_world`.

    path_world: (N, 3) [m; world] the path to fly; shift_m: its shift along the bar (target y) [m];
    clearance_m: smallest distance from the drone's centre to another known target's surface or an
    obstacle point along it [m] (inf without any); clear: whether that is at least drone_radius_m +
    obstacle_gap_m.
    """

    path_world: NDArray[np.float64]
    shift_m: float
    clearance_m: float
    clear: bool


def plan_clear_tying_path_world(
    T_world_target: ArrayLike, diameter_m: float, config: TyingPlanConfig | None = None,
    p_world_exit: ArrayLike | None = None, *, capsules_p0_world: ArrayLike = (), capsules_p1_world: ArrayLike = (),
    capsules_radius_m: ArrayLike = (), visible_length_m: float | None = None,
    obstacle_points_world: ArrayLike | None = None,
) -> ClearPath:
    """:func:`plan_tying_path_world` kept clear of the other known targets (capsules (K, 3) / (K,) [m; world])
    and of ``obstacle_points_world`` (M, 3) [m; world] (an obstacle map's surfaces; the target's own
    points, within its radius + ``own_target_margin_m`` of its axis, are dropped).

    The shifts ``config.along_bar_shifts_m`` of the whole path along the bar are tried in order. A
    shift replaces the best one so far only when its clearance is larger by more than
    ``shift_min_gain_m``; the first one so chosen that keeps ``drone_radius_m + obstacle_gap_m`` from
    every capsule and point is flown, else the best (a wall along the whole bar, about as near to
    every shift, leaves the path where the first shift put it). With ``visible_length_m`` [m],
    non-zero shifts that move the first pass (the turns) beyond the seen part of the bar less 5 cm
    are skipped; when every shift is skipped the unshifted path is flown.
    """
    cfg = config if config is not None else TyingPlanConfig()
    T = check_transform("T_world_target", T_world_target)
    base = plan_tying_path_world(T, diameter_m, cfg, p_world_exit)
    need = cfg.drone_radius_m + cfg.obstacle_gap_m
    obs = np.zeros((0, 3)) if obstacle_points_world is None else check_points("obstacle_points_world", obstacle_points_world)
    if len(obs):
        obs = points_off_target(obs, T, diameter_m, cfg.own_target_margin_m)

    def clearance(path: NDArray[np.float64]) -> float:
        return min(path_clearance_m(path, capsules_p0_world, capsules_p1_world, capsules_radius_m),
                   path_point_clearance_m(path, obs))

    y_first = float(path_world_to_target(T, base[1:2])[0, 1])
    half = None if visible_length_m is None else 0.5 * check_positive("visible_length_m", visible_length_m) - 0.05
    best: ClearPath | None = None
    for dy in cfg.along_bar_shifts_m:
        if dy != 0.0 and half is not None and abs(y_first + dy) > half:
            continue  # the turns would leave the seen part of the bar
        path = base + float(dy) * T[:3, 1]
        gap = clearance(path)
        if best is None or gap > best.clearance_m + cfg.shift_min_gain_m:
            best = ClearPath(path, float(dy), gap, gap >= need)
            if best.clear:
                return best
    if best is None:  # every shift skipped: fly the unshifted path
        gap = clearance(base)
        best = ClearPath(base, 0.0, gap, gap >= need)
    return best


def mirror_path_target(path_target: ArrayLike) -> NDArray[np.float64]:
    """Reflect points (N, 3) [m; target frame] about the target XZ plane (y → -y)."""
    pts = check_points("path_target", path_target).copy()
    pts[:, 1] *= -1.0
    return pts


def plan_tying_path_world(
    T_world_target: ArrayLike, diameter_m: float, config: TyingPlanConfig | None = None,
    p_world_exit: ArrayLike | None = None,
) -> NDArray[np.float64]:
    """Waypoints (6 + 4·extra_turns, 3) [m; world] of :func:`plan_tying_path_target` mapped by ``T_world_target`` (4, 4);
    ``p_world_exit`` (3,) [m; world]: the wire exit, when known (chooses the second pass)."""
    T = check_transform("T_world_target", T_world_target)
    e = None
    if p_world_exit is not None:
        e = transform_points(invert_transform(T), check_vector("p_world_exit", p_world_exit, 3)[None, :])[0]
    return transform_points(T, plan_tying_path_target(diameter_m, config, e))


def path_world_to_target(T_world_target: ArrayLike, path_world: ArrayLike) -> NDArray[np.float64]:
    """Points (N, 3) [m; world] → (N, 3) [m; target frame]."""
    T = check_transform("T_world_target", T_world_target)
    return transform_points(invert_transform(T), check_points("path_world", path_world))


def choose_mirror(p_target_wire_exit: ArrayLike) -> bool:
    """Whether to mirror the path for a wire exit at ``p_target_wire_exit`` (3,) [m; target frame].

    The second pass moves toward +y (unmirrored), so the exit should not lie on the -y side.
    """
    p = check_vector("p_target_wire_exit", p_target_wire_exit, 3)
    return bool(p[1] < 0.0)


def distance_to_axis(points_target: ArrayLike) -> NDArray[np.float64]:
    """Distance (N,) [m] of points (N, 3) [m; target frame] from the bar axis (the target y axis)."""
    pts = check_points("points_target", points_target)
    return np.hypot(pts[:, 0], pts[:, 2])


def sample_polyline(points: ArrayLike, samples_per_segment: int = 50) -> NDArray[np.float64]:
    """Points (N, 3) → densely sampled polyline ((N-1)·samples_per_segment + 1, 3), same frame."""
    pts = check_points("points", points)
    if samples_per_segment < 1:
        raise ValueError(f"samples_per_segment must be >= 1, got {samples_per_segment!r}")
    if len(pts) < 2:
        return pts.copy()
    u = np.linspace(0.0, 1.0, samples_per_segment, endpoint=False)[None, :, None]
    seg = pts[:-1, None, :] + u * (pts[1:, None, :] - pts[:-1, None, :])
    return np.vstack([seg.reshape(-1, 3), pts[-1:]])


def winding_number_about_axis(path_target: ArrayLike, p_target_wire_exit: ArrayLike) -> float:
    """Turns the closed polyline exit → path → exit makes around the bar axis.

    Angles are ``atan2(z, x)`` in the target xz plane, so positive means over the top from the near
    side (+x) toward the far side (-x). A straight segment that misses the axis sweeps less than π,
    so summing wrapped vertex-to-vertex differences is exact. A segment through the axis (a wire
    lying on the bar, e.g. the closure from a waypoint behind/above to an exit diagonally below) is
    counted as passing over the top of the bar, where a tensioned wire rests.

    path_target: (N, 3) [m; target frame]; p_target_wire_exit: (3,) [m; target frame]. Returns the
    total signed swept angle / 2π (an integer up to rounding for the closed loop).
    """
    pts = check_points("path_target", path_target)
    exit_ = check_vector("p_target_wire_exit", p_target_wire_exit, 3)
    loop = np.vstack([exit_, pts, exit_])
    xz = loop[:, [0, 2]]
    theta = np.arctan2(xz[:, 1], xz[:, 0])
    total = 0.0
    for k in range(len(xz) - 1):
        p0, p1 = xz[k], xz[k + 1]
        d = p1 - p0
        L2 = float(d @ d)
        t = 0.0 if L2 == 0.0 else float(np.clip(-(p0 @ d) / L2, 0.0, 1.0))
        if np.linalg.norm(p0 + t * d) < 1e-9 * max(1.0, float(np.linalg.norm(p0))):
            if np.linalg.norm(p0) < 1e-12 or np.linalg.norm(p1) < 1e-12:
                raise ValueError(f"closed path vertex lies on the bar axis: {loop[k]} -> {loop[k + 1]}")
            # Through the axis: take the half-turn whose arc passes over the top (z > 0).
            total += math.pi if math.sin(theta[k] + math.pi / 2) >= 0.0 else -math.pi
        else:
            total += (theta[k + 1] - theta[k] + math.pi) % (2.0 * math.pi) - math.pi
    return float(total / (2.0 * math.pi))


def winding_number_world(
    T_world_target: ArrayLike, path_world: ArrayLike, p_world_wire_exit: ArrayLike
) -> float:
    """:func:`winding_number_about_axis` for a path (N, 3) and exit (3,) given in [m; world]."""
    T = check_transform("T_world_target", T_world_target)
    T_target_world = invert_transform(T)
    path_t = transform_points(T_target_world, check_points("path_world", path_world))
    exit_t = transform_points(T_target_world, check_vector("p_world_wire_exit", p_world_wire_exit, 3)[None, :])[0]
    return winding_number_about_axis(path_t, exit_t)


def crosses_first_wire_segment(path_target: ArrayLike, p_target_wire_exit: ArrayLike) -> bool:
    """Whether segment 3 → 4 passes in front of the first wire segment, seen from the robot (+x).

    The first wire segment is modelled as the straight line from the exit (3,) [m; target frame] to
    the bar axis at the first pass's y (waypoint 1). Both are projected on the target yz plane and
    tested for a proper intersection; the second pass must also be nearer the robot (larger x).
    """
    pts = check_points("path_target", path_target)
    if len(pts) < N_WAYPOINTS or (len(pts) - N_WAYPOINTS) % 4:
        raise ValueError(f"path_target must have {N_WAYPOINTS} + 4·k waypoints, got {len(pts)}")
    e = check_vector("p_target_wire_exit", p_target_wire_exit, 3)
    w0, w1 = e[[1, 2]], np.array([pts[1, 1], 0.0])
    i3 = len(pts) - 3  # the last turn's waypoint 3, then 4
    s0, s1 = pts[i3, [1, 2]], pts[i3 + 1, [1, 2]]

    def cross(o: NDArray[np.float64], a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
        return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))

    d1, d2 = cross(w0, w1, s0), cross(w0, w1, s1)
    d3, d4 = cross(s0, s1, w0), cross(s0, s1, w1)
    proper = (d1 * d2 < 0.0) and (d3 * d4 < 0.0)
    return bool(proper and min(pts[i3, 0], pts[i3 + 1, 0]) > 0.0)


@dataclass(frozen=True)
class WireBudget:
    """Outcome of :func:`check_wire_budget`. Lengths in [m].

    cumulative_required_m: (N,) wire needed (with slack) to reach waypoint j from the exit.
    first_short_index: first waypoint the paid-out wire cannot reach, or None.
    """

    required_m: float
    cumulative_required_m: NDArray[np.float64]
    paid_out_m: float
    max_wire_m: float
    slack_factor: float
    paid_out_ok: bool
    max_ok: bool
    shortfall_m: float
    first_short_index: int | None
    message: str

    @property
    def ok(self) -> bool:
        """True when the paid-out wire suffices for the whole path (and the winch holds enough)."""
        return self.paid_out_ok and self.max_ok

    def require(self) -> None:
        """Raise :class:`WireBudgetError` with :attr:`message` unless :attr:`ok`."""
        if not self.ok:
            raise WireBudgetError(self.message)


class WireBudgetError(RuntimeError):
    """The wire cannot reach along the tying path."""


def check_wire_budget(
    path_world: ArrayLike,
    p_world_wire_exit: ArrayLike,
    paid_out_m: float,
    max_wire_m: float = CUBIX_MAX_WIRE_LENGTH_M,
    slack_factor: float = 1.1,
    p_world_bar: ArrayLike | None = None,
    bar_diameter_m: float = 0.0,
    ground_z_m: float | None = None,
) -> WireBudget:
    """Wire needed to fly the path from the exit, compared with what is paid out and the winch's capacity.

    path_world: (N, 3) [m; world]; p_world_wire_exit: (3,) [m; world]; paid_out_m, max_wire_m [m].

    Without ``p_world_bar`` the need at waypoint k is ``slack_factor · (|wp0 - exit| + Σ segment
    lengths up to k)``: as if the wire were laid along the flight polyline (very conservative). With
    the bar's axis point ``p_world_bar`` (3,) [m; world] and ``bar_diameter_m`` [m] the wire is
    modelled as it hangs while tying: exit → over the bar → drone, plus one full wrap, i.e.
    ``slack_factor · (|bar - exit| + |wp_k - bar| + π·diameter)``. The slack keeps the wire hanging
    freely (a taut wire pulls the drone and moves the wire away from where the crossing expects it).

    With ``ground_z_m`` [m; world z] as well, the slack wire between the exit and the bar is taken to
    lie on the ground, as it does once it is paid out: down from the exit, along the ground to below
    the bar, up to the bar — ``(z_exit - z_g) + |bar_xy - exit_xy| + (z_bar - z_g)`` instead of
    ``slack_factor · |bar - exit|`` (an upper bound; measured in the simulator, the hanging model left
    the drone at the end of its wire under the bar).
    """
    pts = check_points("path_world", path_world)
    if len(pts) < 1:
        raise ValueError("path_world must contain at least one waypoint, got 0")
    exit_ = check_vector("p_world_wire_exit", p_world_wire_exit, 3)
    paid = check_positive("paid_out_m", paid_out_m, allow_zero=True)
    cap = check_positive("max_wire_m", max_wire_m)
    slack = check_in_range("slack_factor", slack_factor, 1.0, 10.0)
    if p_world_bar is None:
        seg = np.linalg.norm(np.diff(np.vstack([exit_, pts]), axis=0), axis=1)
        cum = slack * np.cumsum(seg)
    else:
        bar = check_vector("p_world_bar", p_world_bar, 3)
        dia = check_positive("bar_diameter_m", bar_diameter_m, allow_zero=True)
        if ground_z_m is None:
            to_bar = slack * float(np.linalg.norm(bar - exit_))
        else:
            zg = float(ground_z_m)
            if not math.isfinite(zg) or zg > min(exit_[2], bar[2]):
                raise ValueError(f"ground_z_m must be finite and below the exit and the bar, got {ground_z_m!r}")
            to_bar = (exit_[2] - zg) + float(np.linalg.norm(bar[:2] - exit_[:2])) + (bar[2] - zg)
        cum = to_bar + slack * (np.linalg.norm(pts - bar, axis=1) + math.pi * dia)
        cum = np.maximum.accumulate(cum)
    need = float(cum.max())
    paid_ok = need <= paid
    max_ok = need <= cap
    short = np.nonzero(cum > paid)[0]
    first = int(short[0]) if len(short) else None
    if not max_ok:
        msg = f"path needs {need:.2f} m of wire (slack {slack:g}) but the winch holds only {cap:.2f} m"
    elif not paid_ok:
        msg = (
            f"path needs {need:.2f} m of wire (slack {slack:g}) but only {paid:.2f} m is paid out; "
            f"waypoint {first} is out of reach; pay out {need - paid:.2f} m more before tying"
        )
    else:
        msg = f"wire budget ok: needs {need:.2f} m, {paid:.2f} m paid out, capacity {cap:.2f} m"
    return WireBudget(
        required_m=need,
        cumulative_required_m=cum,
        paid_out_m=paid,
        max_wire_m=cap,
        slack_factor=slack,
        paid_out_ok=paid_ok,
        max_ok=max_ok,
        shortfall_m=max(0.0, need - paid),
        first_short_index=first,
        message=msg,
    )


def path_length_m(path: ArrayLike) -> float:
    """Length [m] of a polyline (N, 3) [m; any frame]."""
    pts = check_points("path", path)
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()) if len(pts) > 1 else 0.0


__all__ = [
    "N_WAYPOINTS",
    "ClearPath",
    "TyingPlanConfig",
    "WireBudget",
    "WireBudgetError",
    "check_wire_budget",
    "choose_mirror",
    "crosses_first_wire_segment",
    "distance_to_axis",
    "mirror_path_target",
    "path_clearance_m",
    "path_length_m",
    "plan_clear_tying_path_world",
    "path_world_to_target",
    "plan_tying_path_target",
    "plan_tying_path_world",
    "sample_polyline",
    "tube_half_side_m",
    "winding_number_about_axis",
    "winding_number_world",
]

