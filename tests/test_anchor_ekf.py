"""Tests of the flying-anchor EKF (flyanchor.anchor_control.ekf)."""

from __future__ import annotations

import math
import numpy as np
import pytest
from pydantic import ValidationError
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from flyanchor.anchor_control import (
    AnchorEkf,
    AnchorEkfConfig,
    AnchorOdometry,
    assign_observations,
    h,
    jacobian_h,
    yaw_world,
)
from flyanchor.frames import make_transform, wrap_angle, yaw_matrix

PAD_YAW = math.radians(30.0)
T_WORLD_INIT = make_transform(Rotation.from_euler("z", PAD_YAW), [1.0, 2.0, 0.0])


def _random_state(rng: np.random.Generator) -> np.ndarray:
    x = rng.normal(0.0, 1.0, 11)
    x[6] = rng.uniform(-math.pi, math.pi)
    x[10] = rng.uniform(-math.pi, math.pi)
    return x


def _odom(x_true: np.ndarray) -> AnchorOdometry:
    z = h(x_true)
    return AnchorOdometry(z[3:6], z[6:9], float(z[9]))


# --------------------------------------------------------------------------------------------------
# Model
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(10))
def test_jacobian_matches_central_differences(seed: int) -> None:
    rng = np.random.default_rng(seed)
    x = _random_state(rng)
    H = jacobian_h(x)
    eps = 1e-6
    H_fd = np.empty_like(H)
    for j in range(11):
        dx = np.zeros(11)
        dx[j] = eps
        H_fd[:, j] = (h(x + dx) - h(x - dx)) / (2.0 * eps)
    np.testing.assert_allclose(H, H_fd, atol=1e-6)


def test_observation_function_frame_chain() -> None:
    """p_odom = T(φ) p_world + u, heading_odom = heading_world + φ, yaw_world = θ_odom − φ."""
    phi = 0.7
    u = np.array([0.3, -0.2, 0.1])
    p_world = np.array([1.0, 2.0, 0.5])
    yaw_w = 0.4
    x = np.zeros(11)
    x[0:3] = p_world
    x[3:6] = [1.0, 0.0, 0.0]
    x[7:10] = u
    x[10] = phi
    x[6] = -(yaw_w + phi)  # anchorθodom = −θ_odom
    z = h(x)
    np.testing.assert_allclose(z[3:6], yaw_matrix(phi) @ p_world + u)
    assert math.atan2(z[7], z[6]) == pytest.approx(phi)  # a world +x velocity points along φ in odom
    assert z[9] == pytest.approx(yaw_w + phi)
    assert yaw_world(x) == pytest.approx(yaw_w)


def _reference_update(x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray, rows: np.ndarray):
    """Textbook EKF update written plainly from the public h / jacobian_h (inverse, Joseph form)."""
    H = jacobian_h(x)[rows]
    e = (z - h(x))[rows]
    if 9 in rows:
        e[-1] = wrap_angle(float(e[-1]))
    Rs = R[np.ix_(rows, rows)]
    S = H @ P @ H.T + Rs
    K = P @ H.T @ np.linalg.inv(S)
    x_new = x + K @ e
    A = np.eye(11) - K @ H
    return x_new, A @ P @ A.T + K @ Rs @ K.T


