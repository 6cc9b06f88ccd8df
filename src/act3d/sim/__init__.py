"""A pip-installable table-top benchmark: robosuite's Franka Panda on MuJoCo 3.3, four RLBench-named
RGB-D cameras, a keypose executor (IK + straight line / RRTConnect + joint tracking), scripted
experts, demo recording and evaluation.

- :mod:`act3d.sim.world`      the scene and its rendering (cameras, render-quality presets)
- :mod:`act3d.sim.motion`     IK, the motion planner, the controller, the keypose executor
- :mod:`act3d.sim.tasks`      the 25 tasks, one file each (suites: :mod:`act3d.sim.suites`; the ``--tasks``
  names: :mod:`act3d.sim.task_names`)
- :mod:`act3d.sim.env`        ``SimEnv``: one task's episode, the one door to the simulator
- :mod:`act3d.sim.gym_env`    the tasks as Gymnasium environments ``act3d/<task>-v0`` (registered on import)
- :mod:`act3d.sim.runner`     the benchmark runner: workers, expert demos, evaluation, failure categories
- :mod:`act3d.sim.sim_robot`  the simulator as a real-robot ``Robot`` (server, client and control loop tests)

Conventions are those of :mod:`act3d.geometry`; the world frame is the robot base frame.
Headless rendering uses EGL unless ``MUJOCO_GL`` is already set. Importing this package is cheap (the
``act3d`` command's help reads the task and suite names from it); MuJoCo loads with :mod:`act3d.sim.world`.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
