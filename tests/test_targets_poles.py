"""Vertical poles as relocalisation landmarks (flyanchor.targets.poles): extracted from a synthetic
obstacle map (ground, a frame of two posts and a bar, a trunk, a crate) against the analytic geometry,
observed through a shifted pose, and fused with bars along y so that the drift along y is found."""

from __future__ import annotations

import numpy as np
import pytest

from flyanchor.targets.poles import Pole, PolesConfig, extract_poles, observe_pole, pole_reference
from flyanchor.targets.relocalise import MapRelocaliser, MapTarget

pytestmark = pytest.mark.slow  # whole missions, real UDP links or long simulations: `make test-fast` skips them

POSTS_XY = [np.array([2.0, 0.3]), np.array([2.0, 1.3])]  # a frame: posts at the bar's ends
BAR = (np.array([2.0, 0.8, 1.8]), np.array([0.0, 1.0, 0.0]), 0.02)  # along y, 1.8 m high, r 2 cm


def _cylinder(xy: np.ndarray, r: float, z0: float, z1: float, rng: np.random.Generator, n: int, seen_from=(0.0, 0.0)) -> np.ndarray:
    """Points on the half of a vertical cylinder facing ``seen_from`` (x, y) [m]."""
    look = np.arctan2(seen_from[1] - xy[1], seen_from[0] - xy[0])
    a = look + rng.uniform(-np.pi / 2, np.pi / 2, n)
    return np.column_stack([xy[0] + r * np.cos(a), xy[1] + r * np.sin(a), rng.uniform(z0, z1, n)])


def _scene(rng: np.random.Generator) -> np.ndarray:
    g = np.column_stack([rng.uniform(0.5, 4.0, 3000), rng.uniform(-2.0, 2.0, 3000), rng.normal(0.0, 0.005, 3000)])
    posts = [_cylinder(xy, 0.03, 0.0, 1.8, rng, 400) for xy in POSTS_XY]
    bar = np.column_stack([np.full(300, 2.0), rng.uniform(0.3, 1.3, 300), 1.8 + rng.uniform(-0.02, 0.02, 300)])
    trunk = _cylinder(np.array([3.0, -1.0]), 0.13, 0.0, 3.0, rng, 1500)
    crate = np.column_stack([rng.uniform(1.0, 1.3, 300), rng.uniform(-1.6, -1.3, 300), rng.uniform(0.0, 0.3, 300)])
    return np.vstack([g, *posts, bar, trunk, crate])


def _voxelise(p: np.ndarray, voxel_m: float = 0.04) -> np.ndarray:
    """One mean point per occupied voxel, as the obstacle map gives them."""
    keys, inv = np.unique(np.floor(p / voxel_m).astype(np.int64), axis=0, return_inverse=True)
    inv = inv.ravel()
    return np.column_stack([np.bincount(inv, weights=p[:, k]) for k in range(3)]) / np.bincount(inv)[:, None]


def test_the_posts_are_the_poles_and_the_rest_is_not() -> None:
    rng = np.random.default_rng(0)
    poles = extract_poles(_voxelise(_scene(rng)), 0.0, [BAR])
    assert len(poles) == 2, poles  # not the ground, the bar, the 13 cm trunk nor the crate
    for xy in POSTS_XY:
        (p,) = [p for p in poles if np.linalg.norm(p.xy_world - xy) < 0.06]
        assert 0.25 < p.z_lo_m < 0.45 and 1.6 < p.z_hi_m < 1.75  # above the ground band, below the bar's margin


def test_without_removing_the_bar_the_frame_is_one_cluster_and_no_pole() -> None:
    poles = extract_poles(_voxelise(_scene(np.random.default_rng(1))), 0.0, [])
    assert all(np.linalg.norm(p.xy_world - xy) > 0.1 for p in poles for xy in POSTS_XY)


