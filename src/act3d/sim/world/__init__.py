"""The simulated world and its rendering: the MuJoCo scene (robosuite's Panda on a table, the task's objects),
the four RLBench-named RGB-D cameras, and the render-quality presets.

- :mod:`act3d.sim.world.scene`           ``Scene``, ``build_model``: the model, the robot's state, body poses
- :mod:`act3d.sim.world.cameras`         camera specs, poses, the RGB-D renderer
- :mod:`act3d.sim.world.render_quality`  ``full`` / ``fast`` presets of what the software renderer draws
"""
