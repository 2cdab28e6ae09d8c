"""Tests of the XPBD wire (flyanchor.sim.wire): length bound, sag, tension, contacts, node bookkeeping."""

from __future__ import annotations

import numpy as np
import pytest

from flyanchor.sim.wire import Box, Capsule, Plane, Wire, WireParams, closest_points_segments, measure_wire_steps_per_s

G = 9.80665
DT = 0.002


def _drone_force(w: Wire, v_cmd: np.ndarray, m: float, f_max: float) -> np.ndarray:
    """Velocity-tracking drone: thrust toward v_cmd (3,) [m/s] clipped to f_max [N], plus hover."""
    f = m * 8.0 * (v_cmd - w.velocities_world[-1])
    n = float(np.linalg.norm(f))
    if n > f_max:
        f *= f_max / n
    return f + np.array([0.0, 0.0, m * G])


def test_drone_flying_away_is_held_back_by_paid_out_length() -> None:
    """A drone commanded to fly away at 2 m/s with up to 3 N of thrust stays within L + tolerance."""
    P = WireParams()
    L = 1.5
    w = Wire(41, P, [0, 0, 2.0], [0.5, 0, 2.0], paid_out_m=L)
    tol = 180.0 / P.axial_stiffness_n  # elastic tolerance at the winch's 180 N limit: 1 %
    worst = 0.0
    for _ in range(1500):
        w.step(DT, [0, 0, 2.0], None, f_world_anchor_ext=_drone_force(w, np.array([2.0, 0, 0]), P.anchor_mass_kg, 3.0))
        worst = max(worst, float(np.linalg.norm(w.p_world_anchor - w.nodes_world[0])), w.length_m())
    assert worst <= L * (1 + tol)
    # held at full length, and the wire's pull balances the thrust
    assert np.linalg.norm(w.p_world_anchor - w.nodes_world[0]) > 0.99 * L
    thrust = min(3.0, P.anchor_mass_kg * 8.0 * 2.0)  # drone at rest, saturated velocity error
    assert w.tension_at_anchor_n == pytest.approx(thrust, rel=0.1)
    assert w.force_on_anchor_world[0] < -0.9 * thrust  # pulls the drone back toward the exit
    assert w.force_on_exit_world[0] > 0.9 * thrust  # pulls CubiX toward the drone


def test_explicit_coupling_with_an_external_body_holds_it_back() -> None:
    """The lead's coupling: a body integrated outside the wire (as MuJoCo would, 2 ms step), the
    anchor kinematic at the body, the wire's force fed back as an applied force."""
    P = WireParams()
    L = 1.0
    w = Wire(41, P, [0, 0, 2.0], [0.3, 0, 2.0], paid_out_m=L)
    m = 0.092
    x = np.array([0.3, 0.0, 2.0])
    v = np.zeros(3)
    worst = 0.0
    for _ in range(1500):
        w.step(DT, [0, 0, 2.0], x)
        thrust = m * 8.0 * (np.array([1.0, 0, 0]) - v)
        thrust *= min(1.0, 2.0 / max(float(np.linalg.norm(thrust)), 1e-12))
        v = v + DT * (w.force_on_anchor_world + thrust) / m  # hover cancels gravity
        x = x + DT * v
        worst = max(worst, float(np.linalg.norm(x - [0, 0, 2.0])))
    assert worst <= L * (1 + 180.0 / P.axial_stiffness_n)
    assert np.linalg.norm(x - [0, 0, 2.0]) > 0.99 * L
    assert np.isfinite(x).all()


def test_slack_wire_sags_like_a_catenary() -> None:
    """2.2 m of wire between supports 2 m apart: the midpoint sag matches the catenary within 5 %."""
    S, L = 2.0, 2.2
    w = Wire(61, WireParams(), [0, 0, 2.0], [S, 0, 2.0], paid_out_m=L)
    for _ in range(2500):
        w.step(DT, [0, 0, 2.0], [S, 0, 2.0])
    sag = 2.0 - float(w.nodes_world[:, 2].min())
    # catenary a: L = 2 a sinh(S / 2a); sag = a (cosh(S / 2a) - 1)
    from scipy.optimize import brentq

    a = brentq(lambda a: 2 * a * np.sinh(S / (2 * a)) - L, 0.1, 100.0)
    expected = a * (np.cosh(S / (2 * a)) - 1)
    assert sag == pytest.approx(expected, rel=0.05)
    assert w.max_segment_stretch() < 1e-3


@pytest.mark.parametrize("mass_kg", [0.5, 2.0])
def test_tension_equals_hung_weight(mass_kg: float) -> None:
    """A known mass hanging on 1.5 m of wire: anchor tension ≈ m g, exit ≈ (m + wire) g, within 5 %."""
    P = WireParams(anchor_mass_kg=mass_kg, damping_per_s=5.0)
    w = Wire(31, P, [0, 0, 3.0], [0, 0, 1.5], paid_out_m=1.5)
    t_exit, t_anchor = [], []
    for k in range(2000):
        w.step(DT, [0, 0, 3.0], None)
        if k >= 1500:
            t_exit.append(w.tension_at_exit_n)
            t_anchor.append(w.tension_at_anchor_n)
    assert np.mean(t_anchor) == pytest.approx(mass_kg * G, rel=0.05)
    assert np.mean(t_exit) == pytest.approx((mass_kg + 1.5 * P.mass_per_m_kg) * G, rel=0.05)
    # elastic stretch ≈ T / EA
    assert w.max_segment_stretch() == pytest.approx(mass_kg * G / P.axial_stiffness_n, rel=0.2)