@pytest.mark.parametrize("which", ["both", "camera", "odom"])
def test_fast_update_matches_reference(which: str) -> None:
    rng = np.random.default_rng(3)
    cfg = AnchorEkfConfig()
    R = np.diag([cfg.camera_sigma_m**2] * 3 + [cfg.odom_p_sigma_m**2] * 3 + [cfg.odom_v_sigma_mps**2] * 3
                + [cfg.odom_theta_sigma_rad**2])
    for _ in range(5):
        x = _random_state(rng)
        x[6] = 0.3
        x[10] = 0.2
        A = rng.normal(size=(11, 11))
        P = 0.01 * (A @ A.T) + 1e-3 * np.eye(11)
        z = h(x) + rng.normal(0.0, 0.05, 10)
        f = AnchorEkf(T_WORLD_INIT, cfg)
        f.set_state(x, P)
        cam = z[0:3] if which in ("both", "camera") else None
        od = AnchorOdometry(z[3:6], z[6:9], float(z[9])) if which in ("both", "odom") else None
        assert f.update(cam, od, gate=False) == which
        rows = {"both": np.arange(10), "camera": np.arange(3), "odom": np.arange(3, 10)}[which]
        x_ref, P_ref = _reference_update(x, P, z, R, rows)
        np.testing.assert_allclose(f.x, x_ref, atol=1e-9)
        np.testing.assert_allclose(f.P, P_ref, atol=1e-9)
        e = (z - h(x))[rows]
        S = jacobian_h(x)[rows] @ P @ jacobian_h(x)[rows].T + R[np.ix_(rows, rows)]
        assert f.last_nis == pytest.approx(float(e @ np.linalg.solve(S, e)))
        np.testing.assert_allclose(f.last_innovation, e, atol=1e-12)


def test_predict_matches_paper_F_and_GQG() -> None:
    rng = np.random.default_rng(4)
    f = AnchorEkf(T_WORLD_INIT)
    x = _random_state(rng)
    A = rng.normal(size=(11, 11))
    P = A @ A.T
    f.set_state(x, P)
    dt = 0.05
    f.predict(dt)
    F = f.transition_matrix(dt)
    G, Q = f.process_noise(dt)
    np.testing.assert_allclose(f.x, F @ x, atol=1e-12)
    np.testing.assert_allclose(f.P, F @ P @ F.T + G @ Q @ G.T, atol=1e-10)
    np.testing.assert_array_equal(F[0:3, 3:6], dt * np.eye(3))
    np.testing.assert_array_equal(F[3:, 3:], np.eye(8))


# --------------------------------------------------------------------------------------------------
# Partial updates, wrapping
# --------------------------------------------------------------------------------------------------


def _diag_state_filter(cfg: AnchorEkfConfig | None = None) -> tuple[AnchorEkf, np.ndarray]:
    x = np.zeros(11)
    x[0:3] = [1.0, 2.0, 1.0]
    x[3:6] = [0.2, 0.0, 0.0]
    x[6] = 0.1
    x[7:10] = [0.5, -0.3, 0.0]
    x[10] = 0.4
    f = AnchorEkf(T_WORLD_INIT, cfg)
    f.set_state(x, np.diag([0.01] * 3 + [0.01] * 3 + [0.01] + [0.04] * 3 + [0.01]))
    return f, x


def test_camera_only_update_moves_position_only() -> None:
    f, x0 = _diag_state_filter()
    assert f.update([1.05, 2.0, 1.0]) == "camera"
    x1 = f.x
    assert 1.0 < x1[0] < 1.05
    np.testing.assert_array_equal(x1[1:3], x0[1:3])
    np.testing.assert_array_equal(x1[3:], x0[3:])  # v, θ, u, φ untouched (no cross-covariance)
    assert f.P[0, 0] < 0.01


def test_odometry_only_update_leaves_camera_only_directions() -> None:
    f, x0 = _diag_state_filter()
    od = _odom(x0)
    od = AnchorOdometry(od.p_odom, od.v_odom, od.yaw_odom + 0.05)  # only the yaw disagrees
    assert f.update(None, od) == "odom"
    x1 = f.x
    assert x1[6] == pytest.approx(x0[6] - 0.05 * 0.01 / (0.01 + 0.01**2), rel=1e-6)
    np.testing.assert_allclose(np.delete(x1, 6), np.delete(x0, 6), atol=1e-12)


