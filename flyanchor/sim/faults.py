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
  ``tension_dropout=P`` — a reading is lost with probability P (the winch repeats its previous one).

A key may repeat (``vo_freeze=0@40,vo_freeze=1@60``). Random faults draw from their own stream
(seeded by the mission's seed), so a run stays reproducible and its physics untouched. What was
injected and when is :meth:`FaultInjector.summary` (the report's ``faults``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from flyanchor.config_loader import ConfigError
from flyanchor.recognition.detection import Detection
from flyanchor.sensors import OdomReading, WinchState

__all__ = ["AnchorAt", "FaultInjector", "FaultSpec", "load_faults", "parse_faults"]

#: the timed faults: one drone, from one instant on
TIMED_FAULTS = ("vo_freeze", "vo_stop", "drone_lost", "autoland")
#: the random faults: one number each
RATE_FAULTS = ("frame_drop", "detector_miss", "false_boxes", "tension_noise_n", "tension_dropout")
#: spurious boxes are of these classes (the shipped detector's)
FALSE_BOX_LABELS = ("bar", "branch", "anchor")
#: seed offset of the fault stream (apart from every stream of the world)
FAULT_SEED_OFFSET = 7_700_001


class AnchorAt(BaseModel):
    """A timed fault's drone ``anchor`` (index) and instant ``t_s`` [s; simulated time]."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    anchor: int = Field(ge=0, le=63)
    t_s: float = Field(ge=0.0, allow_inf_nan=False)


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

    @property
    def any(self) -> bool:
        """Whether any fault is on."""
        return any(getattr(self, k) for k in (*RATE_FAULTS, *TIMED_FAULTS))

    def text(self) -> str:
        """The spec in the command-line syntax (empty when no fault is on)."""
        parts = [f"{k}={getattr(self, k):g}" for k in RATE_FAULTS if getattr(self, k)]
        parts += [f"{k}={e.anchor}@{e.t_s:g}" for k in TIMED_FAULTS for e in getattr(self, k)]
        return ",".join(parts)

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
        elif key in RATE_FAULTS:
            if key in fields:
                raise ConfigError(f"--faults: {key} given twice")
            try:
                fields[key] = float(value)
            except ValueError:
                raise ConfigError(f"--faults: {key} = {value!r}: not a number") from None
        else:
            raise ConfigError(f"--faults: {key!r}: unknown fault (known: {', '.join((*RATE_FAULTS, *TIMED_FAULTS))})")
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
        raise ConfigError(f"{where}: {loc} = {e.get('input')!r}: {e['msg']}") from None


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
        self._pending = sorted(((e.t_s, k, e.anchor) for k in TIMED_FAULTS for e in getattr(spec, k)),
                               key=lambda x: x[0])
        self._world: Any = None
        self._rig: Any = None
        self._links: list[_FaultyDroneLink] = []

    def install(self, rig: Any, world: Any) -> None:
        """Wrap ``rig``'s devices and add the timed faults to its ``on_wait`` (the world changes between
        two control periods, as a real fault happens while the stack waits)."""
        self.spec.check_anchors(len(rig.drones))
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
        """The report's ``faults``: the timed faults as they took effect, the counts of the random ones."""
        return {"events": list(self.events), "frames_dropped": self.frames_dropped,
                "boxes_dropped": self.boxes_dropped, "false_boxes": self.false_boxes_added,
                "tension_readings_lost": self.tension_readings_lost}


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