def test_wire_never_pushes() -> None:
    """Compressed (slack) wire carries no tension: ends brought together → zero tension."""
    w = Wire(21, WireParams(), [0, 0, 2.0], [1.0, 0, 2.0], paid_out_m=1.0)
    for _ in range(300):
        w.step(DT, [0, 0, 2.0], [0.5, 0, 2.0])
    assert w.tension_at_exit_n < 0.05 and w.tension_at_anchor_n < 0.05
    assert np.all(w.segment_tensions_n >= 0.0)


def test_wire_does_not_pass_through_a_bar() -> None:
    """Wire dropped across a 2 cm bar and pulled down on both sides: no node or segment inside it."""
    R = 0.01
    bar = Capsule([0, -1, 1.0], [0, 1, 1.0], R)
    nodes = np.linspace([-0.6, 0, 1.1], [0.6, 0, 1.1], 61)
    w = Wire(61, WireParams(), nodes[0], nodes[-1], paid_out_m=1.2, nodes_world=nodes, obstacles=[bar])
    for k in range(800):
        drop = min(1.0, k / 400) * 0.4
        w.step(DT, [-0.4, 0, 1.1 - drop], [0.4, 0, 1.1 - drop])
    x = w.nodes_world
    rho_nodes = np.hypot(x[:, 0], x[:, 2] - 1.0)
    r = 0.5 * w.params.diameter_m
    assert rho_nodes.min() >= R + r - 1e-3
    # segments: closest point to the axis
    a, b = x[:-1], x[1:]
    s, _ = closest_points_segments(a, b, np.tile([0, -1, 1.0], (len(a), 1)), np.tile([0, 1, 1.0], (len(a), 1)))
    cp = a + s[:, None] * (b - a)
    assert np.hypot(cp[:, 0], cp[:, 2] - 1.0).min() >= R + r - 1e-3
    # it really hangs on the bar (both sides below, taut over the top)
    assert x[:, 2].max() > 1.0 and w.tension_at_exit_n > 0.0


def test_wire_collides_with_ground_and_box() -> None:
    """Slack wire falls onto the ground and onto a box: nodes stay out of both."""
    box = Box([0.5, 0, 0.15], np.eye(3), [0.1, 0.5, 0.15])
    w = Wire(61, WireParams(), [0, 0, 1.0], [1.0, 0, 1.0], paid_out_m=3.0, obstacles=[box, Plane()])
    for _ in range(1500):
        w.step(DT, [0, 0, 1.0], [1.0, 0, 1.0])
    x = w.nodes_world
    r = 0.5 * w.params.diameter_m
    assert x[:, 2].min() >= r - 1e-4
    loc = np.abs(x - box.center_world)
    inside = np.all(loc < box.half_size_m - 1e-4, axis=1)
    assert not inside.any()
    assert x[:, 2].min() < 0.31  # it came down onto the box (or the ground)


def test_node_count_follows_paid_out_length() -> None:
    """Winding removes nodes at the exit, paying out adds them; the free length tracks the winch."""
    w = Wire(41, WireParams(), [0, 0, 2.0], [0, 0, 0.4], paid_out_m=1.6)
    n0 = w.n_nodes
    for k in range(500):
        w.step(DT, [0, 0, 2.0], None, paid_out_m=1.6 - 0.242 * DT * (k + 1))
    assert w.paid_out_m == pytest.approx(1.6 - 0.242 * 1.0, abs=1e-6)
    assert w.n_nodes < n0
    assert w.length_m() <= w.paid_out_m * 1.01
    for k in range(500):
        w.step(DT, [0, 0, 2.0], None, paid_out_m=w.paid_out_m + 0.242 * DT)
    assert w.n_nodes >= n0 - 1
    assert np.isfinite(w.nodes_world).all()


def test_validation_names_the_value() -> None:
    with pytest.raises(ValueError, match="n_nodes"):
        Wire(1, WireParams(), [0, 0, 0], [1, 0, 0])
    with pytest.raises(ValueError, match="p_world_exit"):
        Wire(5, WireParams(), [0, 0], [1, 0, 0])
    with pytest.raises(ValueError, match="radius_m"):
        Capsule([0, 0, 0], [1, 0, 0], -0.1)
    with pytest.raises(Exception, match="extra"):
        WireParams(bogus=1)  # type: ignore[call-arg]


def test_benchmark_runs() -> None:
    out = measure_wire_steps_per_s(1, n_nodes=41, steps=5)
    assert out["steps_per_s"] > 0