def test_partial_updates_equal_full_update_with_huge_noise_on_missing_rows() -> None:
    rng = np.random.default_rng(5)
    f_ref, x0 = _diag_state_filter()
    z = h(x0) + rng.normal(0.0, 0.05, 10)
    od = AnchorOdometry(z[3:6], z[6:9], float(z[9]))
    huge = 1e7
    # Camera-only == full update with (almost) infinitely noisy odometry.
    f_cam, _ = _diag_state_filter()
    f_cam.update(z[0:3], None, gate=False)
    f_full, _ = _diag_state_filter(AnchorEkfConfig(odom_p_sigma_m=huge, odom_v_sigma_mps=huge, odom_theta_sigma_rad=huge))
    f_full.update(z[0:3], od, gate=False)
    np.testing.assert_allclose(f_cam.x, f_full.x, atol=1e-9)
    np.testing.assert_allclose(f_cam.P, f_full.P, atol=1e-9)
    # Odometry-only == full update with an (almost) blind camera.
    f_od, _ = _diag_state_filter()
    f_od.update(None, od)
    f_full2, _ = _diag_state_filter(AnchorEkfConfig(camera_sigma_m=huge))
    f_full2.update(z[0:3], od, gate=False)
    np.testing.assert_allclose(f_od.x, f_full2.x, atol=1e-9)
    np.testing.assert_allclose(f_od.P, f_full2.P, atol=1e-9)


def test_yaw_near_pi_does_not_jump_by_two_pi() -> None:
    f, x0 = _diag_state_filter()
    x = x0.copy()
    x[6] = -(math.pi - 0.01)  # predicted odom yaw θ = π − 0.01
    f.set_state(x, f.P)
    od = _odom(x)
    od = AnchorOdometry(od.p_odom, od.v_odom, -math.pi + 0.01)  # 0.02 rad further on, across ±π
    f.update(None, od)
    assert f.last_innovation[-1] == pytest.approx(0.02, abs=1e-9)
    theta_odom = -f.x[6]
    assert abs(wrap_angle(theta_odom - math.pi)) < 0.021  # moved a little, across the seam at most
    assert -math.pi <= f.x[6] < math.pi and -math.pi <= f.x[10] < math.pi


# --------------------------------------------------------------------------------------------------
# Initialisation and gating
# --------------------------------------------------------------------------------------------------


def test_initialisation_from_init_frame_prior() -> None:
    f = AnchorEkf(T_WORLD_INIT)
    assert not f.initialized
    cam = np.array([1.02, 2.01, 0.3])
    od = AnchorOdometry(np.array([0.0, 0.0, 0.3]), np.array([0.1, 0.0, 0.0]), 0.0)
    assert f.update(cam, None) == "none"  # camera accepted, odometry still missing
    assert f.tick(0.03, None, od) == "init"
    assert f.initialized
    np.testing.assert_allclose(f.p_world, cam)
    assert f.phi == pytest.approx(-PAD_YAW)
    # The init frame origin maps to the odom origin; odom +x is the pad's heading in the world.
    np.testing.assert_allclose(yaw_matrix(f.phi) @ T_WORLD_INIT[:3, 3] + f.u_odom, 0.0, atol=1e-12)
    np.testing.assert_allclose(f.v_world, [0.1 * math.cos(PAD_YAW), 0.1 * math.sin(PAD_YAW), 0.0], atol=1e-12)
    assert f.yaw_world == pytest.approx(PAD_YAW)
    assert np.all(np.linalg.eigvalsh(f.P) > 0)


def test_first_observation_far_from_init_axis_is_rejected() -> None:
    f = AnchorEkf(T_WORLD_INIT, AnchorEkfConfig(c_anchor_m=0.3))
    od = AnchorOdometry(np.zeros(3), np.zeros(3), 0.0)
    assert f.update([1.5, 2.0, 0.3], od) == "none"  # 0.5 m off the axis
    assert f.update([1.0, 2.0, -0.2], od) == "none"  # on the axis but below the pad
    assert not f.initialized and f.n_camera_rejected == 2
    assert f.select_observation(np.array([[1.5, 2.0, 0.3], [3.0, 3.0, 1.0]])) is None
    assert f.select_observation(np.array([[1.5, 2.0, 0.3], [1.1, 2.1, 1.0]])) == 1
    assert f.update([1.1, 2.1, 1.0], od) == "init"


def test_later_observation_far_from_estimate_is_rejected() -> None:
    f, x0 = _diag_state_filter(AnchorEkfConfig(c_anchor_m=0.3))
    assert f.update(x0[0:3] + [0.35, 0.0, 0.0]) == "none"
    np.testing.assert_array_equal(f.x, x0)
    assert f.update(x0[0:3] + [0.25, 0.0, 0.0]) == "camera"


