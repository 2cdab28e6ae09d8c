r"""Tie judge: did a simulated wire really tie itself to a bar?

The judge looks only at the simulated wire (its node polyline and, for the hold test, its
physics), never at the plan that produced it. A tie (the paper's method) needs three things:

1. **Wrap.** ``wrap_turns`` — the signed angle the wire sweeps around the target's axis, divided by
   2π, summed from the exit toward the anchor over the segments whose two nodes both lie in the
   bar's neighbourhood (within ``wrap_radius_m`` = 0.35 m of its surface and within its axial
   extent). Angles are measured in the bar frame — origin at ``p0``, ``y`` along the axis
   p0 → p1, ``z`` the world up direction made perpendicular to the axis (world x when the bar is
   vertical), ``x = y × z`` — as ``atan2(z, x)``; a segment outside the bar always spans less than
   π, so summing wrapped differences is exact. The open wire is *not* closed by the straight
   exit → anchor line: for a wire draped over a bar with both ends below it that line passes under
   the bar and would turn a half wrap into a full one. A wire from a low exit over the top to an
   anchor behind the bar sweeps ≈ 0.5–0.8 turns; one more full turn (the paper's wrap) ≈ 1.5–1.8.
   At least ``min_turns`` (default 1.0) is required.
2. **Crossing.** Two non-adjacent parts of the wire within ``crossing_radius_m`` of the bar's
   surface come closer than ``crossing_tol_m`` at an angle of more than ``crossing_min_angle_deg``
   (two turns lying side by side do not count). ``crossing_later_over`` tells whether the part
   nearer the anchor lies outside (farther from the axis) of the part nearer the exit at the
   crossing; ``anchor_caught`` whether the anchor's hook touches the wire's earlier part.
3. **Hold.** Under winch tension the anchor end stays: :func:`judge_tie` winds a copy of the
   wire with a winch whose tension limit is ``hold_tension_n`` (taking up the slack at ≤ the winch
   speed), lets the wire that snapped taut settle for ``settle_time_s``, then holds that tension
   for ``hold_time_s`` with a free anchor (motors off: the drone is a point mass on the wire's
   end). ``slip_m`` is the anchor's displacement during the hold phase. The wire grips the bar
   by Coulomb friction on its contact nodes (the capstan, see :mod:`flyanchor.sim.wire`). The tie holds when the tension was reached, ``slip_m ≤ slip_tol_m`` and the anchor
   ends within ``near_tol_m`` of the bar's surface. A wire with less than a turn, or without a
   crossing for the hook to catch on, slides off the bar instead: the tension is never reached
   (the winch winds the wire in) or the anchor runs away.

``tied`` = wrap ∧ crossing ∧ hold: wrap and hold judged on the wire's state *after* the hold test;
the crossing must exist in the wire the drone laid (before) or after the hold (a crossing pulled
tight can end up with its two parts side by side), or the wire's hook catch must have fired
(:attr:`flyanchor.sim.wire.Wire.anchor_caught`: the hook jammed against the wire's earlier part
crossing its own tail at ≥ ``hook_catch_min_angle_deg`` — a crossing whose two parts the hook keeps
up to its own size apart, more than ``crossing_tol_m``).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flyanchor.sim.wire import Capsule, Wire, closest_points_segments
from flyanchor.sim.winch import Winch, WinchParams
from flyanchor.validate import check_points, check_positive, check_vector


@dataclass(frozen=True)
class WireGeometry:
    """Geometric part of the verdict (no physics).

    wrap_turns: signed turns around the axis over the contact span [-].
    n_contact_nodes: nodes in contact with the bar.
    crossing: whether the wire crosses itself near the bar.
    crossing_later_over: at the first crossing found, the anchor-side part is outside the exit-side part.
    anchor_caught: the anchor's hook touches the earlier wire (≤ hook radius + tolerance).
    anchor_distance_m: anchor's distance from the bar's surface [m].
    """

    wrap_turns: float
    n_contact_nodes: int
    crossing: bool
    crossing_later_over: bool
    anchor_caught: bool
    anchor_distance_m: float


@dataclass(frozen=True)
class TieResult:
    """Verdict of :func:`judge_tie`. Lengths [m], tension [N]."""

    tied: bool
    wrap_turns: float
    crossing: bool
    slip_m: float
    reason: str
    anchor_caught: bool = False
    tension_reached_n: float = 0.0
    anchor_distance_m: float = math.inf
    geometry_before: WireGeometry | None = None


def bar_frame(target: Capsule) -> NDArray[np.float64]:
    """Rotation (3, 3) whose columns are the bar frame's x, y (= axis), z axes in world (see module doc)."""
    ey = target.axis_world
    up = np.array([0.0, 0.0, 1.0])
    ez = up - (up @ ey) * ey
    if np.linalg.norm(ez) < 1e-6:
        ez = np.array([1.0, 0.0, 0.0]) - ey[0] * ey
    ez /= np.linalg.norm(ez)
    ex = np.cross(ey, ez)
    return np.stack([ex, ey, ez], axis=1)


