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

Threading: one daemon thread per server receives commands and sends state. It calls the drone's
thread-safe methods (``rc``, ``takeoff``, ``land``, ``emergency``, ``keepalive``, ``state_fields``,
``mode``), which take the drone's lock; the physics thread steps the drone and MuJoCo. Replies that
wait for a manoeuvre are polled in the server loop, so the server keeps answering (e.g. an
``emergency`` during take-off) meanwhile. ``close()`` (or leaving the ``with`` block) stops the thread,
joins it and closes the socket.
"""

from __future__ import annotations

import ipaddress
import math
import select
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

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


class TelloSdkServer:
    """Serve ``drone`` as a Tello EDU at ``host:command_port`` on loopback (see the module docstring).

    ``clock`` (wall time [s], default :func:`time.monotonic`) paces the state stream and bounds the
    wait for a manoeuvre's reply (``manoeuvre_timeout_s``, then ``error``). The server starts on
    construction; use it as a context manager or call :meth:`close`.
    """

    def __init__(self, drone: TelloLike, host: str = "127.0.0.2", command_port: int = 8889,
                 state_port: int = 8890, state_rate_hz: float = 10.0,
                 clock: Callable[[], float] = time.monotonic, *, manoeuvre_timeout_s: float = 30.0,
                 reply_to_emergency: bool = False, serial_number: str | None = None) -> None:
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
        self.state_packets_sent = 0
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

    # ------------------------------------------------------------------ loop
    def _serve(self) -> None:
        while not self._stop.is_set():
            now = self.clock()
            wait = 0.02
            if self.sdk_mode:
                wait = max(0.0, min(wait, self._next_state - now))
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
                self._handle(data, address)
            self._poll_pending()
            if self.sdk_mode and self.clock() >= self._next_state:
                self._send_state()

    def _send(self, text: str, address: tuple[str, int]) -> None:
        try:
            self._sock.sendto(text.encode("ascii"), address)
        except OSError:
            pass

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
        self._send(format_state(self.drone.state_fields()), (self.client_host, self.state_port))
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
