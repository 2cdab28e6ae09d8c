"""UDP link impairment (``--faults udp_loss=…,udp_latency_ms=L±J,udp_reorder=…``): the emulator's
:class:`~flyanchor.sim.tello_sdk.LinkImpairment`, the fault spec's keys, and a short flight through an
impaired loopback link (:class:`~flyanchor.mission.udp_rig.UdpSimRig`).

Truth: the impairment's own draws (unit tests) and the simulated drone's mode and position (the flight).
Loopback addresses 127.0.0.111 / 127.0.0.121 and state port 28811 are this file's own.
"""

from __future__ import annotations

import math
import socket
import time

import numpy as np
import pytest

from flyanchor.config_loader import ConfigError
from flyanchor.sim.faults import FaultInjector, FaultSpec, parse_faults
from flyanchor.sim.tello_sdk import LinkImpairment, TelloSdkServer


def _run(imp: LinkImpairment, n: int, interval_s: float) -> list[tuple[int, float, float]]:
    """Submit ``n`` datagrams (their index as payload) every ``interval_s`` [s] while time runs on in
    steps of ``interval_s / 10``, releasing what is due at each; (index, sent [s], delivered [s]) in
    delivery order."""
    out: list[tuple[int, float, float]] = []
    sent: list[float] = []
    step = 0
    while len(sent) < n or imp.pending:
        t = step * interval_s / 10
        if step % 10 == 0 and len(sent) < n:
            sent.append(t)
            imp.submit(len(sent) - 1, t)
        imp.release_due(t, lambda k, t=t: out.append((k, sent[k], t)))
        step += 1
    return out


# ---------------------------------------------------------------------- the impairment object
def test_the_fraction_lost_is_the_loss_probability() -> None:
    for p in (0.05, 0.2, 0.5):
        imp = LinkImpairment(loss=p, rng=np.random.default_rng(11))
        out = _run(imp, 20_000, 0.01)
        lost = 1.0 - len(out) / 20_000
        assert lost == pytest.approx(p, abs=0.01)
        assert imp.counts() == {"datagrams": 20_000, "dropped": 20_000 - len(out), "delayed": 0, "reordered": 0}
        assert [k for k, _, _ in out] == sorted(k for k, _, _ in out)  # loss alone keeps the order


def test_delivery_lies_within_latency_plus_minus_jitter_and_keeps_the_order() -> None:
    latency, jitter = 0.1, 0.03
    imp = LinkImpairment(latency_s=latency, jitter_s=jitter, rng=np.random.default_rng(12))
    out = _run(imp, 5000, 0.01)  # jitter (±30 ms) wider than the interval (10 ms)
    assert len(out) == 5000 and imp.counts()["delayed"] == 5000
    delays = np.array([d - s for _, s, d in out])
    step = 0.001 + 1e-9  # the time step of _run
    assert delays.min() >= latency - jitter - 1e-9 and delays.max() <= latency + jitter + step
    assert delays.mean() > latency  # order kept: a datagram waits for the one ahead of it
    assert [k for k, _, _ in out] == list(range(5000))
    # never before it was sent, even with a jitter beyond the latency
    imp = LinkImpairment(latency_s=0.01, jitter_s=0.05, rng=np.random.default_rng(13))
    assert all(d >= s for _, s, d in _run(imp, 2000, 0.01))


