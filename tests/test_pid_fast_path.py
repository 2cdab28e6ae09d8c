"""AnchorPid's float fast path against the plain numpy vector formulation of the module docstring."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flyanchor.anchor_control.pid import AnchorPid, PidConfig, velocity_body_to_rc
from flyanchor.frames import wrap_angle, yaw_matrix


class _PlainPid:
    """The vector formulation written plainly with numpy (np.linalg.norm, np.clip, yaw_matrix)."""

    def __init__(self, c: PidConfig) -> None:
        self.c = c
        self.integral = np.zeros(3)

    def step(self, p, v, ref, yaw, dt, yaw_ref=None):
        c = self.c
        kp, ki, kd = np.array(c.kp_xyz), np.array(c.ki_xyz), np.array(c.kd_xyz)
        e = np.asarray(ref, float) - np.asarray(p, float)
        u = kp * e + self.integral - kd * np.asarray(v, float)
        speed = float(np.linalg.norm(u))
        saturated = speed > c.max_speed_mps
        u_sat = u * (c.max_speed_mps / speed) if saturated else u
        if c.anti_windup == "back_calculation":
            self.integral += dt * (ki * e + c.kaw_per_s * (u_sat - u))
        elif c.anti_windup == "conditional" and saturated:
            self.integral += np.where(e * u > 0.0, 0.0, dt * ki * e)
        else:
            self.integral += dt * ki * e
        np.clip(self.integral, -c.integral_limit_mps, c.integral_limit_mps, out=self.integral)
        rate = 0.0
        if yaw_ref is not None:
            rate = float(np.clip(c.kp_yaw_per_s * float(wrap_angle(yaw_ref - yaw)), -c.max_yaw_rate_rad_s,
                                 c.max_yaw_rate_rad_s))
        v_body = yaw_matrix(yaw).T @ u_sat
        rc = velocity_body_to_rc(v_body, rate, c.v_at_rc100_mps, c.yaw_rate_at_rc100_rad_s)
        return u_sat, v_body, rate, rc, saturated


@pytest.mark.parametrize("anti_windup", ["conditional", "back_calculation", "none"])
def test_fast_step_matches_plain_formulation(anti_windup: str) -> None:
    cfg = PidConfig(anti_windup=anti_windup, integral_limit_mps=0.15)
    fast, plain = AnchorPid(cfg), _PlainPid(cfg)
    rng = np.random.default_rng(7)
    n_sat = 0
    for k in range(2000):
        p = rng.normal(0.0, 1.0, 3)
        v = rng.normal(0.0, 0.3, 3)
        ref = p + rng.normal(0.0, 0.4 if k % 4 else 0.05, 3)
        yaw = float(rng.uniform(-4.0, 4.0))
        dt = float(rng.uniform(0.01, 0.1))
        yaw_ref = None if k % 3 == 0 else float(rng.uniform(-4.0, 4.0))
        args = (p, v, ref, yaw, dt, yaw_ref) if k % 5 else (p.tolist(), v.tolist(), ref.tolist(), yaw, dt, yaw_ref)
        cmd = fast.step(*args)
        u_sat, v_body, rate, rc, saturated = plain.step(*args)
        n_sat += saturated
        np.testing.assert_allclose(cmd.v_world_mps, u_sat, rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(cmd.v_body_mps, v_body, rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(fast.integral_mps, plain.integral, rtol=1e-13, atol=1e-15)
        assert cmd.yaw_rate_rad_s == rate
        assert cmd.saturated == saturated
        assert cmd.rc == rc and all(type(r) is int for r in cmd.rc)
        if k % 400 == 399:
            # Resynchronise the integral so last-bit rounding differences cannot accumulate.
            plain.integral[:] = fast.integral_mps
    assert 0 < n_sat < 2000  # both the saturated and the unsaturated branch were exercised


def test_rc_clamps_like_velocity_body_to_rc() -> None:
    cfg = PidConfig(max_speed_mps=1.0, v_at_rc100_mps=1.0, max_yaw_rate_rad_s=1.0, yaw_rate_at_rc100_rad_s=1.0)
    cmd = AnchorPid(cfg).step([0, 0, 0], [0, 0, 0], [10.0, -10.0, 10.0], 0.0, 0.05, yaw_world_ref_rad=3.0)
    expected = velocity_body_to_rc(cmd.v_body_mps, cmd.yaw_rate_rad_s, 1.0, 1.0)
    assert cmd.rc == expected
    assert max(abs(r) for r in cmd.rc) <= 100


def test_fast_path_validation_and_config_refresh() -> None:
    pid = AnchorPid()
    with pytest.raises(ValueError, match="p_world.*nan"):
        pid.step(np.array([0.0, np.nan, 0.0]), np.zeros(3), np.zeros(3), 0.0, 0.05)
    with pytest.raises(ValueError, match="v_world.*inf"):
        pid.step(np.zeros(3), np.array([np.inf, 0.0, 0.0]), np.zeros(3), 0.0, 0.05)
    with pytest.raises(ValueError, match=r"p_world_ref.*shape \(2,\)"):
        pid.step(np.zeros(3), np.zeros(3), np.zeros(2), 0.0, 0.05)
    with pytest.raises(ValueError, match="yaw_world_rad"):
        pid.step(np.zeros(3), np.zeros(3), np.zeros(3), math.nan, 0.05)
    # float32 / int inputs are converted, not rejected.
    cmd = pid.step(np.zeros(3, dtype=np.float32), np.zeros(3, dtype=np.int64), np.array([0.25, 0.0, 0.0]), 0.0, 0.05)
    assert cmd.rc == (0, 25, 0, 0)
    # Assigning a new config takes effect (the cached gains follow it).
    pid.config = PidConfig(kp_xyz=(2.0, 2.0, 2.0), ki_xyz=(0.0, 0.0, 0.0))
    pid.reset()
    cmd = pid.step(np.zeros(3), np.zeros(3), np.array([0.1, 0.0, 0.0]), 0.0, 0.05)
    np.testing.assert_allclose(cmd.v_world_mps, [0.2, 0.0, 0.0])
