"""Tests of the tie judge (flyanchor.sim.tie_judge) on wires tied by a scripted drone.

The drone is a point mass (the wire's free anchor, 92 g) under a velocity/position controller
with limited thrust that follows the planner's 6-waypoint path
(:func:`flyanchor.planner.tying.plan_tying_path_world`) around a 4 cm bar; the wire between it and
the winch exit is simulated, so a wire that is too short holds the drone back.
"""

from __future__ import annotations

import numpy as np
import pytest

from flyanchor.frames import make_transform
from flyanchor.planner.tying import TyingPlanConfig, check_wire_budget, plan_tying_path_world, standing_part_is_steep
from flyanchor.sim.tie_judge import fly_point_mass_drone, judge_tie, wire_geometry, wrap_turns_about
from flyanchor.sim.wire import Capsule, Plane, Wire, WireParams

pytestmark = pytest.mark.slow  # whole missions, real UDP links or long simulations: `make test-fast` skips them

DT = 0.002
R_BAR = 0.02
P_BAR = np.array([0.0, 0.0, 2.0])
P_EXIT = np.array([1.0, 0.25, 1.2])
BAR = Capsule(P_BAR + [0, -1.0, 0], P_BAR + [0, 1.0, 0], R_BAR)
T_WORLD_TARGET = make_transform(np.eye(3), P_BAR)


def fly(paid_out_m: float, n_waypoints: int = 6, seg_m: float = 0.03, speed_mps: float = 0.8,
        p_exit: np.ndarray = P_EXIT, second_pass: str = "auto", extra_turns: int = 0) -> Wire:
    """Fly the drone from waypoint 0 along the first ``n_waypoints`` of the path planned for ``p_exit``
    (the paper's six-waypoint path unless ``extra_turns``)."""
    cfg = TyingPlanConfig(second_pass=second_pass, extra_turns=extra_turns)
    path = plan_tying_path_world(T_WORLD_TARGET, 2 * R_BAR, cfg, p_world_exit=p_exit)[:n_waypoints]
    n = int(round(paid_out_m / seg_m)) + 1
    P = WireParams()
    w = Wire(n, P, p_exit, path[0], paid_out_m=paid_out_m, obstacles=[BAR, Plane()])
    fly_point_mass_drone(w, path, p_exit, speed_mps, extra_time_s=1.5, dt=DT)
    return w


@pytest.fixture(scope="module")
def full_wrap() -> Wire:
    path = plan_tying_path_world(T_WORLD_TARGET, 2 * R_BAR, TyingPlanConfig(extra_turns=0))
    budget = check_wire_budget(path, P_EXIT, 2.5, p_world_bar=P_BAR, bar_diameter_m=2 * R_BAR)
    assert budget.ok  # the planner's own budget says 2.5 m is enough
    return fly(2.5)


@pytest.fixture(scope="module")
def half_wrap() -> Wire:
    return fly(2.5, n_waypoints=2)  # over the top only: half a wrap


@pytest.fixture(scope="module")
def short_wire() -> Wire:
    path = plan_tying_path_world(T_WORLD_TARGET, 2 * R_BAR, TyingPlanConfig(extra_turns=0))
    assert not check_wire_budget(path, P_EXIT, 1.3, p_world_bar=P_BAR, bar_diameter_m=2 * R_BAR).ok
    return fly(1.3)  # the paper's failure: too little wire paid out


def test_geometry_of_the_planned_wrap(full_wrap: Wire) -> None:
    g = wire_geometry(full_wrap.nodes_world, BAR)
    assert g.wrap_turns >= 1.0
    assert g.crossing
    x = full_wrap.nodes_world
    rho = np.hypot(x[:, 0] - P_BAR[0], x[:, 2] - P_BAR[2])
    assert rho.min() >= R_BAR + 0.5 * full_wrap.params.diameter_m - 1e-3  # never inside the bar


def test_geometry_of_a_half_wrap(half_wrap: Wire) -> None:
    g = wire_geometry(half_wrap.nodes_world, BAR)
    assert 0.2 < g.wrap_turns < 1.0
    assert not g.crossing


