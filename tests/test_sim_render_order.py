"""Regression: rendering with MuJoCo's EGL and then importing Triton (as torch._dynamo does when a
language model loads) used to kill the process with a segmentation fault."""

import subprocess
import sys

SCRIPT = """
import act3d.sim.world.cameras  # act3d.sim sets MUJOCO_GL=egl; the renderer's module loads Triton first
import mujoco
m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom size="0.1"/></worldbody></mujoco>')
r = mujoco.Renderer(m, 32, 32)
r.update_scene(mujoco.MjData(m))
r.render()
import torch._dynamo  # noqa: F401
print("ok")
"""


def test_render_then_import_dynamo_does_not_crash():
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().endswith("ok")
