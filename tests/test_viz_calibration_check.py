"""``act3d viz --robot``: the calibration check of a live robot (fused clouds, end effector in every image)."""

import math

import numpy as np
from PIL import Image

from act3d import cli
from act3d.sim.env import SimEnv
from act3d.sim.sim_robot import SimRobot
from act3d.viz.calibration_check import calibration_check
from act3d.viz.project import project_to_image


def test_the_end_effector_is_drawn_where_the_calibration_puts_it_in_every_camera(tmp_path):
    env = SimEnv("reach_target")
    try:
        obs = SimRobot(env).get_observation()
    finally:
        env.close()
    result = calibration_check(obs, tmp_path / "check", max_points=4000)
    page = result.page.read_text()
    assert set(result.images) == set(obs.cameras) and all(n > 0 for n in result.points.values())
    assert all(f"{cam} (" in page for cam in obs.cameras)  # one legend entry per camera
    seen = 0
    for cam, view in obs.cameras.items():
        uv, visible = project_to_image(np.asarray(obs.ee_position)[None], view.intrinsics, view.extrinsics,
                                       view.rgb.shape[:2])
        drawn = np.asarray(Image.open(result.images[cam]))
        scale = max(1, math.ceil(256 / min(view.rgb.shape[:2])))
        raw = np.repeat(np.repeat(view.rgb, scale, axis=0), scale, axis=1)
        assert drawn.shape[0] >= raw.shape[0] and drawn.shape[1] == raw.shape[1]  # + the legend band
        if visible[0]:  # the marker changes the pixels at the projected end effector, and only around it
            u, v = (uv[0] * scale).astype(int)
            changed = np.any(drawn[: raw.shape[0]] != raw, axis=-1)
            assert changed[max(v - 3 * scale, 0): v + 3 * scale, max(u - 3 * scale, 0): u + 3 * scale].any()
            assert changed.mean() < 0.2
            seen += 1
    assert seen >= 2  # the front and the shoulder cameras see the gripper


def test_command_line(tmp_path, capsys):
    assert cli.main(["viz", "--robot", "sim:reach_target", "--out", str(tmp_path / "v"), "--max-points", "2000"]) == 0
    assert (tmp_path / "v" / "calibration.html").is_file() and (tmp_path / "v" / "front.png").is_file()
    assert "calibration.html" in capsys.readouterr().out
    assert cli.main(["viz", "--robot", "nonsense", "--out", str(tmp_path / "w")]) == 2
    assert "robot:" in capsys.readouterr().err
    assert cli.main(["viz", "--sim", "reach_target", "--out", str(tmp_path / "x")]) == 2
    assert "--checkpoint: required" in capsys.readouterr().err
