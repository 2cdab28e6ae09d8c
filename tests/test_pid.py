"""Anchor PID: closed loop on a lagged point-mass drone, body-frame/rc conversion, anti-windup, isolation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError
from scipy.spatial.transform import Rotation

from flyanchor.anchor_control.pid import (
    AnchorPid,
    PidConfig,
    rc_to_velocity_body,
    velocity_body_to_rc,
    world_to_body_velocity,
)
from flyanchor.frames import make_transform, transform_points, yaw_matrix
from flyanchor.planner import WaypointSequencer, plan_tying_path_world

TAU_S = 0.25  # velocity lag of the simulated drone [s]
DT_S = 0.05  # controller period [s]
SUBSTEPS = 5


def _fly(
    pid: AnchorPid,
    p0: np.ndarray,
    targets: np.ndarray,
    t_end_s: float,
    yaw: float = 0.7,
    seq: WaypointSequencer | None = None,
) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """Simulate v̇ = (v_cmd - v)/τ, ṗ = v with v_cmd taken from the rc ints (same scale back)."""
    cfg = pid.config
    p, v = p0.astype(float).copy(), np.zeros(3)
    ps, vs, idx = [], [], []
    h = DT_S / SUBSTEPS
    for _ in range(int(round(t_end_s / DT_S))):
        ref = seq.update(p, v) if seq is not None else targets
        cmd = pid.step(p, v, ref, yaw, DT_S)
        v_body, _ = rc_to_velocity_body(cmd.rc, cfg.v_at_rc100_mps, cfg.yaw_rate_at_rc100_rad_s)
        v_cmd = yaw_matrix(yaw) @ v_body
        for _ in range(SUBSTEPS):
            v = v + (v_cmd - v) * (h / TAU_S)
            p = p + v * h
        ps.append(p.copy())
        vs.append(v.copy())
        idx.append(seq.index if seq is not None else 0)
    return np.array(ps), np.array(vs), idx


def test_follows_planned_path_and_settles() -> None:
    T = make_transform(Rotation.from_euler("z", 25, degrees=True), [1.5, -0.5, 2.0])
    path = plan_tying_path_world(T, 0.05)
    seq = WaypointSequencer(path, reach_radius_m=0.05, max_reach_speed_mps=0.1)
    p0 = transform_points(T, np.array([[1.0, 0.0, -1.2]]))[0]
    ps, vs, idx = _fly(AnchorPid(), p0, path, t_end_s=60.0, seq=seq)
    assert seq.done
    idx_arr = np.array(idx)
    assert np.all(np.diff(idx_arr) >= 0)
    for j in range(len(path)):
        # The sequencer only advances once within 5 cm, so each waypoint must have been reached.
        d = np.linalg.norm(ps[idx_arr >= j] - path[j], axis=1)
        assert d.min() <= 0.05, f"waypoint {j} missed by {d.min():.3f} m"
    # Settled at the last waypoint: the final 5 s stay within 3 cm and nearly at rest.
    tail = int(5.0 / DT_S)
    assert np.linalg.norm(ps[-tail:] - path[-1], axis=1).max() < 0.03
    assert np.linalg.norm(vs[-tail:], axis=1).max() < 0.05


def test_world_to_body_and_rc_at_yaw_90() -> None:
    pid = AnchorPid(PidConfig(kp_xyz=(1.0, 1.0, 1.0), ki_xyz=(0.0, 0.0, 0.0)))
    cmd = pid.step([0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [0.3, 0.0, 1.0], math.pi / 2, DT_S)
    np.testing.assert_allclose(cmd.v_world_mps, [0.3, 0.0, 0.0])
    # Nose along world +y: world +x is the drone's right, i.e. body -y, i.e. Tello a > 0.
    np.testing.assert_allclose(cmd.v_body_mps, [0.0, -0.3, 0.0], atol=1e-12)
    assert cmd.rc == (30, 0, 0, 0)
    assert all(isinstance(c, int) for c in cmd.rc)
    # Yaw 0: world +x is forward (b); world +z is up (c).
    cmd0 = AnchorPid(pid.config).step([0, 0, 1], [0, 0, 0], [0.2, 0.0, 1.25], 0.0, DT_S)
    assert cmd0.rc == (0, 20, 25, 0)
    np.testing.assert_allclose(world_to_body_velocity([1.0, 0.0, 0.0], math.pi / 2), [0.0, -1.0, 0.0], atol=1e-12)


def test_rc_conversion_clamps_and_inverts() -> None:
    assert velocity_body_to_rc([5.0, -5.0, 5.0], 10.0, 1.0, 1.0) == (100, 100, 100, -100)
    assert velocity_body_to_rc([-5.0, 5.0, -5.0], -10.0, 1.0, 1.0) == (-100, -100, -100, 100)
    assert velocity_body_to_rc([0.123, 0.456, -0.2], 0.3, 0.5, 1.0) == (-91, 25, -40, -30)
    v, rate = rc_to_velocity_body((-91, 25, -40, -30), 0.5, 1.0)
    np.testing.assert_allclose(v, [0.125, 0.455, -0.2])
    assert rate == pytest.approx(0.3)
    with pytest.raises(ValueError, match="150"):
        rc_to_velocity_body((150, 0, 0, 0), 1.0, 1.0)
    with pytest.raises(ValueError, match="v_at_rc100_mps"):
        velocity_body_to_rc([0, 0, 0], 0.0, 0.0, 1.0)


def test_yaw_hold_channel() -> None:
    cfg = PidConfig()
    pid = AnchorPid(cfg)
    cmd = pid.step([0, 0, 1], [0, 0, 0], [0, 0, 1], 0.0, DT_S, yaw_world_ref_rad=0.5)
    assert cmd.yaw_rate_rad_s == pytest.approx(0.5)
    assert cmd.rc[3] == -round(0.5 / cfg.yaw_rate_at_rc100_rad_s * 100)  # +CCW rate is -d (d is +clockwise)
    wrapped = pid.step([0, 0, 1], [0, 0, 0], [0, 0, 1], math.radians(170), DT_S, yaw_world_ref_rad=math.radians(-170))
    assert wrapped.yaw_rate_rad_s == pytest.approx(math.radians(20))  # the short way round
    big = pid.step([0, 0, 1], [0, 0, 0], [0, 0, 1], 0.0, DT_S, yaw_world_ref_rad=3.0)
    assert big.yaw_rate_rad_s == pytest.approx(cfg.max_yaw_rate_rad_s)


def test_speed_limit_and_derivative_on_velocity() -> None:
    pid = AnchorPid(PidConfig(ki_xyz=(0.0, 0.0, 0.0), max_speed_mps=0.5))
    cmd = pid.step([0, 0, 0], [0, 0, 0], [10.0, 10.0, 0.0], 0.0, DT_S)
    assert cmd.saturated and np.linalg.norm(cmd.v_world_mps) == pytest.approx(0.5)
    np.testing.assert_allclose(cmd.v_world_mps / 0.5, [1 / math.sqrt(2), 1 / math.sqrt(2), 0])
    # D acts on the fused velocity: at the waypoint, moving at +0.5 m/s in x, the command brakes.
    brake = pid.step([0, 0, 0], [0.5, 0, 0], [0, 0, 0], 0.0, DT_S)
    assert brake.v_world_mps[0] == pytest.approx(-0.2 * 0.5)


def _overshoot(anti_windup: str) -> float:
    cfg = PidConfig(
        kp_xyz=(1.0, 1.0, 1.0), ki_xyz=(0.5, 0.5, 0.5), kd_xyz=(0.2, 0.2, 0.2),
        integral_limit_mps=100.0, anti_windup=anti_windup, max_speed_mps=0.3,
    )
    ps, _, _ = _fly(AnchorPid(cfg), np.zeros(3), np.array([3.0, 0.0, 0.0]), t_end_s=40.0, yaw=0.0)
    return float(ps[:, 0].max() - 3.0)


def test_anti_windup_limits_overshoot() -> None:
    none = _overshoot("none")
    cond = _overshoot("conditional")
    back = _overshoot("back_calculation")
    assert none > 0.5  # ~10 s of saturation winds the integral up: large overshoot without protection
    assert cond < 0.15 and back < 0.15  # what is left is the ordinary PI overshoot of the final approach
    assert cond < 0.1 * none and back < 0.1 * none


def test_integral_clamp_and_reset() -> None:
    pid = AnchorPid(PidConfig(integral_limit_mps=0.1, anti_windup="none"))
    for _ in range(500):
        pid.step([0, 0, 0], [0, 0, 0], [0.1, -0.1, 0.1], 0.0, DT_S)
    np.testing.assert_allclose(np.abs(pid.integral_mps), 0.1)
    pid.reset()
    np.testing.assert_allclose(pid.integral_mps, 0.0)


def test_controllers_are_independent() -> None:
    cfg = PidConfig()
    a, b, fresh = AnchorPid(cfg), AnchorPid(cfg), AnchorPid(cfg)
    for _ in range(200):
        a.step([0, 0, 0], [0, 0, 0], [0.2, 0.1, -0.1], 0.3, DT_S)
    assert np.abs(a.integral_mps).max() > 0.0
    np.testing.assert_allclose(b.integral_mps, 0.0)
    args = ([1.0, 2.0, 1.0], [0.1, 0.0, 0.0], [1.1, 2.0, 1.2], 0.3, DT_S)
    cb, cf, ca = b.step(*args), fresh.step(*args), a.step(*args)
    assert cb.rc == cf.rc
    np.testing.assert_allclose(cb.v_world_mps, cf.v_world_mps)
    assert not np.allclose(ca.v_world_mps, cb.v_world_mps)


def test_config_validation() -> None:
    with pytest.raises(ValidationError, match="2.0"):
        PidConfig(max_speed_mps=2.0, v_at_rc100_mps=1.0)
    with pytest.raises(ValidationError, match="-1"):
        PidConfig(kp_xyz=(1.0, -1.0, 1.0))
    with pytest.raises(ValidationError):
        PidConfig(kp=1.0)
    with pytest.raises(ValidationError):
        PidConfig(anti_windup="clamp")
    with pytest.raises(ValueError, match="dt_s"):
        AnchorPid().step([0, 0, 0], [0, 0, 0], [1, 0, 0], 0.0, 0.0)
    with pytest.raises(ValueError, match="p_world"):
        AnchorPid().step([0, 0], [0, 0, 0], [1, 0, 0], 0.0, DT_S)


def test_velocity_command_limits_rotates_into_the_body_and_clears_the_integral() -> None:
    pid = AnchorPid(PidConfig(max_speed_mps=0.5, v_at_rc100_mps=1.0))
    pid.step(np.zeros(3), np.zeros(3), np.array([0.2, 0.0, 0.0]), 0.0, 0.5)  # builds an integral (unsaturated)
    assert np.any(pid.integral_mps != 0.0)
    cmd = pid.velocity_command(np.array([0.0, 0.3, 0.0]), math.pi / 2)  # +y world, drone facing +y: forward
    assert cmd.rc == (0, 30, 0, 0) and not cmd.saturated
    np.testing.assert_allclose(cmd.v_body_mps, [0.3, 0.0, 0.0], atol=1e-12)
    assert np.all(pid.integral_mps == 0.0)
    fast = pid.velocity_command(np.array([3.0, 0.0, 4.0]), 0.0)
    assert fast.saturated and np.linalg.norm(fast.v_world_mps) == pytest.approx(0.5)
    assert fast.rc == (0, 30, 40, 0)
    with pytest.raises(ValueError, match="yaw_world_rad"):
        pid.velocity_command(np.zeros(3), math.nan)
