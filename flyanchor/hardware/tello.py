"""Tello EDU flying-anchor link through DJITelloPy, for drones in *station mode* (joined to the
robot's access point, each reached by its own IP address).

What DJITelloPy provides and what this module adds
--------------------------------------------------
Commands go through DJITelloPy's ``Tello`` object: its module-level client socket (UDP port 8889)
and its response receiver thread, which files every reply under the sender's IP
(``djitellopy.tello.drones[host]['responses']``). On top of it this link adds float time-outs, a
flush of stale replies before each command, retries, a battery check before take-off, an rc stream
and odometry.

State (UDP port 8890) is received by this module's own :class:`StateListener`, not by DJITelloPy's
state thread, because that thread (DJITelloPy 2.5.0) *ends for good* on the first datagram it cannot
decode as ASCII, stores whatever a packet from a known address parses to (a malformed packet wipes
the state), and binds ``("", 8890)`` without ``SO_REUSEADDR``. The listener tells drones apart by the
datagram's source address, accepts packets only from the addresses of open links (all others are
counted in :attr:`StateListener.dropped_foreign` and dropped), validates every packet
(:func:`parse_state`: every required field present once, integers where the SDK sends integers,
values within physical ranges) and drops malformed ones (counted per link) without ever stopping.

If DJITelloPy is not yet initialised, :func:`ensure_djitellopy_client` performs its one-time set-up
*without* its state thread (client socket with ``SO_REUSEADDR``, so emulated drones on
``127.0.0.N:8889`` can coexist). If DJITelloPy's own state thread already holds port 8890 (a plain
``djitellopy.Tello()`` or :func:`flyanchor.sim.tello_sdk.prepare_djitellopy_loopback` ran first), a
link needs another ``state_port`` (the SDK's ``port`` command, or the emulator's ``state_port``).

Conventions (verified against the emulator, :meth:`flyanchor.sim.tello.TelloDrone.state_fields`)
---------------------------------------------------------------------------------------------
The state's ``vgx, vgy, vgz`` [dm/s] are in the drone's odom frame with x forward, y *right*, z
*down* (FRD) and ``yaw`` [deg] is clockwise-positive relative to the take-off heading. The link's
odom frame is FLU (x forward, y left, z up, as :mod:`flyanchor.anchor_control.ekf` expects):
``v_odom = 0.1 · (vgx, −vgy, −vgz)`` [m/s], ``yaw_odom = −radians(yaw)``. The position ``p_odom`` is
the trapezoidal integral of ``v_odom`` over the state packets' arrival times (``clock``, default
``time.monotonic``; gaps longer than ``max_integration_gap_s`` are clamped), reset to 0 at each
take-off: its origin is the take-off point. Velocities are quantised to 0.1 m/s by the SDK, so the
position drifts; the EKF treats it as odometry with drift.

Safety
------
* rc is streamed at ``rc_rate_hz`` (≥ 10 Hz) while flying by a daemon thread that re-sends the
  latest :meth:`TelloLink.send_rc` command — the drone lands itself after 15 s without a command. A
  command older than ``rc_hold_s`` is replaced by ``rc 0 0 0 0`` (hover): a stalled controller never
  leaves a drone flying at its last velocity.
* Deadman: when the controller has not given a command for ``deadman_s`` (on the link's ``clock``:
  the wall clock on hardware, the simulated one over the emulator), the link stops streaming and
  lands the drone (:attr:`TelloLink.deadman_landed`; ``is_flying`` turns False). Time spent in a
  blocking take-off or landing of any link sharing its :class:`ManoeuvreGate` (one per rig) does not
  count: the controller cannot command meanwhile, and the other drones hover.
* take-off is refused (:class:`TakeoffRefused`, ``takeoff`` never sent) below ``min_battery_pct``.
* :meth:`TelloLink.close` lands first if flying. :meth:`TelloLink.emergency` cuts the motors.
* A drone that lands by itself (low battery, its watchdog) while the link flies it is seen in the
  state stream (down for ``LANDED_CONFIRM_S``): ``is_flying`` turns False
  (:attr:`TelloLink.landed_by_itself`), which the mission's drone watch reports.
* Take-off and landing are confirmed by the state stream (the height ``h`` above
  ``TAKEN_OFF_HEIGHT_M`` / at most ``LANDED_HEIGHT_M`` within ``command_timeout_s`` of the ``ok``), not by
  the ``ok`` alone: the SDK's replies carry no sequence number, and a late reply to an earlier command
  would otherwise acknowledge the next one.
"""

from __future__ import annotations

