"""MuJoCo simulator of CubiX, its flying anchors and the paper's three scenes.

Submodules (import them directly; this package imports nothing heavy):

* :mod:`flyanchor.sim.scenario` — validated scene description (YAML under ``scenarios/``) and its
  seeded randomisation.
* :mod:`flyanchor.sim.mjcf` — MJCF text and compiled ``mujoco.MjModel`` of a scenario, with a
  :class:`~flyanchor.sim.mjcf.SceneIndex` of names and ids.
* :mod:`flyanchor.sim.camera` — the simulated RealSense D455 (aligned RGB + z-depth with stereo noise).

The stack only ever sees what these produce through its sensor interfaces (rendered frames, noisy
poses); the ground truth kept in ``SceneIndex`` is for the simulator, the tie judge and tests.
"""

import os as _os

# MuJoCo picks its OpenGL backend when it is first imported: default to headless EGL (Mesa).
_os.environ.setdefault("MUJOCO_GL", "egl")