def to_bar_frame(points_world: ArrayLike, target: Capsule) -> NDArray[np.float64]:
    """Points (N, 3) [m; world] → (N, 3) [m; bar frame] (x, axial y, z)."""
    pts = check_points("points_world", points_world)
    return (pts - target.p0_world) @ bar_frame(target)


def wrap_turns_about(
    nodes_world: ArrayLike, target: Capsule, contact_tol_m: float = 0.01, wrap_radius_m: float = 0.35
) -> tuple[float, int]:
    """(wrap_turns, n_contact_nodes) of a wire polyline (N, 3) [m; world] around ``target``.

    wrap_turns is the signed angle swept, from the exit toward the anchor, by the wire's segments
    whose two nodes both lie in the bar's neighbourhood (within ``wrap_radius_m`` of the bar's
    surface and within its axial extent), divided by 2π; n_contact_nodes counts nodes within
    ``contact_tol_m`` of the surface.
    """
    q = to_bar_frame(nodes_world, target)
    length = float(np.linalg.norm(target.p1_world - target.p0_world))
    rho = np.hypot(q[:, 0], q[:, 2])
    inside_span = (q[:, 1] >= -contact_tol_m) & (q[:, 1] <= length + contact_tol_m)
    contact = (rho <= target.radius_m + contact_tol_m) & inside_span
    hood = (rho <= target.radius_m + wrap_radius_m) & inside_span
    th = np.arctan2(q[:, 2], q[:, 0])
    dth = (np.diff(th) + math.pi) % (2.0 * math.pi) - math.pi
    both = hood[:-1] & hood[1:]
    return float(dth[both].sum() / (2.0 * math.pi)), int(contact.sum())


def wire_geometry(
    nodes_world: ArrayLike,
    target: Capsule,
    *,
    contact_tol_m: float = 0.01,
    crossing_radius_m: float = 0.06,
    crossing_tol_m: float = 0.012,
    crossing_min_angle_deg: float = 15.0,
    hook_radius_m: float = 0.025,
    hook_exclusion_m: float = 0.12,
) -> WireGeometry:
    """Geometric verdict for a wire polyline (N, 3) [m; world], exit first, anchor last."""
    x = check_points("nodes_world", nodes_world)
    turns, n_contact = wrap_turns_about(x, target, contact_tol_m)
    q = to_bar_frame(x, target)
    rho = np.hypot(q[:, 0], q[:, 2])
    R = target.radius_m
    length = float(np.linalg.norm(target.p1_world - target.p0_world))
    near = (rho <= R + crossing_radius_m) & (q[:, 1] >= -crossing_radius_m) & (q[:, 1] <= length + crossing_radius_m)
    seg = np.nonzero(near[:-1] | near[1:])[0]
    crossing = False
    later_over = False
    if len(seg) >= 3:
        i, j = np.triu_indices(len(seg), k=1)
        i, j = seg[i], seg[j]
        keep = j - i >= 2
        i, j = i[keep], j[keep]
        if len(i):
            s, t = closest_points_segments(x[i], x[i + 1], x[j], x[j + 1])
            cp = x[i] + s[:, None] * (x[i + 1] - x[i])
            cq = x[j] + t[:, None] * (x[j + 1] - x[j])
            dist = np.linalg.norm(cp - cq, axis=1)
            di = x[i + 1] - x[i]
            dj = x[j + 1] - x[j]
            cosang = np.abs(np.einsum("ij,ij->i", di, dj)) / np.maximum(np.linalg.norm(di, axis=1) * np.linalg.norm(dj, axis=1), 1e-12)
            ok = (dist <= crossing_tol_m) & (cosang <= math.cos(math.radians(crossing_min_angle_deg)))
            # a crossing joins two parts of the wire that are a real distance apart along it
            arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(x, axis=0), axis=1))])
            ok &= (arc[j] - arc[i + 1]) > 2.0 * math.pi * R
            if ok.any():
                crossing = True
                k = int(np.nonzero(ok)[0][np.argmin(dist[ok])])
                rq = to_bar_frame(np.vstack([cp[k], cq[k]]), target)
                later_over = bool(np.hypot(rq[1, 0], rq[1, 2]) > np.hypot(rq[0, 0], rq[0, 2]))
    # hook: anchor vs the wire before its own tail
    arc_to_anchor = np.concatenate([np.cumsum(np.linalg.norm(np.diff(x, axis=0), axis=1)[::-1])[::-1], [0.0]])
    far = np.nonzero(arc_to_anchor[1:] > hook_exclusion_m)[0]
    caught = False
    if len(far):
        a, b = x[far], x[far + 1]
        ab = b - a
        tt = np.clip(np.einsum("ij,ij->i", x[-1] - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18), 0.0, 1.0)
        d = np.linalg.norm(x[-1] - (a + tt[:, None] * ab), axis=1)
        caught = bool(d.min() <= hook_radius_m + contact_tol_m)
    qa = q[-1]
    ya = min(max(qa[1], 0.0), length)
    anchor_dist = float(max(0.0, np.linalg.norm([qa[0], qa[1] - ya, qa[2]]) - R))
    return WireGeometry(turns, n_contact, crossing, later_over, caught, anchor_dist)