def test_short_wire_never_forms_the_crossing(short_wire: Wire) -> None:
    """Too little wire: the drone is held back, the wire is not where the path assumed."""
    path = plan_tying_path_world(T_WORLD_TARGET, 2 * R_BAR, TyingPlanConfig(extra_turns=0))
    g = wire_geometry(short_wire.nodes_world, BAR)
    assert not g.crossing
    assert np.linalg.norm(short_wire.p_world_anchor - path[-1]) > 0.1  # did not reach waypoint 5
    assert short_wire.length_m() <= 1.3 * 1.01


def test_judge_accepts_the_planned_wrap(full_wrap: Wire) -> None:
    """The planner's wrap, flown by the drone, locks: wound to 20 N with the motors off, the wire
    grips the bar (capstan friction on its contact nodes) and the anchor stays on the bar."""
    r = judge_tie(full_wrap, BAR, hold_tension_n=20.0, hold_time_s=0.5, max_wind_time_s=6.0)
    assert r.tied, r.reason
    assert r.wrap_turns >= 1.0
    assert r.slip_m < 0.02
    assert r.anchor_distance_m < 0.08  # hangs on its short tail at the crossing (measured 4.9 cm at 20 N)
    assert r.tension_reached_n >= 18.0


def test_planned_wrap_holds_cubix_weight(full_wrap: Wire) -> None:
    """CubiX (8 kg in the scenes, < 18 kg by design) can hang on the tie: wound to 150 N it holds."""
    r = judge_tie(full_wrap, BAR, hold_tension_n=150.0, hold_time_s=0.5, max_wind_time_s=6.0)
    assert r.tied, r.reason
    assert r.tension_reached_n >= 135.0
    assert r.slip_m < 0.05


def test_judge_rejects_half_wrap(half_wrap: Wire) -> None:
    r = judge_tie(half_wrap, BAR, hold_tension_n=20.0, hold_time_s=0.3, max_wind_time_s=3.0)
    assert not r.tied
    assert "turns" in r.reason


def test_judge_rejects_short_paid_out_wire(short_wire: Wire) -> None:
    r = judge_tie(short_wire, BAR, hold_tension_n=20.0, hold_time_s=0.3, max_wind_time_s=3.0)
    assert not r.tied
    assert not r.crossing


def test_wrap_turns_of_synthetic_helices() -> None:
    """Exact geometry: a helix of k turns around the bar → wrap_turns ≈ k, sign by direction."""
    for turns in (0.5, 1.0, 1.5):
        th = np.linspace(-0.3, -0.3 + 2 * np.pi * turns, 200)
        pts = np.stack([0.025 * np.cos(th), np.linspace(-0.2, 0.2, 200), 2.0 + 0.025 * np.sin(th)], axis=1)
        got, n_contact = wrap_turns_about(pts, BAR)
        assert got == pytest.approx(turns, abs=0.01)
        assert n_contact == 200
        got_rev, _ = wrap_turns_about(pts[::-1], BAR)
        assert got_rev == pytest.approx(-turns, abs=0.01)


P_EXIT_STEEP = np.array([0.55, 0.25, 0.3])  # 1.7 m below the bar, 0.55 m in front: a robot close under it


def test_steep_standing_part_parallel_pass_only_coils() -> None:
    """Exit far below the bar: the parallel climb 3 → 4 passes in front of the standing part and the
    wire only coils round the bar (no crossing) — why the planner switches to the riding turn."""
    assert standing_part_is_steep(P_EXIT_STEEP - P_BAR, 2 * R_BAR) and not standing_part_is_steep(P_EXIT - P_BAR, 2 * R_BAR)
    w = fly(2.6, p_exit=P_EXIT_STEEP, second_pass="parallel", speed_mps=0.3)
    g = wire_geometry(w.nodes_world, BAR)
    assert g.wrap_turns >= 1.0 and not g.crossing


def test_steep_standing_part_riding_turn_crosses_and_ties() -> None:
    w = fly(2.6, p_exit=P_EXIT_STEEP, speed_mps=0.3)  # auto → riding turn; ≈ the mission's tying speed (at 0.8 m/s it does not cross)
    g = wire_geometry(w.nodes_world, BAR)
    assert g.wrap_turns >= 1.0 and g.crossing
    r = judge_tie(w, BAR, hold_tension_n=20.0, hold_time_s=0.5, max_wind_time_s=6.0)
    assert r.tied, r.reason
