"""Tests of the tail winding (flyanchor.planner.tail_wind): the reference's geometry, the winder's
stop conditions, and — on the simulated wire — that orbiting the bar really winds the tail on."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flyanchor.planner.tail_wind import TailWindConfig, TailWinder, tail_wind_velocity


def polar(theta: float, rho: float, y: float = 0.0) -> np.ndarray:
    """A point [m; target frame] at angle ``theta`` [rad] (atan2(z, x)) and distance ``rho`` [m] from the axis."""
    return np.array([rho * math.cos(theta), y, rho * math.sin(theta)])


@pytest.mark.parametrize("theta", [0.3, 2.0, -2.5, -0.4])
def test_velocity_goes_round_in_the_wrap_sense_pushes_outward_and_holds_y(theta: float) -> None:
    cfg = TailWindConfig(tangential_speed_mps=0.25, outward_speed_mps=0.08, y_gain_per_s=1.0)
    p = polar(theta, 0.25, y=0.1)
    v = tail_wind_velocity(p, -0.15, cfg)
    radial = np.array([math.cos(theta), 0.0, math.sin(theta)])
    tangent = np.array([-math.sin(theta), 0.0, math.cos(theta)])  # d/dθ of the position: +θ
    assert v @ radial == pytest.approx(0.08)
    assert v @ tangent == pytest.approx(0.25)
    assert v[1] == pytest.approx(-0.25)  # 1/s × (-0.15 - 0.1) m
    # moving along v increases θ = atan2(z, x)
    q = p + 0.01 * v
    assert (math.atan2(q[2], q[0]) - theta + math.pi) % (2 * math.pi) - math.pi > 0.0


def test_velocity_and_winder_refuse_bad_input() -> None:
    with pytest.raises(ValueError, match="target_radius_m"):
        TailWinder(math.nan)
    with pytest.raises(ValueError, match="stop_sector_deg"):
        TailWindConfig(stop_sector_deg=(10.0, -10.0))
    with pytest.raises(ValueError, match="touch_gap_m"):
        TailWindConfig(stop_gap_m=0.05, touch_gap_m=0.08)
    with pytest.raises(ValueError, match="axis"):
        tail_wind_velocity([0.0, 0.3, 0.0], 0.0)
    with pytest.raises(ValueError, match="y_hold_m"):
        tail_wind_velocity([0.2, 0.3, 0.0], math.nan)


def spiral(w: TailWinder, rho0: float, rho1: float, turns: float, theta0: float = 0.75 * math.pi) -> tuple[float, float]:
    """Feed ``w`` an inward spiral in +θ until it stops; returns the (θ [rad], ρ [m]) where it did."""
    thetas = np.linspace(theta0, theta0 + 2 * math.pi * turns, 2000)
    rhos = np.linspace(rho0, rho1, 2000)
    for th, rho in zip(thetas, rhos):
        w.update(polar(th, rho), 1.0)
        if w.done:
            return th, rho
    raise AssertionError("the winder never stopped")


def test_winder_stops_close_to_the_surface_behind_and_below_and_counts_turns() -> None:
    w = TailWinder(0.02, TailWindConfig(stop_gap_m=0.12, touch_gap_m=0.05))  # stops 0.14 m from the axis
    th, rho = spiral(w, 0.33, 0.05, 2.0)
    assert w.done and w.reached
    assert w.stop_radius_m == pytest.approx(0.14)
    assert w.radius_m <= 0.14
    assert -180.0 <= math.degrees((th + math.pi) % (2 * math.pi) - math.pi) <= -80.0  # the stop sector
    assert w.turns == pytest.approx((th - 0.75 * math.pi) / (2 * math.pi), abs=1e-9)
    np.testing.assert_array_equal(w.update(polar(0.3, 0.5), 0.01), np.zeros(3))  # done: no more winding


def test_winder_goes_on_past_the_stop_radius_outside_the_sector_until_it_touches() -> None:
    cfg = TailWindConfig(stop_gap_m=0.12, touch_gap_m=0.05, stop_sector_deg=(-180.0, -80.0))
    w = TailWinder(0.02, cfg)
    # inside 0.14 m only on the near side and above (θ from 0 to 90°): no stop until 0.07 m
    th, rho = spiral(w, 0.20, 0.02, 0.25, theta0=0.0)
    assert w.done and w.reached
    assert rho <= 0.07 + 1e-3 and rho > 0.06
    assert 0.0 < th < 0.5 * math.pi


def test_winder_gives_up_after_max_turns_when_the_tail_does_not_wind_on() -> None:
    w = TailWinder(0.02, TailWindConfig(max_turns=1.0))
    for th in np.linspace(0.0, 2.2 * math.pi, 200):  # orbits at a constant 0.3 m: never closer
        w.update(polar(th, 0.3), 0.05)
    assert w.done and not w.reached
    assert w.turns == pytest.approx(1.0, abs=0.02)