import contextlib
import errno
import ipaddress
import logging
import math
import re
import select
import socket
import threading
import time
from collections.abc import Callable, Collection, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flyanchor.frames import wrap_angle
from flyanchor.hardware.protocols import DroneLinkError, TakeoffRefused, check_rc
from flyanchor.sensors import OdomReading
from flyanchor.validate import check_in_range, check_positive

__all__ = [
    "StateListener",
    "TelloLink",
    "TelloState",
    "ensure_djitellopy_client",
    "parse_state",
]

LOG = logging.getLogger(__name__)

#: SDK state fields this link requires, with their allowed range (SDK units).
_REQUIRED_INT: dict[str, tuple[int, int]] = {
    "pitch": (-180, 180), "roll": (-180, 180), "yaw": (-360, 360),  # deg
    "vgx": (-100, 100), "vgy": (-100, 100), "vgz": (-100, 100),  # dm/s (±10 m/s)
    "h": (-1000, 10000),  # cm
    "bat": (0, 100),  # %
}
_OPTIONAL_INT: dict[str, tuple[int, int]] = {
    "templ": (-40, 150), "temph": (-40, 150), "tof": (0, 65535), "time": (0, 10**6),
    "mid": (-2, 8), "x": (-10000, 10000), "y": (-10000, 10000), "z": (-10000, 10000),
}
_OPTIONAL_FLOAT: dict[str, tuple[float, float]] = {
    "baro": (-1000.0, 10000.0), "agx": (-20000.0, 20000.0), "agy": (-20000.0, 20000.0), "agz": (-20000.0, 20000.0),
}
_INT_RE = re.compile(r"^-?\d{1,7}$")
_KEY_RE = re.compile(r"^[a-z]{1,8}$")
MAX_STATE_BYTES = 1024


@dataclass(frozen=True)
class TelloState:
    """One validated SDK state packet, converted to SI where the link uses it.

    ``fields``: every numeric field in SDK units; ``v_odom`` (3,) [m/s; odom FLU]; ``yaw_odom`` [rad;
    odom, counter-clockwise]; ``height_m`` [m] above the take-off point; ``battery_pct`` [%];
    ``t_s``: arrival time [s] on the link's clock.
    """

    fields: dict[str, float]
    v_odom: NDArray[np.float64]
    yaw_odom: float
    height_m: float
    battery_pct: float
    t_s: float = 0.0


def parse_state(data: bytes | str, t_s: float = 0.0) -> TelloState:
    """Parse and validate one SDK 2.0 state datagram; ValueError (naming the problem) if malformed.

    Accepted: ASCII, at most :data:`MAX_STATE_BYTES`, ``key:value;`` pairs (trailing ``\\r\\n``
    allowed), each key at most once; the fields of ``_REQUIRED_INT`` present as integers within their
    ranges; known optional fields (temperatures, tof, time, mission-pad ``mid/x/y/z``, ``baro``,
    ``agx/agy/agz``) valid when present; unknown keys (e.g. ``mpry``) are kept out of ``fields``.
    """
    if isinstance(data, bytes):
        if len(data) > MAX_STATE_BYTES:
            raise ValueError(f"state packet of {len(data)} bytes exceeds {MAX_STATE_BYTES}")
        try:
            text = data.decode("ascii")
        except UnicodeDecodeError:
            raise ValueError(f"state packet is not ASCII: {data[:40]!r}") from None
    else:
        text = data
    text = text.strip()
    if not text:
        raise ValueError("empty state packet")
    if not text.endswith(";"):
        raise ValueError(f"state packet must end with ';': {text[-40:]!r}")
    fields: dict[str, float] = {}
    seen: set[str] = set()
    for part in text[:-1].split(";"):
        key, sep, value = part.partition(":")
        if not sep or not _KEY_RE.match(key) or ":" in value or not value:
            raise ValueError(f"malformed state field {part[:40]!r}")
        if key in seen:
            raise ValueError(f"state field {key!r} appears twice")
        seen.add(key)
        if key in _REQUIRED_INT or key in _OPTIONAL_INT:
            lo, hi = _REQUIRED_INT.get(key) or _OPTIONAL_INT[key]
            if not _INT_RE.match(value):
                raise ValueError(f"state field {key} = {value[:20]!r} is not an integer")
            v = int(value)
            if not lo <= v <= hi:
                raise ValueError(f"state field {key} = {v} outside [{lo}, {hi}]")
            fields[key] = float(v)
        elif key in _OPTIONAL_FLOAT:
            try:
                f = float(value)
            except ValueError:
                raise ValueError(f"state field {key} = {value[:20]!r} is not a number") from None
            lo_f, hi_f = _OPTIONAL_FLOAT[key]
            if not (math.isfinite(f) and lo_f <= f <= hi_f):
                raise ValueError(f"state field {key} = {value[:20]!r} outside [{lo_f}, {hi_f}]")
            fields[key] = f
    missing = [k for k in _REQUIRED_INT if k not in fields]
    if missing:
        raise ValueError(f"state packet lacks fields {missing}")
    v_odom = 0.1 * np.array([fields["vgx"], -fields["vgy"], -fields["vgz"]])
    yaw_odom = float(wrap_angle(-math.radians(fields["yaw"])))
    return TelloState(fields, v_odom, yaw_odom, 0.01 * fields["h"], fields["bat"], float(t_s))


