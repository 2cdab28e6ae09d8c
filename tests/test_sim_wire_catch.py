"""The hook catch (``WireParams.hook_catch``): the paper's lock, on the simulated wire.

A point-mass drone (the tie judge's, 92 g) flies the planner's wrap round a 4 cm bar; then the tie
judge winds the wire with the motors off. On a slippery wire (μ 0.15 / 0.1, a Dyneema braid on
metal) the winch draws the hanging anchor in along its tail until its hook meets the wire's crossing:

* with the catch, the hook jams there: the anchor ends on the bar and the tie holds 150 N without
  slipping;
* without it (the hook only collides), nothing stops the tail: the wire pulls through and the tie
  does not hold.

Truth: the wire's own geometry and the anchor's position against the bar (analytic capsule).
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from flyanchor.frames import make_transform
from flyanchor.planner.tying import TyingPlanConfig, plan_tying_path_world
from flyanchor.sim.tie_judge import fly_point_mass_drone, judge_tie, wire_geometry
from flyanchor.sim.wire import Capsule, Plane, Wire, WireParams

DT = 0.002
R_BAR = 0.02
P_BAR = np.array([0.0, 0.0, 2.0])
P_EXIT = np.array([1.0, 0.25, 1.2])
BAR = Capsule(P_BAR + [0, -1.0, 0], P_BAR + [0, 1.0, 0], R_BAR)
SLIPPERY = dict(friction_static=0.15, friction_dynamic=0.1)


def _flown() -> Wire:
    """The paper's six-waypoint wrap flown at 0.8 m/s on 2.5 m of slippery wire (3 cm segments)."""
    path = plan_tying_path_world(make_transform(np.eye(3), P_BAR), 2 * R_BAR, TyingPlanConfig(extra_turns=0), p_world_exit=P_EXIT)
    w = Wire(int(round(2.5 / 0.03)) + 1, WireParams(**SLIPPERY), P_EXIT, path[0], paid_out_m=2.5, obstacles=[BAR, Plane()])
    fly_point_mass_drone(w, path, P_EXIT, 0.8, extra_time_s=1.5, dt=DT)
    return w


@pytest.fixture(scope="module")
def flown() -> Wire:
    w = _flown()
    assert not w.anchor_caught  # flown as a kinematic anchor: no catch in flight
    assert abs(wire_geometry(w.nodes_world, BAR).wrap_turns) >= 1.5
    return w


def test_hook_catches_at_the_crossing_and_the_tie_holds(flown: Wire) -> None:
    w = copy.deepcopy(flown)
    r = judge_tie(w, BAR, hold_tension_n=150.0, hold_time_s=0.5, max_wind_time_s=15.0, in_place=True)
    assert w.anchor_caught, r.reason
    assert r.tied, r.reason  # wraps (≥ 1 turn), crosses, holds
    assert r.tension_reached_n >= 135.0 and r.slip_m < 0.01
    # the anchor ends on the bar (its hook at the crossing), not hanging on a tail below it
    d_axis = float(np.linalg.norm((w.p_world_anchor - P_BAR)[[0, 2]]))
    assert d_axis < R_BAR + 0.04, d_axis


def test_without_the_catch_the_slippery_wire_does_not_hold(flown: Wire) -> None:
    w = copy.deepcopy(flown)
    w.params = w.params.model_copy(update={"hook_catch": False})
    r = judge_tie(w, BAR, hold_tension_n=150.0, hold_time_s=0.5, max_wind_time_s=15.0, in_place=True)
    assert not w.anchor_caught
    assert not r.tied, r.reason
    # the wire pulled through: it no longer wraps the bar, and the anchor is far from it
    assert abs(r.wrap_turns) < 1.0
    assert float(np.linalg.norm((w.p_world_anchor - P_BAR)[[0, 2]])) > 0.2


def test_substeps_in_one_call_equal_substeps_one_by_one_through_the_catch(flown: Wire) -> None:
    """``Wire.fused_substeps`` (the substeps up to a node change in one compiled call) winds, catches
    and holds the knot exactly as one call per substep: the same nodes, bit for bit."""
    runs = []
    for fused in (True, False):
        w = copy.deepcopy(flown)
        w.fused_substeps = fused
        r = judge_tie(w, BAR, hold_tension_n=150.0, hold_time_s=0.2, max_wind_time_s=15.0, in_place=True)
        runs.append((w, r))
    (a, ra), (b, rb) = runs
    assert a.anchor_caught and b.anchor_caught
    assert ra.tied == rb.tied and ra.tension_reached_n == rb.tension_reached_n
    assert a.n_nodes == b.n_nodes < flown.n_nodes  # wound in: nodes went onto the drum
    np.testing.assert_array_equal(a.nodes_world, b.nodes_world)
    np.testing.assert_array_equal(a.velocities_world, b.velocities_world)