def fly_point_mass_drone(wire: Wire, path_world: ArrayLike, p_world_exit: ArrayLike, speed_mps: float, *,
                         extra_time_s: float = 1.5, dt: float = 0.002, thrust_margin_n: float = 1.5) -> None:
    """Fly ``wire``'s free anchor as a scripted drone along the polyline ``path_world`` (K, 3) [m; world],
    in place: a carrot moves along the path at ``speed_mps`` [m/s] and a PD force (25 /s², 8 /s)
    beyond hover, capped at ``thrust_margin_n`` [N] (a Tello-class margin), pulls the point mass
    toward it; the exit stays at ``p_world_exit`` (3,). Runs path length / speed + ``extra_time_s``
    [s] in steps of ``dt`` [s]. For tests and benches of tying paths (no flight controller, no camera)."""
    path = check_points("path_world", path_world)
    pe = check_vector("p_world_exit", p_world_exit, 3)
    speed = check_positive("speed_mps", speed_mps)
    m = wire.params.anchor_mass_kg
    seglen = np.linalg.norm(np.diff(path, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seglen)])

    def carrot(s: float) -> NDArray[np.float64]:
        s = min(s, cum[-1])
        k = min(int(np.searchsorted(cum, s, side="right")) - 1, len(seglen) - 1)
        return path[k] + (s - cum[k]) / seglen[k] * (path[k + 1] - path[k])

    hover = np.array([0.0, 0.0, m * wire.params.gravity_mps2])
    t = 0.0
    for _ in range(int((cum[-1] / speed + extra_time_s) / dt)):
        f = m * (25.0 * (carrot(speed * t) - wire.p_world_anchor) - 8.0 * wire.velocities_world[-1])
        nf = float(np.linalg.norm(f))
        if nf > thrust_margin_n:
            f *= thrust_margin_n / nf
        wire.step(dt, pe, None, f_world_anchor_ext=f + hover)
        t += dt


