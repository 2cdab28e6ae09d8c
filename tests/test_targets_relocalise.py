"""Relocalisation against the target map (flyanchor.targets.relocalise): the V-SLAM drift estimated
from targets seen again, against a simulated random-walk drift (seeded) and analytic bar geometry."""

from __future__ import annotations

import numpy as np
import pytest

from flyanchor.targets.relocalise import MapRelocaliser, MapTarget, RelocaliseConfig, perpendicular_basis

BAR_Y = MapTarget(np.array([2.0, 0.0, 1.8]), np.array([0.0, 1.0, 0.0]))  # along world y
BAR_X = MapTarget(np.array([0.5, 1.5, 1.6]), np.array([1.0, 0.0, 0.0]))  # along world x


def _run(targets: list[MapTarget], seed: int, t_end_s: float = 120.0, dt: float = 0.1, noise_m: float = 0.005):
    """A drift random walk (0.002 m/√s per axis, from 0) seen through every target each period;
    each sighting lies anywhere along its bar (what is in view) plus noise. Returns (estimate, truth)."""
    rng = np.random.default_rng(seed)
    cfg = RelocaliseConfig()
    f = MapRelocaliser(targets, cfg)
    delta = np.zeros(3)  # the map was made through the same pose: no drift relative to it at first
    for _ in range(int(t_end_s / dt)):
        delta = delta + rng.normal(0.0, cfg.drift_density_m_per_sqrt_s * np.sqrt(dt), 3)
        f.predict(dt)
        for t in targets:
            p_true = t.p_world + rng.uniform(-0.3, 0.3) * t.axis_world
            tilt = t.axis_world + rng.normal(0.0, 0.01, 3)
            assert f.update(p_true + delta + rng.normal(0.0, noise_m, 3), tilt)
    return f, delta


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_two_crossed_bars_give_the_whole_drift(seed: int) -> None:
    f, delta = _run([BAR_Y, BAR_X], seed)
    assert np.linalg.norm(f.delta_world - delta) < 0.006, (f.delta_world, delta)
    assert f.n_rejected == 0


def test_one_bar_gives_the_drift_across_it_only() -> None:
    f, delta = _run([BAR_Y], 3)
    # x and z (across the bar) are found; y (along it) is not observable and stays at the prior
    assert abs(f.delta_world[0] - delta[0]) < 0.006 and abs(f.delta_world[2] - delta[2]) < 0.006
    assert abs(f.delta_world[1]) < 1e-9
    assert f.P[1, 1] > 10 * f.P[0, 0]


def test_association_gates_distance_and_axis() -> None:
    f = MapRelocaliser([BAR_Y, BAR_X])
    assert f.associate(BAR_Y.p_world + [0.05, 0.4, 0.0], [0.0, 1.0, 0.0]) == 0
    assert f.associate(BAR_X.p_world + [0.3, 0.0, 0.04], [1.0, 0.05, 0.0]) == 1
    assert f.associate(BAR_Y.p_world + [0.3, 0.0, 0.0], [0.0, 1.0, 0.0]) is None  # 0.3 m off its axis
    assert f.associate(BAR_Y.p_world, [0.0, 0.0, 1.0]) is None  # a vertical thing at the bar: not the bar
    assert not f.update(BAR_Y.p_world + [0.0, 0.0, 0.5], [0.0, 1.0, 0.0])
    assert f.n_accepted == 0 and np.all(f.delta_world == 0.0)


def test_an_outlier_is_rejected_once_the_drift_is_known() -> None:
    f, delta = _run([BAR_Y, BAR_X], 4, t_end_s=30.0)
    before = f.delta_world.copy()
    assert not f.update(BAR_Y.p_world + delta + [0.1, 0.0, 0.0], [0.0, 1.0, 0.0])  # 10 cm off: χ² gate
    assert f.n_rejected == 1 and np.array_equal(f.delta_world, before)


def test_correct_transform_removes_the_drift_estimate() -> None:
    f = MapRelocaliser([BAR_Y])
    f.delta_world = np.array([0.01, -0.02, 0.03])
    T = np.eye(4)
    T[:3, 3] = [1.0, 2.0, 3.0]
    Tc = f.correct_transform(T)
    assert np.allclose(Tc[:3, 3], [0.99, 2.02, 2.97]) and np.allclose(Tc[:3, :3], np.eye(3))
    assert T[0, 3] == 1.0  # input untouched
    with pytest.raises(ValueError, match="T_world_x"):
        f.correct_transform(np.eye(3))


def test_perpendicular_basis_is_orthonormal_and_across_the_axis() -> None:
    for axis in ([0, 1, 0], [1, 1, 0], [0, 0, 1], [0.3, -0.2, 0.9]):
        B = perpendicular_basis(axis)
        u = np.asarray(axis, float) / np.linalg.norm(axis)
        assert np.allclose(B @ B.T, np.eye(2)) and np.allclose(B @ u, 0.0)
    with pytest.raises(ValueError, match="axis_world"):
        perpendicular_basis([0.0, 0.0, 0.0])


def test_nearly_parallel_bars_leave_the_drift_along_them_alone() -> None:
    """Four bars within 2° of world y (four_frames), each mapped 1 cm off across its axis in its own
    direction: their disagreement must not be read as drift along y (it would be ≈ 1 cm / sin 2°)."""
    rng = np.random.default_rng(5)
    bars = []
    for k, yaw_deg in enumerate((88.0, 89.0, 91.0, 92.0)):
        u = np.array([np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg)), 0.0])
        bars.append(MapTarget(np.array([2.0 if k < 2 else -2.0, 0.8 * (-1) ** k, 1.8]), u))
    f = MapRelocaliser(bars)
    assert np.allclose(f.observable @ [0.0, 1.0, 0.0], 0.0, atol=0.05)  # y is not estimated
    bias = [0.01 * np.array([(-1) ** k, 0.0, 0.0]) for k in range(4)]  # map errors across the bars
    delta = np.array([0.02, 0.05, -0.01])  # true drift: 5 cm of it along the bars
    for _ in range(2000):
        f.predict(0.1)
        for b, e in zip(bars, bias):
            f.update(b.p_world + rng.uniform(-0.3, 0.3) * b.axis_world + delta - e + rng.normal(0.0, 0.003, 3), b.axis_world)
    assert abs(f.delta_world[1]) < 0.01, f.delta_world  # not amplified
    assert abs(f.delta_world[2] - delta[2]) < 0.005  # the vertical drift is still found
