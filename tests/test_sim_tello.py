"""Tello EDU anchor model in MuJoCo: rc tracking, take-off/landing, emergency, watchdog, VO statistics,
external forces, validation. Each test builds its own small model (ground plane + free-body drones)."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from pydantic import ValidationError

from flyanchor.frames import wrap_angle, yaw_matrix
from flyanchor.sim.tello import TELLO_SIZE_M, TelloDrone, TelloParams, tello_mjcf

Z0 = TELLO_SIZE_M[2] / 2  # body origin height when resting on the ground [m]


def make_world(yaw_world_rad: float = 0.0, params: TelloParams | None = None, seed: int = 0,
               dt_s: float = 0.002, pos_xy: tuple[float, float] = (0.3, -0.2)):
    """(model, data, drone) for one drone on a ground plane."""
    xml = (
        f'<mujoco><option timestep="{dt_s}"/><worldbody>'
        '<geom name="ground" type="plane" size="30 30 0.1"/>'
        f"{tello_mjcf('tello', (pos_xy[0], pos_xy[1], Z0), yaw_world_rad, params)}"
        "</worldbody></mujoco>"
    )
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    drone = TelloDrone(model, data, "tello", params, np.random.default_rng(seed))
    return model, data, drone


def run(model, data, drone: TelloDrone, seconds: float, each=None) -> None:
    """Step drone + physics for ``seconds`` of simulated time (bounded count)."""
    dt = model.opt.timestep
    for _ in range(int(round(seconds / dt))):
        drone.step(dt)
        mujoco.mj_step(model, data)
        if each is not None:
            each()


def take_off(model, data, drone) -> None:
    assert drone.takeoff()
    run(model, data, drone, 4.0)
    assert drone.mode == "flying"


def test_params_are_validated_frozen_and_closed():
    p = TelloParams()
    assert p.total_mass_kg == pytest.approx(0.092)
    with pytest.raises(ValidationError, match="max_sped"):
        TelloParams(max_sped=3.0)
    with pytest.raises(ValidationError):
        p.tau_velocity_s = 1.0  # frozen
    with pytest.raises(ValidationError, match="takeoff_height_m"):
        TelloParams(takeoff_height_m=5.0)
    with pytest.raises(ValidationError, match="auto_land_battery_pct"):
        TelloParams(auto_land_battery_pct=20.0, min_takeoff_battery_pct=10.0)


def test_mjcf_body_has_tello_mass_and_constructor_checks_body():
    model, data, drone = make_world()
    assert drone.mass_kg == pytest.approx(0.092, abs=1e-9)
    with pytest.raises(ValueError, match="nope"):
        TelloDrone(model, data, "nope")
    with pytest.raises(ValueError, match="free joint"):
        TelloDrone(model, data, "tello_anchor")


@pytest.mark.parametrize("yaw_deg", [0.0, 40.0, -120.0])
def test_constant_rc_reaches_configured_speed_along_yawed_body_axes(yaw_deg):
    params = TelloParams(v_at_rc100_mps=1.2, vz_at_rc100_mps=0.8, vo_velocity_noise_mps=0.0)
    yaw = math.radians(yaw_deg)
    model, data, drone = make_world(yaw, params)
    take_off(model, data, drone)
    a, b, c = 30, 60, 25
    drone.rc(a, b, c, 0)
    run(model, data, drone, 2.5)  # 10 time constants
    _, v_world, yaw_now = drone.truth()
    v_expected_world = yaw_matrix(yaw) @ np.array([1.2 * b / 100, -1.2 * a / 100, 0.8 * c / 100])
    assert abs(wrap_angle(yaw_now - yaw)) < math.radians(1.0)
    speed, speed_expected = np.linalg.norm(v_world), np.linalg.norm(v_expected_world)
    assert abs(speed - speed_expected) < 0.05 * speed_expected
    cos_angle = v_world @ v_expected_world / (speed * speed_expected)
    assert cos_angle > math.cos(math.radians(3.0))
    # the odometry reports the same velocity in the odom frame (heading at take-off)
    _, v_odom, _ = drone.odometry()
    np.testing.assert_allclose(v_odom, yaw_matrix(-yaw) @ v_world, atol=1e-9)
    # first-order lag: after one time constant about 63 % of the step (from hover)
    model, data, drone = make_world(yaw, params)
    take_off(model, data, drone)
    drone.rc(0, 100, 0, 0)
    run(model, data, drone, params.tau_velocity_s)
    frac = np.linalg.norm(drone.truth()[1][:2]) / 1.2
    assert 0.5 < frac < 0.75


def test_yaw_rate_follows_rc_clockwise():
    params = TelloParams(yaw_rate_at_rc100_rps=math.radians(90.0))
    model, data, drone = make_world(0.3, params)
    take_off(model, data, drone)
    drone.rc(0, 0, 0, 50)  # clockwise = negative about world +z
    run(model, data, drone, 1.0)
    y0 = drone.truth()[2]
    run(model, data, drone, 1.0)
    rate = wrap_angle(drone.truth()[2] - y0) / 1.0
    assert rate == pytest.approx(-math.radians(45.0), rel=0.05)
    assert drone.state_fields()["yaw"] > 0  # SDK yaw is clockwise positive


def test_takeoff_reaches_height_and_land_returns_to_ground():
    model, data, drone = make_world(0.5)
    p0, _, _ = drone.truth()
    assert drone.mode == "landed" and not drone.land()
    take_off(model, data, drone)
    p, v, _ = drone.truth()
    assert p[2] - p0[2] == pytest.approx(0.9, abs=0.04)
    assert np.linalg.norm(p[:2] - p0[:2]) < 0.01 and np.linalg.norm(v) < 0.05
    fields = drone.state_fields()
    assert fields["h"] == 90 and 80 <= fields["tof"] <= 100 and fields["agz"] == pytest.approx(-1000, abs=30)
    assert not drone.takeoff()  # already flying
    assert drone.land()
    run(model, data, drone, 4.0)
    assert drone.mode == "landed"
    p, v, _ = drone.truth()
    assert p[2] == pytest.approx(Z0, abs=0.005) and np.linalg.norm(v) < 0.01
    assert drone.state_fields()["h"] == 0
    assert np.allclose(data.xfrc_applied[drone.body_id], 0.0)  # motors off


def test_emergency_cuts_motors_and_the_drone_falls():
    model, data, drone = make_world()
    take_off(model, data, drone)
    z_hover = drone.truth()[0][2]
    drone.emergency()
    run(model, data, drone, 0.3)
    assert drone.mode == "emergency"
    assert np.allclose(data.xfrc_applied[drone.body_id], 0.0)
    drop = z_hover - drone.truth()[0][2]
    assert drop == pytest.approx(0.5 * 9.81 * 0.3**2, rel=0.1)  # free fall
    run(model, data, drone, 2.5)
    assert drone.mode == "landed" and drone.truth()[0][2] < 0.05


def test_auto_land_after_15_s_without_command_in_simulated_time():
    params = TelloParams(command_timeout_s=15.0)
    model, data, drone = make_world(params=params, dt_s=0.005)
    take_off(model, data, drone)
    t_cmd = drone.last_command_time_s
    drone.rc(0, 0, 0, 0)  # a command: restarts the 15 s
    t_cmd = drone.last_command_time_s
    run(model, data, drone, 14.5 - (drone.sim_time_s - t_cmd))
    assert drone.mode == "flying"
    run(model, data, drone, 1.0)
    assert drone.mode == "landing"
    assert any("auto-land" in text for _, text in drone.events)
    run(model, data, drone, 4.0)
    assert drone.mode == "landed"
    # a command stream keeps it flying
    take_off(model, data, drone)
    for _ in range(6):
        drone.rc(0, 0, 0, 0)
        run(model, data, drone, 5.0)
    assert drone.mode == "flying"


def test_low_battery_refuses_takeoff():
    model, data, drone = make_world(params=TelloParams(battery_initial_pct=8.0))
    assert not drone.takeoff()
    assert drone.mode == "landed"
    assert drone.state_fields()["bat"] == 8


def test_battery_drains_faster_when_flying():
    params = TelloParams(battery_drain_flying_pct_per_s=0.5, battery_drain_idle_pct_per_s=0.01)
    model, data, drone = make_world(params=params, dt_s=0.005)
    run(model, data, drone, 2.0)
    assert drone.battery_pct == pytest.approx(100.0 - 0.02, abs=1e-6)
    take_off(model, data, drone)
    b0 = drone.battery_pct
    run(model, data, drone, 2.0)
    assert b0 - drone.battery_pct == pytest.approx(1.0, abs=1e-6)


def test_odometry_is_in_the_takeoff_frame():
    params = TelloParams(vo_drift_mps_per_sqrt_s=0.0, vo_yaw_drift_rad_per_sqrt_s=0.0, vo_yaw_noise_rad=0.0)
    yaw0 = math.radians(70.0)
    model, data, drone = make_world(yaw0, params, pos_xy=(2.0, -1.0))
    p_start, _, _ = drone.truth()
    assert drone.takeoff()
    p_odom, _, yaw_odom = drone.odometry()
    np.testing.assert_allclose(p_odom, 0.0, atol=1e-9)
    assert yaw_odom == pytest.approx(0.0, abs=1e-9)
    run(model, data, drone, 3.0)
    drone.rc(0, 50, 0, 30)
    run(model, data, drone, 2.0)
    p_world, _, yaw_world = drone.truth()
    p_odom, _, yaw_odom = drone.odometry()
    phi = -yaw0
    np.testing.assert_allclose(p_odom, yaw_matrix(phi) @ p_world - yaw_matrix(phi) @ p_start, atol=1e-9)
    assert wrap_angle(yaw_odom - (yaw_world + phi)) == pytest.approx(0.0, abs=1e-9)
    origin, yaw_takeoff = drone.odom_origin_world()
    np.testing.assert_allclose(origin, p_start)
    assert yaw_takeoff == pytest.approx(yaw0, abs=1e-6)


def test_vo_drift_variance_grows_as_sigma_squared_t():
    sigma = 0.02
    params = TelloParams(vo_drift_mps_per_sqrt_s=sigma)
    model, data, _ = make_world(params=params, dt_s=0.01)
    ends_a, ends_b = [], []
    for seed in range(60):
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        drone = TelloDrone(model, data, "tello", params, np.random.default_rng(1000 + seed))
        drone.takeoff()
        run(model, data, drone, 1.5)
        ends_a.append(drone.vo_drift()[0])
        run(model, data, drone, 1.5)
        ends_b.append(drone.vo_drift()[0])
        p_world, _, _ = drone.truth()
        p0, yaw0 = drone.odom_origin_world()
        T = yaw_matrix(-yaw0)
        np.testing.assert_allclose(drone.odometry()[0] - (T @ p_world - T @ p0), ends_b[-1], atol=1e-9)
    for t, ends in ((1.5, ends_a), (3.0, ends_b)):
        arr = np.array(ends)  # (60, 3)
        var = float(np.mean(arr**2))  # zero-mean random walk, pooled over axes
        assert var == pytest.approx(sigma**2 * t, rel=0.3), t
        assert abs(float(arr.mean())) < 4 * sigma * math.sqrt(t / arr.size)


def test_velocity_and_yaw_noise_have_configured_std():
    params = TelloParams(vo_velocity_noise_mps=0.03, vo_yaw_noise_rad=0.01)
    model, data, drone = make_world(params=params)
    run(model, data, drone, 0.2)  # at rest on the ground
    samples = [drone.odometry() for _ in range(3000)]
    v = np.array([s[1] for s in samples])
    yaw = np.array([s[2] for s in samples])
    assert np.std(v, axis=0) == pytest.approx([0.03] * 3, rel=0.08)
    assert np.abs(v.mean(axis=0)).max() < 0.003
    assert np.std(yaw) == pytest.approx(0.01, rel=0.08)


def test_external_force_on_the_anchor_moves_the_drone_physically():
    params = TelloParams(vo_velocity_noise_mps=0.0)
    model, data, drone = make_world(params=params)
    take_off(model, data, drone)
    anchor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "tello_anchor")
    p0, _, _ = drone.truth()
    # a taut "wire" pulls harder than the drone's tilt-limited horizontal force (≈ 0.42 N)
    positions, speeds = [], []

    def pull():
        data.xfrc_applied[anchor, :3] = [0.8, 0.0, 0.0]
        positions.append(data.qpos[:3].copy())
        speeds.append(float(np.linalg.norm(data.qvel[:3])))

    run(model, data, drone, 1.0, each=pull)
    p1, v1, _ = drone.truth()
    assert p1[0] - p0[0] > 0.3 and v1[0] > 0.3
    assert data.xfrc_applied[drone.body_id, 0] < -0.3  # the controller pulls back, saturated
    # continuous motion (no teleport): each step moves by what the velocity integrates to
    steps = np.linalg.norm(np.diff(np.array(positions), axis=0), axis=1)
    assert np.all(steps <= np.array(speeds[1:]) * model.opt.timestep * 1.01 + 1e-9)


def test_constant_wire_weight_sags_then_the_height_is_held():
    model, data, drone = make_world(params=TelloParams(vo_velocity_noise_mps=0.0))
    take_off(model, data, drone)
    anchor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "tello_anchor")
    z_ref = drone.truth()[0][2]
    data.xfrc_applied[anchor, :3] = [0.0, 0.0, -0.05]  # ≈ 5 g of hanging wire
    heights = []
    run(model, data, drone, 8.0, each=lambda: heights.append(float(data.qpos[2])))
    sag = z_ref - min(heights)
    assert sag > 0.03
    assert abs(heights[-1] - z_ref) < 0.25 * sag
    assert drone.mode == "flying"


def test_rc_validation_names_the_channel_and_value_and_changes_nothing():
    model, data, drone = make_world()
    drone.rc(10, 20, 30, 40)
    with pytest.raises(ValueError, match=r"b \(forward\).*150"):
        drone.rc(0, 150, 0, 0)
    with pytest.raises(ValueError, match=r"d \(clockwise yaw\).*2\.5"):
        drone.rc(0, 0, 0, 2.5)
    with pytest.raises(ValueError, match=r"a \(right\).*True"):
        drone.rc(True, 0, 0, 0)
    with pytest.raises(ValueError, match=r"c \(up\).*-101"):
        drone.rc(0, 0, -101, 0)
    assert drone.rc_setpoint == (10, 20, 30, 40)
    drone.rc(np.int64(-100), 100, 0, 0)
    assert drone.rc_setpoint == (-100, 100, 0, 0)


def test_state_fields_use_sdk_units():
    params = TelloParams(vo_velocity_noise_mps=0.0, vo_yaw_noise_rad=0.0, vo_yaw_drift_rad_per_sqrt_s=0.0)
    model, data, drone = make_world(0.4, params)
    take_off(model, data, drone)
    drone.rc(-50, 70, 0, 0)  # left 0.5 m/s, forward 0.7 m/s
    run(model, data, drone, 2.5)
    f = drone.state_fields()
    assert set(f) == {"pitch", "roll", "yaw", "vgx", "vgy", "vgz", "templ", "temph", "tof", "h", "bat", "baro",
                      "time", "agx", "agy", "agz"}
    assert (f["vgx"], f["vgy"], f["vgz"]) == (7, -5, 0)  # dm/s, forward/right/down of the take-off heading
    assert f["yaw"] == 0 and f["h"] == 90 and f["time"] >= 4
    assert f["baro"] == pytest.approx(100.0 + drone.truth()[0][2], abs=0.3)
