"""Tello SDK 2.0 emulator: one simulated drone served as a UDP endpoint on loopback.

Each :class:`TelloSdkServer` binds its own loopback address ``127.0.0.N`` at the command port
(8889) and speaks the Tello SDK 2.0 text protocol, so that a client written for the real drone —
DJITelloPy, unmodified, or flyanchor's hardware link — flies the simulated drone:

* ``command`` enters SDK mode (reply ``ok``) and starts the state stream. Before it, every other
  datagram is ignored without a reply (the emulator's choice for the undocumented pre-SDK
  behaviour: a client must send ``command`` first, as the SDK guide requires).
* control commands ``takeoff``, ``land`` reply ``ok`` once the manoeuvre is complete in simulated
  time (as the real drone does, hence DJITelloPy's long take-off timeout), or ``error`` when refused
  (not landed, low battery, not flying, interrupted); ``emergency`` cuts the motors and, by default,
  sends no reply (DJITelloPy sends it without waiting, so a reply would be taken as the answer to
  the client's *next* command); ``stop`` (hover), ``keepalive``, ``streamon``/``streamoff``
  (no video is produced), ``speed x`` (10..100 cm/s, kept for ``speed?``) reply ``ok``.
* ``rc a b c d`` (integers -100..100: right, forward, up, clockwise yaw) has **no reply**;
  a malformed rc gets ``error`` and changes nothing.
* read commands, answered in the real drone's formats: ``battery?`` → ``87``, ``speed?`` → ``100.0``
  [cm/s], ``time?`` → ``12s``, ``height?`` → ``9dm``, ``temp?`` → ``45~48C``,
  ``attitude?`` → ``pitch:0;roll:0;yaw:0;``, ``baro?`` → ``100.93`` [m], ``tof?`` → ``801mm``,
  ``acceleration?`` → ``agx:..;agy:..;agz:..;`` [0.001 g], ``wifi?`` → ``90``, ``sdk?`` → ``20``,
  ``sn?`` → a serial string, ``active?`` → ``ok``.
* distance/flip/go/curve commands (``up 50``, ``cw 90``…) are not emulated: ``error``. Anything
  malformed or unknown: ``error``, and nothing changes (it does not even feed the 15-s watchdog).
* the state string (SDK units, see :meth:`flyanchor.sim.tello.TelloDrone.state_fields`)
  ``pitch:%d;roll:%d;yaw:%d;vgx:%d;vgy:%d;vgz:%d;templ:%d;temph:%d;tof:%d;h:%d;bat:%d;baro:%.2f;``
  ``time:%d;agx:%.2f;agy:%.2f;agz:%.2f;\\r\\n`` goes at ``state_rate_hz`` (≈ 10 Hz) to port
  ``state_port`` (8890) of the host that sent the last ``command``, *from the drone's own address*
  (it is sent from the command socket), which is how clients tell drones apart.

Loopback only: ``host`` must be a 127.x.y.z address (Linux routes all of 127/8 to ``lo``).
``127.0.0.1`` is refused on the standard port because the client itself uses it: a client socket
bound to ``("", 8889)`` sends from ``127.0.0.1:8889`` and receives the replies there.

Sockets: the command socket sets ``SO_REUSEADDR`` so that it can share port 8889 with a client
socket bound to the wildcard address, *if that client also set it*; Linux refuses the pair
otherwise. DJITelloPy binds ``("", 8889)`` without it, hence :func:`prepare_djitellopy_loopback`.

Link impairment: a server may be given a :class:`LinkImpairment` per direction (``uplink``: the
datagrams it receives — commands, rc; ``downlink``: the datagrams it sends — replies, the state
stream). Each datagram then passes through it: lost with probability ``loss``, delivered (handled, or
put on the wire) ``latency_s`` ± ``jitter_s`` later on the server's ``clock``, or held back behind the
next datagram of its direction with probability ``reorder``. Without one (the default) every datagram
is handled and sent at once, as before. The client sees only what a lossy, late Wi-Fi link gives it.

Threading: one daemon thread per server receives commands and sends state. It calls the drone's
thread-safe methods (``rc``, ``takeoff``, ``land``, ``emergency``, ``keepalive``, ``state_fields``,
``mode``), which take the drone's lock; the physics thread steps the drone and MuJoCo. Replies that
wait for a manoeuvre are polled in the server loop, so the server keeps answering (e.g. an
``emergency`` during take-off) meanwhile. ``close()`` (or leaving the ``with`` block) stops the thread,
joins it and closes the socket.
"""

