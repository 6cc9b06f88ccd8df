"""Test-session setup. Headless rendering: MuJoCo picks its OpenGL backend when it is first imported,
and some test modules import ``mujoco`` before ``act3d.sim`` (which sets the same defaults)."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
