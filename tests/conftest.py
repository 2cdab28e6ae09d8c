"""Test-session set-up: MuJoCo picks its GL backend at first import, so choose headless EGL first."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