def test_reordering_delivers_a_datagram_after_the_next_one_at_about_its_rate() -> None:
    p = 0.05
    imp = LinkImpairment(latency_s=0.05, reorder=p, rng=np.random.default_rng(14))
    out = _run(imp, 20_000, 0.01)
    assert len(out) == 20_000
    order = [k for k, _, _ in out]
    late = sum(1 for k, highest in zip(order[1:], np.maximum.accumulate(order)) if k < highest)  # after a later one
    # while one is held the next is never held: a rate of p / (1 + p) of all datagrams
    assert late == imp.counts()["reordered"]
    assert late / 20_000 == pytest.approx(p / (1 + p), abs=0.01)
    swaps = sum(1 for a, b in zip(order, order[1:]) if b == a - 1)
    assert swaps == late  # each held one comes right after the next one
    # nothing follows it: a held datagram still goes, max_hold_s after its due time
    imp = LinkImpairment(latency_s=0.05, reorder=0.999, rng=np.random.default_rng(15), max_hold_s=0.2)
    assert imp.submit("only", 0.0) == math.inf and imp.next_due() == pytest.approx(0.25)
    got: list[str] = []
    assert imp.release_due(0.24, got.append) == 0 and imp.release_due(0.25, got.append) == 1 and got == ["only"]


def test_no_loss_and_no_latency_pass_everything_through_at_once_in_order() -> None:
    imp = LinkImpairment()
    assert imp.passthrough
    got: list[int] = []
    for k in range(100):
        assert imp.submit(k, 1.0 + k) == 1.0 + k
        assert imp.release_due(1.0 + k, got.append) == 1
    assert got == list(range(100)) and imp.pending == 0 and imp.next_due() is None
    assert imp.counts() == {"datagrams": 100, "dropped": 0, "delayed": 0, "reordered": 0}


def test_bad_impairment_settings_are_refused_naming_the_value() -> None:
    for kwargs, needle in (({"loss": 1.0}, "loss .* 1.0"), ({"loss": -0.1}, "-0.1"), ({"latency_s": -1.0}, "latency_s"),
                           ({"jitter_s": math.nan}, "jitter_s"), ({"reorder": 2}, "reorder")):
        with pytest.raises(ValueError, match=needle):
            LinkImpairment(rng=np.random.default_rng(0), **kwargs)
    with pytest.raises(ValueError, match="rng"):
        LinkImpairment(loss=0.1)


class _Drone:
    """The least a TelloSdkServer needs: a landed drone that records the commands it gets."""

    mode = "landed"

    def __init__(self) -> None:
        self.rcs: list[tuple[int, int, int, int]] = []

    def takeoff(self) -> bool:
        return False

    def land(self) -> bool:
        return False

    def emergency(self) -> None:
        pass

    def rc(self, a: int, b: int, c: int, d: int) -> None:
        self.rcs.append((a, b, c, d))

    def keepalive(self) -> None:
        pass

    def state_fields(self) -> dict[str, int | float]:
        return dict.fromkeys(("pitch", "roll", "yaw", "vgx", "vgy", "vgz", "templ", "temph", "tof", "h", "bat", "baro",
                              "time", "agx", "agy", "agz"), 0)


def _recv(sock: socket.socket, timeout_s: float) -> bytes | None:
    sock.settimeout(timeout_s)
    try:
        return sock.recv(2048)
    except socket.timeout:
        return None


def test_the_server_delays_both_directions_on_its_own_clock() -> None:
    """Latency is counted on the server's clock (the simulated one in a rig): while it stands still,
    nothing delayed is handled or sent, however long the wall clock runs."""
    t = [0.0]
    drone = _Drone()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as client, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as state:
        client.bind(("127.0.0.1", 0))
        state.bind(("127.0.0.1", 0))
        up, down = LinkImpairment(latency_s=0.1), LinkImpairment(latency_s=0.05)
        with TelloSdkServer(drone, "127.0.0.121", state_port=state.getsockname()[1], clock=lambda: t[0],
                            uplink=up, downlink=down) as server:
            client.sendto(b"command", ("127.0.0.121", 8889))
            assert _recv(client, 0.2) is None and not server.sdk_mode  # queued on the uplink
            t[0] = 0.1
            time.sleep(0.1)
            assert server.sdk_mode and _recv(client, 0.1) is None  # handled; the reply waits on the downlink
            t[0] = 0.2  # past 0.1 + 0.05
            assert _recv(client, 1.0) == b"ok" and _recv(state, 1.0) is not None
            assert server.last_state_delivered_s == pytest.approx(0.2)
            client.sendto(b"rc 1 2 3 4", ("127.0.0.121", 8889))
            deadline = time.monotonic() + 1.0
            while server.rc_received is None and time.monotonic() < deadline:
                time.sleep(0.005)
            assert server.rc_received == (1, 2, 3, 4) and drone.rcs == []  # received, not yet in force
            t[0] = 0.31  # past 0.2 + 0.1
            deadline = time.monotonic() + 1.0
            while not drone.rcs and time.monotonic() < deadline:
                time.sleep(0.005)
            assert drone.rcs == [(1, 2, 3, 4)]
        assert up.counts()["delayed"] == 2 and down.counts()["dropped"] == 0