# ---------------------------------------------------------------------------------- state listener
class StateListener:
    """One UDP socket on ``(bind_host, port)`` receiving the state of every drone, routed by source IP.

    Shared by all links on the same port (:meth:`acquire` / :meth:`release`, reference counted). The
    receiver thread never ends on bad input: each datagram is handed to the handler registered for
    its source IP, or counted in :attr:`dropped_foreign` and dropped; handler exceptions are counted
    in :attr:`handler_errors`.
    """

    _instances: dict[tuple[str, int], "StateListener"] = {}
    _instances_lock = threading.Lock()

    def __init__(self, bind_host: str, port: int) -> None:
        self.bind_host, self.port = bind_host, port
        self._handlers: dict[str, Callable[[bytes], None]] = {}
        self._lock = threading.Lock()
        self.dropped_foreign = 0
        self.dropped_foreign_from: dict[str, int] = {}
        self.handler_errors = 0
        self.received = 0
        self._refs = 0
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((bind_host, port))
        except OSError as exc:
            sock.close()
            hint = (" (DJITelloPy's own state receiver binds ('', 8890) without SO_REUSEADDR once a plain "
                    "djitellopy.Tello() or prepare_djitellopy_loopback() has run in this process; use another "
                    "state_port)") if exc.errno == errno.EADDRINUSE else ""
            raise DroneLinkError(f"cannot bind the Tello state port {bind_host or '*'}:{port}: {exc}{hint}") from exc
        self._sock = sock
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"tello-state-{port}", daemon=True)
        self._thread.start()

    @classmethod
    def acquire(cls, bind_host: str, port: int) -> "StateListener":
        """The listener of ``(bind_host, port)``, created on first use; pair with :meth:`release`."""
        with cls._instances_lock:
            inst = cls._instances.get((bind_host, port))
            if inst is None:
                inst = cls(bind_host, port)
                cls._instances[(bind_host, port)] = inst
            inst._refs += 1
            return inst

    def release(self) -> None:
        """Drop one reference; the last one stops the thread and closes the socket."""
        with StateListener._instances_lock:
            self._refs -= 1
            if self._refs > 0:
                return
            StateListener._instances.pop((self.bind_host, self.port), None)
        self._stop.set()
        self._thread.join(2.0)
        self._sock.close()

    def register(self, host: str, handler: Callable[[bytes], None]) -> None:
        """Route datagrams from ``host`` to ``handler``; ValueError if another link has it."""
        with self._lock:
            if host in self._handlers:
                raise ValueError(f"a Tello link for {host} already listens on state port {self.port}")
            self._handlers[host] = handler

    def unregister(self, host: str) -> None:
        """Stop routing ``host`` (its packets then count as foreign)."""
        with self._lock:
            self._handlers.pop(host, None)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                readable, _, _ = select.select([self._sock], [], [], 0.1)
                if not readable:
                    continue
                data, addr = self._sock.recvfrom(4096)
            except (OSError, ValueError):
                if self._stop.is_set():
                    return
                time.sleep(0.01)
                continue
            self.received += 1
            with self._lock:
                handler = self._handlers.get(addr[0])
            if handler is None:
                self.dropped_foreign += 1
                if len(self.dropped_foreign_from) < 256 or addr[0] in self.dropped_foreign_from:
                    self.dropped_foreign_from[addr[0]] = self.dropped_foreign_from.get(addr[0], 0) + 1
                continue
            try:
                handler(data)
            except Exception:  # never let one packet end the receiver
                self.handler_errors += 1
                LOG.exception("Tello state handler failed")


# ---------------------------------------------------------------------------------- DJITelloPy
_DJI_LOCK = threading.Lock()


