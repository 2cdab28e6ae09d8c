"""The pipelined simulated loop: commands one control period late, the physics beside the stack, and the
same run bit for bit whether the physics runs on its own thread or not."""

from __future__ import annotations

import numpy as np
import pytest

from flyanchor.mission.pipelined_rig import PipelinedSimRig
from flyanchor.sim.world import SimWorld

pytestmark = pytest.mark.slow  # whole missions, real UDP links or long simulations: `make test-fast` skips them

PERIOD_S = 1.0 / 30.0


def _fly(parallel: bool, seconds: float = 1.5, render_ahead: bool = True) -> dict[str, list]:
    """Four drones take off and are steered from their own odometry; every reading the stack gets, the
    world's final truth and how many frames had been rendered ahead (``ahead``)."""
    world = SimWorld("four_frames", seed=3)
    rig = PipelinedSimRig(world, PERIOD_S, parallel=parallel, render_ahead=render_ahead)
    log: dict[str, list] = {"odom": [], "winch": [], "pose": [], "rgb": [], "depth": [], "qpos": [], "wires": []}
    try:
        rig.set_helipads(True)
        for w in rig.winches:
            w.command_length(2.0, 0.242)
        rig.wait(0.5)
        for d in rig.drones:
            d.takeoff()
        for _ in range(int(seconds / PERIOD_S)):
            rig.wait(PERIOD_S)
            frame = rig.camera.read()
            if frame is not None:
                log["rgb"].append(frame.rgb.copy())
                log["depth"].append(frame.depth_m.copy())
            log["pose"].append(rig.T_world_cubix())
            for i, d in enumerate(rig.drones):
                o = d.odometry()
                log["odom"].append(np.concatenate([o.p_odom, o.v_odom, [o.yaw_odom]]))
                if d.is_flying:
                    d.send_rc(int(np.clip(-40 * o.v_odom[1], -100, 100)), 20 if i % 2 else -20, 10, 0)
            log["winch"].append([(w.read().paid_out_m, w.read().tension_n) for w in rig.winches])
        rig.close()
        log["ahead"] = [rig.frames_rendered_ahead]
        log["qpos"].append(world.data.qpos.copy())
        log["wires"] += [w.nodes_world for w in world.wires]
    finally:
        rig.close()
        world.close()
    return log


@pytest.fixture(scope="module")
def runs() -> dict[str, dict[str, list]]:
    return {"parallel": _fly(True), "serial": _fly(False), "parallel again": _fly(True),
            "rendered at the read": _fly(True, render_ahead=False)}


@pytest.mark.parametrize("other", ["serial", "parallel again", "rendered at the read"])
def test_the_physics_beside_the_stack_gives_the_same_run_bit_for_bit(runs: dict, other: str) -> None:
    a, b = runs["parallel"], runs[other]
    assert len(a["rgb"]) >= 40  # every 30 Hz frame was taken
    # the images were rendered ahead beside the physics, but for the first two reads (the first tells the
    # rig that frames are read, while the next period already runs); the serial and control runs render at the read
    assert a["ahead"] == [len(a["rgb"]) - 2]
    assert b["ahead"] == (a["ahead"] if other == "parallel again" else [0])  # serial: rendered at the read
    for key in a:
        if key == "ahead":
            continue
        assert len(a[key]) == len(b[key]), key
        for x, y in zip(a[key], b[key]):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=key)


def test_commands_act_one_period_late_while_a_drone_flies_and_at_once_otherwise() -> None:
    """While no drone's motors run, a command given at snapshot time s acts at s (the physics waits for
    the stack); from a snapshot with a drone in the air it acts at s + one period (the physics ran ahead)."""
    world = SimWorld("cliff", seed=0)
    rig = PipelinedSimRig(world, PERIOD_S, parallel=True)
    acted: list[float] = []
    try:
        rig.set_helipads(True)
        rig.wait(0.5)
        assert not rig.runs_ahead
        s = rig.time_s
        rig.command(lambda: acted.append(world.t))
        rig.drones[0].takeoff()
        rig.wait(PERIOD_S)
        assert acted == [pytest.approx(s, abs=1e-12)] and rig.drones[0].is_flying and rig.runs_ahead
        s = rig.time_s
        rig.command(lambda: acted.append(world.t))
        rig.wait(PERIOD_S)
        assert acted[1] == pytest.approx(s + rig.lookahead_steps * world.dt, abs=1e-12)
    finally:
        rig.close()
        world.close()


