"""The parts of :meth:`flyanchor.sim.world.SimWorld.step` that it times into its ``step_timing`` dict
(a module of its own, so that benchmarks and profilers name them without loading MuJoCo)."""

from __future__ import annotations

__all__ = ["STEP_TIMING_PARTS"]

#: The parts of :meth:`SimWorld.step` timed into :attr:`SimWorld.step_timing`, in the order they run.
STEP_TIMING_PARTS: tuple[str, ...] = ("drones", "coupling", "mujoco", "wires", "sensors")
