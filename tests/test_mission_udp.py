"""`--link udp`: the simulated rig with its drones flown through DJITelloPy (unmodified) and the real
TelloLink over loopback UDP to the Tello SDK 2.0 emulator (:mod:`flyanchor.mission.udp_rig`).

A short flight of the cliff scene's drone through the link (take-off, rc forward, odometry against
the simulator's truth, safe stop = landing through the link), the link choice, and that the sockets
are released. Loopback addresses 127.0.0.7x and state port 2887x are this file's own; DJITelloPy may
already hold 8890 in this process (other test modules call prepare_djitellopy_loopback()).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import djitellopy  # noqa: F401  (a main dependency: a missing install must fail, not skip)

from flyanchor.hardware.tello import TelloLink
from flyanchor.mission.simrun import LinkNotAvailable, check_link
from flyanchor.mission.udp_rig import UdpSimRig
from flyanchor.sim.world import SimWorld

pytestmark = pytest.mark.slow  # whole missions, real UDP links or long simulations: `make test-fast` skips them


def _odom_truth(world: SimWorld, i: int) -> np.ndarray:
    """Drone ``i``'s true position in its odom frame (take-off point and heading) [m]."""
    p, _v, _yaw = world.drones[i].truth()
    p0, yaw0 = world.drones[i].odom_origin_world()
    c, s = math.cos(yaw0), math.sin(yaw0)
    d = p - p0
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]])


def _prepare_takeoff(rig: UdpSimRig) -> None:
    """As the mission does before a take-off: helipads out, wire paid out (it goes on paying out while flying)."""
    rig.set_helipads(True)
    winch = rig.winches[0]
    start = winch.read().paid_out_m
    winch.command_length(start + 2.5, 0.242)
    while winch.read().paid_out_m < start + 1.0:
        rig.wait(0.1)


def test_udp_rig_flies_the_drone_through_djitellopy_and_lands_it_on_safe_stop() -> None:
    world = SimWorld("cliff", 3)
    try:
        # a generous sync time-out: the synchronisation never gives up here, even on a loaded machine
        with UdpSimRig(world, first_host=71, state_port=28871, sync_timeout_s=5.0) as rig:
            assert [s.host for s in world.servers] == [f"127.0.0.{71 + i}" for i in range(len(world.drones))]
            link = rig.drones[0]
            assert isinstance(link, TelloLink) and link.address == "127.0.0.71"
            assert world.drones[0].mode == "landed" and not link.is_flying

            _prepare_takeoff(rig)
            t0 = rig.time_s
            link.takeoff()  # blocks until the emulator replies ok; the rig steps the world meanwhile
            assert link.is_flying and world.drones[0].mode == "flying"
            assert rig.time_s - t0 > 0.5  # the climb took simulated time
            rig.wait(0.5)
            p_start = link.odometry().p_odom
            truth_start = _odom_truth(world, 0)
            assert p_start[2] == pytest.approx(truth_start[2], abs=0.15)  # climbed ≈ 0.9 m, seen through the link
            assert truth_start[2] > 0.6

            t1 = rig.time_s
            while rig.time_s - t1 < 1.5:  # forward at rc 50 (≈ 0.5 m/s), the stack's 30 Hz
                link.send_rc(0, 50, 0, 0)
                rig.wait(1 / 30)
                assert world.drones[0].rc_setpoint == (0, 50, 0, 0)  # applied before the world stepped on
            link.send_rc(0, 0, 0, 0)
            rig.wait(0.5)
            odom = link.odometry()
            truth = _odom_truth(world, 0)
            moved_link, moved_truth = odom.p_odom - p_start, truth - truth_start
            assert moved_truth[0] > 0.4  # it flew forward
            assert moved_link[0] == pytest.approx(moved_truth[0], abs=0.15)  # the link's odometry agrees
            assert abs(moved_link[1] - moved_truth[1]) < 0.15 and abs(moved_truth[1]) < 0.15
            assert link.states_received >= 20 and link.rc_sent > 0  # state stream and rc stream over UDP

            rig.safe_stop()  # lands through the link (DJITelloPy 'land', ok once down)
            assert not link.is_flying and world.drones[0].mode == "landed" and not rig.errors
            assert ("land", "ok") in link.log
            server = world.servers[0]
            assert any(cmd == "land" and reply == "ok" for cmd, reply in server.log)
            assert any(cmd.startswith("rc 0 50 0 0") for cmd, _ in server.log)
        # closed: emulators and links released, the addresses and the state port free again
        assert world.servers == [] and not server.running
    finally:
        world.close()
    world2 = SimWorld("cliff", 3)
    try:
        with UdpSimRig(world2, first_host=71, state_port=28871) as rig2:
            assert rig2.drones[0].state() is not None
    finally:
        world2.close()


