"""TelloLink (through DJITelloPy, unmodified) against the simulator's Tello SDK emulator: connect,
take-off, rc stream, odometry against the simulated truth, landing, emergency, low-battery refusal,
command silence → auto-land, and malformed / foreign-address state packets dropped.

Each test has its own loopback drone address (127.0.0.2x) and its own state port; the physics runs
in a daemon thread at a few times real time (bounded in wall time), and the link integrates its
odometry on the simulator's clock.
"""

from __future__ import annotations

import math
import socket
import threading
import time

import mujoco
import numpy as np
import pytest

import djitellopy  # noqa: F401  (a main dependency: a missing install must fail, not skip)

from flyanchor.frames import yaw_matrix  # noqa: E402
from flyanchor.hardware.protocols import DroneLink, DroneLinkError, TakeoffRefused, check_drone_link  # noqa: E402
from flyanchor.hardware.tello import TelloLink, parse_state  # noqa: E402
from flyanchor.sim.tello import TELLO_SIZE_M, TelloDrone, TelloParams, tello_mjcf  # noqa: E402
from flyanchor.sim.tello_sdk import TelloSdkServer, format_state, prepare_djitellopy_loopback  # noqa: E402

pytestmark = pytest.mark.slow  # whole missions, real UDP links or long simulations: `make test-fast` skips them

# Before any Tello(): DJITelloPy's shared client socket must allow emulators on 127.0.0.N:8889.
prepare_djitellopy_loopback()


class PhysicsThread:
    """One Tello on a ground plane, stepped at ``rtf`` × real time by a daemon thread (≤ ``max_wall_s``)."""

    def __init__(self, params: TelloParams | None = None, rtf: float = 4.0, max_wall_s: float = 40.0,
                 yaw_rad: float = 0.4, dt_s: float = 0.002) -> None:
        xml = (f'<mujoco><option timestep="{dt_s}"/><worldbody><geom type="plane" size="30 30 0.1"/>'
               f'{tello_mjcf("t0", (0.5, -0.3, TELLO_SIZE_M[2] / 2), yaw_rad, params)}</worldbody></mujoco>')
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, self.data)
        self.drone = TelloDrone(self.model, self.data, "t0", params, np.random.default_rng(3))
        self.rtf, self.max_wall_s, self.dt_s = rtf, max_wall_s, dt_s
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        try:
            t0 = time.monotonic()
            n = 0
            while not self._stop.is_set() and time.monotonic() - t0 < self.max_wall_s:
                target = int((time.monotonic() - t0) * self.rtf / self.dt_s)
                for _ in range(min(target - n, 4000)):
                    self.drone.step(self.dt_s)
                    mujoco.mj_step(self.model, self.data)
                    n += 1
                time.sleep(0.001)
        except BaseException as exc:
            self.error = exc

    def sim_clock(self) -> float:
        return self.drone.sim_time_s

    def __enter__(self) -> "PhysicsThread":
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5.0)
        assert not self._thread.is_alive()
        if self.error is not None:
            raise self.error


def wait_until(pred, timeout_s: float, poll_s: float = 0.02) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(poll_s)
    return bool(pred())


def make_link(host: str, port: int, world: PhysicsThread, **kw) -> TelloLink:
    kw.setdefault("bind_host", "127.0.0.1")
    kw.setdefault("min_battery_pct", 20.0)
    kw.setdefault("command_timeout_s", 1.0)
    kw.setdefault("connect_timeout_s", 2.0)
    return TelloLink(host, state_port=port, clock=world.sim_clock, **kw)


def odom_truth(drone: TelloDrone) -> np.ndarray:
    """The drone's true position in its odom frame (origin and heading at take-off), without VO drift."""
    p_world, _, _ = drone.truth()
    p0, yaw0 = drone.odom_origin_world()
    return yaw_matrix(-yaw0) @ (p_world - p0)


