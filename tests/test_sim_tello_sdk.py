"""Tello SDK 2.0 emulator on loopback: protocol, malformed input, state stream, threads — with a raw UDP
client and with DJITelloPy (unmodified) flying emulated drones while a thread steps the physics."""

from __future__ import annotations

import logging
import re
import socket
import threading
import time

import mujoco
import numpy as np
import pytest

from flyanchor.sim.tello import TELLO_SIZE_M, TelloDrone, TelloParams, tello_mjcf
from flyanchor.sim.tello_sdk import TelloSdkServer, format_state, prepare_djitellopy_loopback

pytestmark = pytest.mark.slow  # whole missions, real UDP links or long simulations: `make test-fast` skips them

STATE_RE = re.compile(
    r"^pitch:-?\d+;roll:-?\d+;yaw:-?\d+;vgx:-?\d+;vgy:-?\d+;vgz:-?\d+;templ:-?\d+;temph:-?\d+;tof:\d+;h:-?\d+;"
    r"bat:\d+;baro:-?\d+\.\d\d;time:\d+;agx:-?\d+\.\d\d;agy:-?\d+\.\d\d;agz:-?\d+\.\d\d;\r\n$"
)
H_RE = re.compile(r";h:(-?\d+);")


class World:
    """Drones on a ground plane, stepped by a daemon thread at ``rtf`` × real time (bounded in wall time)."""

    def __init__(self, params: list[TelloParams], rtf: float = 2.0, max_wall_s: float = 60.0, dt_s: float = 0.002):
        bodies = "".join(tello_mjcf(f"t{i}", (1.0 * i, 0.0, TELLO_SIZE_M[2] / 2), 0.3 * i, p)
                         for i, p in enumerate(params))
        xml = (f'<mujoco><option timestep="{dt_s}"/><worldbody><geom type="plane" size="30 30 0.1"/>'
               f"{bodies}</worldbody></mujoco>")
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, self.data)
        self.drones = [TelloDrone(self.model, self.data, f"t{i}", p, np.random.default_rng(10 + i))
                       for i, p in enumerate(params)]
        self.rtf, self.max_wall_s, self.dt_s = rtf, max_wall_s, dt_s
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="test-world", daemon=True)

    def _run(self) -> None:
        try:
            t0 = time.monotonic()
            n = 0
            while not self._stop.is_set() and time.monotonic() - t0 < self.max_wall_s:
                target = int((time.monotonic() - t0) * self.rtf / self.dt_s)
                for _ in range(min(target - n, 2000)):
                    for d in self.drones:
                        d.step(self.dt_s)
                    mujoco.mj_step(self.model, self.data)
                    n += 1
                time.sleep(0.001)
        except BaseException as exc:  # surfaced in __exit__
            self.error = exc

    def __enter__(self) -> "World":
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5.0)
        assert not self._thread.is_alive()
        if self.error is not None:
            raise self.error


class RawClient:
    """A bare UDP client on 127.0.0.1 (ephemeral command port) with its own state socket."""

    def __init__(self) -> None:
        self.cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.cmd.bind(("127.0.0.1", 0))
        self.state = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.state.bind(("127.0.0.1", 0))
        self.state_port = self.state.getsockname()[1]

    def ask(self, server: TelloSdkServer, text: str | bytes, timeout_s: float = 1.0) -> tuple[str | None, tuple]:
        data = text.encode() if isinstance(text, str) else text
        self.cmd.sendto(data, (server.host, server.command_port))
        self.cmd.settimeout(timeout_s)
        try:
            reply, addr = self.cmd.recvfrom(2048)
        except socket.timeout:
            return None, ()
        return reply.decode(), addr

    def states(self, duration_s: float) -> list[tuple[str, tuple]]:
        out = []
        end = time.monotonic() + duration_s
        while (left := end - time.monotonic()) > 0 and len(out) < 500:
            self.state.settimeout(left)
            try:
                data, addr = self.state.recvfrom(2048)
            except socket.timeout:
                break
            out.append((data.decode(), addr))
        return out

    def close(self) -> None:
        self.cmd.close()
        self.state.close()


@pytest.fixture
def raw():
    client = RawClient()
    yield client
    client.close()


def still_drone(**kw) -> TelloDrone:
    """A drone that nobody steps (for protocol tests that need no physics)."""
    return World([TelloParams(**kw)]).drones[0]


def test_refuses_non_loopback_hosts_and_duplicates():
    drone = still_drone()
    for host in ("192.168.10.1", "0.0.0.0", "localhost", "10.0.0.2", "::1"):
        with pytest.raises(ValueError, match="host"):
            TelloSdkServer(drone, host)
    with pytest.raises(ValueError, match="127.0.0.1"):
        TelloSdkServer(drone, "127.0.0.1")
    with pytest.raises(ValueError, match="state_rate_hz"):
        TelloSdkServer(drone, "127.0.0.9", state_rate_hz=0)
    with TelloSdkServer(drone, "127.0.0.9"):
        with pytest.raises(ValueError, match="already serves"):
            TelloSdkServer(drone, "127.0.0.9")