def ensure_djitellopy_client() -> Any:
    """Initialise DJITelloPy's module-level command socket and response thread once (without its
    state thread, see the module docstring) unless it already is; returns the ``djitellopy.tello``
    module. DJITelloPy's logger is lowered to WARNING (it logs every rc datagram at INFO)."""
    import djitellopy.tello as dt

    with _DJI_LOCK:
        if dt.Tello.LOGGER.level < logging.WARNING:
            dt.Tello.LOGGER.setLevel(logging.WARNING)
        if dt.threads_initialized:
            return dt
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(("", dt.Tello.CONTROL_UDP_PORT))
        dt.client_socket = sock
        threading.Thread(target=dt.Tello.udp_response_receiver, name="djitellopy-responses", daemon=True).start()
        dt.threads_initialized = True
        return dt


def _tello_class() -> type:
    """DJITelloPy's ``Tello`` without its ``__del__`` (which lands and deregisters the host whenever the
    object is garbage-collected — possibly after a newer link registered the same host)."""
    import djitellopy.tello as dt

    global _QuietTello
    if _QuietTello is None:
        class _Tello(dt.Tello):  # type: ignore[misc, valid-type]
            def __del__(self) -> None:  # the link lands and deregisters explicitly in close()
                pass

        _QuietTello = _Tello
    return _QuietTello


_QuietTello: type | None = None


# ---------------------------------------------------------------------------------- the link
#: a take-off is confirmed when the state shows the drone above this height [m] over its take-off point
TAKEN_OFF_HEIGHT_M = 0.2
#: a landing is confirmed when the state shows it at most this high [m] over its take-off point
LANDED_HEIGHT_M = 0.1
#: a flying drone whose downward range is at most this [m] (and height at most LANDED_HEIGHT_M, no
#: vertical speed) for LANDED_CONFIRM_S [s] has landed by itself
LANDED_TOF_M = 0.15
LANDED_CONFIRM_S = 1.0