def test_parse_state_accepts_the_emulator_format_and_rejects_malformed() -> None:
    fields = dict(pitch=1, roll=-2, yaw=30, vgx=5, vgy=-3, vgz=2, templ=45, temph=48, tof=80, h=90, bat=77,
                  baro=100.9, time=12, agx=1.0, agy=2.0, agz=-1000.0)
    st = parse_state(format_state(fields).encode())
    np.testing.assert_allclose(st.v_odom, [0.5, 0.3, -0.2])  # FRD dm/s → FLU m/s
    assert st.yaw_odom == pytest.approx(-math.radians(30)) and st.height_m == pytest.approx(0.9) and st.battery_pct == 77
    assert parse_state(b"mid:-1;x:0;y:0;z:0;mpry:0,0,0;" + format_state(fields).encode()).battery_pct == 77  # EDU pads
    good = format_state(fields)
    for bad, why in [(b"\xff\xfe\x00garbage", "ASCII"), (b"", "empty"), (b"ok", "end with"),
                     (good.replace("vgx:5", "vgx:abc").encode(), "vgx"), (good.replace("bat:77", "bat:250").encode(), "bat"),
                     (good.replace("yaw:30;", "").encode(), "yaw"), ((good.strip() + "bat:5;").encode(), "twice"),
                     (good.replace("h:90", "h:9.5").encode(), "integer"), (b"pitch:1;" * 200, "bytes"),
                     (good.replace("baro:100.90", "baro:nan").encode(), "baro"), (b"pitch::1;", "malformed")]:
        with pytest.raises(ValueError, match=why):
            parse_state(bad)


def test_constructor_validates_arguments() -> None:
    with pytest.raises(ValueError, match="rc_rate_hz"):
        TelloLink("127.0.0.20", rc_rate_hz=5)
    with pytest.raises(ValueError, match="IPv4"):
        TelloLink("tello.local")
    with pytest.raises(ValueError, match="not among the configured"):
        TelloLink("127.0.0.20", allowed_addresses=["192.168.50.11"])
    with pytest.raises(ValueError, match="state_port"):
        TelloLink("127.0.0.20", state_port=70000)


def test_fly_rc_stream_odometry_and_land() -> None:
    host, port = "127.0.0.21", 28921
    with PhysicsThread(rtf=4.0) as world, TelloSdkServer(world.drone, host, state_port=port) as server:
        link = make_link(host, port, world, name="a0", rc_rate_hz=20)
        assert isinstance(link, DroneLink)
        try:
            check_drone_link(link)  # connects, reads battery and odometry, rc validation
            assert 90 <= link.battery_pct() <= 100
            link.takeoff()
            assert link.is_flying and world.drone.mode == "flying"
            p_start = odom_truth(world.drone)
            link.send_rc(0, 40, 0, 0)  # forward 0.4 m/s (gain 1 m/s at rc 100)
            t_end = time.monotonic() + 1.2
            while time.monotonic() < t_end:  # keep the command fresh (rc_hold_s)
                link.send_rc(0, 40, 0, 0)
                time.sleep(0.1)
            assert world.drone.rc_setpoint == (0, 40, 0, 0)
            link.send_rc(0, 0, 0, 0)
            # the controller keeps commanding hover (a second of silence is the deadman's)
            assert wait_until(lambda: (link.send_rc(0, 0, 0, 0), np.linalg.norm(link.odometry().v_odom) < 0.15)[1], 3.0)
            truth = odom_truth(world.drone)
            odo = link.odometry()
            moved = truth - p_start
            assert moved[0] > 0.8 and abs(moved[1]) < 0.2  # it flew forward in its own odom frame
            err = np.linalg.norm(odo.p_odom - truth)
            assert err < 0.15 + 0.1 * np.linalg.norm(truth), (odo.p_odom, truth)
            assert abs(odo.yaw_odom) < 0.1  # heading kept
            rc_cmds = [c for c, _ in server.log if c.startswith("rc ")]
            assert len(rc_cmds) >= 10 and link.rc_sent >= 20  # ≥ 10 Hz stream re-sending the latest command
            link.land()
            assert not link.is_flying and world.drone.mode == "landed"
            assert link.malformed_dropped == 0
        finally:
            link.close()
        assert ("land", "ok") in server.log


def test_close_lands_and_emergency_cuts_motors() -> None:
    host, port = "127.0.0.22", 28922
    with PhysicsThread(rtf=4.0) as world, TelloSdkServer(world.drone, host, state_port=port):
        with make_link(host, port, world) as link:
            link.takeoff()
            assert world.drone.mode == "flying"
            link.emergency()
            assert wait_until(lambda: world.drone.mode in ("emergency", "landed"), 1.0)
            assert not link.is_flying
        host2, port2 = "127.0.0.23", 28923
    with PhysicsThread(rtf=4.0) as world, TelloSdkServer(world.drone, host2, state_port=port2):
        link = make_link(host2, port2, world)
        link.connect()
        link.takeoff()
        link.close()  # lands first
        assert world.drone.mode == "landed"
        with pytest.raises(DroneLinkError, match="closed"):
            link.connect()