def test_commands_before_sdk_mode_are_ignored(raw):
    drone = still_drone()
    with TelloSdkServer(drone, "127.0.0.5", state_port=raw.state_port) as server:
        assert raw.ask(server, "battery?", 0.3)[0] is None
        assert raw.ask(server, "takeoff", 0.3)[0] is None
        assert raw.states(0.3) == []
        assert drone.mode == "landed"


def test_command_starts_state_stream_from_the_drones_own_address(raw):
    drone = still_drone(battery_initial_pct=77.0)
    with TelloSdkServer(drone, "127.0.0.5", state_port=raw.state_port, state_rate_hz=10) as server:
        reply, addr = raw.ask(server, "command")
        assert reply == "ok" and addr == ("127.0.0.5", 8889)
        packets = raw.states(1.05)
    assert 8 <= len(packets) <= 13  # ≈ 10 Hz
    for text, addr in packets:
        assert addr[0] == "127.0.0.5"
        assert STATE_RE.match(text), text
    assert ";bat:77;" in packets[-1][0] and ";h:0;" in packets[-1][0]


def test_format_state_matches_sdk_layout():
    fields = dict(pitch=1, roll=-2, yaw=3, vgx=4, vgy=-5, vgz=6, templ=45, temph=48, tof=10, h=0, bat=87,
                  baro=101.234, time=7, agx=1.0, agy=-2.5, agz=-1000.0)
    assert format_state(fields) == (
        "pitch:1;roll:-2;yaw:3;vgx:4;vgy:-5;vgz:6;templ:45;temph:48;tof:10;h:0;bat:87;baro:101.23;time:7;"
        "agx:1.00;agy:-2.50;agz:-1000.00;\r\n"
    )


def test_read_commands_answer_in_sdk_formats(raw):
    drone = still_drone(battery_initial_pct=64.5)
    with TelloSdkServer(drone, "127.0.0.6", state_port=raw.state_port) as server:
        assert raw.ask(server, "command")[0] == "ok"
        answers = {q: raw.ask(server, q)[0] for q in (
            "battery?", "speed?", "time?", "height?", "temp?", "attitude?", "baro?", "tof?", "wifi?", "sdk?",
            "sn?", "acceleration?")}
        assert raw.ask(server, "speed 50")[0] == "ok"
        assert raw.ask(server, "speed?")[0] == "50.0"
        assert raw.ask(server, "streamon")[0] == "ok" and raw.ask(server, "streamoff")[0] == "ok"
    assert answers["battery?"] == "64"
    assert answers["speed?"] == "100.0"
    assert answers["time?"] == "0s"
    assert answers["height?"] == "0dm"
    assert answers["temp?"] == "45~48C"
    assert re.fullmatch(r"pitch:-?\d+;roll:-?\d+;yaw:-?\d+;", answers["attitude?"])
    assert float(answers["baro?"]) == pytest.approx(100.0, abs=0.5)
    assert re.fullmatch(r"\d+mm", answers["tof?"])
    assert answers["wifi?"].isdigit() and answers["sdk?"] == "20" and answers["sn?"]
    assert re.fullmatch(r"agx:-?[\d.]+;agy:-?[\d.]+;agz:-?[\d.]+;", answers["acceleration?"])


def test_malformed_commands_get_error_and_change_nothing(raw):
    drone = still_drone()
    with TelloSdkServer(drone, "127.0.0.7", state_port=raw.state_port) as server:
        assert raw.ask(server, "command")[0] == "ok"
        assert raw.ask(server, "rc 1 2 3 4", 0.3)[0] is None  # well-formed rc: no reply
        t_cmd = drone.last_command_time_s
        bad = ["rc 1 2 3", "rc 0 150 0 0", "rc a b c d", "rc 1 2 3 4 5", "rc 1.5 0 0 0", "takeoff now",
               "land 3", "fly", "battery? x", "speed 5", "speed fast", "up 50", "cw 90", "\x00\x01", b"\xff\xfe",
               "command please"]
        for text in bad:
            assert raw.ask(server, text)[0] == "error", text
        assert drone.mode == "landed"
        assert drone.rc_setpoint == (1, 2, 3, 4)
        assert drone.last_command_time_s == t_cmd  # malformed input does not feed the watchdog
        assert raw.ask(server, "battery?")[0] == "100"  # still serving


def test_takeoff_reply_waits_for_the_manoeuvre_and_land_errors_when_landed(raw):
    with World([TelloParams()], rtf=3.0) as world:
        drone = world.drones[0]
        with TelloSdkServer(drone, "127.0.0.8", state_port=raw.state_port) as server:
            assert raw.ask(server, "command")[0] == "ok"
            assert raw.ask(server, "land")[0] == "error"
            t0 = time.monotonic()
            assert raw.ask(server, "takeoff", 5.0)[0] == "ok"
            assert drone.mode == "flying" and time.monotonic() - t0 > 0.3
            assert raw.ask(server, "takeoff")[0] == "error"
            assert raw.ask(server, "land", 5.0)[0] == "ok"
            assert drone.mode == "landed"
            assert raw.ask(server, "takeoff", 5.0)[0] == "ok"
            assert raw.ask(server, "emergency", 0.3)[0] is None  # no reply by default (see module doc)
            time.sleep(0.2)
            assert drone.mode in ("emergency", "landed")


