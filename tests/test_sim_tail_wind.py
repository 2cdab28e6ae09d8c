"""Winding the tail on the simulated wire: the tail winding (flyanchor.planner.tail_wind) flown by a
point-mass drone with a Tello-like thrust margin on a wire wrapped 2.5 turns round a 4 cm bar with a
0.33 m tail (where the mission's tying flight leaves it).

Ground truth is the simulated wire: the tail (wire from its last contact with the bar to the
anchor) and, after the tie judge's hold with the motors off, the anchor's distance from the bar.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from flyanchor.planner.tail_wind import TailWindConfig, TailWinder
from flyanchor.sim.tie_judge import judge_tie
from flyanchor.sim.wire import Capsule, Plane, Wire, WireParams
from flyanchor.sim.winch import Winch, WinchParams

pytestmark = pytest.mark.slow  # whole missions, real UDP links or long simulations: `make test-fast` skips them

DT = 0.002
R_BAR = 0.02
P_BAR = np.array([0.0, 0.0, 2.0])
P_EXIT = np.array([1.0, 0.25, 1.2])
BAR = Capsule(P_BAR + [0, -1.0, 0], P_BAR + [0, 1.0, 0], R_BAR)
THRUST_MARGIN_N = 0.45  # the simulated Tello's horizontal force at its 25° tilt limit


def tail_m(wire: Wire) -> float:
    """Wire length [m] from the last node touching the bar to the anchor."""
    x = wire.nodes_world
    rho = np.hypot(x[:, 0] - P_BAR[0], x[:, 2] - P_BAR[2])
    k = int(np.nonzero(rho < R_BAR + 0.01)[0][-1])
    return float(np.linalg.norm(np.diff(x[k:], axis=0), axis=1).sum())


def drone_force(wire: Wire, v_ref: np.ndarray) -> np.ndarray:
    """A velocity-tracking drone: force toward ``v_ref`` [m/s; world], capped at the thrust margin, plus hover."""
    m = wire.params.anchor_mass_kg
    f = m * 8.0 * (v_ref - wire.velocities_world[-1])
    n = float(np.linalg.norm(f))
    if n > THRUST_MARGIN_N:
        f *= THRUST_MARGIN_N / n
    return f + np.array([0.0, 0.0, m * wire.params.gravity_mps2])


def wrapped_wire(tail_m_: float = 0.33, turns: float = 2.5, seg_m: float = 0.02) -> Wire:
    """A wire that comes up from the exit, wraps ``turns`` round the bar in the tying sense (+θ = over the
    top from the robot's side) and leaves it tangentially with a straight tail of ``tail_m_`` [m] to the
    free anchor (the state the tying flight leaves: turns laid, the drone out on its tube)."""
    rc = R_BAR + 0.5 * WireParams().diameter_m + 5e-4
    e = P_EXIT - P_BAR
    d = float(np.hypot(e[0], e[2]))
    th_t = np.arctan2(e[2], e[0]) + np.arccos(rc / d)  # tangent point whose +θ tangent points away from the exit
    th = th_t + np.linspace(0.0, 2 * np.pi * turns, int(2 * np.pi * rc * turns / seg_m) + 1)
    y = np.linspace(-0.1, 0.1, len(th))
    helix = P_BAR + np.c_[rc * np.cos(th), y, rc * np.sin(th)]
    t_end = np.array([-np.sin(th[-1]), 0.0, np.cos(th[-1])])
    start = np.linspace(P_EXIT, helix[0], int(np.linalg.norm(helix[0] - P_EXIT) / seg_m) + 1, endpoint=False)
    tail = helix[-1] + np.outer(np.arange(1, int(tail_m_ / seg_m) + 1) * seg_m, t_end)
    poly = np.vstack([start, helix, tail])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])
    su = np.linspace(0.0, s[-1], int(round(s[-1] / seg_m)) + 1)  # equal segments, as the wire's rest lengths
    nodes = np.c_[[np.interp(su, s, poly[:, k]) for k in range(3)]].T
    return Wire(len(nodes), WireParams(), P_EXIT, nodes[-1], paid_out_m=float(s[-1]), nodes_world=nodes, obstacles=[BAR, Plane()])


@pytest.fixture(scope="module")
def taken_up() -> Wire:
    """The wrapped wire settled with the drone holding its place, then wound in to 1 N (the mission's take-up)."""
    w = wrapped_wire()
    p_hold = w.p_world_anchor
    winch = Winch(WinchParams(), paid_out_m=w.paid_out_m)
    for k in range(int(10.0 / DT)):
        if k == int(1.0 / DT):
            winch.wind(0.05)
        L = winch.update(DT, w.tension_at_exit_n)
        w.step(DT, P_EXIT, None, paid_out_m=L, f_world_anchor_ext=drone_force(w, 1.0 * (p_hold - w.p_world_anchor)))
        if k > int(1.0 / DT) and w.tension_at_exit_n >= 1.0:
            break
    assert w.tension_at_exit_n >= 1.0
    return w


@pytest.fixture(scope="module")
def wound(taken_up: Wire) -> tuple[Wire, TailWinder]:
    w = copy.deepcopy(taken_up)
    winder = TailWinder(R_BAR, TailWindConfig())
    for _ in range(int(40.0 / DT)):  # the winch holds; the drone flies the winding law on its true position
        v = winder.update(w.p_world_anchor - P_BAR, DT)  # target frame = world axes, origin on the bar axis
        if winder.done:
            break
        w.step(DT, P_EXIT, None, f_world_anchor_ext=drone_force(w, v))
    return w, winder


def test_winding_shortens_the_tail_by_the_bar_circumference_per_turn(taken_up: Wire, wound: tuple[Wire, TailWinder]) -> None:
    w, winder = wound
    before, after = tail_m(taken_up), tail_m(w)
    assert winder.done and winder.reached
    assert before > 0.25  # the tying flight leaves the drone on its tube, ≈ 0.3 m out
    assert after < 0.1
    # each turn lays 2π·(R_BAR + half the wire) onto the bar, give or take the slack taken up
    assert before - after == pytest.approx(winder.turns * 2 * np.pi * R_BAR, abs=0.1)


def test_a_wound_tail_hangs_the_anchor_at_the_bar_and_holds(taken_up: Wire, wound: tuple[Wire, TailWinder]) -> None:
    w, _ = wound
    held = judge_tie(w, BAR, p_world_exit=P_EXIT, hold_tension_n=40.0, hover_force_n=0.0, settle_time_s=4.0)
    plain = judge_tie(taken_up, BAR, p_world_exit=P_EXIT, hold_tension_n=40.0, hover_force_n=0.0, settle_time_s=4.0)
    assert held.tied, held.reason
    assert held.anchor_distance_m < 0.05  # from the bar's surface
    assert plain.anchor_distance_m > 0.2  # without the winding the anchor hangs on its long tail