@pytest.mark.parametrize("growth", [0.0, 0.1])
def test_an_estimate_knocked_off_past_the_gate_reacquires_only_with_gate_growth(growth: float) -> None:
    """The drone really is 0.5 m from where the filter believes (its estimate was dragged off while
    the drone hung at a bar): the paper's fixed gate refuses it for ever, the growing gate takes it
    back after (0.5 - 0.3) / 0.1 = 2 s and the estimate then follows the camera."""
    cfg = AnchorEkfConfig(c_anchor_m=0.3, gate_growth_mps=growth, gate_max_m=0.8)
    f = AnchorEkf(T_WORLD_INIT, cfg)
    od = AnchorOdometry(np.array([0.0, 0.0, 0.8]), np.zeros(3), 0.0)
    assert f.update([1.0, 2.0, 0.8], od) == "init"
    p_true = np.array([1.5, 2.0, 0.8])  # still, and seen there by the camera
    t_accepted = None
    for k in range(1, 151):  # 5 s at 30 Hz
        f.predict(1.0 / 30.0)
        if f.update(p_true, od) in ("both", "camera") and t_accepted is None:
            t_accepted = k / 30.0
    if growth == 0.0:
        assert t_accepted is None and f.n_camera_rejected == 150
        assert np.linalg.norm(f.p_world - p_true) > 0.45
    else:
        assert t_accepted == pytest.approx(2.0, abs=0.1) and f.n_reacquired == 1
        assert np.linalg.norm(f.p_world - p_true) < 0.03
        assert f.gate_radius_m == pytest.approx(0.3)  # back to the nominal gate while fixes arrive


def test_after_a_camera_gap_spurious_detections_are_not_fused_and_the_drone_is_after_one_more_frame() -> None:
    """The drone hovers unseen for 1 s (behind its bar): then one spurious detection per frame, each
    somewhere else in the gate, is never fused, while the drone seen again at a steady offset is fused
    from its second frame on. With ``confirm_after_s`` None the first spurious one is fused at once."""
    rng = np.random.default_rng(5)
    od = AnchorOdometry(np.array([0.0, 0.0, 0.8]), np.zeros(3), 0.0)
    for confirm in (0.5, None):
        f = AnchorEkf(T_WORLD_INIT, AnchorEkfConfig(c_anchor_m=0.3, confirm_after_s=confirm))
        assert f.update([1.0, 2.0, 0.8], od) == "init"
        for _ in range(30):
            f.predict(1.0 / 30.0)
            f.update(None, od)
        p0 = f.p_world
        fused = []
        for _ in range(30):
            f.predict(1.0 / 30.0)
            d = rng.normal(size=3)
            fused.append(f.update(p0 + rng.uniform(0.1, 0.35) * d / np.linalg.norm(d), od) == "both")
        if confirm is None:
            assert fused[0]
            continue
        assert not any(fused) and f.n_camera_unconfirmed == 30 and f.n_camera_accepted == 1  # the first fix
        np.testing.assert_allclose(f.p_world, p0, atol=0.02)
        p_seen = p0 + np.array([0.12, 0.0, 0.0])  # the estimate drifted 12 cm while the drone was unseen
        kinds = []
        for _ in range(3):
            f.predict(1.0 / 30.0)
            kinds.append(f.update(p_seen + rng.normal(0.0, 0.01, 3), od))
        assert kinds == ["odom", "both", "both"]


# --------------------------------------------------------------------------------------------------
# Synthetic flights
# --------------------------------------------------------------------------------------------------


def _truth_offsets(rng: np.random.Generator, cfg: AnchorEkfConfig, T_world_init: np.ndarray) -> tuple[np.ndarray, float]:
    """Draw (u, φ) from the prior the filter assumes: odom origin ≈ pad origin, heading ≈ pad yaw."""
    origin = T_world_init[:3, 3] + rng.normal(0.0, cfg.init_sigma_odom_origin_m, 3)
    pad_yaw = math.atan2(T_world_init[1, 0], T_world_init[0, 0])
    phi = -(pad_yaw + rng.normal(0.0, cfg.init_sigma_odom_yaw_rad))
    return -yaw_matrix(phi) @ origin, phi