def test_silence_auto_lands_the_drone_seen_in_the_state_stream(raw):
    params = TelloParams(command_timeout_s=15.0)
    with World([params], rtf=12.0) as world:
        drone = world.drones[0]
        with TelloSdkServer(drone, "127.0.0.10", state_port=raw.state_port) as server:
            assert raw.ask(server, "command")[0] == "ok"
            assert raw.ask(server, "takeoff", 5.0)[0] == "ok"
            t_flying = drone.sim_time_s
            heights = []
            end = time.monotonic() + 4.0
            while time.monotonic() < end and drone.mode != "landed":
                heights += [int(H_RE.search(t).group(1)) for t, _ in raw.states(0.1)]
            assert drone.mode == "landed"
            heights += [int(H_RE.search(t).group(1)) for t, _ in raw.states(0.35)]
            assert drone.sim_time_s - t_flying > 15.0
            assert max(heights) >= 80 and heights[-1] <= 10
            assert any("auto-land" in text for _, text in drone.events)


def test_close_stops_thread_and_socket():
    drone = still_drone()
    server = TelloSdkServer(drone, "127.0.0.11")
    assert server.running
    server.close()
    assert not server.running
    server.close()  # idempotent
    with TelloSdkServer(drone, "127.0.0.11"):  # the address is free again
        pass
    assert not [t for t in threading.enumerate() if t.name.startswith("tello-sdk-")]


# ---------------------------------------------------------------------------------------------- DJITelloPy

@pytest.fixture(scope="module")
def djitello():
    import djitellopy  # a main dependency: missing must fail, not skip
    prepare_djitellopy_loopback()
    djitellopy.Tello.LOGGER.setLevel(logging.WARNING)
    return djitellopy.Tello


def _finish(tellos, servers) -> None:
    """Stop the emulators, let in-flight packets drain, then drop the Tello objects from DJITelloPy's
    global table. (DJITelloPy's receiver threads die for good on any exception, e.g. a state packet that
    arrives while end() deletes its host's entry; and end() would try to land a flying drone.)"""
    for server in servers:
        server.close()
    time.sleep(0.25)
    for tello in tellos:
        tello.is_flying = False
        tello.end()


def test_djitellopy_flies_an_emulated_drone(djitello):
    with World([TelloParams(battery_initial_pct=90.0, vo_velocity_noise_mps=0.0)], rtf=3.0) as world:
        drone = world.drones[0]
        with TelloSdkServer(drone, "127.0.0.2") as server:
            tello = djitello(host="127.0.0.2")
            try:
                tello.connect()
                assert tello.get_battery() in (89, 90)
                assert tello.query_battery() in (89, 90)
                p0, _, yaw0 = drone.truth()
                tello.takeoff()
                assert drone.mode == "flying"
                time.sleep(0.3)
                assert tello.get_height() == 90
                for _ in range(40):  # 2 s wall at 20 Hz = 6 s simulated
                    tello.send_rc_control(0, 60, 0, 0)
                    time.sleep(0.05)
                assert tello.get_speed_x() == 6  # dm/s, forward
                assert tello.get_speed_y() == 0
                assert tello.query_distance_tof() == pytest.approx(90, abs=8)  # cm
                p1, _, _ = drone.truth()
                forward = np.array([np.cos(yaw0), np.sin(yaw0), 0.0])
                assert (p1 - p0) @ forward > 1.5
                tello.send_rc_control(0, 0, 0, 0)
                tello.land()
                assert drone.mode == "landed"
                time.sleep(0.3)
                assert tello.get_height() == 0
            finally:
                _finish([tello], [server])
        assert any(cmd.startswith("rc ") for cmd, _ in server.log)


def test_djitellopy_flies_two_drones_told_apart_by_address(djitello):
    params = [TelloParams(battery_initial_pct=80.0, vo_velocity_noise_mps=0.0),
              TelloParams(battery_initial_pct=55.0, vo_velocity_noise_mps=0.0)]
    with World(params, rtf=3.0) as world:
        d2, d3 = world.drones
        with TelloSdkServer(d2, "127.0.0.2") as s2, TelloSdkServer(d3, "127.0.0.3") as s3:
            t2, t3 = djitello(host="127.0.0.2"), djitello(host="127.0.0.3")
            try:
                t2.connect()
                t3.connect()
                assert t2.get_battery() in (79, 80) and t3.get_battery() in (54, 55)
                t2.takeoff()
                t3.takeoff()
                for _ in range(50):
                    t2.send_rc_control(0, 50, 0, 0)   # forward
                    t3.send_rc_control(-50, 0, 0, 0)  # left
                    time.sleep(0.05)
                assert (t2.get_speed_x(), t2.get_speed_y()) == (5, 0)
                assert (t3.get_speed_x(), t3.get_speed_y()) == (0, -5)
                t2.land()
                t3.land()
                assert d2.mode == "landed" and d3.mode == "landed"
            finally:
                _finish([t2, t3], [s2, s3])