def test_low_battery_refuses_takeoff_without_sending_it() -> None:
    host, port = "127.0.0.24", 28924
    params = TelloParams(battery_initial_pct=15.0)
    with PhysicsThread(params) as world, TelloSdkServer(world.drone, host, state_port=port) as server:
        with make_link(host, port, world, min_battery_pct=20.0) as link:
            with pytest.raises(TakeoffRefused, match=r"battery 1[45] % is below the configured minimum 20 %"):
                link.takeoff()
            assert not link.is_flying and world.drone.mode == "landed"
            assert all(c != "takeoff" for c, _ in server.log)
    # the drone's own refusal (below its 10 %) is reported as TakeoffRefused too
    host, port = "127.0.0.25", 28925
    with PhysicsThread(TelloParams(battery_initial_pct=8.0)) as world, TelloSdkServer(world.drone, host, state_port=port):
        with make_link(host, port, world, min_battery_pct=5.0) as link:
            with pytest.raises(TakeoffRefused, match="answered 'error'"):
                link.takeoff()


def test_command_silence_auto_lands_the_emulated_drone() -> None:
    host, port = "127.0.0.26", 28926
    with PhysicsThread(rtf=12.0, max_wall_s=30.0) as world, TelloSdkServer(world.drone, host, state_port=port):
        with make_link(host, port, world, rc_rate_hz=10, takeoff_timeout_s=10.0, deadman_s=None) as link:
            link.takeoff()
            t_up = world.drone.sim_time_s
            # with the rc stream running (deadman off) the drone stays up past its 15-s watchdog
            assert wait_until(lambda: world.drone.sim_time_s > t_up + 18.0, 5.0)
            assert world.drone.mode == "flying"
            link.suspend_rc_stream()
            t_quiet = world.drone.sim_time_s
            assert wait_until(lambda: world.drone.mode in ("landing", "landed"), 5.0)
            t_auto = [t for t, e in world.drone.events if "auto-land: no command" in e]
            assert len(t_auto) == 1
            # it was the watchdog: 15 s after the last rc, which preceded the suspension by ≤ one rc period
            assert t_quiet + 15.0 - 0.1 * 12.0 * 1.5 <= t_auto[0] <= t_quiet + 15.0 + 0.5
            assert wait_until(lambda: world.drone.mode == "landed", 5.0)
            assert wait_until(lambda: (link.state() is not None and link.state().height_m <= 0.05), 2.0)


def _send_from(src_ip: str, port: int, payloads: list[bytes]) -> None:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((src_ip, 0))
        for p in payloads:
            s.sendto(p, ("127.0.0.1", port))
    finally:
        s.close()


def test_malformed_and_foreign_state_packets_are_dropped() -> None:
    host, port = "127.0.0.27", 28927
    with PhysicsThread(rtf=2.0) as world, TelloSdkServer(world.drone, host, state_port=port, state_rate_hz=20):
        with make_link(host, port, world, allowed_addresses=[host, "127.0.0.28"]) as link:
            n0 = link.states_received
            fake = dict(pitch=0, roll=0, yaw=90, vgx=50, vgy=0, vgz=0, templ=1, temph=2, tof=10, h=500, bat=3,
                        baro=1.0, time=0, agx=0.0, agy=0.0, agz=0.0)
            # a well-formed but foreign state (a configured drone without an open link, and a stranger)
            _send_from("127.0.0.28", port, [format_state(fake).encode()] * 5)
            _send_from("127.0.0.90", port, [format_state(fake).encode()] * 5)
            # malformed packets from the drone's own address (another source port)
            bad = [b"\xff\xfe\xfd", b"", b"pitch:1;roll", format_state(fake).replace("bat:3", "bat:x").encode(),
                   format_state(fake).replace("vgx:50", "vgx:5000").encode(), b"x" * 3000, b"ok"]
            _send_from(host, port, bad)
            assert wait_until(lambda: link.foreign_dropped >= 10 and link.malformed_dropped >= len(bad), 2.0)
            assert link.malformed_dropped == len(bad)
            # the stream goes on and nothing foreign leaked into the state or the odometry
            assert wait_until(lambda: link.states_received >= n0 + 10, 3.0)
            st = link.state()
            assert st.battery_pct > 90 and st.height_m < 0.2 and abs(st.yaw_odom) < 0.1
            assert np.linalg.norm(link.odometry().p_odom) < 0.1
            assert link.battery_pct() > 90


