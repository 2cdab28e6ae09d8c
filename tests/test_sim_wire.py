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


def _capstan_slip(mu: float, ratio: float, hold_s: float = 0.6) -> tuple[float, float]:
    """One full turn of wire around a 4 cm bar: a 2 kg mass hangs on the free end, a slipping winch
    holds the other end at m g / ``ratio``. Returns how far the mass sinks [m] during ``hold_s``
    after 0.3 s of settling, and the largest segment strain at the end. Capstan (Euler–Eytelwein):
    it holds iff ratio ≤ e^{μ 2π}."""
    import math

    from flyanchor.sim.winch import Winch, WinchParams

    mass, seg, zb, R = 2.0, 0.01, 1.0, 0.02
    P = WireParams(axial_stiffness_n=6000.0, friction_static=mu, friction_dynamic=mu, anchor_mass_kg=mass)
    Rc = (R + 0.5 * P.diameter_m) / math.cos(0.5 * seg / (R + 0.5 * P.diameter_m)) + 2e-4
    th = np.linspace(math.pi, 3 * math.pi, 400)  # down the -x side, under, up, over, down again
    helix = np.stack([Rc * np.cos(th), np.linspace(-0.015, 0.015, 400), zb + Rc * np.sin(th)], axis=1)
    top = np.array([-Rc, -0.015, zb + 0.4])
    bottom = np.array([-Rc, 0.015, zb - 0.4])
    fine = np.vstack([np.linspace(top, helix[0], 200, endpoint=False), helix, np.linspace(helix[-1], bottom, 200)[1:]])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(fine, axis=0), axis=1))])
    n = int(round(s[-1] / seg)) + 1
    nodes = np.stack([np.interp(np.linspace(0, s[-1], n), s, fine[:, k]) for k in range(3)], axis=1)
    L = float(np.linalg.norm(np.diff(nodes, axis=0), axis=1).sum())
    bar = Capsule([0.0, -0.5, zb], [0.0, 0.5, zb], R)
    w = Wire(n, P, nodes[0], nodes[-1], paid_out_m=L, nodes_world=nodes, obstacles=[bar])
    winch = Winch(WinchParams(tension_limit_n=mass * 9.80665 / ratio, slip=True, knee_fraction=0.2,
                              max_length_m=5.0, max_speed_mps=0.1), paid_out_m=L)
    winch.wind()
    z0 = None
    for k in range(int((0.3 + hold_s) / 0.002)):
        w.step(0.002, nodes[0], None, paid_out_m=winch.update(0.002, w.tension_at_exit_n))
        if k == int(0.3 / 0.002):
            z0 = float(w.p_world_anchor[2])
    assert np.isfinite(w.nodes_world).all()
    return z0 - float(w.p_world_anchor[2]), w.max_segment_stretch()


def test_capstan_one_turn_holds_below_and_slips_above_e_mu_theta() -> None:
    """μ = 0.35, one turn: e^{μ 2π} ≈ 9.0. A 1:6 load ratio holds; 1:20 slips; so does 1:3 without friction."""
    slip, strain = _capstan_slip(0.35, 6.0)
    assert slip < 0.002
    assert strain < 0.01  # elastic: 19.6 N / 6 kN ≈ 0.3 %
    for mu, ratio in ((0.35, 20.0), (0.0, 3.0)):
        slip, strain = _capstan_slip(mu, ratio)
        assert slip > 0.02
        assert strain < 0.06  # slipping over the bar at the winch speed: transient stretch measured 4–5.2 %


