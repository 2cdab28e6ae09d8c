"""SimWorld integration: the stack-facing sensors and commands of a MuJoCo scene, against its truth."""

import numpy as np
import pytest

from flyanchor.frames import invert_transform
from flyanchor.sim.world import SimWorld, SimWorldConfig

pytestmark = pytest.mark.slow  # whole missions, real UDP links or long simulations: `make test-fast` skips them


@pytest.fixture(scope="module")
def world() -> SimWorld:
    w = SimWorld("cliff", seed=2, config=SimWorldConfig(wire_every=2), width=424, height=240)
    yield w
    w.close()


def test_sensors_are_noisy_views_of_the_truth(world: SimWorld) -> None:
    world.advance(0.2)
    T_est = world.cubix_pose_t265()
    T_true = world.truth.T_world_cubix()
    assert np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]) < 0.03
    assert not np.allclose(T_est, T_true)  # the stack never gets the exact pose
    frame = None
    for _ in range(100):
        world.step()
        frame = world.camera_frame()
        if frame is not None:
            break
    assert frame is not None and frame.rgb.shape == (240, 424, 3) and frame.depth_m.shape == (240, 424)
    valid = frame.depth_m[frame.depth_m > 0]
    assert valid.size > 1000 and valid.min() >= 0.4 and valid.max() <= 6.0
    dT = invert_transform(world.truth.T_world_camera()) @ frame.T_world_camera
    assert np.linalg.norm(dT[:3, 3]) < 0.03  # camera pose built on the T265 estimate, close to truth


def test_take_off_releases_the_dock_and_the_wire_holds_the_drone_back(world: SimWorld) -> None:
    paid = 0.7
    world.winch_command(0, paid)
    world.set_helipads(True)
    world.advance(1.0)
    assert world.takeoff(0)
    p0 = world.truth.p_world_drone(0)
    max_dist, max_z = 0.0, -np.inf
    for _ in range(int(4.0 / world.dt)):
        world.step()
        d = float(np.linalg.norm(world.data.site_xpos[world.index.anchor_site_ids[0]] - world._p_exit(0)))
        max_dist = max(max_dist, d)
        max_z = max(max_z, float(world.truth.p_world_drone(0)[2]))
    assert max_z > p0[2] + 0.1  # it flew
    assert max_z < p0[2] + 0.9 - 0.1  # but not to its take-off height: the wire held it back
    assert max_dist <= world.winch_reading(0).paid_out_m * 1.02 + 0.02  # never past the paid-out wire
    odom = world.drone_odometry(0)
    assert odom.p_odom.shape == (3,) and np.isfinite(odom.yaw_odom)
    world.safe_stop()
    assert world.drones[0].mode in ("landing", "landed")


def test_djitellopy_flies_a_simulated_drone_over_udp() -> None:
    import threading

    from djitellopy import Tello

    from flyanchor.sim.tello_sdk import prepare_djitellopy_loopback

    prepare_djitellopy_loopback()
    w = SimWorld("cliff", seed=4, config=SimWorldConfig(), width=212, height=120)
    stop = threading.Event()
    try:
        (host,) = w.serve_udp(first_host=40)
        w.winch_command(0, 2.5)
        w.set_helipads(True)
        w.advance(1.0)
        z0 = float(w.truth.p_world_drone(0)[2])
        stepper = threading.Thread(target=w.run_realtime, args=(60.0,), kwargs={"stop": stop.is_set}, daemon=True)
        stepper.start()
        tello = Tello(host=host)
        tello.connect()
        assert 0 < tello.get_battery() <= 100
        tello.takeoff()
        assert w.drones[0].mode == "flying"
        assert float(w.truth.p_world_drone(0)[2]) > z0 + 0.5  # it really climbed, undocked from the pad
        tello.send_rc_control(0, 0, 0, 0)
        tello.land()
        assert w.drones[0].mode in ("landed", "landing")
        tello.end()  # while the emulator still answers (DJITelloPy's __del__ would try again later)
    finally:
        stop.set()
        w.close()


@pytest.mark.parametrize("scene", ["cliff", "tree", "four_frames"])
def test_wires_collide_with_every_target_bar_of_the_scene(scene: str) -> None:
    """Every target bar / branch of the scene is a capsule the wires collide with, at its true place."""
    from flyanchor.sim.scenario import target_capsules
    from flyanchor.sim.wire import Capsule

    w = SimWorld(scene, 0)
    try:
        caps = [o for o in w.wires[0].obstacles if isinstance(o, Capsule)]
        targets = target_capsules(w.scenario)
        assert targets
        for t in targets:
            mid = 0.5 * (np.array(t.p0_world) + np.array(t.p1_world))
            match = [c for c in caps if np.linalg.norm(0.5 * (c.p0_world + c.p1_world) - mid) < 1e-6]
            assert match, f"{t.name} is not a wire obstacle"
            assert match[0].radius_m == pytest.approx(t.radius_m)
    finally:
        w.close()


def _cliff_drone_held_by_a_short_wire() -> SimWorld:
    """cliff seed 5 with drone 0 in the air, climbing against its 0.7 m wire (held back by it)."""
    world = SimWorld("cliff", 5)
    world.winch_command(0, 0.7)
    world.set_helipads(True)
    world.advance(1.0)
    assert world.takeoff(0)
    world.advance(3.0)
    return world