def test_deadman_lands_a_drone_whose_controller_fell_silent() -> None:
    """No command for ``deadman_s``: the link stops streaming hover and lands the drone. A blocking
    manoeuvre of a link sharing its gate (another drone's take-off) does not count as silence."""
    from flyanchor.hardware.tello import ManoeuvreGate

    host, port = "127.0.0.27", 28927
    with PhysicsThread(rtf=4.0) as world, TelloSdkServer(world.drone, host, state_port=port) as server:
        gate = ManoeuvreGate()
        link = make_link(host, port, world, rc_rate_hz=20, deadman_s=1.0, gate=gate)
        try:
            link.connect()
            link.takeoff()
            assert link.is_flying and world.drone.mode == "flying"
            clock = world.sim_clock  # the link's (4 × the wall clock)
            with gate.during():  # another drone's take-off: 3 s without a command, still hovering
                t0 = clock()
                assert wait_until(lambda: clock() > t0 + 3.0, 5.0)
                assert link.is_flying and not link.deadman_landed
            t0 = clock()
            while clock() < t0 + 2.0:  # the controller commands again
                link.send_rc(0, 0, 0, 0)
                time.sleep(0.02)
            assert link.is_flying
            t_silent = clock()  # ... then falls silent
            assert wait_until(lambda: link.deadman_landed, 3.0)
            # 1 s after the last command (the rc thread looks every 50 ms of wall time: 0.2 s here)
            assert 0.9 <= clock() - t_silent <= 1.5
            assert wait_until(lambda: world.drone.mode == "landed", 10.0)
            assert not link.is_flying
            assert any(c == "land" for c, _ in server.log), [e for e in server.log if not e[0].startswith("rc")]
        finally:
            link.close()


def test_a_stray_ok_does_not_confirm_a_landing_the_state_does_not_show() -> None:
    """The SDK's replies carry no sequence number: an "ok" that the drone did not send for ``land`` (a
    late reply) must not make the link report the drone down while its state shows it flying."""
    import djitellopy.tello as dt

    host, port = "127.0.0.28", 28928
    with PhysicsThread(rtf=4.0) as world, TelloSdkServer(world.drone, host, state_port=port) as server:
        link = make_link(host, port, world, rc_rate_hz=20, deadman_s=None, retries=0)
        try:
            link.connect()
            link.takeoff()
            assert link.is_flying and world.drone.mode == "flying"
            real_send = link._tello.send_command_without_return  # noqa: SLF001 - the DJITelloPy client

            def stray_ok(cmd: str) -> None:
                if cmd == "land":  # the drone never gets it; a stray "ok" arrives instead
                    dt.drones[host]["responses"].append(b"ok")
                    return
                real_send(cmd)

            link._tello.send_command_without_return = stray_ok  # noqa: SLF001
            with pytest.raises(DroneLinkError, match="land acknowledged, but the state shows it above"):
                link.land()
            assert link.is_flying and world.drone.mode == "flying"  # still flying, and the link knows it
            link._tello.send_command_without_return = real_send  # noqa: SLF001
            link.land()
            assert not link.is_flying and world.drone.mode == "landed"
            assert ("land", "ok") in server.log
        finally:
            link.close()


def test_a_drone_that_lands_by_itself_is_no_longer_flying() -> None:
    """The drone lands on its own (its low-battery landing; no ``land`` from the link): the link sees it
    down in the state stream and no longer counts it flying."""
    host, port = "127.0.0.29", 28929
    with PhysicsThread(rtf=4.0) as world, TelloSdkServer(world.drone, host, state_port=port):
        link = make_link(host, port, world, rc_rate_hz=20, deadman_s=None)
        try:
            link.connect()
            link.takeoff()
            t0 = world.sim_clock()
            while world.sim_clock() < t0 + 2.0:  # flying and commanded: still flying
                link.send_rc(0, 0, 0, 0)
                time.sleep(0.02)
            assert link.is_flying and not link.landed_by_itself
            assert world.drone.land()  # the drone's own decision
            assert wait_until(lambda: not link.is_flying, 10.0)
            assert link.landed_by_itself and world.drone.mode == "landed"
        finally:
            link.close()