# ---------------------------------------------------------------------- the fault spec
def test_udp_fault_keys_parse_and_round_trip() -> None:
    spec = parse_faults("udp_loss=0.2,udp_latency_ms=100±30,udp_reorder=0.05")
    assert spec.udp_loss == 0.2 and spec.udp_reorder == 0.05
    assert (spec.udp_latency_ms.mean_ms, spec.udp_latency_ms.jitter_ms) == (100.0, 30.0)
    assert spec.any and spec.udp_any and parse_faults(spec.text()) == spec
    assert parse_faults("udp_latency_ms=100+-30") == parse_faults("udp_latency_ms=100 ± 30")
    assert parse_faults("udp_latency_ms=40").udp_latency_ms.jitter_ms == 0.0
    assert FaultSpec(udp_latency_ms={"mean_ms": 5, "jitter_ms": 1}).udp_latency_ms.text() == "5±1"  # a YAML mapping
    assert not FaultSpec().udp_any and not parse_faults("frame_drop=0.1").udp_any


@pytest.mark.parametrize("text, needle", [
    ("udp_loss=-0.1", "udp_loss = -0.1"), ("udp_loss=1", "udp_loss = 1.0"), ("udp_loss=1.5", "udp_loss = 1.5"),
    ("udp_loss=lots", "udp_loss = 'lots'"), ("udp_reorder=1", "udp_reorder = 1.0"), ("udp_reorder=-1", "udp_reorder = -1.0"),
    ("udp_latency_ms=-5", "udp_latency_ms = '-5'"), ("udp_latency_ms=100±-3", "udp_latency_ms = '100±-3'"),
    ("udp_latency_ms=fast", "udp_latency_ms = 'fast'"), ("udp_latency_ms=100±", "udp_latency_ms = '100±'"),
    ("udp_latency_ms=inf", "udp_latency_ms = 'inf'"), ("udp_loss=0.1,udp_loss=0.2", "udp_loss given twice"),
])
def test_bad_udp_fault_values_are_refused_naming_the_key_and_value(text: str, needle: str) -> None:
    with pytest.raises(ValueError) as info:
        parse_faults(text)
    assert isinstance(info.value, ConfigError) and needle in str(info.value) and "\n" not in str(info.value)


def test_the_sim_link_refuses_udp_faults_in_one_line_naming_the_key() -> None:
    spec = parse_faults("frame_drop=0.1,udp_latency_ms=100±30")
    spec.check_link("udp")
    with pytest.raises(ConfigError, match=r"^--faults: udp_latency_ms=100±30: needs --link udp") as info:
        spec.check_link("sim")
    assert "\n" not in str(info.value)
    parse_faults("frame_drop=0.1").check_link("sim")  # the other faults run on either link
    from flyanchor.mission.simrun import run_simulated_mission

    with pytest.raises(ConfigError, match="udp_loss=0.2: needs --link udp"):  # before anything is built
        run_simulated_mission("cliff", 0, detector="oracle", link="sim", faults="udp_loss=0.2")