class ManoeuvreGate:
    """Shared by the links of one rig: whether one of them is inside a blocking take-off or landing
    (the deadman does not count that time: the controller cannot command meanwhile)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._active = 0

    @property
    def active(self) -> bool:
        """Whether a manoeuvre is in progress."""
        return self._active > 0

    @contextlib.contextmanager
    def during(self) -> Iterator[None]:
        """The block is a blocking manoeuvre."""
        with self._lock:
            self._active += 1
        try:
            yield
        finally:
            with self._lock:
                self._active -= 1


@dataclass
class _RcCommand:
    values: tuple[int, int, int, int] = (0, 0, 0, 0)
    t_s: float = field(default_factory=time.monotonic)


class TelloLink:
    """:class:`~flyanchor.hardware.protocols.DroneLink` to one Tello EDU at ``address`` (station mode).

    Parameters (SI unless named otherwise):

    * ``address`` — the drone's IPv4 address on the robot's access point; ``allowed_addresses`` — the
      addresses of the hardware registry (``address`` must be one of them; guards against typos).
    * ``state_port`` — UDP port the drone sends its state to (SDK: 8890); ``bind_host`` — local
      address the state socket binds ("" = all).
    * ``rc_rate_hz`` ≥ 10 — rc stream rate while flying; ``rc_hold_s`` — an rc command older than this
      is replaced by hover; ``deadman_s`` (> ``rc_hold_s``, or None: off) — no command for this long
      lands the drone; ``gate`` — the :class:`ManoeuvreGate` shared with the rig's other links (None:
      its own).
    * ``min_battery_pct`` [%] — take-off refused below it.
    * ``command_timeout_s`` / ``takeoff_timeout_s`` / ``land_timeout_s`` [s] — reply time-outs;
      ``retries`` — extra attempts after a time-out (or an ``error`` reply, except for take-off).
    * ``connect_timeout_s`` [s] — wait for the first valid state packet in :meth:`connect`.
    * ``clock`` — time base [s] of the odometry integration and the deadman (tests and the emulated
      rig pass the simulator's clock).
    """

    def __init__(self, address: str, *, name: str | None = None, state_port: int = 8890, bind_host: str = "",
                 allowed_addresses: Collection[str] | None = None, rc_rate_hz: float = 20.0, rc_hold_s: float = 0.5,
                 deadman_s: float | None = 1.0, gate: ManoeuvreGate | None = None,
                 min_battery_pct: float = 20.0, command_timeout_s: float = 3.0, takeoff_timeout_s: float = 20.0,
                 land_timeout_s: float = 20.0, retries: int = 2, connect_timeout_s: float = 3.0,
                 max_integration_gap_s: float = 0.5, clock: Callable[[], float] = time.monotonic) -> None:
        try:
            self.address = str(ipaddress.IPv4Address(address))
        except (ipaddress.AddressValueError, ValueError):
            raise ValueError(f"address must be an IPv4 address, got {address!r}") from None
        if allowed_addresses is not None and self.address not in {str(a) for a in allowed_addresses}:
            raise ValueError(f"address {self.address} is not among the configured drone addresses {sorted(allowed_addresses)}")
        if isinstance(state_port, bool) or not isinstance(state_port, int) or not 1 <= state_port <= 65535:
            raise ValueError(f"state_port must be an integer port in 1..65535, got {state_port!r}")
        if not (isinstance(rc_rate_hz, (int, float)) and math.isfinite(rc_rate_hz) and 10.0 <= rc_rate_hz <= 100.0):
            raise ValueError(f"rc_rate_hz must lie in [10, 100] Hz (the drone lands after 15 s without a command), got {rc_rate_hz!r}")
        if isinstance(retries, bool) or not isinstance(retries, int) or not 0 <= retries <= 10:
            raise ValueError(f"retries must be an integer in 0..10, got {retries!r}")
        self.name = name or self.address
        self.state_port = state_port
        self.bind_host = bind_host
        self.rc_rate_hz = float(rc_rate_hz)
        self.rc_hold_s = check_positive("rc_hold_s", rc_hold_s)
        if deadman_s is not None and not (isinstance(deadman_s, (int, float)) and math.isfinite(deadman_s)
                                          and self.rc_hold_s < deadman_s <= 15.0):
            raise ValueError(f"deadman_s must be None or lie in (rc_hold_s, 15] s (the drone's own watchdog), got {deadman_s!r}")
        self.deadman_s = None if deadman_s is None else float(deadman_s)
        self.gate = gate if gate is not None else ManoeuvreGate()
        #: True once the deadman landed the drone (until the next take-off)
        self.deadman_landed = False
        #: True once the state showed the drone down while the link flew it (until the next take-off)
        self.landed_by_itself = False
        self._down_since_s: float | None = None
        self._deadman_cmd: _RcCommand | None = None
        self._quiet_since_s = 0.0  # [s; clock] since when the controller gave no command
        self.min_battery_pct = check_in_range("min_battery_pct", min_battery_pct, 0.0, 100.0)
        self.command_timeout_s = check_positive("command_timeout_s", command_timeout_s)
        self.takeoff_timeout_s = check_positive("takeoff_timeout_s", takeoff_timeout_s)
        self.land_timeout_s = check_positive("land_timeout_s", land_timeout_s)
        self.connect_timeout_s = check_positive("connect_timeout_s", connect_timeout_s)
        self.max_integration_gap_s = check_positive("max_integration_gap_s", max_integration_gap_s)
        self.retries = retries
        self.clock = clock

        self.malformed_dropped = 0
        self.last_malformed: str | None = None
        self.states_received = 0
        self.rc_sent = 0
        self.log: list[tuple[str, str | None]] = []  # (command, reply or None on time-out); bounded

        self._lock = threading.Lock()
        self._cmd_lock = threading.Lock()
        self._state: TelloState | None = None
        self._state_wall_s = 0.0
        self._p_odom = np.zeros(3)
        self._v_prev: NDArray[np.float64] | None = None
        self._t_prev: float | None = None
        self._rc = _RcCommand()
        self._flying = False
        self._rc_suspended = False
        self._connected = False
        self._closed = False
        self._tello: Any = None
        self._listener: StateListener | None = None
        self._rc_stop = threading.Event()
        self._rc_thread: threading.Thread | None = None

    # ------------------------------------------------------------------ lifecycle
    def connect(self) -> None:
        """Enter SDK mode (``command``) and wait for the first valid state packet; moves nothing.

        Raises :class:`DroneLinkError` (no reply, or no valid state within ``connect_timeout_s``).
        """
        if self._closed:
            raise DroneLinkError(f"{self.name}: link is closed")
        if self._connected:
            return
        dt = ensure_djitellopy_client()
        if self._listener is None:
            listener = StateListener.acquire(self.bind_host, self.state_port)
            try:
                listener.register(self.address, self._on_state)
            except ValueError:
                listener.release()
                raise
            self._listener = listener
        if self._tello is None:
            self._tello = _tello_class()(host=self.address, retry_count=1)
        try:
            self._control("command", self.command_timeout_s)
            end = time.monotonic() + self.connect_timeout_s
            while self.state() is None and time.monotonic() < end:
                time.sleep(0.02)
            if self.state() is None:
                raise DroneLinkError(
                    f"{self.name}: no valid state packet from {self.address} on UDP port {self.state_port} within "
                    f"{self.connect_timeout_s:g} s ({self.malformed_dropped} malformed dropped"
                    + (f"; last: {self.last_malformed}" if self.last_malformed else "") + ")")
        except BaseException:
            self._release_resources(dt)
            raise
        self._connected = True
        self._rc_stop.clear()
        self._rc_thread = threading.Thread(target=self._rc_loop, name=f"tello-rc-{self.address}", daemon=True)
        self._rc_thread.start()

    def close(self) -> None:
        """Land if flying (errors logged), stop the rc stream, release the state port; idempotent."""
        if self._closed:
            return
        try:
            if self._flying:
                try:
                    self.land()
                except DroneLinkError as exc:
                    LOG.error("%s: landing on close failed: %s", self.name, exc)
        finally:
            self._closed = True
            self._connected = False
            self._rc_stop.set()
            if self._rc_thread is not None and self._rc_thread is not threading.current_thread():
                self._rc_thread.join(2.0)
            self._release_resources(None)

    def _release_resources(self, dt: Any) -> None:
        if self._listener is not None:
            self._listener.unregister(self.address)
            self._listener.release()
            self._listener = None
        if self._tello is not None:
            try:
                import djitellopy.tello as dtm

                dtm.drones.pop(self.address, None)
            except ImportError:  # pragma: no cover
                pass
            self._tello = None

    def __enter__(self) -> "TelloLink":
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ state and odometry
    def _on_state(self, data: bytes) -> None:
        t = float(self.clock())
        try:
            st = parse_state(data, t)
        except ValueError as exc:
            with self._lock:
                self.malformed_dropped += 1
                self.last_malformed = str(exc)
            return
        with self._lock:
            v = st.v_odom
            if self._t_prev is not None and self._v_prev is not None:
                dt_s = min(max(t - self._t_prev, 0.0), self.max_integration_gap_s)
                self._p_odom = self._p_odom + 0.5 * (v + self._v_prev) * dt_s
            self._t_prev, self._v_prev = t, v
            self._state = st
            self._state_wall_s = time.monotonic()
            self.states_received += 1
            self._note_landed(st, t)

    def _note_landed(self, st: TelloState, t: float) -> None:
        """A drone the link flies whose state shows it down (ToF at most ``LANDED_TOF_M``, height at most
        ``LANDED_HEIGHT_M``, no vertical speed) for ``LANDED_CONFIRM_S`` landed by itself (its
        low-battery or watchdog landing): it is no longer flying (called with the lock held)."""
        tof_cm = st.fields.get("tof")
        down = (self._flying and tof_cm is not None and tof_cm <= 100.0 * LANDED_TOF_M
                and st.height_m <= LANDED_HEIGHT_M and abs(float(st.v_odom[2])) < 0.1)
        if not down:
            self._down_since_s = None
            return
        if self._down_since_s is None:
            self._down_since_s = t
        elif t - self._down_since_s >= LANDED_CONFIRM_S:
            LOG.error("%s: the state shows the drone down for %.1f s: it landed by itself", self.name, t - self._down_since_s)
            self._flying = False
            self.landed_by_itself = True
            self._down_since_s = None

    def state(self) -> TelloState | None:
        """The latest valid state packet, or None before the first."""
        with self._lock:
            return self._state

    @property
    def state_age_s(self) -> float:
        """Wall time [s] since the latest valid state packet (inf before the first)."""
        with self._lock:
            return math.inf if self._state is None else time.monotonic() - self._state_wall_s

    @property
    def foreign_dropped(self) -> int:
        """State datagrams dropped on this link's port because they came from no open link's address."""
        return 0 if self._listener is None else self._listener.dropped_foreign

    def odometry(self) -> OdomReading:
        """(p_odom [m], v_odom [m/s], yaw_odom [rad], t_s [s]: the state packet's arrival on ``clock``)
        in the odom frame (FLU, origin at take-off).

        :class:`DroneLinkError` before the first state packet.
        """
        with self._lock:
            st = self._state
            if st is None:
                raise DroneLinkError(f"{self.name}: no state received yet")
            return OdomReading(self._p_odom.copy(), st.v_odom.copy(), st.yaw_odom, st.t_s)

    def _reset_odometry(self) -> None:
        with self._lock:
            self._p_odom = np.zeros(3)

    # ------------------------------------------------------------------ commands
    def _record(self, cmd: str, reply: str | None) -> None:
        self.log.append((cmd, reply))
        if len(self.log) > 500:
            del self.log[:250]

    def _request(self, cmd: str, timeout_s: float) -> str | None:
        """Send ``cmd`` once and wait ≤ ``timeout_s`` [s] for this drone's reply (None on time-out)."""
        if self._tello is None:
            raise DroneLinkError(f"{self.name}: not connected")
        import djitellopy.tello as dt

        with self._cmd_lock:
            entry = dt.drones.get(self.address)
            if entry is None:
                raise DroneLinkError(f"{self.name}: DJITelloPy no longer knows host {self.address}")
            responses = entry["responses"]
            responses.clear()  # a late reply to an earlier command must not answer this one
            self._tello.send_command_without_return(cmd)
            end = time.monotonic() + timeout_s
            while True:
                if responses:
                    raw = responses.pop(0)
                    reply = raw.decode("utf-8", "replace").strip() if isinstance(raw, bytes) else str(raw).strip()
                    self._record(cmd, reply)
                    return reply
                if time.monotonic() >= end:
                    self._record(cmd, None)
                    return None
                time.sleep(0.005)

    def _control(self, cmd: str, timeout_s: float, *, retry_on_error: bool = True) -> None:
        """Send a control command until it is acknowledged with ``ok`` (1 + ``retries`` attempts)."""
        last: str | None = None
        for _ in range(1 + self.retries):
            last = self._request(cmd, timeout_s)
            if last is not None and last.lower() == "ok":
                return
            if last is not None and not retry_on_error:
                break
        raise DroneLinkError(f"{self.name}: {cmd!r} not acknowledged after {1 + self.retries} attempt(s); "
                             f"last reply: {last if last is not None else f'none within {timeout_s:g} s'}")

    def _read(self, cmd: str, parse: Callable[[str], float]) -> float:
        last: str | None = None
        for _ in range(1 + self.retries):
            last = self._request(cmd, self.command_timeout_s)
            if last is None or "error" in last.lower():
                continue
            try:
                return parse(last)
            except ValueError:
                continue
        raise DroneLinkError(f"{self.name}: {cmd!r} gave no valid answer after {1 + self.retries} attempt(s); last: {last!r}")

    def battery_pct(self) -> float:
        """Battery charge [%] from ``battery?`` (with retries), else from a state packet < 1 s old."""

        def parse(text: str) -> float:
            v = int(text)
            if not 0 <= v <= 100:
                raise ValueError(text)
            return float(v)

        try:
            return self._read("battery?", parse)
        except DroneLinkError:
            st = self.state()
            if st is not None and self.state_age_s < 1.0:
                return st.battery_pct
            raise

    def takeoff(self) -> None:
        """Check the battery, take off and return once the drone reports it complete.

        :class:`TakeoffRefused` (``takeoff`` not sent) below ``min_battery_pct`` or when the battery
        cannot be read; :class:`TakeoffRefused` when the drone answers ``error``. A time-out is retried
        only while the state still shows the drone on the ground (h ≤ 10 cm).
        """
        if not self._connected:
            raise DroneLinkError(f"{self.name}: connect() first")
        if self._flying:
            return
        try:
            bat = self.battery_pct()
        except DroneLinkError as exc:
            raise TakeoffRefused(f"{self.name}: battery unknown, take-off refused: {exc}") from exc
        if bat < self.min_battery_pct:
            raise TakeoffRefused(f"{self.name}: battery {bat:.0f} % is below the configured minimum "
                                 f"{self.min_battery_pct:g} %; take-off refused")
        self._reset_odometry()
        with self._lock:
            self._rc = _RcCommand((0, 0, 0, 0), time.monotonic())
        last: str | None = None
        self.deadman_landed = False
        self.landed_by_itself = False
        with self.gate.during():
            for _ in range(1 + self.retries):
                last = self._request("takeoff", self.takeoff_timeout_s)
                if last is not None and last.lower() == "ok":
                    # an "ok" may be a late reply to an earlier command: the state must show the drone up
                    self._start_flying()  # until shown otherwise it may fly: hover, deadman and close() apply
                    if not self._wait_state(lambda st: st.height_m > TAKEN_OFF_HEIGHT_M, self.command_timeout_s):
                        raise DroneLinkError(f"{self.name}: takeoff acknowledged, but the state shows no height above "
                                             f"{TAKEN_OFF_HEIGHT_M:g} m within {self.command_timeout_s:g} s "
                                             f"(h = {self._height_text()})")
                    return
                if last is not None:
                    raise TakeoffRefused(f"{self.name}: the drone answered {last!r} to takeoff")
                st = self.state()
                if st is not None and st.height_m > 0.1:  # it is up, the reply was lost
                    self._start_flying()
                    return
        raise DroneLinkError(f"{self.name}: takeoff not acknowledged within {self.takeoff_timeout_s:g} s "
                             f"({1 + self.retries} attempt(s))")

    def _wait_state(self, ok: Callable[[TelloState], bool], timeout_s: float) -> bool:
        """Whether a state packet received within ``timeout_s`` [s, wall] of now satisfies ``ok``."""
        end = time.monotonic() + timeout_s
        while True:
            with self._lock:
                st, t_wall = self._state, self._state_wall_s
            if st is not None and ok(st) and time.monotonic() - t_wall <= max(timeout_s, 1.0):
                return True
            if time.monotonic() >= end:
                return False
            time.sleep(0.01)

    def _height_text(self) -> str:
        st = self.state()
        return "no state" if st is None else f"{st.height_m:.2f} m"

    def _start_flying(self) -> None:
        with self._lock:  # the controller's commands count from now (the take-off blocked it)
            self._rc = _RcCommand((0, 0, 0, 0), time.monotonic())
        self._flying = True

    def land(self) -> None:
        """Land and return once the drone reports it down. The rc stream stops meanwhile and resumes
        if landing fails (:class:`DroneLinkError`)."""
        self._land_blocking()

    def _land_blocking(self) -> None:
        """:meth:`land` on this thread (what the deadman calls from the rc thread)."""
        if not self._connected:
            raise DroneLinkError(f"{self.name}: not connected")
        was_flying = self._flying
        self._flying = False
        try:
            with self.gate.during():
                self._control("land", self.land_timeout_s)
                # an "ok" may be a late reply to an earlier command: the state must show the drone down
                if not self._wait_state(lambda st: st.height_m <= LANDED_HEIGHT_M, self.command_timeout_s):
                    raise DroneLinkError(f"{self.name}: land acknowledged, but the state shows it above "
                                         f"{LANDED_HEIGHT_M:g} m after {self.command_timeout_s:g} s "
                                         f"(h = {self._height_text()})")
        except DroneLinkError:
            st = self.state()
            if st is not None and st.height_m <= 0.05 and abs(st.v_odom[2]) < 0.1:
                return  # already down (e.g. it auto-landed)
            self._flying = was_flying
            raise

    def emergency(self) -> None:
        """Cut the motors at once (sent twice, no reply awaited): the drone falls."""
        if self._tello is None:
            raise DroneLinkError(f"{self.name}: not connected")
        self._flying = False
        for _ in range(2):
            self._tello.send_command_without_return("emergency")
        self._record("emergency", None)

    def send_rc(self, a: int, b: int, c: int, d: int) -> None:
        """Set the rc command streamed while flying: a right, b forward, c up, d clockwise yaw
        (integers -100..100; ValueError names the channel)."""
        values = check_rc(a, b, c, d)
        with self._lock:
            self._rc = _RcCommand(values, time.monotonic())

    def suspend_rc_stream(self, suspended: bool = True) -> None:
        """Stop (or resume) streaming rc while flying — for tests and diagnostics only: a suspended
        stream lets the drone's 15-s command watchdog land it."""
        self._rc_suspended = bool(suspended)

    @property
    def is_flying(self) -> bool:
        """True between an acknowledged take-off and a landing / emergency."""
        return self._flying

    def _deadman_land(self, silent_s: float) -> None:
        """The controller fell silent: stop streaming and land (from the rc thread)."""
        LOG.error("%s: no command for %.1f s (deadman %.1f s): landing", self.name, silent_s, self.deadman_s)
        self.deadman_landed = True
        try:
            self._land_blocking()
        except DroneLinkError as exc:
            LOG.error("%s: deadman landing failed: %s", self.name, exc)
            self._flying = False  # stop streaming: the drone's own 15-s watchdog lands it

    def _rc_loop(self) -> None:
        period = 1.0 / self.rc_rate_hz
        next_t = time.monotonic()
        while not self._rc_stop.is_set():
            next_t += period
            self._rc_stop.wait(max(0.0, next_t - time.monotonic()))
            if self._rc_stop.is_set():
                return
            now = time.monotonic()
            if next_t < now - period:  # fell behind: do not burst
                next_t = now
            if not self._flying or self._rc_suspended or self._tello is None:
                continue
            with self._lock:
                cmd = self._rc
            if self.deadman_s is not None:
                t = float(self.clock())
                if cmd is not self._deadman_cmd or self.gate.active:  # a new command, or a manoeuvre
                    self._deadman_cmd, self._quiet_since_s = cmd, t
                elif t - self._quiet_since_s > self.deadman_s:
                    self._deadman_land(t - self._quiet_since_s)
                    continue
            values = cmd.values if now - cmd.t_s <= self.rc_hold_s else (0, 0, 0, 0)
            try:
                self._tello.send_command_without_return("rc {} {} {} {}".format(*values))
                self.rc_sent += 1
            except Exception as exc:  # keep streaming
                LOG.warning("%s: rc send failed: %s", self.name, exc)