def test_compiled_chain_solve_equals_the_numpy_reference() -> None:
    """The numba kernel and the numpy reference take the same Newton step (random taut/slack wire,
    some nodes pinned on a bar, some sliding in its tangent plane)."""
    rng = np.random.default_rng(3)
    n = 40
    nodes = np.cumsum(rng.normal(0.0, 0.02, (n, 3)), axis=0)
    L = float(np.linalg.norm(np.diff(nodes, axis=0), axis=1).sum())  # uniform rest: some segments stretched, some slack
    w = Wire(n, WireParams(), nodes[0], nodes[-1], paid_out_m=L, nodes_world=nodes)
    C = np.linalg.norm(np.diff(nodes, axis=0), axis=1) - w._rest
    assert (C > 0).any() and (C < 0).any()
    w._wk = w._w.copy()
    w._wk[[5, 6, 7]] = 0.0
    nu = np.zeros((n, 3))
    nu[8:12] = rng.normal(size=(4, 3))
    nu[8:12] /= np.linalg.norm(nu[8:12], axis=1)[:, None]
    w._nu = nu
    w._mu_prev = np.abs(rng.normal(0.0, 1e-6, n - 1)) * (rng.random(n - 1) < 0.5)
    for _ in range(3):
        mu0 = np.abs(rng.normal(0.0, 1e-6, n - 1)) * (rng.random(n - 1) < 0.5)
        p0 = nodes + rng.normal(0.0, 0.003, nodes.shape)
        p_ref, p_jit = p0.copy(), p0.copy()
        w._mu = mu0.copy()
        r_ref = w._solve_chain_reference(p_ref, 5e-4)
        mu_ref = w._mu.copy()
        w._mu = mu0.copy()
        r_jit = w._solve_chain(p_jit, 5e-4)
        np.testing.assert_allclose(p_jit, p_ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(w._mu, mu_ref, rtol=1e-9, atol=1e-18)
        assert r_jit == pytest.approx(r_ref, rel=1e-9, abs=1e-15)


@pytest.mark.parametrize("free", [False, True])
def test_compiled_contact_forces_equal_the_numpy_reference(free: bool) -> None:
    """Bar reaction, tangential force and slide stiffness: kernel = numpy reference."""
    rng = np.random.default_rng(5)
    n = 30
    nodes = np.cumsum(rng.normal(0.0, 0.02, (n, 3)), axis=0)
    w = Wire(n, WireParams(), nodes[0], nodes[-1], paid_out_m=0.6, nodes_world=nodes)
    w._free_anchor = free
    w._update_masses()
    w._wk = w._w.copy()
    idx = np.array([3, 4, 5, 9, 17, n - 1])
    w._wk[idx] = 0.0
    nu = rng.normal(size=(n, 3))
    w._nu = nu / np.linalg.norm(nu, axis=1)[:, None]
    w._mu = np.abs(rng.normal(0.0, 1e-6, n - 1))
    f = np.array([0.1, -0.2, 0.9])
    got = w._contact_forces(nodes, 5e-4, f, idx)
    ref = w._contact_forces_reference(nodes, 5e-4, f, idx)
    for a, b in zip(got, ref):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)


def test_slack_wire_falls_off_the_underside_of_a_bar() -> None:
    """Gravity frees wire from the bottom of a bar: nothing presses it there (regression: the
    capture gap put lifted nodes back on the surface every substep, so slack stuck like velcro)."""
    bar = Capsule(np.array([0.0, -1.0, 1.0]), np.array([0.0, 1.0, 1.0]), 0.02)
    z_bottom = 1.0 - 0.0215
    rise = np.stack([np.linspace(-0.6, 0.0, 30), np.zeros(30), np.linspace(0.6, z_bottom, 30)], axis=1)
    under = np.stack([np.zeros(16), np.linspace(0.02, 0.3, 16), np.full(16, z_bottom)], axis=1)
    drop = np.stack([np.zeros(15), np.full(15, 0.3), np.linspace(0.96, 0.72, 15)], axis=1)
    pts = np.concatenate([rise, under, drop])
    length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()) * 1.02
    w = Wire(len(pts), WireParams(), p_world_exit=pts[0], p_world_anchor=pts[-1], paid_out_m=length,
             nodes_world=pts, obstacles=[bar, Plane()])
    for _ in range(500):  # 1 s, both ends held
        w.step(0.002, pts[0], pts[-1])
    rel = w.nodes_world - np.array([0.0, 0.0, 1.0])
    on_underside = (np.hypot(rel[:, 0], rel[:, 2]) < 0.03) & (rel[:, 2] < -0.01)
    assert int(on_underside.sum()) == 0
    assert float(w.nodes_world[:, 2].min()) < 0.9  # the slack hangs below the bar


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