def _measure(rng: np.random.Generator, cfg: AnchorEkfConfig, x_true: np.ndarray) -> tuple[np.ndarray, AnchorOdometry]:
    z = h(x_true)
    cam = z[0:3] + rng.normal(0.0, cfg.camera_sigma_m, 3)
    od = AnchorOdometry(z[3:6] + rng.normal(0.0, cfg.odom_p_sigma_m, 3), z[6:9] + rng.normal(0.0, cfg.odom_v_sigma_mps, 3),
                        float(wrap_angle(z[9] + rng.normal(0.0, cfg.odom_theta_sigma_rad))))
    return cam, od


def _deterministic_flight(seed: int, duration_s: float = 40.0):
    """Take off from the pad, climb, fly a loop while yawing; odom drifts as a random walk."""
    rng = np.random.default_rng(seed)
    cfg = AnchorEkfConfig(u_rw_sigma_m_per_sqrt_s=0.005, phi_rw_sigma_rad_per_sqrt_s=0.001)
    u, phi = _truth_offsets(rng, cfg, T_WORLD_INIT)
    dt = 1.0 / 30.0
    pad = T_WORLD_INIT[:3, 3]
    f = AnchorEkf(T_WORLD_INIT, cfg)
    log = []
    n = int(duration_s / dt)
    for k in range(n):
        t = k * dt
        climb = min(t / 3.0, 1.0)
        w = 2.0 * math.pi / 15.0
        loop = max(t - 3.0, 0.0)
        p = pad + np.array([1.2 * math.sin(w * loop), 0.8 * math.sin(2.0 * w * loop), 0.2 + 0.8 * climb])
        v = np.array([1.2 * w * math.cos(w * loop) if t > 3 else 0.0,
                      1.6 * w * math.cos(2.0 * w * loop) if t > 3 else 0.0, 0.8 / 3.0 if t < 3 else 0.0])
        yaw_w = PAD_YAW + 0.5 * math.sin(0.3 * t)
        if k:
            u = u + rng.normal(0.0, cfg.u_rw_sigma_m_per_sqrt_s * math.sqrt(dt), 3)
            phi = phi + rng.normal(0.0, cfg.phi_rw_sigma_rad_per_sqrt_s * math.sqrt(dt))
        x_true = np.concatenate([p, v, [-(yaw_w + phi)], u, [phi]])
        cam, od = _measure(rng, cfg, x_true)
        cam_seen = k == 0 or rng.random() < 0.5  # camera at ~15 Hz on average, odometry at 30 Hz
        f.tick(dt, cam if cam_seen else None, od)
        log.append((t, x_true.copy(), f.x, yaw_w))
    return f, log


def test_synthetic_flight_recovers_odom_offset_and_position() -> None:
    f, log = _deterministic_flight(seed=11)
    t, x_true, x_est, yaw_w = log[-1]
    assert np.linalg.norm(x_est[7:10] - x_true[7:10]) < 0.04
    assert abs(math.degrees(wrap_angle(x_est[10] - x_true[10]))) < 2.0
    assert abs(math.degrees(wrap_angle(yaw_world(x_est) - yaw_w))) < 2.0
    err = np.array([np.linalg.norm(xe[0:3] - xt[0:3]) for tt, xt, xe, _ in log if tt > 2.0])
    assert math.sqrt(float(np.mean(err**2))) < 0.02
    verr = np.array([np.linalg.norm(xe[3:6] - xt[3:6]) for tt, xt, xe, _ in log if tt > 5.0])
    assert math.sqrt(float(np.mean(verr**2))) < 0.1
    assert f.n_camera_rejected == 0


