"""Where a simulated mission's wall time goes, phase by phase (``flyanchor run --profile``).

:class:`MissionProfiler` follows a lock-step simulated mission: after every ``rig.wait`` it books the
wall time and the simulated time since the previous one to the runner's phase (its first word: ``scan``,
``plan``, ``launch``, ``tie``, ``tension``, ``drive``), with the world's own timing of its parts
(:attr:`flyanchor.sim.world.SimWorld.step_timing`: the Tello controllers, the drone–wire coupling,
``mj_step``, the wires and winches, the T265 model, and the D455 renders). What is left of the wall
time is the stack's and the loop's (detector, recognition, EKFs, PIDs, recorder).

:meth:`MissionProfiler.summary` → ``{"phases": {phase: figures}, "total": figures}``, each with
``sim_s`` and ``wall_s`` [s], ``wall_per_sim_s`` [-], ``frames_per_sim_s`` [Hz] and
``ms_per_sim_s_<part>`` [ms of wall per simulated second] for every part of :data:`PROFILE_PARTS`
and ``stack`` (the rest).
"""

from __future__ import annotations

import time
from typing import Any

from flyanchor.sim.step_timing import STEP_TIMING_PARTS

__all__ = ["PROFILE_PARTS", "MissionProfiler", "phase_group"]

#: The world's timed parts: those of :meth:`SimWorld.step` and the D455 renders of
#: :meth:`SimWorld.render_camera_frame` (``render``).
PROFILE_PARTS: tuple[str, ...] = (*STEP_TIMING_PARTS, "render")


def phase_group(phase: str) -> str:
    """The phase's kind: its first word (``"tie 0,2"`` → ``"tie"``, ``"drive up return"`` → ``"drive"``)."""
    return phase.split(" ", 1)[0] if phase else "init"


class MissionProfiler:
    """Books a lock-step simulated mission's wall time to its phases and the world's parts (see the module)."""

    def __init__(self) -> None:
        self._timing: dict[str, float] = {}
        self._acc: dict[str, dict[str, float]] = {}
        self._world: Any = None
        self._runner: Any = None
        self._last: tuple[float, float, dict[str, float]] = (0.0, 0.0, {})

    def attach(self, rig: Any, runner: Any) -> None:
        """Follow ``runner`` on ``rig`` (a simulated rig: its ``world`` times its parts into this profiler)."""
        world = getattr(rig, "world", None)
        if world is None or not hasattr(world, "step_timing"):
            raise ValueError(f"profiling needs a simulated rig with a world, got {type(rig).__name__}")
        self._world, self._runner = world, runner
        world.step_timing = self._timing
        self._last = (time.perf_counter(), float(world.t), dict(self._timing))
        rig.on_wait.append(self.sample)

    def sample(self) -> None:
        """Book the time since the previous sample to the runner's current phase."""
        now, t = time.perf_counter(), float(self._world.t)
        wall0, t0, parts0 = self._last
        acc = self._acc.setdefault(phase_group(str(getattr(self._runner, "phase", ""))),
                                   {"sim_s": 0.0, "wall_s": 0.0, "frames": 0.0, **{k: 0.0 for k in PROFILE_PARTS}})
        acc["sim_s"] += t - t0
        acc["wall_s"] += now - wall0
        for k in (*PROFILE_PARTS, "frames"):
            acc[k] += self._timing.get(k, 0.0) - parts0.get(k, 0.0)
        self._last = (now, t, dict(self._timing))

    def summary(self) -> dict[str, Any]:
        """Per phase and in total: ``sim_s``, ``wall_s``, ``wall_per_sim_s``, ``frames_per_sim_s`` and
        ``ms_per_sim_s_<part>`` for :data:`PROFILE_PARTS` and ``stack`` (see the module)."""
        total = {k: sum(a[k] for a in self._acc.values()) for k in ("sim_s", "wall_s", "frames", *PROFILE_PARTS)}
        return {"phases": {name: _figures(a) for name, a in self._acc.items()}, "total": _figures(total)}


def _figures(acc: dict[str, float]) -> dict[str, float | None]:
    sim = acc["sim_s"]
    out: dict[str, float | None] = {"sim_s": sim, "wall_s": acc["wall_s"]}
    if sim <= 0.0:
        return out
    out["wall_per_sim_s"] = acc["wall_s"] / sim
    out["frames_per_sim_s"] = acc["frames"] / sim
    for k in PROFILE_PARTS:
        out[f"ms_per_sim_s_{k}"] = 1e3 * acc[k] / sim
    out["ms_per_sim_s_stack"] = 1e3 * (acc["wall_s"] - sum(acc[k] for k in PROFILE_PARTS)) / sim
    return out
