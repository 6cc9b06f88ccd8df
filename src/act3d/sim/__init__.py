"""A pip-installable table-top benchmark: robosuite's Franka Panda on MuJoCo 3.3, four RLBench-named
RGB-D cameras, a keypose executor (IK + straight line / RRTConnect + joint tracking), scripted
experts, demo recording and evaluation.

Conventions are those of :mod:`act3d.geometry`; the world frame is the robot base frame.
Headless rendering uses EGL unless ``MUJOCO_GL`` is already set.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

# Mesa's software OpenGL (llvmpipe) and Triton (imported by torch._dynamo, e.g. when transformers loads
# a text encoder) each carry an LLVM; loading Triton's after an EGL context exists crashes the process.
# Loading it first, when it is installed, makes any import order safe (tests/test_sim_render_order.py).
try:
    import triton  # noqa: F401
except ImportError:
    pass