def test_a_drone_with_its_motors_off_falls_on_its_wire_and_stays_within_it() -> None:
    """Motors off in the air: the drone falls (the rope solve carries it as the wire's end mass) and
    its body never gets further from the exit than the paid-out wire; nothing diverges."""
    world = _cliff_drone_held_by_a_short_wire()
    try:
        z0 = float(world.truth.p_world_drone(0)[2])
        world.drones[0].emergency()
        max_dist, z_after = 0.0, []
        for k in range(int(2.0 / world.dt)):
            world.step()
            p = world.data.site_xpos[world.index.anchor_site_ids[0]]
            assert np.all(np.isfinite(p))
            max_dist = max(max_dist, float(np.linalg.norm(p - world._p_exit(0))))
            if k == int(0.2 / world.dt):
                z_after.append(float(world.truth.p_world_drone(0)[2]))
        assert max_dist <= world.winch_reading(0).paid_out_m * 1.03 + 0.02
        assert z_after[0] < z0 - 0.05  # it fell
        assert world.truth.wire_tension_n(0) < 50.0
    finally:
        world.close()


def test_a_hanging_drone_that_reports_landed_stays_the_wires_end_mass() -> None:
    """A motors-off drone that hangs still on its wire is reported 'landed' by its Tello (it came to
    rest). It must stay in the rope solve as the wire's end mass: when it dropped out of it, the
    explicit coupling of a 92 g body on a short taut tail made four_frames' wires diverge."""
    world = _cliff_drone_held_by_a_short_wire()
    try:
        world.drones[0].emergency()
        world.step()
        world.drones[0]._mode = "landed"  # what its state machine reports once it hangs still
        assert world._hanging(0)
        for _ in range(int(0.5 / world.dt)):
            world.step()
            p = world.data.site_xpos[world.index.anchor_site_ids[0]]
            assert np.all(np.isfinite(p)) and world.truth.wire_tension_n(0) < 50.0
            if world._hanging(0):
                assert float(np.linalg.norm(p - world.wires[0].p_world_anchor)) < 0.01  # the body is the wire's end
    finally:
        world.close()


@pytest.mark.parametrize("tension", [float("nan"), 5.0e4])
def test_a_diverged_wire_stops_the_world_with_an_error_that_names_it(tension: float) -> None:
    """A wire whose solve blew up (tension NaN, or far beyond anything a winch can pull) must stop the
    run with SimulationDiverged naming the wire and the time, not a validator message in the winch."""
    from flyanchor.sim.world import SimulationDiverged

    w = SimWorld("cliff", seed=0, config=SimWorldConfig(wire_every=2), width=160, height=120)
    try:
        w.advance(0.05)
        w.wires[0].tension_at_exit_n = tension
        with pytest.raises(SimulationDiverged, match=r"wire 0 tension (nan|50000\.0)"):
            for _ in range(4):
                w.step()
    finally:
        w.close()


def test_the_wires_drawn_are_those_in_view_and_the_image_is_as_with_every_segment() -> None:
    """Wire segments outside the D455's frustum are not drawn: the RGB-D frame equals the one with every
    segment drawn (bit for bit), the wires are in it, and the scene holds fewer geoms."""
    import mujoco

    from flyanchor.sim.scenario import DepthNoiseSpec

    w = SimWorld("four_frames", seed=0, config=SimWorldConfig(wire_render_merge_m=0.0))
    try:
        w.camera.noise = DepthNoiseSpec(enabled=False, min_range_m=0.0, max_range_m=50.0)
        w.set_helipads(True)
        for i in range(len(w.drones)):
            w.winch_command(i, 3.0)
        w.advance(1.0)
        for i in range(len(w.drones)):
            w.takeoff(i)
        w.set_pan_tilt(0.7, -0.5)  # down at the front-left drones and their wires
        w.advance(2.0)
        rgba = np.array([0.85, 0.85, 0.8, 1.0], dtype=np.float32)

        def every_segment(scene: mujoco.MjvScene) -> None:
            for wire in w.wires:
                x = wire.nodes_world
                for k in range(len(x) - 1):
                    g = scene.geoms[scene.ngeom]
                    mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3), np.zeros(9), rgba)
                    mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_CAPSULE, w.config.wire_render_radius_m, x[k], x[k + 1])
                    scene.ngeom += 1

        cam = w.camera
        n_segments = sum(wire.n_nodes - 1 for wire in w.wires)
        drawn = cam.render(w.data)
        n_drawn = cam._scene.ngeom - w.model.ngeom
        cam.scene_hook = every_segment
        ref = cam.render(w.data)
        cam.scene_hook = None
        bare = cam.render(w.data)
        np.testing.assert_array_equal(drawn.rgb, ref.rgb)
        np.testing.assert_array_equal(drawn.depth_m, ref.depth_m)
        assert (drawn.rgb != bare.rgb).any(axis=-1).sum() > 200  # the wires are in the image
        assert 0 < n_drawn < n_segments / 2
    finally:
        w.close()