def test_udp_link_is_accepted_and_unknown_links_are_refused() -> None:
    assert check_link("udp") == "udp" and check_link("sim") == "sim"
    with pytest.raises(ValueError, match="'carrier-pigeon'"):
        check_link("carrier-pigeon")
    assert issubclass(LinkNotAvailable, ValueError)


def test_udp_rig_closes_its_servers_when_a_link_cannot_connect() -> None:
    world = SimWorld("cliff", 0)
    try:
        with pytest.raises(ValueError, match="first_host"):
            UdpSimRig(world, first_host=1)
        # a bad link option fails while building the links: the servers already started are closed again
        with pytest.raises(ValueError, match="rc_rate_hz"):
            UdpSimRig(world, first_host=75, state_port=28875, link_options={"rc_rate_hz": 5.0})
        assert world.servers == []
    finally:
        world.close()


def test_a_take_off_interrupted_by_ctrl_c_ends_and_safe_stop_lands_through_the_link() -> None:
    world = SimWorld("cliff", 4)
    try:
        with UdpSimRig(world, first_host=73, state_port=28873, sync_timeout_s=5.0) as rig:
            link = rig.drones[0]
            _prepare_takeoff(rig)
            t0 = rig.time_s

            def ctrl_c() -> None:  # Ctrl-C half a second into the climb, while takeoff() blocks
                if world.drones[0].mode == "taking_off" and rig.time_s - t0 > 0.5:
                    raise KeyboardInterrupt

            rig.on_wait.append(ctrl_c)
            with pytest.raises(KeyboardInterrupt):
                link.takeoff()
            rig.on_wait.remove(ctrl_c)
            assert world.drones[0].mode == "taking_off"
            rig.safe_stop()  # the take-off in flight ends first, then the drone lands through the link
            assert world.drones[0].mode == "landed" and not link.is_flying and not rig.errors
            assert [c for c in link.log if c[0] in ("takeoff", "land")] == [("takeoff", "ok"), ("land", "ok")]
    finally:
        world.close()


class _SeesNothing:
    """A detector that finds nothing: the scan fails at once (a short mission end to end)."""

    name = "sees-nothing"

    def detect(self, rgb):  # noqa: ANN001, ANN201
        return []


def test_run_simulated_mission_over_udp_reports_the_link_and_releases_the_sockets(tmp_path, monkeypatch) -> None:
    import json

    import flyanchor.mission.simrun as simrun
    from flyanchor.mission.runner import MissionConfig

    rigs: list[UdpSimRig] = []

    def build(world, link, sim_loop, period_s):  # noqa: ANN001, ANN202 - this file's own addresses instead of 127.0.0.2
        assert link == "udp"
        rigs.append(UdpSimRig(world, first_host=77, state_port=28877))
        return rigs[-1]

    monkeypatch.setattr(simrun, "_build_rig", build)
    mission = MissionConfig(scan_aims_cubix=[(2.0, 0.0, 1.4)], scan_frames_per_aim=3, head_settle_s=0.1)
    report = simrun.run_simulated_mission("cliff", 0, detector=lambda world: _SeesNothing(), link="udp", camera_rate_hz=10,
                                          out_dir=tmp_path, figures=False, mission_config=mission)
    assert report["link"] == "udp" and json.loads((tmp_path / "report.json").read_text())["link"] == "udp"
    assert report["failure"]["phase"] == "scan" and report["safe_state"]["all_down"]
    rig = rigs[0]
    assert rig.servers == [] and all(not link.receiving for link in rig.drones)  # closed at the end of the run
    world2 = SimWorld("cliff", 0)
    try:
        with UdpSimRig(world2, first_host=77, state_port=28877):  # addresses and state port free again
            pass
    finally:
        world2.close()
