"""Fault injection for simulated missions: lost frames and boxes, frozen odometry, dead and self-landing
drones, noisy winch readings — applied by the simulator and the rig's devices, never by the stack.

A spec (``flyanchor run/eval --faults SPEC``, or a ``faults:`` mapping in a YAML file) is a
comma-separated list:

* ``frame_drop=P`` — each D455 frame is lost with probability P;
* ``detector_miss=P`` — each box of the detector is dropped with probability P;
  ``false_boxes=R`` — R spurious boxes per frame on average (Poisson), of every class, anywhere;
* ``vo_freeze=ANCHOR@T`` — that drone's odometry repeats its last reading from T [s] on;
  ``vo_stop=ANCHOR@T`` — it stops arriving (a link then keeps its last reading: the same to the stack);
* ``drone_lost=ANCHOR@T`` — its motors stop at T (battery dead): it falls, its odometry stops, and
  its link still believes it flies; ``autoland=ANCHOR@T`` — it lands by itself at T;
* ``tension_noise_n=S`` — white noise of S [N] on every winch tension reading;
  ``tension_dropout=P`` — a reading is lost with probability P (the winch repeats its previous one);
* ``--link udp`` only (the Tello SDK emulators' UDP links, :class:`~flyanchor.sim.tello_sdk.LinkImpairment`):
  ``udp_loss=P`` (0 ≤ P < 1) — each datagram, in both directions, is lost with probability P;
  ``udp_latency_ms=L`` or ``L±J`` (also ``L+-J``) — each is delivered L [ms] later plus a uniform
  jitter in [−J, +J] [ms] (never before it was sent; jitter alone keeps the order), in *simulated*
  time; ``udp_reorder=P`` — with probability P a datagram is held back and delivered right after the
  next one of its direction (at most 200 ms past its due time when none follows).

A key may repeat (``vo_freeze=0@40,vo_freeze=1@60``). Random faults draw from their own stream
(seeded by the mission's seed; each udp link direction from its own child of it), so a run stays
reproducible in what is drawn and its physics untouched. What was injected and when is
:meth:`FaultInjector.summary` (the report's ``faults``).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from flyanchor.config_loader import ConfigError
from flyanchor.recognition.detection import Detection
from flyanchor.sensors import OdomReading, WinchState
from flyanchor.sim.tello_sdk import LinkImpairment, sum_impairment_counts

__all__ = ["AnchorAt", "FaultInjector", "FaultSpec", "UdpLatency", "load_faults", "parse_faults"]

#: the timed faults: one drone, from one instant on
TIMED_FAULTS = ("vo_freeze", "vo_stop", "drone_lost", "autoland")
#: the random faults: one number each
RATE_FAULTS = ("frame_drop", "detector_miss", "false_boxes", "tension_noise_n", "tension_dropout")
#: spurious boxes are of these classes (the shipped detector's)
FALSE_BOX_LABELS = ("bar", "branch", "anchor")
#: the UDP link faults (``--link udp`` only): probabilities, and the latency ``L±J`` [ms]
UDP_RATE_FAULTS = ("udp_loss", "udp_reorder")
UDP_FAULTS = ("udp_loss", "udp_latency_ms", "udp_reorder")
#: seed offset of the fault stream (apart from every stream of the world)
FAULT_SEED_OFFSET = 7_700_001
#: first word of the spawn key of the udp links' streams (children of the fault stream's seed)
UDP_STREAM_KEY = 1
#: how much longer than its due time a held-back (reordered) datagram waits for the next one [s; simulated]
UDP_MAX_HOLD_S = 0.2
_LATENCY_RE = re.compile(r"^\s*([^±+]+?)\s*(?:(?:±|\+-)\s*(.+?)\s*)?$")


class AnchorAt(BaseModel):
    """A timed fault's drone ``anchor`` (index) and instant ``t_s`` [s; simulated time]."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    anchor: int = Field(ge=0, le=63)
    t_s: float = Field(ge=0.0, allow_inf_nan=False)