def test_the_injector_refuses_udp_faults_on_a_rig_without_udp_links() -> None:
    class _Rig:
        drones = [object()]

    with pytest.raises(ConfigError, match="udp_reorder=0.1: needs --link udp"):
        FaultInjector(parse_faults("udp_reorder=0.1"), 0).install(_Rig(), None)


def test_each_link_direction_draws_from_its_own_seeded_stream() -> None:
    spec = parse_faults("udp_loss=0.3,udp_latency_ms=50±10")
    a, b = FaultInjector(spec, 4), FaultInjector(spec, 4)
    draws = {(i, d): a.udp_impairment(i, d).rng.random(5).tolist() for i in range(2) for d in ("uplink", "downlink")}
    assert draws[(1, "downlink")] == b.udp_impairment(1, "downlink").rng.random(5).tolist()  # reproducible
    assert len({tuple(v) for v in draws.values()}) == 4  # and apart from each other
    imp = a.udp_impairment(0, "uplink")
    assert (imp.loss, imp.latency_s, imp.jitter_s) == (0.3, pytest.approx(0.05), pytest.approx(0.01))
    assert FaultInjector(spec, 5).udp_impairment(0, "uplink").rng.random() != draws[(0, "uplink")][0]


# ---------------------------------------------------------------------- a flight through an impaired link
@pytest.mark.slow
def test_a_drone_takes_off_holds_rc_and_lands_through_a_lossy_late_link() -> None:
    from flyanchor.mission.udp_rig import UdpSimRig
    from flyanchor.sim.world import SimWorld

    world = SimWorld("cliff", 5)
    try:
        # short reply time-outs: a lost reply costs the link its time-out in wall time, as on hardware
        opts = {"command_timeout_s": 1.0, "takeoff_timeout_s": 2.0, "land_timeout_s": 3.0, "retries": 3}
        with UdpSimRig(world, first_host=111, state_port=28811, sync_timeout_s=1.0, link_options=opts) as rig:
            injector = FaultInjector(parse_faults("udp_loss=0.2,udp_latency_ms=100±30"), 5)
            injector.install(rig, world)
            assert all(s.uplink is not None and s.downlink is not None for s in rig.servers)
            link, drone = rig.drones[0], world.drones[0]
            rig.set_helipads(True)
            winch = rig.winches[0]
            start = winch.read().paid_out_m
            winch.command_length(start + 2.5, 0.242)
            while winch.read().paid_out_m < start + 1.0:
                rig.wait(0.1)

            def hold(rc: tuple[int, int, int, int], duration_s: float) -> None:
                """Give ``rc`` at the stack's 30 Hz for ``duration_s`` [s; simulated] (the link's deadman is 1 s)."""
                t1 = rig.time_s
                while rig.time_s - t1 < duration_s:
                    link.send_rc(*rc)
                    rig.wait(1 / 30)

            link.takeoff()  # a lost reply: the link sees the drone up in its (late) state stream
            assert link.is_flying and drone.mode in ("taking_off", "flying")
            hold((0, 0, 0, 0), 1.0)
            p0 = drone.truth()[0].copy()
            hold((0, 40, 0, 0), 3.0)  # forward at rc 40
            hold((0, 0, 0, 0), 0.5)
            p1 = drone.truth()[0]
            assert drone.mode == "flying" and p1[2] - p0[2] > -0.2 and np.linalg.norm(p1[:2] - p0[:2]) > 0.3

            link.land()
            assert drone.mode == "landed" and not link.is_flying

            counts = rig.impairment_counts()
            for direction in ("uplink", "downlink"):
                c = counts[direction]
                assert c["datagrams"] > 20 and c["dropped"] > 0 and c["delayed"] > 0, counts
                assert c["dropped"] / c["datagrams"] == pytest.approx(0.2, abs=0.12)
            assert injector.summary()["udp"] == counts
            assert rig.sync_waits > 20 and rig.sync_timeouts <= 0.05 * rig.sync_waits, (rig.sync_timeouts, rig.sync_waits)
    finally:
        world.close()
