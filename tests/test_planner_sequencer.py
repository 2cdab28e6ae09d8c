"""Waypoint sequencer: ordered advance, no skipping, speed gate, reset."""

from __future__ import annotations

import numpy as np
import pytest

from flyanchor.planner import WaypointSequencer, plan_tying_path_target
from flyanchor.planner.tying import TyingPlanConfig


@pytest.fixture()
def path() -> np.ndarray:
    return plan_tying_path_target(0.05, TyingPlanConfig(extra_turns=0)) + np.array([0.0, 0.0, 2.0])


def test_visiting_waypoints_advances_in_order(path: np.ndarray) -> None:
    rng = np.random.default_rng(3)
    seq = WaypointSequencer(path, reach_radius_m=0.05)
    seen = []
    for j in range(len(path)):
        far = path[j] + np.array([0.3, 0.0, 0.0])
        assert np.allclose(seq.update(far), path[j])  # not there yet: keep heading for j
        assert seq.index == j and not seq.done
        near = path[j] + rng.normal(0.0, 0.01, 3)
        target = seq.update(near)
        seen.append(seq.index)
        assert np.allclose(target, path[min(j + 1, len(path) - 1)])
    assert seen == [1, 2, 3, 4, 5, 5]
    assert seq.done and seq.index == 5
    assert np.allclose(seq.update(path[0]), path[5])  # done: hold the last waypoint
    assert seq.index == 5


def test_near_later_waypoint_does_not_skip(path: np.ndarray) -> None:
    seq = WaypointSequencer(path, reach_radius_m=0.05)
    for _ in range(10):
        assert np.allclose(seq.update(path[3]), path[0])
    assert seq.index == 0 and not seq.done


def test_at_most_one_advance_per_update() -> None:
    same = np.zeros((4, 3))
    seq = WaypointSequencer(same, reach_radius_m=0.1)
    for k in range(1, 4):
        seq.update([0.0, 0.0, 0.0])
        assert seq.index == k
    seq.update([0.0, 0.0, 0.0])
    assert seq.done


def test_speed_gate(path: np.ndarray) -> None:
    seq = WaypointSequencer(path, reach_radius_m=0.05, max_reach_speed_mps=0.1)
    seq.update(path[0], [0.5, 0.0, 0.0])
    assert seq.index == 0
    seq.update(path[0], [0.05, 0.0, 0.0])
    assert seq.index == 1
    with pytest.raises(ValueError, match="v_world"):
        seq.update(path[1])


def test_reset_and_validation(path: np.ndarray) -> None:
    seq = WaypointSequencer(path, reach_radius_m=0.05)
    seq.update(path[0])
    seq.update(path[1])
    assert seq.index == 2
    seq.reset()
    assert seq.index == 0 and not seq.done
    assert seq.n_waypoints == 6
    with pytest.raises(ValueError, match="-0.1"):
        WaypointSequencer(path, reach_radius_m=-0.1)
    with pytest.raises(ValueError, match="path_world"):
        WaypointSequencer(np.zeros((6, 2)), reach_radius_m=0.1)
    with pytest.raises(ValueError):
        seq.path_world[0, 0] = 1.0  # read-only


def test_fast_reach_test_matches_plain_norms(path: np.ndarray) -> None:
    """The float reach test agrees with the plain np.linalg.norm formulation (away from the boundary)."""
    rng = np.random.default_rng(5)
    r, vmax = 0.05, 0.1
    seq = WaypointSequencer(path, reach_radius_m=r, max_reach_speed_mps=vmax)
    for _ in range(3000):
        j = int(rng.integers(len(path)))
        seq._index = j  # probe every waypoint
        p = path[j] + rng.normal(0.0, 0.04, 3)
        v = rng.normal(0.0, 0.07, 3)
        d, s = float(np.linalg.norm(p - path[j])), float(np.linalg.norm(v))
        if abs(d - r) < 1e-12 or abs(s - vmax) < 1e-12:
            continue
        assert seq.is_reached(p, v) == (d <= r and s <= vmax)
        assert seq.is_reached(p.tolist(), v.tolist()) == (d <= r and s <= vmax)
    seq.reset()
    with pytest.raises(ValueError, match="p_world.*nan"):
        seq.update(np.array([0.0, np.nan, 0.0]), np.zeros(3))
    with pytest.raises(ValueError, match="v_world.*inf"):
        seq.update(path[0], np.array([np.inf, 0.0, 0.0]))