@pytest.mark.parametrize("friction", [False, True])
def test_compiled_box_and_plane_collisions_equal_the_numpy_reference(friction: bool) -> None:
    """Node projection out of an inflated oriented box / plane and the displacement friction:
    kernels = numpy references (nodes inside, in the radius shell and outside; some not dynamic)."""
    rng = np.random.default_rng(11)
    n = 200
    w = Wire(n, WireParams(anchor_radius_m=0.03), [0, 0, 0], [1, 0, 0])
    for trial in range(6):
        bx = Box(rng.normal(0.0, 0.3, 3), _random_rotation(rng), rng.uniform(0.05, 0.4, 3))
        loc = rng.uniform(-1.3, 1.3, (n, 3)) * (bx.half_size_m + 0.02)
        p0 = bx.center_world + loc @ bx.R_world_box.T
        x_start = p0 + rng.normal(0.0, 0.01, (n, 3))
        dyn = rng.random(n) < 0.85
        p_ref, p_jit = p0.copy(), p0.copy()
        w._collide_box_reference(p_ref, x_start, bx, dyn, friction)
        w._collide_box(p_jit, x_start, bx, dyn, friction)
        assert not np.allclose(p_ref, p0)  # something was pushed out
        np.testing.assert_allclose(p_jit, p_ref, rtol=0, atol=1e-12)
        pl = Plane(rng.normal(size=3), float(rng.normal(0.0, 0.1)))
        p0 = rng.normal(0.0, 0.2, (n, 3))
        p0 += (pl.offset_m - p0 @ pl.normal_world + rng.uniform(-0.05, 0.05, n))[:, None] * pl.normal_world
        p_ref, p_jit = p0.copy(), p0.copy()
        w._collide_plane_reference(p_ref, x_start, pl, dyn, friction)
        w._collide_plane(p_jit, x_start, pl, dyn, friction)
        assert not np.allclose(p_ref, p0)
        np.testing.assert_allclose(p_jit, p_ref, rtol=0, atol=1e-12)


def _obstacle_reaches(w: Wire, o, pts: np.ndarray) -> bool:
    """Whether primitive ``o`` affects (contact, capture gap or self-contact margin) any of ``pts``."""
    P = w.params
    if isinstance(o, Plane):
        return True
    if isinstance(o, Capsule):
        ab = o.p1_world - o.p0_world
        t = np.clip((pts - o.p0_world) @ ab / (ab @ ab), 0.0, 1.0)
        d = np.linalg.norm(pts - (o.p0_world + t[:, None] * ab), axis=1)
        return bool((d < o.radius_m + max(P.self_contact_margin_m, P.anchor_radius_m + P.capsule_contact_gap_m)).any())
    loc = np.abs((pts - o.center_world) @ o.R_world_box)
    return bool(np.all(loc <= o.half_size_m + P.anchor_radius_m, axis=1).any())