class UdpLatency(BaseModel):
    """A UDP link's one-way latency ``mean_ms`` [ms] with a uniform jitter of ±``jitter_ms`` [ms], in
    simulated time. Given as a number (no jitter), the text ``"L±J"`` / ``"L+-J"`` or a mapping."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    mean_ms: float = Field(0.0, ge=0.0, le=10_000.0, allow_inf_nan=False)
    jitter_ms: float = Field(0.0, ge=0.0, le=10_000.0, allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _from_text(cls, value: Any) -> Any:
        if isinstance(value, bool):
            raise ValueError(f"expected L or L±J (latency ± jitter [ms]), got {value!r}")
        if isinstance(value, (int, float)):
            return {"mean_ms": value}
        if isinstance(value, str):
            m = _LATENCY_RE.match(value)
            try:
                if m is None:
                    raise ValueError(value)
                return {"mean_ms": float(m.group(1)), "jitter_ms": float(m.group(2) or 0.0)}
            except ValueError:
                raise ValueError(f"expected L or L±J (latency ± jitter [ms]), got {value!r}") from None
        return value

    @property
    def any(self) -> bool:
        """Whether it delays anything."""
        return bool(self.mean_ms or self.jitter_ms)

    def text(self) -> str:
        """``L`` or ``L±J`` [ms]."""
        return f"{self.mean_ms:g}±{self.jitter_ms:g}" if self.jitter_ms else f"{self.mean_ms:g}"


class FaultSpec(BaseModel):
    """The faults of one run (all off by default)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    frame_drop: float = Field(0.0, ge=0.0, le=1.0, description="probability that a D455 frame is lost")
    detector_miss: float = Field(0.0, ge=0.0, le=1.0, description="probability that a detector box is dropped")
    false_boxes: float = Field(0.0, ge=0.0, le=50.0, description="spurious boxes per frame, on average")
    vo_freeze: list[AnchorAt] = Field(default_factory=list, description="odometry repeats its last reading from then on")
    vo_stop: list[AnchorAt] = Field(default_factory=list, description="odometry stops arriving from then on")
    drone_lost: list[AnchorAt] = Field(default_factory=list, description="motors stop then (battery dead)")
    autoland: list[AnchorAt] = Field(default_factory=list, description="the drone lands by itself then")
    tension_noise_n: float = Field(0.0, ge=0.0, le=1000.0, description="white noise on winch tension readings [N]")
    tension_dropout: float = Field(0.0, ge=0.0, le=1.0, description="probability that a winch reading is lost")
    udp_loss: float = Field(0.0, ge=0.0, lt=1.0, description="probability that a UDP datagram is lost (--link udp)")
    udp_latency_ms: UdpLatency = Field(default_factory=UdpLatency,
                                       description="UDP one-way latency ± jitter [ms; simulated time] (--link udp)")
    udp_reorder: float = Field(0.0, ge=0.0, lt=1.0, description="probability that a UDP datagram is held back "
                                                                "behind the next one (--link udp)")

    @property
    def any(self) -> bool:
        """Whether any fault is on."""
        return any(getattr(self, k) for k in (*RATE_FAULTS, *TIMED_FAULTS)) or self.udp_any

    @property
    def udp_any(self) -> bool:
        """Whether any UDP link fault is on."""
        return bool(self.udp_loss or self.udp_reorder or self.udp_latency_ms.any)

    def udp_keys(self) -> list[str]:
        """The UDP link faults that are on, as ``KEY=VALUE`` items."""
        parts = [f"{k}={getattr(self, k):g}" for k in UDP_RATE_FAULTS if getattr(self, k)]
        if self.udp_latency_ms.any:
            parts.insert(1 if self.udp_loss else 0, f"udp_latency_ms={self.udp_latency_ms.text()}")
        return parts

    def text(self) -> str:
        """The spec in the command-line syntax (empty when no fault is on)."""
        parts = [f"{k}={getattr(self, k):g}" for k in RATE_FAULTS if getattr(self, k)]
        parts += [f"{k}={e.anchor}@{e.t_s:g}" for k in TIMED_FAULTS for e in getattr(self, k)]
        parts += self.udp_keys()
        return ",".join(parts)

    def check_link(self, link: str) -> None:
        """ConfigError naming the first UDP link fault when ``link`` is not ``udp`` (only its emulators' links have datagrams)."""
        keys = self.udp_keys()
        if keys and link != "udp":
            raise ConfigError(f"--faults: {keys[0]}: needs --link udp (the Tello SDK emulator's UDP link), "
                              f"got --link {link}")

    def check_anchors(self, n_drones: int) -> None:
        """ConfigError naming the fault whose anchor is not one of the scene's ``n_drones`` drones."""
        for k in TIMED_FAULTS:
            for e in getattr(self, k):
                if e.anchor >= n_drones:
                    raise ConfigError(f"--faults: {k} = {e.anchor}@{e.t_s:g}: the scene has drones 0..{n_drones - 1}")


