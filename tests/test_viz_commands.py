"""``act3d viz`` and ``act3d data viz`` end to end with a tiny untrained checkpoint, the demo-file
observation pairing, CLI error messages, and the no-model import rule for the demo viewer."""

import subprocess
import sys

import numpy as np
import pytest
from fixtures_data import make_demo
from fixtures_models import CAMS, tiny_checkpoint
from PIL import Image

from act3d import geometry
from act3d.cli import main
from act3d.data.dataset import KeyposeDataset
from act3d.data.store import DemoReader, DemoWriter
from act3d.model import Act3D, Act3DConfig
from act3d.viz.demo_sample import demo_sample


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    root = tmp_path_factory.mktemp("viz")
    data = root / "demos.hdf5"
    with DemoWriter(data) as w:
        w.append(make_demo(size=48))  # not the model's 64x64: the policy resizes
        w.append(make_demo("push_box", 1, size=48, seed=1))
    tiny_checkpoint(root / "run" / "pretrained_model")
    return root, data


def test_act3d_viz_writes_page_and_one_png_per_camera(files, capsys):
    root, data = files
    out = root / "out"
    rc = main(["viz", "--checkpoint", str(root / "run"), "--data", str(data), "--demo", "1", "--keypose", "2",
               "--out", str(out), "--max-points", "2000"])
    assert rc == 0
    printed = capsys.readouterr().out
    for name in ["scene.html", "front.png", "left.png"]:
        assert (out / name).is_file() and str(out / name) in printed
    page = (out / "scene.html").read_text()
    assert "push box (variation 1)" in page and "observation at step 12, true keypose 2 at step 20" in page
    for cam in CAMS:
        img = np.asarray(Image.open(out / f"{cam}.png"))
        assert img.dtype == np.uint8 and img.shape[1] == 6 * 48  # enlarged to >= 256 px


def test_demo_sample_pairs_like_the_training_dataset(files):
    _, data = files
    ds = KeyposeDataset(data, CAMS)
    with DemoReader(data) as reader:
        view = reader[0]
        for k in range(len(view.keypose_indices)):
            s, item = demo_sample(view, k), ds[k]
            assert np.allclose(s.observation.ee_position, item["ee_position"], atol=1e-6)
            assert np.allclose(s.truth.position, item["target_position"], atol=1e-6)
            assert geometry.quat_angle(s.truth.quat, item["target_quat"].numpy()) < 1e-3
            assert s.truth.gripper_open == bool(item["target_gripper_open"])
            assert s.truth.ignore_collisions == bool(item["target_ignore_collisions"])
            rgb = np.stack([s.observation.cameras[c].rgb for c in CAMS])
            assert np.allclose(rgb.transpose(0, 3, 1, 2) / 255.0, item["rgb"].numpy(), atol=1e-6)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--demo", "7"], "--demo: 7 out of range"),
        (["--keypose", "5"], "keypose: 5 out of range"),
        (["--max-points", "0"], "--max-points"),
    ],
)
def test_act3d_viz_rejects_bad_arguments_by_name(files, capsys, args, message):
    root, data = files
    rc = main(["viz", "--checkpoint", str(root / "run"), "--data", str(data), "--out", str(root / "bad"), *args])
    assert rc == 2 and message in capsys.readouterr().err


def test_act3d_viz_names_a_missing_checkpoint(files, capsys):
    root, data = files
    rc = main(["viz", "--checkpoint", str(root / "nope"), "--data", str(data), "--out", str(root / "bad")])
    assert rc == 2 and "--checkpoint" in capsys.readouterr().err


def test_act3d_data_viz_writes_beside_the_file_by_default(files, capsys):
    root, data = files
    assert main(["data", "viz", str(data), "--demo", "1"]) == 0
    assert (root / "demos_viz" / "demo_1.html").is_file() and (root / "demos_viz" / "demo_1_keyposes.png").is_file()
    assert main(["data", "viz", str(data), "--demo", "2"]) == 2
    assert "demo: 2 out of range" in capsys.readouterr().err


def test_demo_viewer_and_video_overlay_do_not_import_the_model():
    code = ("import sys, act3d.viz.demo_viz, act3d.viz.project, act3d.viz.prediction, act3d.cli.data; "
            "bad = [m for m in sys.modules if m == 'torch' or m.startswith(('act3d.model', 'act3d.policy'))]; "
            "print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr


def test_act3d_viz_from_a_live_simulator_episode(tmp_path, capsys):
    from act3d.sim.world.cameras import DEFAULT_CAMERAS

    cameras = [c.name for c in DEFAULT_CAMERAS]
    cfg = Act3DConfig(backbone="none", language="minilm", embedding_dim=24, num_heads=2, num_ghost_points_eval=300,
                      workspace_lower=(-0.3, -0.5, -0.2), workspace_upper=(0.9, 0.5, 0.6),
                      extra={"cameras": cameras, "image_size": [64, 64]})
    Act3D(cfg).save_pretrained(tmp_path / "ckpt")
    rc = main(["viz", "--checkpoint", str(tmp_path / "ckpt"), "--sim", "reach_target", "--seed", "3",
               "--out", str(tmp_path / "out"), "--max-points", "2000"])
    assert rc == 0
    page = (tmp_path / "out" / "scene.html").read_text()
    assert "sim reach_target seed 3" in page and "truth = the scripted expert keypose 1" in page
    assert all((tmp_path / "out" / f"{c}.png").is_file() for c in cameras)
    assert main(["viz", "--checkpoint", str(tmp_path / "ckpt"), "--sim", "no_such_task", "--out", str(tmp_path)]) == 2
    assert "no_such_task" in capsys.readouterr().err