from __future__ import annotations

import heapq
import ipaddress
import math
import select
import socket
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

_BOUND: set[tuple[str, int]] = set()
_BOUND_LOCK = threading.Lock()


class TelloLike(Protocol):
    """What the emulator needs from a drone (:class:`flyanchor.sim.tello.TelloDrone` provides it)."""

    @property
    def mode(self) -> str: ...  # 'landed' | 'taking_off' | 'flying' | 'landing' | 'emergency'

    def takeoff(self) -> bool: ...

    def land(self) -> bool: ...

    def emergency(self) -> None: ...

    def rc(self, a: int, b: int, c: int, d: int) -> None: ...

    def keepalive(self) -> None: ...

    def state_fields(self) -> dict[str, int | float]: ...


#: Field order and formats of the SDK 2.0 state string.
STATE_FORMAT: tuple[tuple[str, str], ...] = (
    ("pitch", "%d"), ("roll", "%d"), ("yaw", "%d"), ("vgx", "%d"), ("vgy", "%d"), ("vgz", "%d"),
    ("templ", "%d"), ("temph", "%d"), ("tof", "%d"), ("h", "%d"), ("bat", "%d"), ("baro", "%.2f"),
    ("time", "%d"), ("agx", "%.2f"), ("agy", "%.2f"), ("agz", "%.2f"),
)


def format_state(fields: dict[str, int | float]) -> str:
    """The SDK 2.0 state string of ``fields`` (keys of :data:`STATE_FORMAT`), ending in ``\\r\\n``."""
    parts = []
    for key, fmt in STATE_FORMAT:
        value = fields[key]
        parts.append(f"{key}:{fmt % (int(round(value)) if fmt == '%d' else float(value))};")
    return "".join(parts) + "\r\n"


def check_loopback_host(host: str, command_port: int) -> str:
    """Return ``host`` if it is a loopback IPv4 address usable by an emulated drone, else ValueError."""
    try:
        addr = ipaddress.IPv4Address(host)
    except (ipaddress.AddressValueError, ValueError):
        raise ValueError(f"host must be an IPv4 loopback address 127.x.y.z, got {host!r}") from None
    if not addr.is_loopback:
        raise ValueError(f"host must be a loopback address (127.0.0.0/8), got {host!r}: the emulator binds loopback only")
    if str(addr) == "127.0.0.1" and command_port == 8889:
        raise ValueError(
            "host 127.0.0.1 is the client's own address on port 8889; give each emulated drone "
            "127.0.0.2, 127.0.0.3, ..."
        )
    return str(addr)


@dataclass
class _Pending:
    command: str
    address: tuple[str, int]
    deadline: float


@dataclass(order=True)
class _Queued:
    due_s: float
    seq: int
    payload: Any = field(compare=False)