def parse_faults(text: str) -> FaultSpec:
    """The :class:`FaultSpec` of a command-line spec (see the module docstring); a YAML path (``.yaml`` /
    ``.yml``) is read as :func:`load_faults`. ConfigError (a ValueError) naming the item, the field and the value."""
    if text.strip().lower().endswith((".yaml", ".yml")):
        return load_faults(text.strip())
    fields: dict[str, Any] = {}
    for item in (s.strip() for s in text.split(",")):
        if not item:
            continue
        key, sep, value = item.partition("=")
        key, value = key.strip(), value.strip()
        if not sep or not value:
            raise ConfigError(f"--faults: {item!r}: expected KEY=VALUE (e.g. frame_drop=0.3, vo_freeze=0@40)")
        if key in TIMED_FAULTS:
            anchor, at, t = value.partition("@")
            try:
                fields.setdefault(key, []).append({"anchor": int(anchor), "t_s": float(t)})
            except ValueError:
                raise ConfigError(f"--faults: {key} = {value!r}: expected ANCHOR@T (drone index @ time [s])") from None
            if not at:
                raise ConfigError(f"--faults: {key} = {value!r}: expected ANCHOR@T (drone index @ time [s])")
        elif key in RATE_FAULTS or key in UDP_FAULTS:
            if key in fields:
                raise ConfigError(f"--faults: {key} given twice")
            if key == "udp_latency_ms":
                fields[key] = value  # L or L±J, parsed by UdpLatency
                continue
            try:
                fields[key] = float(value)
            except ValueError:
                raise ConfigError(f"--faults: {key} = {value!r}: not a number") from None
        else:
            known = ", ".join((*RATE_FAULTS, *TIMED_FAULTS, *UDP_FAULTS))
            raise ConfigError(f"--faults: {key!r}: unknown fault (known: {known})")
    return _validated(fields, "--faults")


