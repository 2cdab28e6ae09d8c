"""Tying planner: geometry around the bar, winding, crossing, mirroring, frames, wire budget."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError
from scipy.spatial.transform import Rotation

from flyanchor.frames import make_transform, transform_points
from flyanchor.planner import (
    N_WAYPOINTS,
    TyingPlanConfig,
    WireBudgetError,
    check_wire_budget,
    choose_mirror,
    crosses_first_wire_segment,
    distance_to_axis,
    mirror_path_target,
    path_clearance_m,
    path_point_clearance_m,
    points_off_target,
    path_length_m,
    path_world_to_target,
    plan_clear_tying_path_world,
    plan_tying_path_target,
    plan_tying_path_world,
    sample_polyline,
    tube_half_side_m,
    winding_number_about_axis,
    winding_number_world,
)

BAR_LENGTH_M = 1.0
EXITS_TARGET = [
    np.array([1.0, 0.0, -1.0]),
    np.array([0.5, 0.3, -1.5]),
    np.array([2.0, 0.5, -0.2]),
    np.array([0.3, 0.0, -2.0]),
]


def test_six_waypoints_with_expected_layout() -> None:
    cfg = TyingPlanConfig(extra_turns=0)  # the paper's path
    path = plan_tying_path_target(0.05, cfg)
    assert path.shape == (N_WAYPOINTS, 3) == (6, 3)
    a = 0.025 + cfg.clearance_m + cfg.drone_radius_m
    # 0 near/above, 1 far/above, 2 far/below, 3 near/below, 4 near/above shifted, 5 far/above shifted.
    np.testing.assert_allclose(np.sign(path[:, [0, 2]]), [[1, 1], [-1, 1], [-1, -1], [1, -1], [1, 1], [-1, 1]])
    np.testing.assert_allclose(np.abs(path[1:, [0, 2]]), a)
    assert path[0, 2] == pytest.approx(a + cfg.approach_height_m)
    np.testing.assert_allclose(path[4:, 1] - path[:1, 1], cfg.crossing_offset_m)


@pytest.mark.parametrize("diameter_m", [0.02, 0.05, 0.12])
def test_path_keeps_clearance_from_bar(diameter_m: float) -> None:
    cfg = TyingPlanConfig(clearance_m=0.08, drone_radius_m=0.1)
    path = plan_tying_path_target(diameter_m, cfg)
    dense = sample_polyline(path, 200)
    on_bar = np.abs(dense[:, 1]) <= BAR_LENGTH_M / 2
    assert on_bar.all()  # the whole path lies along the bar, so the clearance applies everywhere
    r = distance_to_axis(dense[on_bar])
    assert r.min() >= diameter_m / 2 + cfg.clearance_m + cfg.drone_radius_m - 1e-12
    assert distance_to_axis(path).min() >= diameter_m / 2 + cfg.clearance_m


@pytest.mark.parametrize("exit_target", EXITS_TARGET)
def test_winding_at_least_one_turn_and_crossing(exit_target: np.ndarray) -> None:
    path = plan_tying_path_target(0.05)
    w = winding_number_about_axis(path, exit_target)
    assert w >= 1.0 - 1e-9
    assert w == pytest.approx(round(w), abs=1e-9)  # a closed loop winds an integer number of times
    assert crosses_first_wire_segment(path, exit_target)


def test_winding_number_ground_truth() -> None:
    ring = np.array([[1.0, 0, 1], [-1, 0, 1], [-1, 0, -1], [1, 0, -1]])
    start = np.array([1.0, 0.0, 0.0])
    assert winding_number_about_axis(ring, start) == pytest.approx(1.0)
    assert winding_number_about_axis(ring[::-1], start) == pytest.approx(-1.0)
    # Only over the top and back: no turn around the bar.
    assert winding_number_about_axis(plan_tying_path_target(0.05)[:2], EXITS_TARGET[0]) == pytest.approx(0.0)
    # A closure through the axis (wire lying on the bar) counts as passing over the top.
    behind_above = np.array([[-1.0, 0.0, 1.0]])
    assert winding_number_about_axis(behind_above, np.array([1.0, 0.0, -1.0])) == pytest.approx(0.0)
    loop = np.array([[1.0, 0, 1], [-1, 0, 1], [-1, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1]])
    assert winding_number_about_axis(loop, np.array([2.0, 0.0, -2.0])) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="axis"):
        winding_number_about_axis(np.array([[0.0, 0.3, 0.0]]), start)


def test_crossing_needs_the_right_mirror_side() -> None:
    exit_left = np.array([1.0, -2.0, -1.0])
    path = plan_tying_path_target(0.05)
    assert not crosses_first_wire_segment(path, exit_left)
    assert choose_mirror(exit_left) is True
    mirrored = plan_tying_path_target(0.05, TyingPlanConfig(mirror=choose_mirror(exit_left)))
    assert crosses_first_wire_segment(mirrored, exit_left)
    assert winding_number_about_axis(mirrored, exit_left) >= 1.0 - 1e-9


def test_mirror_is_reflection_about_xz() -> None:
    path = plan_tying_path_target(0.04)
    mirrored = plan_tying_path_target(0.04, TyingPlanConfig(mirror=True))
    np.testing.assert_allclose(mirrored, path * np.array([1.0, -1.0, 1.0]))
    np.testing.assert_allclose(mirror_path_target(mirrored), path)
    assert not np.allclose(mirrored, path)


def test_world_transform_round_trip() -> None:
    rng = np.random.default_rng(7)
    for _ in range(5):
        T = make_transform(Rotation.random(random_state=rng), rng.uniform(-3, 3, 3))
        path_t = plan_tying_path_target(0.05)
        path_w = plan_tying_path_world(T, 0.05)
        np.testing.assert_allclose(path_w, transform_points(T, path_t), atol=1e-12)
        np.testing.assert_allclose(path_world_to_target(T, path_w), path_t, atol=1e-12)
        exit_w = transform_points(T, EXITS_TARGET[0][None, :])[0]
        assert winding_number_world(T, path_w, exit_w) == pytest.approx(
            winding_number_about_axis(path_t, EXITS_TARGET[0])
        )


def test_thicker_bar_gives_larger_radius() -> None:
    cfg = TyingPlanConfig()
    thin = plan_tying_path_target(0.02, cfg)
    thick = plan_tying_path_target(0.20, cfg)
    assert tube_half_side_m(0.20, cfg) - tube_half_side_m(0.02, cfg) == pytest.approx(0.09)
    r_thin = distance_to_axis(sample_polyline(thin)).min()
    r_thick = distance_to_axis(sample_polyline(thick)).min()
    assert r_thick - r_thin == pytest.approx(0.09)
    more_clearance = plan_tying_path_target(0.02, TyingPlanConfig(clearance_m=0.3))
    assert distance_to_axis(more_clearance).min() > distance_to_axis(thin).min()


def test_wire_budget() -> None:
    T = make_transform(Rotation.from_euler("z", 30, degrees=True), [2.0, 1.0, 1.8])
    path_w = plan_tying_path_world(T, 0.05, TyingPlanConfig(extra_turns=0))
    exit_w = transform_points(T, EXITS_TARGET[0][None, :])[0]
    expected = 1.1 * (np.linalg.norm(path_w[0] - exit_w) + path_length_m(path_w))

    ok = check_wire_budget(path_w, exit_w, paid_out_m=5.0)
    assert ok.ok and ok.first_short_index is None and ok.shortfall_m == 0.0
    assert ok.required_m == pytest.approx(expected)
    assert ok.cumulative_required_m[-1] == pytest.approx(expected)
    assert np.all(np.diff(ok.cumulative_required_m) > 0)
    ok.require()

    short = check_wire_budget(path_w, exit_w, paid_out_m=2.0)
    assert not short.ok and not short.paid_out_ok and short.max_ok
    assert short.shortfall_m == pytest.approx(expected - 2.0)
    assert short.first_short_index is not None and short.cumulative_required_m[short.first_short_index] > 2.0
    assert "paid out" in short.message
    with pytest.raises(WireBudgetError, match="paid out"):
        short.require()

    over = check_wire_budget(path_w, exit_w, paid_out_m=10.0, max_wire_m=3.0)
    assert not over.ok and not over.max_ok and "winch holds" in over.message

    with pytest.raises(ValueError, match="-1"):
        check_wire_budget(path_w, exit_w, paid_out_m=-1.0)


def test_config_and_argument_validation() -> None:
    with pytest.raises(ValidationError):
        TyingPlanConfig(clearence_m=0.1)  # typo: extra fields are rejected
    with pytest.raises(ValidationError):
        TyingPlanConfig(clearance_m=-0.1)
    cfg = TyingPlanConfig()
    with pytest.raises(ValidationError):
        cfg.clearance_m = 0.5  # frozen
    with pytest.raises(ValueError, match="-0.05"):
        plan_tying_path_target(-0.05)
    with pytest.raises(ValueError, match="T_world_target"):
        plan_tying_path_world(np.eye(3), 0.05)


def test_second_pass_follows_the_standing_part() -> None:
    """Parallel second pass for a shallow standing part, riding turn (waypoint 5 back across the
    first turn) for a steep one; unknown exit → parallel; forced modes override."""
    from flyanchor.planner.tying import TyingPlanConfig, standing_part_is_steep

    cfg = TyingPlanConfig(extra_turns=0)
    a = tube_half_side_m(0.04, cfg)
    s = 0.5 * cfg.crossing_offset_m
    shallow, steep = np.array([1.0, 0.25, -0.8]), np.array([1.1, 0.14, -1.78])
    # the standing part (exit → axis) at z = -a lies at x = 0.30 (in front of waypoint 3) / 0.15 (behind it)
    assert not standing_part_is_steep(shallow, 0.04) and standing_part_is_steep(steep, 0.04)
    assert not standing_part_is_steep(np.array([1.0, 0.0, 0.5]), 0.04)  # exit above the bar
    base = plan_tying_path_target(0.04, cfg)
    assert np.allclose(plan_tying_path_target(0.04, cfg, shallow), base)
    ride = plan_tying_path_target(0.04, cfg, steep)
    assert np.allclose(ride[:5], base[:5])
    assert np.isclose(ride[5, 1], -3 * s) and np.isclose(base[5, 1], +s)
    # the pass 4 → 5 runs over the top across the first turn (y = -s/2)
    assert ride[4, 1] > -s > ride[5, 1] and ride[4, 2] == ride[5, 2] == a
    assert np.allclose(plan_tying_path_target(0.04, TyingPlanConfig(extra_turns=0, second_pass="riding")), ride)
    assert np.allclose(plan_tying_path_target(0.04, TyingPlanConfig(extra_turns=0, second_pass="parallel"), steep), base)
    with pytest.raises(ValueError):
        TyingPlanConfig(second_pass="sideways")


@pytest.mark.parametrize("k", [1, 2])
def test_extra_turns_repeat_the_first_turn_before_the_second_pass(k: int) -> None:
    """k more full turns (4 waypoints each) at the first pass's y between waypoints 3 and 4; the
    path still keeps its clearance and winds k + 1 times (+ the second pass's half) round the bar."""
    base = plan_tying_path_target(0.04, TyingPlanConfig(extra_turns=0))
    cfg = TyingPlanConfig(extra_turns=k)
    path = plan_tying_path_target(0.04, cfg)
    assert path.shape == (6 + 4 * k, 3)
    np.testing.assert_allclose(path[:4], base[:4])
    np.testing.assert_allclose(path[-2:], base[-2:])
    for j in range(k):
        turn = path[4 + 4 * j: 8 + 4 * j]
        np.testing.assert_allclose(np.sign(turn[:, [0, 2]]), [[1, 1], [-1, 1], [-1, -1], [1, -1]])
        np.testing.assert_allclose(turn[:, 1], base[0, 1])
    dense = sample_polyline(path, 100)
    assert distance_to_axis(dense).min() >= 0.02 + cfg.clearance_m + cfg.drone_radius_m - 1e-9

    def winding(p: np.ndarray) -> float:
        ang = np.unwrap(np.arctan2(p[:, 2], p[:, 0]))
        return abs(ang[-1] - ang[0]) / (2 * np.pi)

    assert winding(dense) - winding(sample_polyline(base, 100)) == pytest.approx(k, abs=1e-6)




# --- keeping the tying path clear of other known targets ---------------------------------------------


def test_path_clearance_is_the_distance_to_the_nearest_capsule_surface() -> None:
    path = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    # a capsule along y crossing above the path's middle: 0.3 m above the axis, radius 0.05
    gap = path_clearance_m(path, [[0.5, -1.0, 0.3]], [[0.5, 1.0, 0.3]], [0.05])
    assert gap == pytest.approx(0.25, abs=1e-9)
    # a short capsule whose end cap is nearest: from (2, 0, 0) on, 1 m beyond the path's end
    assert path_clearance_m(path, [[2.0, 0.0, 0.0]], [[3.0, 0.0, 0.0]], [0.1]) == pytest.approx(0.9, abs=1e-9)
    assert path_clearance_m(path, np.zeros((0, 3)), np.zeros((0, 3)), []) == math.inf
    with pytest.raises(ValueError, match="one row each"):
        path_clearance_m(path, [[0.0, 0.0, 1.0]], [[0.0, 1.0, 1.0], [0.0, 2.0, 1.0]], [0.1])
    with pytest.raises(ValueError, match="radii"):
        path_clearance_m(path, [[0.0, 0.0, 1.0]], [[0.0, 1.0, 1.0]], [-0.1])


def _brute_gap(path: np.ndarray, p0: np.ndarray, p1: np.ndarray, r: float) -> float:
    pts = sample_polyline(path, 400)
    s = np.linspace(0.0, 1.0, 2001)
    axis = p0 + s[:, None] * (p1 - p0)
    return float(np.min(np.linalg.norm(pts[:, None, :] - axis[None, :, :], axis=2))) - r


def test_clear_path_shifts_along_the_bar_away_from_a_neighbour_below_the_turns() -> None:
    # bar of 5 cm along the target y axis; a neighbouring branch (radius 3 cm) runs along x 0.35 m
    # below the bar at the turns' y (-0.15 m): the unshifted turns pass 7.5 cm from its surface, the
    # drone needs its 0.12 m half-size + 0.10 m. Shifts of +0.1 / +0.2 m are not enough, +0.3 m is.
    T = np.eye(4)
    cfg = TyingPlanConfig(second_pass="parallel")
    p0, p1, r = np.array([-1.0, -0.15, -0.35]), np.array([1.0, -0.15, -0.35]), 0.03
    plain = plan_tying_path_world(T, 0.05, cfg)
    assert _brute_gap(plain, p0, p1, r) < 0.1
    clear = plan_clear_tying_path_world(T, 0.05, cfg, capsules_p0_world=[p0], capsules_p1_world=[p1], capsules_radius_m=[r])
    assert clear.clear and clear.shift_m == pytest.approx(0.3)
    np.testing.assert_allclose(clear.path_world, plain + [0.0, 0.3, 0.0], atol=1e-12)
    need = cfg.drone_radius_m + cfg.obstacle_gap_m
    assert clear.clearance_m >= need
    assert _brute_gap(clear.path_world, p0, p1, r) == pytest.approx(clear.clearance_m, abs=2e-3)
    # without neighbours nothing moves
    free = plan_clear_tying_path_world(T, 0.05, cfg)
    assert free.shift_m == 0.0 and free.clear and free.clearance_m == math.inf
    np.testing.assert_array_equal(free.path_world, plain)


def test_clear_path_keeps_the_turns_on_the_seen_bar_and_reports_when_it_cannot_clear() -> None:
    # only 0.3 m of the bar was seen: the turns (y = -0.15 m) may move to |y| <= 0.10 m, so +0.3 m is
    # out; the best reachable shift (+0.2 m) is flown and reported as not clear
    T = np.eye(4)
    cfg = TyingPlanConfig(second_pass="parallel")
    p0, p1, r = np.array([-1.0, -0.15, -0.35]), np.array([1.0, -0.15, -0.35]), 0.03
    clear = plan_clear_tying_path_world(T, 0.05, cfg, capsules_p0_world=[p0], capsules_p1_world=[p1],
                                        capsules_radius_m=[r], visible_length_m=0.3)
    assert not clear.clear
    assert clear.shift_m == pytest.approx(0.2)
    assert clear.clearance_m < cfg.drone_radius_m + cfg.obstacle_gap_m
    # the order of the shifts is the config's: a neighbour on the other side makes -0.1 m the first clear one
    q0, q1 = np.array([-1.0, 0.2, 0.0]), np.array([1.0, 0.2, 0.0])
    other = plan_clear_tying_path_world(T, 0.05, cfg, capsules_p0_world=[q0], capsules_p1_world=[q1],
                                        capsules_radius_m=[0.02])
    assert other.clear and other.shift_m == pytest.approx(-0.1)


def _capsule_surface_points(p0: np.ndarray, p1: np.ndarray, r: float, n_along: int = 60, n_around: int = 24) -> np.ndarray:
    """Points (n_along·n_around, 3) on a cylinder's surface [m]."""
    axis = (p1 - p0) / np.linalg.norm(p1 - p0)
    u = np.cross(axis, [0.0, 0.0, 1.0]) if abs(axis[2]) < 0.9 else np.cross(axis, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    s, th = np.meshgrid(np.linspace(0.0, 1.0, n_along), np.linspace(0.0, 2 * np.pi, n_around, endpoint=False))
    return (p0 + s.reshape(-1, 1) * (p1 - p0) + r * (np.cos(th).reshape(-1, 1) * u + np.sin(th).reshape(-1, 1) * v))


def test_point_clearance_and_the_targets_own_points() -> None:
    path = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    assert path_point_clearance_m(path, [[0.5, 0.0, 0.3], [2.0, 0.0, 0.0]]) == pytest.approx(0.3, abs=1e-9)
    assert path_point_clearance_m(path, np.zeros((0, 3))) == math.inf
    with pytest.raises(ValueError, match="finite"):
        path_point_clearance_m(path, [[np.nan, 0.0, 0.0]])
    # a bar along the target y through (1, 2, 3): its surface (radius 2.5 cm) is the target, a point 0.2 m off is not
    T = make_transform(Rotation.from_euler("z", 30, degrees=True), [1.0, 2.0, 3.0])
    bar = transform_points(T, _capsule_surface_points(np.array([0.0, -0.5, 0.0]), np.array([0.0, 0.5, 0.0]), 0.025))
    off = transform_points(T, np.array([[0.0, 0.1, 0.2]]))
    kept = points_off_target(np.vstack([bar, off]), T, 0.05, 0.06)
    np.testing.assert_allclose(kept, off)


def test_clear_path_avoids_mapped_surfaces_as_it_avoids_capsules() -> None:
    # the neighbour of the capsule test above, given only as its surface points (an obstacle map), plus
    # the bar's own surface points, which must not count: the same +0.3 m shift
    T = np.eye(4)
    cfg = TyingPlanConfig(second_pass="parallel")
    p0, p1, r = np.array([-1.0, -0.15, -0.35]), np.array([1.0, -0.15, -0.35]), 0.03
    neighbour = _capsule_surface_points(p0, p1, r, n_along=400)
    own = _capsule_surface_points(np.array([0.0, -1.0, 0.0]), np.array([0.0, 1.0, 0.0]), 0.025, n_along=200)
    clear = plan_clear_tying_path_world(T, 0.05, cfg, obstacle_points_world=np.vstack([neighbour, own]))
    assert clear.clear and clear.shift_m == pytest.approx(0.3)
    assert _brute_gap(clear.path_world, p0, p1, r) == pytest.approx(clear.clearance_m, abs=0.01)
    # a wall under the whole bar, 0.21 m below the path's lowest side, is about as near to every
    # shift: no shift gains shift_min_gain_m, the path stays unshifted and is reported as not clear
    a = tube_half_side_m(0.05, cfg)
    gx, gy = np.meshgrid(np.linspace(-1.0, 1.0, 81), np.linspace(-1.5, 1.5, 121))
    wall = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, -a - 0.21)])
    flat = plan_clear_tying_path_world(T, 0.05, cfg, obstacle_points_world=wall)
    assert flat.shift_m == 0.0 and not flat.clear
    assert flat.clearance_m == pytest.approx(0.21, abs=1e-6)
    with pytest.raises(ValueError, match="obstacle_points_world"):
        plan_clear_tying_path_world(T, 0.05, cfg, obstacle_points_world=np.zeros((3, 2)))