def test_nees_of_position_velocity_is_consistent() -> None:
    """Monte-Carlo NEES of (p, v) against a truth that follows the filter's own noise model."""
    cfg = AnchorEkfConfig(accel_sigma_mps2=0.5, init_sigma_p_m=0.02, init_sigma_v_mps=0.05,
                          init_sigma_theta_rad=0.01, c_anchor_m=1.0)
    n_runs, n_steps, dt = 30, 450, 1.0 / 30.0
    nees = np.zeros((n_runs, n_steps))
    for r in range(n_runs):
        rng = np.random.default_rng(1000 + r)
        u, phi = _truth_offsets(rng, cfg, T_WORLD_INIT)
        x = np.concatenate([T_WORLD_INIT[:3, 3] + [0.0, 0.0, 0.5], np.zeros(3), [-(PAD_YAW + phi)], u, [phi]])
        f = AnchorEkf(T_WORLD_INIT, cfg)
        for k in range(n_steps):
            if k:
                a = rng.normal(0.0, cfg.accel_sigma_mps2, 3)
                x[0:3] += x[3:6] * dt + 0.5 * a * dt * dt
                x[3:6] += a * dt
                x[6] += rng.normal(0.0, cfg.theta_rw_sigma_rad_per_sqrt_s * math.sqrt(dt))
                x[7:10] += rng.normal(0.0, cfg.u_rw_sigma_m_per_sqrt_s * math.sqrt(dt), 3)
                x[10] += rng.normal(0.0, cfg.phi_rw_sigma_rad_per_sqrt_s * math.sqrt(dt))
            cam, od = _measure(rng, cfg, x)
            f.tick(dt, cam if k % 2 == 0 else None, od)
            err = f.x[0:6] - x[0:6]
            nees[r, k] = float(err @ np.linalg.solve(f.P[0:6, 0:6], err))
    mean_nees = nees[:, 1:].mean(axis=0)
    lo, hi = chi2.ppf([0.025, 0.975], 6 * n_runs) / n_runs
    inside = float(np.mean((mean_nees >= lo) & (mean_nees <= hi)))
    assert inside >= 0.85, (inside, mean_nees.mean(), lo, hi)
    assert lo <= float(mean_nees.mean()) <= hi


def _two_drone_run(use_joint: bool, c_anchor_m: float = 0.5) -> float:
    """Two drones 0.4 m apart at closest approach, both detected every frame in random order.

    Returns the worst distance [m] between a filter's estimate and its own drone.
    """
    rng = np.random.default_rng(21)
    cfg = AnchorEkfConfig(c_anchor_m=c_anchor_m)
    pads = [make_transform(np.eye(3), [0.0, 0.0, 0.0]), make_transform(np.eye(3), [2.0, 0.0, 0.0])]
    filters = [AnchorEkf(T, cfg) for T in pads]
    offsets = [_truth_offsets(rng, cfg, T) for T in pads]
    dt = 1.0 / 30.0
    worst = 0.0
    for k in range(int(14.0 / dt)):
        t = k * dt
        s = min(max((t - 2.0) / 10.0, 0.0), 1.0)  # 0 → 1 over 10 s
        # Drone A flies +x along y = +0.2, drone B flies −x along y = −0.2: they pass 0.4 m apart.
        p_true = [np.array([2.0 * s, 0.2 * min(t, 1.0), 1.0 * min(t, 1.0) + 0.1]),
                  np.array([2.0 - 2.0 * s, -0.2 * min(t, 1.0), 1.0 * min(t, 1.0) + 0.1])]
        v_true = [np.array([0.2 if 2.0 < t < 12.0 else 0.0, 0.2 if t < 1.0 else 0.0, 1.0 if t < 1.0 else 0.0]),
                  np.array([-0.2 if 2.0 < t < 12.0 else 0.0, -0.2 if t < 1.0 else 0.0, 1.0 if t < 1.0 else 0.0])]
        cams, odoms = [], []
        for i in range(2):
            u, phi = offsets[i]
            x_true = np.concatenate([p_true[i], v_true[i], [-phi], u, [phi]])
            cam, od = _measure(rng, cfg, x_true)
            cams.append(cam)
            odoms.append(od)
        order = rng.permutation(2)
        candidates = np.array([cams[j] for j in order])
        for f in filters:
            f.predict(dt)
        if use_joint:
            picks = assign_observations(filters, candidates)
        else:
            picks = [f.select_observation(candidates) for f in filters]
        for i, f in enumerate(filters):
            f.update(None if picks[i] is None else candidates[picks[i]], odoms[i])
            if f.initialized and t > 1.5:
                worst = max(worst, float(np.linalg.norm(f.p_world - p_true[i])))
    assert all(f.initialized for f in filters)
    return worst