def judge_tie(
    wire: Wire,
    target: Capsule,
    *,
    p_world_exit: ArrayLike | None = None,
    hold_tension_n: float = 20.0,
    hold_time_s: float = 1.0,
    settle_time_s: float = 1.0,
    max_wind_time_s: float = 10.0,
    dt: float = 0.002,
    min_turns: float = 1.0,
    slip_tol_m: float = 0.05,
    near_tol_m: float = 0.12,
    winch_params: WinchParams | None = None,
    hover_force_n: float = 1.0,
    in_place: bool = False,
) -> TieResult:
    """Judge a tie on ``wire`` (a :class:`Wire` in its current state) around ``target``.

    The hold test runs on a deep copy unless ``in_place``. The exit stays at ``p_world_exit``
    (3,) [m; world] (default: the wire's current exit node; CubiX held still). Winding speed and
    stored length come from ``winch_params`` (default :class:`WinchParams`), whose tension limit is
    replaced by ``hold_tension_n`` [N]. ``max_wind_time_s`` [s] bounds taking up the slack.

    While the slack is taken up the drone hovers: it compensates its weight and holds its position
    with at most ``hover_force_n`` [N] (so the wire drags it back onto the bar, as in the paper);
    for the hold phase its motors are off and it hangs on the wire. ``hover_force_n=0`` switches
    the motors off from the start.
    """
    check_positive("hold_tension_n", hold_tension_n)
    check_positive("hold_time_s", hold_time_s)
    check_positive("dt", dt)
    w = wire if in_place else copy.deepcopy(wire)
    P = w.params
    geo_kw = dict(hook_radius_m=P.hook_radius_m, hook_exclusion_m=P.hook_exclusion_m)
    before = wire_geometry(w.nodes_world, target, **geo_kw)
    pe = w.nodes_world[0] if p_world_exit is None else np.asarray(p_world_exit, dtype=np.float64)
    base = winch_params if winch_params is not None else WinchParams()
    L0 = w.paid_out_m
    wp = base.model_copy(update={"tension_limit_n": float(hold_tension_n), "max_length_m": max(base.max_length_m, L0 + 1e-3)})
    winch = Winch(wp, paid_out_m=min(max(L0, wp.min_length_m), wp.max_length_m))
    winch.wind()
    reached = 0.0
    t = 0.0
    p_hover = w.p_world_anchor
    m_drone = P.anchor_mass_kg
    # 1) take up the slack until the set tension is reached (drone hovering)
    while t < max_wind_time_s:
        L = winch.update(dt, w.tension_at_exit_n)
        f = None
        if hover_force_n > 0:
            xa, va = w.p_world_anchor, w.velocities_world[-1]
            f = m_drone * (100.0 * (p_hover - xa) - 20.0 * va)
            nf = float(np.linalg.norm(f))
            if nf > hover_force_n:
                f *= hover_force_n / nf
            f = f + np.array([0.0, 0.0, m_drone * P.gravity_mps2])
        w.step(dt, pe, None, paid_out_m=L, f_world_anchor_ext=f)
        t += dt
        reached = max(reached, w.tension_at_exit_n)
        if w.tension_at_exit_n >= 0.9 * hold_tension_n:
            break
        if winch.paid_out_m <= wp.min_length_m + 1e-9:
            break
    tension_ok = w.tension_at_exit_n >= 0.9 * hold_tension_n
    # 2) let the wire that just snapped taut settle (motors off), then hold (keep winding against
    #    the limit) and watch the anchor
    for _ in range(int(round(settle_time_s / dt))):
        L = winch.update(dt, w.tension_at_exit_n)
        w.step(dt, pe, None, paid_out_m=L)
    p_hold0 = w.p_world_anchor
    n_hold = max(1, int(round(hold_time_s / dt)))
    t_sum = 0.0
    for _ in range(n_hold):
        L = winch.update(dt, w.tension_at_exit_n)
        w.step(dt, pe, None, paid_out_m=L)
        t_sum += w.tension_at_exit_n
    t_mean = t_sum / n_hold
    slip = float(np.linalg.norm(w.p_world_anchor - p_hold0))
    after = wire_geometry(w.nodes_world, target, **geo_kw)
    reasons = []
    if abs(after.wrap_turns) < min_turns:
        reasons.append(f"wire wraps {after.wrap_turns:+.2f} turns < {min_turns}")
    if not (before.crossing or after.crossing or w.anchor_caught):
        reasons.append("no crossing of the wire near the bar")
    if not tension_ok or t_mean < 0.8 * hold_tension_n:
        reasons.append(
            f"tension {max(reached, t_mean):.1f} N never held at {hold_tension_n:.1f} N (wire slid off or was wound in)"
        )
    if slip > slip_tol_m:
        reasons.append(f"anchor slipped {slip:.3f} m > {slip_tol_m} m under tension")
    if after.anchor_distance_m > near_tol_m:
        reasons.append(f"anchor ends {after.anchor_distance_m:.3f} m from the bar > {near_tol_m} m")
    tied = not reasons
    return TieResult(
        tied=tied,
        wrap_turns=after.wrap_turns,
        crossing=after.crossing,
        slip_m=slip,
        reason="tied: wraps, crosses and holds" if tied else "; ".join(reasons),
        anchor_caught=after.anchor_caught,
        tension_reached_n=max(reached, t_mean),
        anchor_distance_m=after.anchor_distance_m,
        geometry_before=before,
    )


__all__ = ["TieResult", "WireGeometry", "bar_frame", "fly_point_mass_drone", "judge_tie", "to_bar_frame", "wire_geometry", "wrap_turns_about"]