def test_broadphase_drops_only_obstacles_no_node_reaches() -> None:
    """The chunked, cached broadphase keeps a subset of the one-box reference, in the same order,
    and never drops an obstacle that a node (anywhere within the step's motion) could touch; the
    cache follows a reassigned or edited obstacle list."""
    rng = np.random.default_rng(7)
    obstacles: list = [Plane()]
    for _ in range(40):
        c = rng.uniform(-2.0, 2.0, 3)
        if rng.random() < 0.6:
            d = rng.normal(size=3)
            obstacles.append(Capsule(c - 0.3 * d, c + 0.3 * d, float(rng.uniform(0.01, 0.1))))
        else:
            obstacles.append(Box(c, _random_rotation(rng), rng.uniform(0.02, 0.3, 3)))
    dropped = 0
    for trial in range(30):
        n = int(rng.integers(2, 60))
        nodes = np.cumsum(rng.normal(0.0, 0.08, (n, 3)), axis=0) + rng.uniform(-1.5, 1.5, 3)
        w = Wire(n, WireParams(), nodes[0], nodes[-1], paid_out_m=float(np.linalg.norm(np.diff(nodes, axis=0), axis=1).sum()),
                 nodes_world=nodes, obstacles=obstacles)
        w._v = rng.normal(0.0, 0.5, (n, 3))
        for _ in range(2):  # second call: cached bounds
            pe1 = nodes[0] + rng.normal(0.0, 0.01, 3)
            pa1 = nodes[-1] + rng.normal(0.0, 0.01, 3)
            got = w._broadphase(pe1, pa1, 0.002)
            ref = w._broadphase_reference(pe1, pa1, 0.002)
            assert all(any(g is r for r in ref) for g in got)
            pos = [next(k for k, o in enumerate(obstacles) if o is g) for g in got]
            assert pos == sorted(pos)
            moved = np.concatenate([nodes, [pe1, pa1]]) + rng.uniform(-0.1, 0.1, (n + 2, 3))  # within the step's reach
            for o in ref:
                if _obstacle_reaches(w, o, moved) or _obstacle_reaches(w, o, nodes):
                    assert any(g is o for g in got)
            dropped += len(ref) - len(got)
        # the list may be reassigned (a moved box, as the world does with CubiX) or edited in place
        box = Box(nodes[n // 2], np.eye(3), [0.05, 0.05, 0.05])
        w.obstacles = [*obstacles, box]
        assert any(g is box for g in w._broadphase(nodes[0], nodes[-1], 0.002))
        w.obstacles.pop()
        assert not any(g is box for g in w._broadphase(nodes[0], nodes[-1], 0.002))
    assert dropped > 0  # tighter than the one-box reference


def test_compiled_box_plane_and_broadphase_step_like_the_references() -> None:
    """A wire settling onto a box and a bar, with obstacles far away and others inside its bounding
    box but out of its reach: the compiled collisions and the chunked broadphase give the same nodes
    as the numpy references (over 100 steps; in the long run float rounding may flip a stick/slip
    decision, and the two runs part chaotically)."""
    rng = np.random.default_rng(2)
    far = [Capsule(c, c + [0.0, 0.5, 0.0], 0.02) for c in rng.uniform(-3.0, 3.0, (6, 3)) + [0.0, 0.0, 4.0]]
    # inside the wire's bounding box (it sags from z = 1 to 0.25 between x = 0 and 2), out of its reach
    decoys = [Capsule([0.9, 0.0, 1.1], [1.1, 0.0, 1.1], 0.01), Box([1.0, 0.05, 0.9], np.eye(3), [0.03, 0.03, 0.03])]
    box = Box([1.0, 0, 0.12], np.eye(3), [0.1, 0.5, 0.12])  # the wire hangs 1 cm above these
    tilted = Box([1.48, 0.0, 0.28], _random_rotation(rng), [0.05, 0.1, 0.05])
    bar = Capsule([0.52, -1.0, 0.39], [0.52, 1.0, 0.39], 0.02)
    obstacles = [*far[:3], decoys[0], box, bar, Plane(), tilted, decoys[1], *far[3:]]
    wires = [Wire(81, WireParams(), [0, 0, 1.0], [2.0, 0, 1.0], paid_out_m=2.6, obstacles=obstacles) for _ in range(2)]
    ref = wires[1]
    ref._collide_box = ref._collide_box_reference
    ref._collide_plane = ref._collide_plane_reference
    ref._broadphase = ref._broadphase_reference
    on_box = 0
    for k in range(100):
        drop = 0.003 * min(k, 50)  # both ends come down 15 cm: the wire lands on the box and the bar
        for w in wires:
            w.step(DT, [0, 0, 1.0 - drop], [2.0, 0.001 * k, 1.0 - drop])
        np.testing.assert_allclose(wires[0].nodes_world, ref.nodes_world, rtol=0, atol=1e-9)
        near = wires[0]._near_obstacles
        assert not any(d is o for d in decoys for o in near) and all(any(d is o for o in ref._near_obstacles) for d in decoys)
        assert any(box is o for o in near) and any(bar is o for o in near)
        loc = np.abs(wires[0].nodes_world - box.center_world)
        on_box += int(np.all(loc < box.half_size_m + 0.002, axis=1).sum())
    assert on_box > 0


def test_the_hooks_gap_to_every_near_bar_at_once_equals_each_bars_gap_bit_for_bit() -> None:
    from flyanchor.sim.wire import _capsule_gaps_m, _point_capsules_gaps_m

    rng = np.random.default_rng(5)
    for _ in range(200):
        k = int(rng.integers(1, 30))
        p0 = 2.0 * rng.normal(size=(k, 3))
        p1 = p0 + rng.normal(size=(k, 3))
        r = rng.uniform(0.01, 0.1, k)
        p = 2.0 * rng.normal(size=3)
        each = np.array([_capsule_gaps_m(p[None], Capsule(p0[i], p1[i], float(r[i])))[0] for i in range(k)])
        np.testing.assert_array_equal(_point_capsules_gaps_m(p, p0, p1, r), each)