@pytest.mark.parametrize("use_joint", [False, True])
def test_two_drones_never_swap(use_joint: bool) -> None:
    assert _two_drone_run(use_joint) < 0.1


def test_assign_observations_is_unique_and_gated() -> None:
    cfg = AnchorEkfConfig(c_anchor_m=0.5)
    a, b = AnchorEkf(T_WORLD_INIT, cfg), AnchorEkf(T_WORLD_INIT, cfg)
    P = np.eye(11) * 0.01
    xa, xb = np.zeros(11), np.zeros(11)
    xa[0:3] = [0.0, 0.0, 1.0]
    xb[0:3] = [0.25, 0.0, 1.0]
    a.set_state(xa, P)
    b.set_state(xb, P)
    # Both filters are nearest to candidate 0; the joint assignment gives candidate 1 to b.
    cands = np.array([[0.1, 0.0, 1.0], [0.45, 0.0, 1.0], [5.0, 5.0, 5.0]])
    assert a.select_observation(cands) == 0 and b.select_observation(cands) == 0
    assert assign_observations([a, b], cands) == [0, 1]
    assert assign_observations([a, b], cands[2:]) == [None, None]
    assert assign_observations([a, b], np.zeros((0, 3))) == [None, None]


# --------------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------------


def test_invalid_arguments_raise_with_value() -> None:
    f, _ = _diag_state_filter()
    with pytest.raises(ValueError, match=r"-0\.1"):
        f.predict(-0.1)
    with pytest.raises(ValueError, match="nan"):
        f.predict(float("nan"))
    with pytest.raises(ValueError, match=r"camera_p_world.*shape \(2,\)"):
        f.update([1.0, 2.0])
    with pytest.raises(ValueError, match="camera_p_world.*nan"):
        f.update([1.0, np.nan, 2.0])
    with pytest.raises(ValueError, match="odom.yaw_odom.*nan"):
        f.update(None, AnchorOdometry(np.zeros(3), np.zeros(3), float("nan")))
    with pytest.raises(ValueError, match="odom.v_odom.*inf"):
        f.update(None, AnchorOdometry(np.zeros(3), np.array([0.0, np.inf, 0.0]), 0.0))
    with pytest.raises(ValueError, match="odom must carry"):
        f.update(None, object())  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"candidates.*\(4,\)"):
        f.select_observation(np.zeros(4))
    with pytest.raises(ValueError, match="T_world_init"):
        AnchorEkf(np.eye(3))
    with pytest.raises(ValueError, match="x.*shape"):
        h(np.zeros(10))
    with pytest.raises(ValidationError):
        AnchorEkfConfig(c_anchor_m=-0.3)
    with pytest.raises(ValidationError):
        AnchorEkfConfig(c_anchor=0.3)  # type: ignore[call-arg]


# --------------------------------------------------------------------------------------------------
# Fast path vs plain formulation
# --------------------------------------------------------------------------------------------------