def test_commands_act_one_control_period_after_the_readings() -> None:
    """A take-off given at snapshot time s is queued (the readings still say landed) and takes effect
    when the next wait starts, where the next snapshot sees it; the physics then runs one period ahead."""
    world = SimWorld("cliff", seed=0)
    rig = PipelinedSimRig(world, PERIOD_S, parallel=True)
    try:
        rig.set_helipads(True)
        rig.wait(1.0)
        link = rig.drones[0]
        assert not link.is_flying
        link.takeoff()
        assert not link.is_flying  # queued, not applied
        rig.wait(PERIOD_S)  # the take-off took effect at the start of this period
        assert link.is_flying
        t_cmd = rig.time_s
        with pytest.raises(ValueError, match="at least one control period"):
            rig.wait(0.5 * PERIOD_S)
        z0 = link.odometry().p_odom[2]
        rig.wait(0.5)
        assert link.odometry().p_odom[2] > z0 + 0.1  # it climbs
        assert rig.time_s == pytest.approx(t_cmd + 0.5, abs=world.dt)
        rig.sync()
        assert world.t == pytest.approx(rig.time_s + rig.lookahead_steps * world.dt, abs=1e-9)  # the physics is one period ahead
    finally:
        rig.close()
        world.close()


def test_a_safe_stop_drops_the_queued_commands_and_lands_at_once() -> None:
    world = SimWorld("cliff", seed=0)
    rig = PipelinedSimRig(world, PERIOD_S, parallel=True)
    try:
        rig.set_helipads(True)
        rig.wait(1.0)
        rig.drones[0].takeoff()
        rig.wait(1.0)
        assert rig.drones[0].is_flying
        rig.winches[0].command_length(3.0, 0.242)
        rig.safe_stop()
        assert world.drones[0].mode == "landing"  # at once, not a period later
        rig.drones[0].send_rc(0, 50, 0, 0)
        rig.wait(3.0)
        assert not rig.drones[0].is_flying
        assert rig.winches[0].read().paid_out_m < 3.0 - 0.5  # the queued pay-out never ran
    finally:
        rig.close()
        world.close()


def test_with_the_camera_slower_than_the_control_rate_the_frames_are_rendered_ahead_too() -> None:
    """D455 at 10 Hz, the stack at 30 Hz reading every period: every frame but the first is rendered
    ahead (the periods without a due frame do not count as frames left unread), and the frames equal
    those rendered at the read."""
    frames = {}
    for ahead in (True, False):
        world = SimWorld("cliff", seed=1, camera_rate_hz=10.0)
        rig = PipelinedSimRig(world, PERIOD_S, parallel=True, render_ahead=ahead)
        try:
            got = []
            for _ in range(30):
                rig.wait(PERIOD_S)
                frame = rig.camera.read()
                if frame is not None:
                    got.append((frame.timestamp_s, frame.rgb.copy(), frame.depth_m.copy()))
            frames[ahead] = (got, rig.frames_rendered_ahead)
        finally:
            rig.close()
            world.close()
    (a, n_ahead), (b, n_read) = frames[True], frames[False]
    assert len(a) == len(b) >= 9 and n_ahead == len(a) - 1 and n_read == 0
    for (ta, ra, da), (tb, rb, db) in zip(a, b):
        assert ta == tb
        np.testing.assert_array_equal(ra, rb)
        np.testing.assert_array_equal(da, db)
