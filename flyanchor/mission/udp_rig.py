"""The simulated rig with every drone flown over UDP: DJITelloPy (unmodified) and the Tello SDK 2.0 emulator.

:class:`UdpSimRig` is :class:`~flyanchor.mission.sim_rig.SimRig` (camera, winches, head, helipads and
CubiX's pose straight from the :class:`~flyanchor.sim.world.SimWorld`, in process) except for its
``drones``: each is a :class:`~flyanchor.hardware.tello.TelloLink` — the real drone link, through
DJITelloPy's client socket and the link's own state listener — connected over loopback to a
:class:`~flyanchor.sim.tello_sdk.TelloSdkServer` serving the world's simulated Tello at
``127.0.0.<first_host + i>:8889``. This is what ``flyanchor run --link udp`` flies.

Time
----
Simulated time, as in :class:`SimRig`: the world advances only inside :meth:`UdpSimRig.wait` (and
while a blocking manoeuvre runs, see below); the emulators' state stream, their take-off / landing
replies and the drones' 15-s no-command auto-land all run on the simulated clock, and the links
integrate their odometry on it. Because DJITelloPy's datagrams travel asynchronously between
threads, the rig synchronises the two sides:

* before stepping, it waits (real time, ≤ ``sync_timeout_s``) until every command the stack gave
  since the last wait is in force at the emulated drone: the latest rc (streamed by the link at
  ``rc_rate_hz``), or the motors being off after an ``emergency``;
* it steps in chunks of ≤ ``sync_step_s`` (shorter than the state period), and after each chunk waits
  until every link whose last state packet is a period old has received the next one, so that packets
  are sent and stamped at the simulated time they describe.

A link's ``takeoff()`` / ``land()`` blocks until the drone reports the manoeuvre done, as on hardware.
Here it runs in a worker thread while the calling thread keeps stepping the world (at most
``max_manoeuvre_s`` of simulated time, then it only waits for the link's own time-outs); the other
drones keep their last rc meanwhile, which the link replaces by hover after ``rc_hold_s`` of *wall*
time, as on hardware. The ``on_wait`` callbacks run after every chunk stepped meanwhile.

Impaired links (``--faults udp_loss=…,udp_latency_ms=…,udp_reorder=…``, :meth:`UdpSimRig.impair_links`):
each emulator passes the datagrams it receives and sends through a
:class:`~flyanchor.sim.tello_sdk.LinkImpairment` timed on the simulated clock, and the synchronisation
waits only for what the link can deliver: an rc counts as in force once a copy of it reached the
emulator and was not lost (it is then queued for its latency; a lost copy is followed by the next one of
the rc stream), an ``emergency`` once a copy reached the emulator, and after each chunk the rig waits
until every emulator has generated the state packets due by now, put on the wire every datagram due by
now (lost ones are never awaited, late ones only once due) and its link has received the latest state
packet put on the wire.

A synchronisation that times out is counted in :attr:`UdpSimRig.sync_timeouts` and the run goes on;
:attr:`UdpSimRig.sync_waits` counts those that found something pending.
A udp run is **not bit-deterministic**: when a packet is handled relative to the stepping, the
emulators' noise draws (made in their server threads) and wall-clock rc hold all depend on thread
scheduling. Use ``link="sim"`` for reproducible runs.

Sockets and threads: the emulator servers (recorded in ``world.servers`` as well) and the links'
rc threads and state listener are closed by :meth:`UdpSimRig.close` (links first: a flying drone
lands through its link), also when construction fails; use the rig as a context manager or call
:meth:`close` in a ``finally``. DJITelloPy's module-level client socket and response thread live for
the process (that is DJITelloPy's design); :func:`prepare_loopback_client` binds it to a free port on 127.0.0.1
when the rig is the first DJITelloPy user of the process. Each drone address (port 8889) and the
state port (a free one unless given) are bound on loopback, so two udp runs at the same time, in one
process or two, need different ``first_host``.
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

from flyanchor.hardware.protocols import check_rc
from flyanchor.hardware.tello import ManoeuvreGate, TelloLink, ensure_djitellopy_client
from flyanchor.mission.sim_rig import SimRig
from flyanchor.sim.tello_sdk import LinkImpairment, TelloSdkServer, sum_impairment_counts
from flyanchor.sim.world import SimWorld
from flyanchor.validate import check_positive

__all__ = ["EmulatedTelloLink", "UdpSimRig", "free_loopback_udp_port", "prepare_loopback_client"]

LOG = logging.getLogger(__name__)

_MOTORS_OFF = ("emergency", "landed")


_INIT_LOCK = threading.Lock()


def prepare_loopback_client() -> None:
    """Initialise DJITelloPy's module-level client for loopback, unless it already is (then nothing changes).

    The same one-time set-up as :func:`flyanchor.hardware.tello.ensure_djitellopy_client` (its
    command socket, with ``SO_REUSEADDR``, its response thread, no state thread), except that the
    socket binds ``127.0.0.1`` on a port of the OS's choice instead of ``("", 8889)``: the emulators
    answer the address a command came from, so nothing needs 8889 on the client side, and no other
    process's DJITelloPy client on 8889 (a test run, a hardware tool) can take this one's replies or
    lose its own to it. The process's DJITelloPy then reaches loopback drones only, which is all a udp
    run needs.
    """
    import djitellopy.tello as dt

    with _INIT_LOCK:
        if not dt.threads_initialized:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                sock.bind(("127.0.0.1", 0))
            except OSError:
                sock.close()
                raise
            dt.client_socket = sock
            threading.Thread(target=dt.Tello.udp_response_receiver, name="djitellopy-responses", daemon=True).start()
            dt.threads_initialized = True
    ensure_djitellopy_client()  # already initialised: only lowers DJITelloPy's per-datagram logging


def free_loopback_udp_port() -> int:
    """A UDP port free on 127.0.0.1 now (the OS's choice)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class EmulatedTelloLink(TelloLink):
    """A :class:`TelloLink` (same protocol, same DJITelloPy traffic) to an emulated drone of a
    :class:`UdpSimRig`: its blocking manoeuvres let the rig step the world meanwhile, and it notes the
    last command given so that the rig can wait until the emulator applied it."""

    def __init__(self, address: str, rig: "UdpSimRig", **kwargs: Any) -> None:
        super().__init__(address, **kwargs)
        self._rig = rig
        #: The latest rc given through :meth:`send_rc` (None before the first) and when [s, monotonic].
        self.last_rc: tuple[int, int, int, int] | None = None
        self.last_rc_wall_s = 0.0
        #: True after :meth:`emergency` until the next take-off.
        self.emergency_sent = False
        #: :meth:`emergency` calls so far (each sends at least one ``emergency`` datagram).
        self.emergencies_sent = 0
        self.rc_streaming = True
        #: True between a successful :meth:`connect` and :meth:`close` (its state packets are awaited).
        self.receiving = False

    def connect(self) -> None:
        super().connect()
        self.receiving = True

    def close(self) -> None:
        """Land if flying (the rig steps meanwhile), then release the link."""
        try:
            if self.is_flying:
                try:
                    self.land()
                except Exception as exc:  # noqa: BLE001 - logged, the link is released anyway
                    LOG.error("%s: landing on close failed: %s", self.name, exc)
        finally:
            self.receiving = False
            super().close()

    def takeoff(self) -> None:
        """Take off and return once the emulated drone reports it done (the rig steps meanwhile)."""
        self.emergency_sent = False
        self._rig._call_stepping(super().takeoff, f"takeoff-{self.name}")

    def land(self) -> None:
        """Land and return once the emulated drone reports it down (the rig steps meanwhile)."""
        self._rig._call_stepping(super().land, f"land-{self.name}")

    def emergency(self) -> None:
        super().emergency()
        self.emergencies_sent += 1
        self.emergency_sent = True

    def send_rc(self, a: int, b: int, c: int, d: int) -> None:
        values = check_rc(a, b, c, d)
        super().send_rc(*values)
        self.last_rc, self.last_rc_wall_s = values, time.monotonic()

    def suspend_rc_stream(self, suspended: bool = True) -> None:
        super().suspend_rc_stream(suspended)
        self.rc_streaming = not suspended


class UdpSimRig(SimRig):
    """:class:`SimRig` whose ``drones`` are :class:`EmulatedTelloLink` s over loopback UDP (see the module docstring).

    ``first_host``: drone ``i`` is served at ``127.0.0.<first_host + i>:8889`` (≥ 2: 127.0.0.1 is
    DJITelloPy's own); ``state_port``: UDP port the emulators send their state to and the links listen
    on, on 127.0.0.1 (None: a free one, as the SDK's ``port`` command would set; the SDK's 8890 is
    often held by DJITelloPy's own state thread without ``SO_REUSEADDR``, in this process or another);
    ``state_rate_hz`` [Hz] of the state stream (simulated time). ``sync_step_s`` [s, simulated]
    and ``sync_timeout_s`` [s, wall] bound the synchronisation; ``max_manoeuvre_s`` [s, simulated]
    bounds the stepping during one take-off / landing. ``link_options`` override the links'
    :class:`TelloLink` settings (default here: ``rc_rate_hz=100``, ``bind_host="127.0.0.1"``, the
    world's clock). The links are connected (SDK mode, first state packet) on construction.
    """

    def __init__(self, world: SimWorld, *, first_host: int = 2, state_port: int | None = None, state_rate_hz: float = 10.0,
                 sync_step_s: float = 0.05, sync_timeout_s: float = 0.5, max_manoeuvre_s: float = 60.0,
                 link_options: dict[str, Any] | None = None) -> None:
        if isinstance(first_host, bool) or not isinstance(first_host, int) or not 2 <= first_host <= 254 - len(world.drones) + 1:
            raise ValueError(f"first_host must be an integer in 2..{255 - len(world.drones)} "
                             f"(addresses 127.0.0.<first_host + i> for {len(world.drones)} drones), got {first_host!r}")
        if world.servers:
            raise ValueError(f"the world already serves its drones over UDP: {[s.host for s in world.servers]}")
        super().__init__(world)  # camera, winches, head, helipads, geometry; its in-process drone links are replaced below
        self.state_period_s = 1.0 / check_positive("state_rate_hz", state_rate_hz)
        self.sync_step_s = check_positive("sync_step_s", sync_step_s)
        self.sync_timeout_s = check_positive("sync_timeout_s", sync_timeout_s)
        self.max_manoeuvre_s = check_positive("max_manoeuvre_s", max_manoeuvre_s)
        self._chunk_steps = max(1, int(round(self.sync_step_s / world.dt)))
        #: Synchronisations that gave up after ``sync_timeout_s`` (the run went on).
        self.sync_timeouts = 0
        #: Synchronisations that found something pending and waited (the time-outs among them).
        self.sync_waits = 0
        #: (uplink, downlink) impairment of each drone's link, once :meth:`impair_links` set them.
        self.impairments: list[tuple[LinkImpairment, LinkImpairment]] = []
        #: What :meth:`safe_stop` / :meth:`close` could not do (also logged).
        self.errors: list[str] = []
        self.servers: list[TelloSdkServer] = []
        self.drones: list[EmulatedTelloLink] = []  # type: ignore[assignment]
        self._workers: list[threading.Thread] = []
        self._closed = False
        try:
            prepare_loopback_client()
            if state_port is None:
                state_port = free_loopback_udp_port()
            #: UDP port [127.0.0.1] the emulators send their state to.
            self.state_port = state_port
            clock: Callable[[], float] = lambda: world.t  # noqa: E731
            for i, drone in enumerate(world.drones):
                server = TelloSdkServer(drone, host=f"127.0.0.{first_host + i}", state_port=state_port,
                                        state_rate_hz=state_rate_hz, clock=clock)
                self.servers.append(server)
                world.servers.append(server)  # world.close() closes them too
            hosts = [s.host for s in self.servers]
            opts: dict[str, Any] = {"rc_rate_hz": 100.0, "bind_host": "127.0.0.1", "clock": clock,
                                    "gate": ManoeuvreGate(), **(link_options or {})}
            for i, host in enumerate(hosts):
                link = EmulatedTelloLink(host, self, name=f"udp{i}", state_port=state_port, allowed_addresses=hosts, **opts)
                self.drones.append(link)
                link.connect()
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------ link impairment
    def impair_links(self, impairments: Sequence[tuple[LinkImpairment, LinkImpairment]]) -> None:
        """From now on, drone ``i``'s emulator passes the datagrams it receives through
        ``impairments[i][0]`` and those it sends through ``impairments[i][1]`` (timed on the simulated
        clock), and the synchronisation waits only for what they deliver (see the module docstring).
        ValueError unless there is one pair per drone."""
        pairs = [tuple(p) for p in impairments]
        if len(pairs) != len(self.servers) or any(len(p) != 2 for p in pairs):
            raise ValueError(f"impairments: expected one (uplink, downlink) pair per drone ({len(self.servers)}), "
                             f"got {len(pairs)}")
        for server, (up, down) in zip(self.servers, pairs):
            server.impair(up, down)
        self.impairments = [(up, down) for up, down in pairs]

    def impairment_counts(self) -> dict[str, dict[str, int]]:
        """``{"uplink": {datagrams, dropped, delayed, reordered}, "downlink": {...}}`` summed over the
        links (all zero before :meth:`impair_links`)."""
        return sum_impairment_counts(self.impairments)

    # ------------------------------------------------------------------ time
    def wait(self, dt_s: float) -> None:
        """Let ``dt_s`` [s] of simulated time pass (as many physics steps as :class:`SimRig`), the
        commands given so far in force at the emulators and their state packets delivered on time."""
        n = int(round(dt_s / self.world.dt))
        self._sync_commands()
        while n > 0:
            m = min(self._chunk_steps, n)
            self._step(m)
            n -= m
        for callback in self.on_wait:
            callback()

    def _step(self, n: int) -> None:
        for _ in range(n):
            self.world.step()
        self._sync_state()

    def _command_applied(self, i: int) -> bool:
        link, drone, server = self.drones[i], self.world.drones[i], self.servers[i]
        mode = drone.mode
        impaired = server.uplink is not None
        if link.emergency_sent:  # impaired: a copy reached the emulator (it acts once its latency passed)
            return mode in _MOTORS_OFF or (impaired and server.emergencies_received >= link.emergencies_sent)
        if not (link.is_flying and link.rc_streaming and link.last_rc is not None and mode == "flying"):
            return True  # no rc stream to wait for
        have = server.rc_received if impaired else drone.rc_setpoint  # impaired: queued for its latency
        if have == link.last_rc:
            return True
        # past the link's rc hold (wall time) it streams hover instead
        return have == (0, 0, 0, 0) and time.monotonic() - link.last_rc_wall_s > link.rc_hold_s - 0.05

    def _sync_commands(self) -> None:
        self._sync(lambda: not all(self._command_applied(i) for i in range(len(self.drones))))

    def _state_due(self) -> bool:
        t = self.world.t
        for link, server in zip(self.drones, self.servers):
            if not link.receiving:
                continue
            st = link.state()
            if server.downlink is None:
                if st is not None and t - st.t_s >= self.state_period_s + 1e-6:
                    return True
                continue
            # impaired: what the emulator must send by now and the link receive (lost packets never come)
            if server.sdk_mode and server.next_state_s <= t:
                return True  # a state packet to generate (then lost, queued or sent)
            due = server.downlink.next_due()
            if due is not None and due <= t:
                return True  # a datagram due, not yet on the wire
            sent = server.last_state_delivered_s
            if sent is not None and (st is None or st.t_s < sent - 1e-9):
                return True  # on the wire, not yet received
        return False

    def _sync_state(self) -> None:
        self._sync(self._state_due)

    def _sync(self, pending: Callable[[], bool]) -> None:
        """Wait (wall time, ≤ ``sync_timeout_s``) while ``pending()``; counted in :attr:`sync_waits` / :attr:`sync_timeouts`."""
        if not pending():
            return
        self.sync_waits += 1
        deadline = time.monotonic() + self.sync_timeout_s
        while pending():
            if time.monotonic() > deadline:
                self.sync_timeouts += 1
                return
            time.sleep(0.001)

    # ------------------------------------------------------------------ blocking manoeuvres
    def _run_stepping(self, calls: list[tuple[Callable[[], None], str]]) -> list[BaseException | None]:
        """Run ``calls`` (blocking link calls) in worker threads while this thread steps the world; their exceptions."""
        errors: list[BaseException | None] = [None] * len(calls)
        threads = []
        for j, (fn, name) in enumerate(calls):
            def target(j: int = j, fn: Callable[[], None] = fn) -> None:
                try:
                    fn()
                except BaseException as exc:  # noqa: BLE001 - handed to the caller
                    errors[j] = exc
            th = threading.Thread(target=target, name=name, daemon=True)
            th.start()
            threads.append(th)
            self._workers.append(th)
        self._step_while(threads)
        self._workers = [t for t in self._workers if t.is_alive()]
        return errors

    def _step_while(self, threads: list[threading.Thread]) -> None:
        t0 = self.world.t
        while any(t.is_alive() for t in threads):
            if self._closed or self.world.t - t0 >= self.max_manoeuvre_s:
                for t in threads:  # no more stepping: the link's own (wall-time) time-outs end it
                    t.join(0.05)
                continue
            self._step(self._chunk_steps)
            for callback in self.on_wait:
                callback()

    def _call_stepping(self, fn: Callable[[], None], name: str) -> None:
        error = self._run_stepping([(fn, name)])[0]
        if error is not None:
            raise error

    # ------------------------------------------------------------------ safety and lifecycle
    def safe_stop(self) -> None:
        """Every winch holds; then every drone in the air (as its link or the emulator knows it) lands
        through its link, in parallel, the world stepping meanwhile. Failures are logged in
        :attr:`errors`, never raised."""
        for i in range(len(self.world.winches)):
            self.world.winch_hold(i)
        if any(t.is_alive() for t in self._workers):  # a manoeuvre interrupted (e.g. Ctrl-C): let it end first
            self._step_while(self._workers)
            self._workers = []
        todo = [link for i, link in enumerate(self.drones)
                if link.is_flying or self.world.drones[i].mode in ("taking_off", "flying")]
        calls = [(lambda link=link: TelloLink.land(link), f"safe-stop-land-{link.name}") for link in todo]
        for link, err in zip(todo, self._run_stepping(calls)):
            if err is not None:
                msg = f"{link.name}: landing through the link failed: {type(err).__name__}: {err}"
                LOG.error(msg)
                self.errors.append(msg)

    def close(self) -> None:
        """Close the links (a flying one lands first) and the emulator servers; idempotent."""
        if self._closed:
            return
        if self.sync_timeouts:
            LOG.warning("udp rig: %d synchronisation(s) with the emulators gave up after %g s", self.sync_timeouts,
                        self.sync_timeout_s)
        try:
            for link in self.drones:
                try:
                    link.close()
                except Exception as exc:  # noqa: BLE001 - close the rest
                    msg = f"{link.name}: close failed: {type(exc).__name__}: {exc}"
                    LOG.error(msg)
                    self.errors.append(msg)
        finally:
            self._closed = True
            for server in self.servers:
                server.close()
                if server in self.world.servers:
                    self.world.servers.remove(server)
            self.servers = []

    def __enter__(self) -> "UdpSimRig":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