def test_an_observation_through_a_drifted_pose_moves_with_the_drift() -> None:
    rng = np.random.default_rng(2)
    frame = _cylinder(POSTS_XY[0], 0.03, 0.0, 1.8, rng, 600)
    ref = pole_reference([frame], Pole(POSTS_XY[0].copy(), 0.35, 1.65))
    assert ref is not None and np.linalg.norm(ref.xy_world - POSTS_XY[0]) < 0.03  # the visible side's median
    drift = np.array([0.03, -0.05, 0.01])
    live = _cylinder(POSTS_XY[0], 0.03, 0.0, 1.8, rng, 600) + drift
    p = observe_pole(live, ref, drift)
    assert p is not None
    assert np.allclose(p[:2] - ref.xy_world, drift[:2], atol=0.004)
    # the gate follows the drift estimate: without it, 5.8 cm of drift is still inside the 10 cm gate,
    # but 25 cm is not
    assert observe_pole(live, ref) is not None
    assert observe_pole(live + [0.0, 0.2, 0.0], ref) is None


def test_a_short_blob_in_the_gate_is_not_the_pole() -> None:
    rng = np.random.default_rng(3)
    pole = Pole(POSTS_XY[0].copy(), 0.35, 1.65)
    drone = np.column_stack([rng.normal(2.0, 0.04, 200), rng.normal(0.3, 0.04, 200), rng.normal(1.2, 0.03, 200)])
    assert observe_pole(drone, pole) is None  # many points, but 0.2 m tall
    assert observe_pole(_cylinder(POSTS_XY[0], 0.03, 0.5, 1.5, rng, 5), pole) is None  # too few
    assert pole_reference([drone], pole) is None


def test_bad_input_names_the_problem() -> None:
    with pytest.raises(ValueError, match="points_world"):
        extract_poles(np.zeros((5, 2)), 0.0, [])
    with pytest.raises(ValueError, match="axis"):
        extract_poles(np.zeros((5, 3)), 0.0, [(np.zeros(3), np.zeros(3), 0.02)])
    with pytest.raises(ValueError, match="offset_world"):
        observe_pole(np.zeros((5, 3)), Pole(np.zeros(2), 0.0, 1.0), np.zeros(2))
    with pytest.raises(ValueError):
        PolesConfig(gate_m=0.0)


@pytest.mark.parametrize("seed", [0, 1])
def test_posts_make_the_drift_along_the_bars_observable(seed: int) -> None:
    """Four bars along y (four_frames) alone cannot give the drift along y; with their eight posts the
    relocaliser finds all of it (a seeded random walk, seen through noisy post and bar sightings)."""
    rng = np.random.default_rng(seed)
    bars = [MapTarget(np.array([x, y, 1.8]), np.array([0.0, 1.0, 0.0])) for x in (2.0, -2.0) for y in (0.8, -0.8)]
    posts = [MapTarget(np.array([b.p_world[0], b.p_world[1] + s, 1.0]), np.array([0.0, 0.0, 1.0])) for b in bars for s in (-0.5, 0.5)]
    only_bars, with_posts = MapRelocaliser(bars), MapRelocaliser(bars + posts)
    assert np.allclose(only_bars.observable @ [0.0, 1.0, 0.0], 0.0)
    assert np.allclose(with_posts.observable, np.eye(3))
    delta = np.zeros(3)
    for _ in range(2000):  # 200 s at 10 Hz
        delta = delta + rng.normal(0.0, 0.002 * np.sqrt(0.1), 3)
        for f in (only_bars, with_posts):
            f.predict(0.1)
        for t in bars + posts:
            obs = t.p_world + rng.uniform(-0.3, 0.3) * t.axis_world + delta + rng.normal(0.0, 0.005, 3)
            only_bars.update(obs, t.axis_world)
            with_posts.update(obs, t.axis_world)
    assert abs(delta[1]) > 0.005  # there was drift along y to find
    assert abs(only_bars.delta_world[1]) < 1e-9
    assert np.linalg.norm(with_posts.delta_world - delta) < 0.006, (with_posts.delta_world, delta)