def load_faults(path: str | Path) -> FaultSpec:
    """The :class:`FaultSpec` of the ``faults:`` mapping in YAML file ``path`` (keys as on the command
    line; a timed fault is a list of ``{anchor, t_s}``). ConfigError naming the file, field and value."""
    p = Path(path)
    try:
        doc = yaml.safe_load(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise ConfigError(f"{p}: cannot read faults: {exc}".splitlines()[0]) from None
    if not isinstance(doc, dict) or not isinstance(doc.get("faults"), dict):
        raise ConfigError(f"{p}: faults: expected a mapping under the key 'faults'")
    return _validated(doc["faults"], str(p))


def _validated(fields: dict[str, Any], where: str) -> FaultSpec:
    try:
        return FaultSpec(**fields)
    except ValidationError as exc:
        e = exc.errors()[0]
        loc = ".".join(str(x) for x in e["loc"])
        msg = str(e["msg"]).removeprefix("Value error, ")
        top = e["loc"][0] if e["loc"] else None
        if top == "udp_latency_ms" and len(e["loc"]) > 1 and top in fields:  # name the value as given
            raise ConfigError(f"{where}: {top} = {fields[top]!r}: {loc}: {msg}".splitlines()[0]) from None
        raise ConfigError(f"{where}: {loc} = {e.get('input')!r}: {msg}".splitlines()[0]) from None


class FaultInjector:
    """The faults of ``spec`` on one simulated run: :meth:`install` wraps the rig's camera, drone
    links and winches and watches the clock for the timed faults; :meth:`wrap_detector` wraps the
    detector. ``seed``: the mission's seed (the fault stream's)."""

    def __init__(self, spec: FaultSpec, seed: int) -> None:
        self.spec = spec
        self.rng = np.random.default_rng(int(seed) + FAULT_SEED_OFFSET)
        #: timed faults that took effect: {kind, anchor, t_s [s]} (in order)
        self.events: list[dict[str, Any]] = []
        self.frames_dropped = 0
        self.boxes_dropped = 0
        self.false_boxes_added = 0
        self.tension_readings_lost = 0
        self._seed = int(seed)
        #: (uplink, downlink) impairment of each udp link, once installed
        self.udp_impairments: list[tuple[LinkImpairment, LinkImpairment]] = []
        self._pending = sorted(((e.t_s, k, e.anchor) for k in TIMED_FAULTS for e in getattr(spec, k)),
                               key=lambda x: x[0])
        self._world: Any = None
        self._rig: Any = None
        self._links: list[_FaultyDroneLink] = []

    def install(self, rig: Any, world: Any) -> None:
        """Wrap ``rig``'s devices and add the timed faults to its ``on_wait`` (the world changes between
        two control periods, as a real fault happens while the stack waits); impair the UDP links of a
        rig that has them (``impair_links``: :class:`~flyanchor.mission.udp_rig.UdpSimRig`, whose links
        are connected by then), else ConfigError naming the first UDP fault."""
        self.spec.check_anchors(len(rig.drones))
        if self.spec.udp_any:
            impair = getattr(rig, "impair_links", None)
            if impair is None:
                raise ConfigError(f"--faults: {self.spec.udp_keys()[0]}: needs --link udp (the Tello SDK "
                                  f"emulator's UDP link), got a {type(rig).__name__}")
            self.udp_impairments = [(self.udp_impairment(i, "uplink"), self.udp_impairment(i, "downlink"))
                                    for i in range(len(rig.drones))]
            impair(self.udp_impairments)
        self._world, self._rig = world, rig
        if self.spec.frame_drop:
            rig.camera = _FaultyCamera(rig.camera, self)
        if self._pending:
            self._links = [_FaultyDroneLink(d, i, self) for i, d in enumerate(rig.drones)]
            rig.drones = list(self._links)
        if self.spec.tension_noise_n or self.spec.tension_dropout:
            rig.winches = [_FaultyWinch(w, self) for w in rig.winches]
        if self._pending:
            rig.on_wait.insert(0, self._apply_timed)

    def udp_impairment(self, link: int, direction: str) -> LinkImpairment:
        """The :class:`LinkImpairment` of ``direction`` (``"uplink"``: to the drone, ``"downlink"``: from
        it) of drone ``link``'s UDP link, timed in [s; simulated], drawing from its own stream (a child of
        the fault stream's seed: the same draws whatever the other links and faults draw)."""
        if direction not in ("uplink", "downlink"):
            raise ValueError(f"direction must be 'uplink' or 'downlink', got {direction!r}")
        seq = np.random.SeedSequence(self._seed + FAULT_SEED_OFFSET,
                                     spawn_key=(UDP_STREAM_KEY, int(link), 0 if direction == "uplink" else 1))
        lat = self.spec.udp_latency_ms
        return LinkImpairment(self.spec.udp_loss, lat.mean_ms / 1000.0, lat.jitter_ms / 1000.0, self.spec.udp_reorder,
                              np.random.default_rng(seq), max_hold_s=UDP_MAX_HOLD_S)

    def wrap_detector(self, detector: Any, image_size_px: tuple[int, int]) -> Any:
        """``detector`` with ``detector_miss`` / ``false_boxes`` applied to its boxes (itself when both
        are off); ``image_size_px`` (width, height) of the frames it sees."""
        if not (self.spec.detector_miss or self.spec.false_boxes):
            return detector
        return _FaultyDetector(detector, self, image_size_px)

    def _apply_timed(self) -> None:
        t = float(self._rig.time_s)
        while self._pending and self._pending[0][0] <= t:
            _, kind, i = self._pending.pop(0)
            link = self._links[i]
            if kind in ("vo_freeze", "vo_stop", "drone_lost"):
                link.odometry_frozen = True
            if kind == "drone_lost":
                link.believed_flying = bool(link.inner.is_flying)  # the link does not learn it
                self._world.drones[i].emergency()
            elif kind == "autoland":
                self._world.land(i)
            self.events.append({"kind": kind, "anchor": i, "t_s": t})

    def summary(self) -> dict[str, Any]:
        """The report's ``faults``: the timed faults as they took effect, the counts of the random ones;
        with UDP link faults also ``udp``: ``{"uplink": {datagrams, dropped, delayed, reordered},
        "downlink": {...}}`` summed over the links (uplink: received by the emulators, downlink: sent)."""
        out: dict[str, Any] = {"events": list(self.events), "frames_dropped": self.frames_dropped,
                               "boxes_dropped": self.boxes_dropped, "false_boxes": self.false_boxes_added,
                               "tension_readings_lost": self.tension_readings_lost}
        if self.spec.udp_any:
            out["udp"] = sum_impairment_counts(self.udp_impairments)
        return out


class _Wrapper:
    """Passes every attribute it does not define on to ``inner``."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


class _FaultyCamera(_Wrapper):
    def __init__(self, inner: Any, faults: FaultInjector) -> None:
        super().__init__(inner)
        self._faults = faults

    def read(self) -> Any:
        frame = self.inner.read()
        if frame is not None and self._faults.rng.random() < self._faults.spec.frame_drop:
            self._faults.frames_dropped += 1
            return None
        return frame


class _FaultyDroneLink(_Wrapper):
    def __init__(self, inner: Any, index: int, faults: FaultInjector) -> None:
        super().__init__(inner)
        self.index = index
        self.odometry_frozen = False
        self.believed_flying: bool | None = None  # set when the link no longer learns the drone's state
        self._last: OdomReading | None = None

    def odometry(self) -> OdomReading:
        if self.odometry_frozen and self._last is not None:
            return self._last
        reading = self.inner.odometry()
        self._last = OdomReading(np.array(reading.p_odom, dtype=np.float64), np.array(reading.v_odom, dtype=np.float64),
                                 float(reading.yaw_odom), float(reading.t_s))
        return reading

    @property
    def is_flying(self) -> bool:
        return self.believed_flying if self.believed_flying is not None else bool(self.inner.is_flying)


class _FaultyWinch(_Wrapper):
    def __init__(self, inner: Any, faults: FaultInjector) -> None:
        super().__init__(inner)
        self._faults = faults
        self._last: WinchState | None = None

    def read(self) -> WinchState:
        st = self.inner.read()
        f = self._faults
        if self._last is not None and f.spec.tension_dropout and f.rng.random() < f.spec.tension_dropout:
            f.tension_readings_lost += 1
            return self._last
        tension = float(st.tension_n)
        if f.spec.tension_noise_n:
            tension = max(0.0, tension + float(f.rng.normal(0.0, f.spec.tension_noise_n)))
        self._last = WinchState(float(st.paid_out_m), tension)
        return self._last


class _FaultyDetector(_Wrapper):
    def __init__(self, inner: Any, faults: FaultInjector, image_size_px: tuple[int, int]) -> None:
        super().__init__(inner)
        self._faults = faults
        self._w, self._h = int(image_size_px[0]), int(image_size_px[1])

    def detect(self, rgb: NDArray[np.uint8]) -> list[Detection]:
        f = self._faults
        boxes = list(self.inner.detect(rgb))
        if f.spec.detector_miss:
            keep = f.rng.random(len(boxes)) >= f.spec.detector_miss
            f.boxes_dropped += int(len(boxes) - keep.sum())
            boxes = [b for b, k in zip(boxes, keep) if k]
        if f.spec.false_boxes:
            for _ in range(int(f.rng.poisson(f.spec.false_boxes))):
                w = float(f.rng.uniform(12.0, 0.35 * self._w))
                h = float(f.rng.uniform(12.0, 0.35 * self._h))
                x0 = float(f.rng.uniform(0.0, self._w - w))
                y0 = float(f.rng.uniform(0.0, self._h - h))
                label = FALSE_BOX_LABELS[int(f.rng.integers(len(FALSE_BOX_LABELS)))]
                boxes.append(Detection((x0, y0, x0 + w, y0 + h), label, float(f.rng.uniform(0.3, 0.95))))
                f.false_boxes_added += 1
        return boxes

