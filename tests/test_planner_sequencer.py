"""Waypoint sequencer: ordered advance, no skipping, speed gate, reset."""

from __future__ import annotations

import numpy as np
import pytest

from flyanchor.planner import ApproachMonitor, WaypointSequencer, plan_tying_path_target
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


# --- ApproachMonitor: the approach to the last waypoint, and where to hold when it stalls ---------


def _fly(monitor: ApproachMonitor, track_world: np.ndarray, dt_s: float) -> tuple[int | None, np.ndarray]:
    """Feed a track (N, 3) [m; world] at dt_s [s]; returns (index where it stalled or None, positions)."""
    for k, p in enumerate(track_world):
        if monitor.update(p, k * dt_s):
            return k, track_world
    return None, track_world


def test_approach_monitor_holds_at_the_closest_point_when_the_drone_overshoots() -> None:
    # a drone flies straight through the goal at 0.3 m/s (too fast to count as reached), runs on 0.25 m
    # past it and stops there: the stall fires after 3 s without progress, the hold point is the goal's
    # neighbourhood (within progress_m), not the 0.25 m overshoot
    goal = np.array([1.0, 2.0, 1.5])
    dt = 0.05
    s = np.concatenate([np.arange(-0.6, 0.25, 0.3 * dt), np.full(200, 0.25)])  # along-track [m]
    direction = np.array([0.6, -0.8, 0.0])
    track = goal + s[:, None] * direction
    mon = ApproachMonitor(goal, stall_s=3.0, progress_m=0.02)
    k, _ = _fly(mon, track, dt)
    assert k is not None
    assert np.linalg.norm(track[k] - goal) == pytest.approx(0.25, abs=1e-9)
    closest = mon.p_world_closest
    assert closest is not None and np.linalg.norm(closest - goal) <= 0.02 + 1e-9
    assert mon.closest_m <= 0.02 + 1e-9
    # it stalled 3 s after its last 2 cm of progress, which ended as it came within 2 cm of the goal
    t_close = dt * int(np.argmax(np.linalg.norm(track - goal, axis=1) <= 0.02))
    assert 3.0 - 0.04 / 0.3 - dt <= k * dt - t_close <= 3.0 + dt


def test_approach_monitor_held_short_by_the_wire_holds_where_it_stopped() -> None:
    # the wire stops the drone 0.15 m short of its goal: the hold point is where it stopped
    goal = np.array([0.0, 0.0, 2.0])
    dt = 0.1
    s = np.concatenate([np.arange(-0.8, -0.15, 0.2 * dt), np.full(100, -0.15)])
    track = goal + s[:, None] * np.array([0.0, 0.0, 1.0])
    mon = ApproachMonitor(goal, stall_s=3.0, progress_m=0.02)
    k, _ = _fly(mon, track, dt)
    assert k is not None
    closest = mon.p_world_closest
    assert closest is not None
    assert np.linalg.norm(closest - goal) == pytest.approx(0.15, abs=0.02 + 1e-9)


def test_approach_monitor_does_not_stall_while_the_drone_makes_progress() -> None:
    goal = np.zeros(3)
    mon = ApproachMonitor(goal, stall_s=1.0, progress_m=0.02)
    # 0.05 m/s toward the goal: 2 cm every 0.4 s, well inside the 1 s stall time
    stalled = [mon.update([2.0 - 0.05 * t, 0.0, 0.0], t) for t in np.arange(0.0, 30.0, 0.1)]
    assert not any(stalled)
    assert mon.p_world_closest is not None


@pytest.mark.parametrize("kw", [{"stall_s": 0.0}, {"progress_m": -0.1}, {"p_world_goal": [0.0, 1.0]}])
def test_approach_monitor_rejects_bad_parameters(kw: dict) -> None:
    args = {"p_world_goal": [0.0, 0.0, 1.0], "stall_s": 3.0, "progress_m": 0.02} | kw
    with pytest.raises(ValueError):
        ApproachMonitor(**args)
    mon = ApproachMonitor([0.0, 0.0, 1.0], 3.0, 0.02)
    with pytest.raises(ValueError, match="t_s"):
        mon.update([0.0, 0.0, 0.0], float("nan"))