def test_fast_filter_matches_plain_formulation_over_a_mixed_sequence() -> None:
    """Many predict/update steps (both, camera-only, odometry-only, wrapping yaws) against the plain
    F P Fᵀ + G Q Gᵀ prediction and the textbook update built from h / jacobian_h."""
    rng = np.random.default_rng(11)
    cfg = AnchorEkfConfig()
    R = np.diag([cfg.camera_sigma_m**2] * 3 + [cfg.odom_p_sigma_m**2] * 3 + [cfg.odom_v_sigma_mps**2] * 3
                + [cfg.odom_theta_sigma_rad**2])
    f = AnchorEkf(T_WORLD_INIT, cfg)
    x = _random_state(rng)
    x[6] = math.pi - 0.01  # near the wrap so the angle states cross ±π during the run
    A = rng.normal(size=(11, 11))
    P = 0.01 * (A @ A.T) + 1e-3 * np.eye(11)
    f.set_state(x, P)
    x_true = x.copy()
    rows_of = {"both": np.arange(10), "camera": np.arange(3), "odom": np.arange(3, 10)}
    for k in range(200):
        dt = [1.0 / 30.0, 0.05, 0.02][k % 3]
        F = f.transition_matrix(dt)
        G, Q = f.process_noise(dt)
        x, P = F @ x, F @ P @ F.T + G @ Q @ G.T
        f.predict(dt)
        np.testing.assert_allclose(f.x, x, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(f.P, P, rtol=1e-10, atol=1e-14)
        x_true[6] += 0.03  # the drone keeps turning
        z = h(x_true) + rng.normal(0.0, 0.01, 10)
        which = ["both", "camera", "odom"][k % 3]
        cam = z[0:3] if which != "odom" else None
        od = AnchorOdometry(z[3:6], z[6:9], float(z[9])) if which != "camera" else None
        assert f.update(cam, od, gate=False) == which
        rows = rows_of[which]
        x, P = _reference_update(x, P, z, R, rows)
        P = 0.5 * (P + P.T)
        for i in (6, 10):
            x[i] = wrap_angle(float(x[i]))
        np.testing.assert_allclose(f.x, x, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(f.P, P, rtol=1e-9, atol=1e-14)
        assert np.array_equal(f.P, f.P.T)
        x, P = f.x, f.P  # re-anchor the reference on the filter to keep rounding from accumulating


def test_fast_input_paths_match_generic_inputs() -> None:
    """float64 arrays take the fast path; lists, int and float32 arrays go through check_vector; all agree."""
    cam = np.array([1.03125, 2.015625, 1.0])  # exact in float32 too
    od = AnchorOdometry(np.array([0.4, 0.1, 1.0]), np.array([0.1, 0.0, 0.0]), 0.2)
    variants = [
        (cam, od),
        (cam.tolist(), AnchorOdometry(od.p_odom.tolist(), od.v_odom.tolist(), od.yaw_odom)),  # type: ignore[arg-type]
        (np.stack([cam, cam], axis=1)[:, 0], od),  # strided float64 view
        (cam.astype(np.float32), AnchorOdometry(od.p_odom, od.v_odom.astype(np.int64) + od.v_odom, od.yaw_odom)),
    ]
    results = []
    for c, o in variants:
        f, _ = _diag_state_filter()
        f.predict(0.03)
        assert f.update(c, o) == "both"
        results.append((f.x, f.P, f.last_nis))
    for x, P, nis in results[1:]:
        np.testing.assert_array_equal(x, results[0][0])
        np.testing.assert_array_equal(P, results[0][1])
        assert nis == results[0][2]
    f, _ = _diag_state_filter()
    with pytest.raises(ValueError, match="camera_p_world.*inf"):
        f.update(np.array([1.0, np.inf, 1.0]))
    with pytest.raises(ValueError, match=r"camera_p_world.*shape \(4,\)"):
        f.update(np.zeros(4))
    with pytest.raises(ValueError, match="odom.p_odom.*nan"):
        f.update(None, AnchorOdometry(np.array([0.0, np.nan, 0.0]), np.zeros(3), 0.0))
    assert f.update(np.array([1.0, 2.0, 1.0], dtype=np.float32)) == "camera"  # converted, not rejected


def test_state_accessors_are_copies_and_set_state_does_not_alias() -> None:
    f, x0 = _diag_state_filter()
    x_in = x0.copy()
    P_in = np.eye(11) * 0.01
    f.set_state(x_in, P_in)
    x_in[:] = 99.0
    P_in[:] = 99.0
    np.testing.assert_array_equal(f.x, x0)
    np.testing.assert_array_equal(f.P, np.eye(11) * 0.01)
    x_out = f.x
    f.predict(0.1)
    f.update([1.0, 2.0, 1.0])
    np.testing.assert_array_equal(x_out, x0)  # earlier copies are not updated in place
    assert f.yaw_world == pytest.approx(yaw_world(f.x))