def _check_probability(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (0.0 <= float(value) < 1.0):
        raise ValueError(f"{name} must be a probability in [0, 1), got {value!r}")
    return float(value)


def _check_delay(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"{name} must be a finite delay >= 0 [s], got {value!r}")
    return float(value)


class LinkImpairment:
    """One direction of an impaired UDP link: loss, latency with jitter and reordering of its datagrams.

    :meth:`submit` takes a datagram sent at ``now_s`` [s; the owner's clock — the simulated time in a
    :class:`~flyanchor.mission.udp_rig.UdpSimRig`] and either loses it (probability ``loss``) or queues
    it for delivery at ``now_s + max(0, latency_s + U(−jitter_s, +jitter_s))``; :meth:`release_due`
    delivers the queued datagrams that are due, in the order of their due times. Jitter alone keeps the
    order (a datagram is never due before the one queued ahead of it, as behind a single radio queue), so
    every delivery lies within ``[t + latency_s − jitter_s, t + latency_s + jitter_s]`` of its sending
    ``t`` (never before ``t``). With probability ``reorder`` a datagram is *held back*: it is delivered
    right after the next datagram of this direction (the out-of-order delivery), or ``max_hold_s`` [s]
    after its own due time if none follows by then; while one is held, the next is never held.

    ``rng``: the stream every draw comes from (one uniform per datagram for the loss when ``loss`` > 0,
    one for the jitter when ``jitter_s`` > 0, one for the reordering when ``reorder`` > 0 and none is
    held). Counts (:meth:`counts`): ``datagrams`` submitted, ``dropped``, ``delayed`` (delivered later
    than sent: latency, FIFO wait or held back) and ``reordered`` (held back). Thread-safe: the owner's
    thread submits and releases, others may read :meth:`next_due` and :meth:`counts`.
    """

    def __init__(self, loss: float = 0.0, latency_s: float = 0.0, jitter_s: float = 0.0, reorder: float = 0.0,
                 rng: np.random.Generator | None = None, *, max_hold_s: float = 0.2) -> None:
        self.loss = _check_probability("loss", loss)
        self.latency_s = _check_delay("latency_s", latency_s)
        self.jitter_s = _check_delay("jitter_s", jitter_s)
        self.reorder = _check_probability("reorder", reorder)
        self.max_hold_s = _check_delay("max_hold_s", max_hold_s)
        if rng is None and (self.loss or self.jitter_s or self.reorder):
            raise ValueError("rng is required when loss, jitter_s or reorder is on (the impairment's own stream)")
        self.rng = rng
        self.datagrams = 0
        self.dropped = 0
        self.delayed = 0
        self.reordered = 0
        self._queue: list[_Queued] = []
        self._held: _Queued | None = None
        self._last_due_s = -math.inf
        self._seq = 0
        self._lock = threading.Lock()

    @property
    def passthrough(self) -> bool:
        """True when it changes nothing (no loss, no delay, no reordering)."""
        return not (self.loss or self.latency_s or self.jitter_s or self.reorder)

    def submit(self, payload: Any, now_s: float) -> float | None:
        """Queue ``payload`` sent at ``now_s`` [s]: its due time [s] (``inf`` while held back), or None when lost."""
        with self._lock:
            self.datagrams += 1
            rng = self.rng
            if self.loss and rng is not None and rng.random() < self.loss:
                self.dropped += 1
                return None
            delay = self.latency_s
            if self.jitter_s and rng is not None:
                delay += float(rng.uniform(-self.jitter_s, self.jitter_s))
            due = max(now_s + max(delay, 0.0), self._last_due_s)
            held, self._held = self._held, None
            if held is None and self.reorder and rng is not None and rng.random() < self.reorder:
                self._held = self._item(due, payload)
                self.reordered += 1
                self.delayed += 1
                return math.inf
            self._last_due_s = due
            heapq.heappush(self._queue, self._item(due, payload))
            if due > now_s:
                self.delayed += 1
            if held is not None:  # the one held back goes right after this one
                held.due_s = max(held.due_s, due)
                held.seq = self._next_seq()
                heapq.heappush(self._queue, held)
            return due

    def release_due(self, now_s: float, deliver: Callable[[Any], None]) -> int:
        """Deliver (``deliver(payload)``, in due order) every datagram due by ``now_s`` [s]; how many.
        A datagram leaves the queue only once delivered (:meth:`next_due` shows it until then)."""
        n = 0
        with self._lock:
            if self._held is not None and self._held.due_s + self.max_hold_s <= now_s:  # nothing followed it
                held, self._held = self._held, None
                held.seq = self._next_seq()
                heapq.heappush(self._queue, held)
            while self._queue and self._queue[0].due_s <= now_s:
                deliver(self._queue[0].payload)
                heapq.heappop(self._queue)
                n += 1
        return n

    def next_due(self) -> float | None:
        """When [s] the next datagram is due (a held-back one: at the latest), or None when none waits."""
        with self._lock:
            due = self._queue[0].due_s if self._queue else None
            if self._held is not None:
                hold = self._held.due_s + self.max_hold_s
                due = hold if due is None else min(due, hold)
            return due

    @property
    def pending(self) -> int:
        """Datagrams queued or held back, not yet delivered."""
        with self._lock:
            return len(self._queue) + (self._held is not None)

    def counts(self) -> dict[str, int]:
        """``{datagrams, dropped, delayed, reordered}`` so far."""
        with self._lock:
            return {"datagrams": self.datagrams, "dropped": self.dropped, "delayed": self.delayed,
                    "reordered": self.reordered}

    def _item(self, due_s: float, payload: Any) -> _Queued:
        return _Queued(due_s, self._next_seq(), payload)

    def _next_seq(self) -> int:
        self._seq += 1
        return self._seq


class TelloSdkServer:
    """Serve ``drone`` as a Tello EDU at ``host:command_port`` on loopback (see the module docstring).

    ``clock`` (wall time [s], default :func:`time.monotonic`) paces the state stream and bounds the
    wait for a manoeuvre's reply (``manoeuvre_timeout_s``, then ``error``). ``uplink`` / ``downlink``:
    the :class:`LinkImpairment` of the datagrams received / sent (None: none; see also :meth:`impair`),
    timed on ``clock``. The server starts on construction; use it as a context manager or call :meth:`close`.
    """

    def __init__(self, drone: TelloLike, host: str = "127.0.0.2", command_port: int = 8889,
                 state_port: int = 8890, state_rate_hz: float = 10.0,
                 clock: Callable[[], float] = time.monotonic, *, manoeuvre_timeout_s: float = 30.0,
                 reply_to_emergency: bool = False, serial_number: str | None = None,
                 uplink: LinkImpairment | None = None, downlink: LinkImpairment | None = None) -> None:
        for name, port in (("command_port", command_port), ("state_port", state_port)):
            if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
                raise ValueError(f"{name} must be an integer port in 1..65535, got {port!r}")
        if not (isinstance(state_rate_hz, (int, float)) and math.isfinite(state_rate_hz) and 0 < state_rate_hz <= 1000):
            raise ValueError(f"state_rate_hz must lie in (0, 1000], got {state_rate_hz!r}")
        self.host = check_loopback_host(host, command_port)
        self.command_port = command_port
        self.state_port = state_port
        self.state_period_s = 1.0 / float(state_rate_hz)
        self.drone = drone
        self.clock = clock
        self.manoeuvre_timeout_s = float(manoeuvre_timeout_s)
        self.reply_to_emergency = reply_to_emergency
        self.serial_number = serial_number or f"0TQZSIM{int(ipaddress.IPv4Address(self.host)) & 0xFFFF:05d}"

        self.sdk_mode = False
        self.client_host: str | None = None
        self.speed_cmps = 100.0
        self.log: list[tuple[str, str]] = []  # (command, reply or '' for none); bounded below
        self.state_packets_sent = 0  # generated (then lost, queued or put on the wire by the downlink)
        #: [s; clock] when the latest state packet was put on the wire (after the downlink's delay), None before
        self.last_state_delivered_s: float | None = None
        #: the latest well-formed rc values received and not lost on the uplink (queued or applied), None before
        self.rc_received: tuple[int, int, int, int] | None = None
        #: ``emergency`` datagrams that reached the server (lost on the uplink ones included)
        self.emergencies_received = 0
        self.uplink: LinkImpairment | None = None
        self.downlink: LinkImpairment | None = None
        self.impair(uplink, downlink)
        self._pending: list[_Pending] = []
        self._next_state = 0.0
        self._stop = threading.Event()

        key = (self.host, command_port)
        with _BOUND_LOCK:
            if key in _BOUND:
                raise ValueError(f"an emulated drone already serves {self.host}:{command_port}")
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                sock.bind(key)
            except OSError as exc:
                sock.close()
                raise OSError(
                    f"cannot bind {self.host}:{command_port} ({exc}); a client socket bound to the wildcard "
                    "address on this port without SO_REUSEADDR blocks it (see prepare_djitellopy_loopback)"
                ) from exc
            _BOUND.add(key)
        self._sock = sock
        self._thread = threading.Thread(target=self._serve, name=f"tello-sdk-{self.host}", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ lifecycle
    def close(self, timeout_s: float = 2.0) -> None:
        """Stop the server thread, join it and close the socket (idempotent)."""
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout_s)
        try:
            self._sock.close()
        finally:
            with _BOUND_LOCK:
                _BOUND.discard((self.host, self.command_port))

    def __enter__(self) -> "TelloSdkServer":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def running(self) -> bool:
        """True while the server thread runs."""
        return self._thread.is_alive()

    def impair(self, uplink: LinkImpairment | None, downlink: LinkImpairment | None) -> None:
        """From now on, pass the received datagrams through ``uplink`` and the sent ones through
        ``downlink`` (None: that direction unimpaired). TypeError unless each is a LinkImpairment or None."""
        for name, imp in (("uplink", uplink), ("downlink", downlink)):
            if imp is not None and not isinstance(imp, LinkImpairment):
                raise TypeError(f"{name} must be a LinkImpairment or None, got {imp!r}")
        self.downlink = downlink
        self.uplink = uplink

    @property
    def next_state_s(self) -> float:
        """[s; clock] when the next state packet is sent (meaningful in SDK mode)."""
        return self._next_state

    # ------------------------------------------------------------------ loop
    def _serve(self) -> None:
        while not self._stop.is_set():
            now = self.clock()
            wait = 0.02
            if self.sdk_mode:
                wait = min(wait, self._next_state - now)
            for imp in (self.uplink, self.downlink):
                due = imp.next_due() if imp is not None else None
                if due is not None:  # wake for the next datagram due
                    wait = min(wait, due - now)
            wait = max(0.0, wait)
            try:
                readable, _, _ = select.select([self._sock], [], [], wait)
            except (OSError, ValueError):
                break
            if readable:
                try:
                    data, address = self._sock.recvfrom(2048)
                except OSError:
                    if self._stop.is_set():
                        break
                    continue
                self._receive(data, address)
            self._flush()
            self._poll_pending()
            if self.sdk_mode and self.clock() >= self._next_state:
                self._send_state()

    def _receive(self, data: bytes, address: tuple[str, int]) -> None:
        """A datagram from the socket: handled at once, or through the uplink impairment."""
        rc = _rc_values(data)
        if data.strip() == b"emergency":
            self.emergencies_received += 1
        uplink = self.uplink
        if uplink is None:
            if rc is not None:
                self.rc_received = rc
            self._handle(data, address)
            return
        if uplink.submit((data, address), self.clock()) is not None and rc is not None:
            self.rc_received = rc
        uplink.release_due(self.clock(), self._deliver_received)

    def _deliver_received(self, item: tuple[bytes, tuple[str, int]]) -> None:
        self._handle(*item)

    def _flush(self) -> None:
        """Handle and send every impaired datagram due by now."""
        for imp, deliver in ((self.uplink, self._deliver_received), (self.downlink, self._put_on_wire)):
            if imp is not None:
                imp.release_due(self.clock(), deliver)

    def _send(self, text: str, address: tuple[str, int], *, state: bool = False) -> None:
        downlink = self.downlink
        if downlink is None:
            self._put_on_wire((text.encode("ascii"), address, state))
            return
        downlink.submit((text.encode("ascii"), address, state), self.clock())
        downlink.release_due(self.clock(), self._put_on_wire)

    def _put_on_wire(self, item: tuple[bytes, tuple[str, int], bool]) -> None:
        data, address, state = item
        t = float(self.clock())  # before sending: the receiver's clock reads at least this on arrival
        try:
            self._sock.sendto(data, address)
        except OSError:
            pass
        if state:
            self.last_state_delivered_s = t

    def _reply(self, command: str, text: str, address: tuple[str, int]) -> None:
        self._record(command, text)
        self._send(text, address)

    def _record(self, command: str, reply: str) -> None:
        self.log.append((command, reply))
        if len(self.log) > 1000:
            del self.log[:500]

    def _send_state(self) -> None:
        if self.client_host is None:
            return
        self._send(format_state(self.drone.state_fields()), (self.client_host, self.state_port), state=True)
        self.state_packets_sent += 1
        now = self.clock()
        self._next_state = max(self._next_state + self.state_period_s, now)

    def _poll_pending(self) -> None:
        if not self._pending:
            return
        mode = self.drone.mode
        now = self.clock()
        keep: list[_Pending] = []
        for p in self._pending:
            if p.command == "takeoff":
                done = "ok" if mode == "flying" else ("error" if mode in ("landing", "landed", "emergency") else None)
            else:  # land
                done = "ok" if mode == "landed" else ("error" if mode in ("taking_off", "flying") else None)
            if done is None and now > p.deadline:
                done = "error"
            if done is None:
                keep.append(p)
            else:
                self._reply(p.command, done, p.address)
        self._pending = keep

    # ------------------------------------------------------------------ protocol
    def _handle(self, data: bytes, address: tuple[str, int]) -> None:
        try:
            text = data.decode("ascii").strip()
        except UnicodeDecodeError:
            text = None
        if not self.sdk_mode and text != "command":
            self._record(repr(data[:60]), "")  # ignored before SDK mode
            return
        if text is None or not text or any(not (ch.isprintable()) for ch in text):
            self._reply(repr(data[:60]), "error", address)
            return
        reply = self._execute(text, address)
        if reply is not None:
            self._reply(text, reply, address)
        else:
            self._record(text, "")

    def _execute(self, text: str, address: tuple[str, int]) -> str | None:
        """Run one command; the reply text, or None for no (or a deferred) reply."""
        words = text.split()
        cmd, args = words[0], words[1:]
        drone = self.drone

        if cmd == "rc":
            if len(args) != 4:
                return "error"
            try:
                values = [int(a) for a in args]
            except ValueError:
                return "error"
            try:
                drone.rc(*values)
            except ValueError:
                return "error"
            return None
        if args and cmd in ("command", "takeoff", "land", "emergency", "stop", "keepalive", "streamon",
                            "streamoff") or (cmd.endswith("?") and args):
            return "error"
        if cmd == "command":
            first = not self.sdk_mode
            self.sdk_mode = True
            self.client_host = address[0]
            drone.keepalive()
            if first:
                self._next_state = self.clock()  # first state packet right after the reply
            return "ok"
        if cmd == "takeoff":
            if not drone.takeoff():
                return "error"
            self._pending.append(_Pending("takeoff", address, self.clock() + self.manoeuvre_timeout_s))
            return None
        if cmd == "land":
            if not drone.land():
                return "error"
            self._pending.append(_Pending("land", address, self.clock() + self.manoeuvre_timeout_s))
            return None
        if cmd == "emergency":
            drone.emergency()
            return "ok" if self.reply_to_emergency else None
        if cmd == "stop":
            if drone.mode != "flying":
                drone.keepalive()
                return "error"
            drone.rc(0, 0, 0, 0)
            return "ok"
        if cmd in ("keepalive", "streamon", "streamoff"):
            drone.keepalive()
            return "ok"
        if cmd == "speed":
            if len(args) != 1:
                return "error"
            try:
                value = float(args[0])
            except ValueError:
                return "error"
            if not (math.isfinite(value) and 10.0 <= value <= 100.0):
                return "error"
            drone.keepalive()
            self.speed_cmps = value
            return "ok"
        if cmd.endswith("?"):
            reply = self._read(cmd)
            if reply is not None:
                drone.keepalive()
            return reply if reply is not None else "error"
        return "error"

    def _read(self, cmd: str) -> str | None:
        if cmd == "speed?":
            return f"{self.speed_cmps:.1f}"
        if cmd == "wifi?":
            return "90"
        if cmd == "sdk?":
            return "20"
        if cmd == "sn?":
            return self.serial_number
        if cmd == "active?":
            return "ok"
        s = self.drone.state_fields()
        if cmd == "battery?":
            return f"{int(s['bat'])}"
        if cmd == "time?":
            return f"{int(s['time'])}s"
        if cmd == "height?":
            return f"{int(round(float(s['h']) / 10.0))}dm"
        if cmd == "temp?":
            return f"{int(s['templ'])}~{int(s['temph'])}C"
        if cmd == "attitude?":
            return f"pitch:{int(s['pitch'])};roll:{int(s['roll'])};yaw:{int(s['yaw'])};"
        if cmd == "baro?":
            return f"{float(s['baro']):.2f}"
        if cmd == "tof?":
            return f"{int(s['tof']) * 10}mm"
        if cmd == "acceleration?":
            return f"agx:{float(s['agx']):.2f};agy:{float(s['agy']):.2f};agz:{float(s['agz']):.2f};"
        return None


def sum_impairment_counts(impairments: Sequence[tuple[LinkImpairment, LinkImpairment]]) -> dict[str, dict[str, int]]:
    """``{"uplink": {datagrams, dropped, delayed, reordered}, "downlink": {...}}`` summed over the
    (uplink, downlink) pairs of ``impairments``."""
    keys = ("datagrams", "dropped", "delayed", "reordered")
    total = {d: dict.fromkeys(keys, 0) for d in ("uplink", "downlink")}
    for pair in impairments:
        for direction, imp in zip(("uplink", "downlink"), pair):
            for k, v in imp.counts().items():
                total[direction][k] += v
    return total


def _rc_values(data: bytes) -> tuple[int, int, int, int] | None:
    """The values of a well-formed ``rc a b c d`` datagram (-100..100 each), else None."""
    words = data.split()
    if len(words) != 5 or words[0] != b"rc":
        return None
    try:
        values = tuple(int(w) for w in words[1:])
    except ValueError:
        return None
    if any(not -100 <= v <= 100 for v in values):
        return None
    return values  # type: ignore[return-value]


def prepare_djitellopy_loopback() -> None:
    """Let DJITelloPy (unmodified) share port 8889 with emulated drones on this host.

    DJITelloPy creates, on its first ``Tello(...)``, one module-level client socket bound to
    ``("", 8889)`` *without* ``SO_REUSEADDR`` plus two module-level receiver threads (command
    responses from that socket; state from its own socket bound to ``("", 8890)``). Linux then refuses
    any emulator bound to ``127.0.0.N:8889``. This function performs that one-time set-up itself with
    the option set: it binds the client socket, stores it as ``djitellopy.tello.client_socket``,
    starts DJITelloPy's own receiver functions in daemon threads and marks them initialised, so later
    ``Tello(host)`` objects use them. Call it before the first ``Tello(...)``; calling it again is a
    no-op. RuntimeError if DJITelloPy was already initialised without the option.
    """
    import djitellopy.tello as dt  # optional dependency, only for loopback tests

    if dt.threads_initialized:
        sock = getattr(dt, "client_socket", None)
        if sock is not None and sock.getsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR):
            return
        raise RuntimeError(
            "DJITelloPy already bound its client socket without SO_REUSEADDR; call "
            "prepare_djitellopy_loopback() before the first Tello(...) of the process"
        )
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind(("", dt.Tello.CONTROL_UDP_PORT))
    dt.client_socket = sock
    threading.Thread(target=dt.Tello.udp_response_receiver, name="djitellopy-responses", daemon=True).start()
    threading.Thread(target=dt.Tello.udp_state_receiver, name="djitellopy-state", daemon=True).start()
    dt.threads_initialized = True
