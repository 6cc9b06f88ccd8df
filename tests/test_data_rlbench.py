import argparse
import os
import pickle
import sys
import types
from contextlib import contextmanager

import numpy as np
import pytest
from fixtures_data import BOX_CENTER, BOX_HALF, BOX_HEIGHT, RED, camera, make_demo, render
from PIL import Image

from act3d import geometry
from act3d.cli import data as commands
from act3d.data.file_check import validate_file
from act3d.data.rlbench import DEPTH_SCALE, import_rlbench, load_episode
from act3d.data.schema import DataError
from act3d.data.store import DemoReader

SIZE = 16
NEAR, FAR = 0.01, 3.0
QUAT_Z90 = np.array([0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)])  # xyzw: 90 degrees about z


class Demo:  # stand-ins pickled under RLBench's module names
    def __init__(self, observations):
        self._observations = observations
        self.random_seed = None


class Observation:
    def __init__(self, **kw):
        self.__dict__.update(kw)


@contextmanager
def rlbench_modules():
    """Register fake rlbench.demo / rlbench.backend.observation only while pickling."""
    names = ["rlbench", "rlbench.demo", "rlbench.backend", "rlbench.backend.observation"]
    mods = {n: types.ModuleType(n) for n in names}
    mods["rlbench.demo"].Demo = Demo
    mods["rlbench.backend.observation"].Observation = Observation
    saved = (Demo.__module__, Observation.__module__)
    Demo.__module__, Observation.__module__ = "rlbench.demo", "rlbench.backend.observation"
    sys.modules.update(mods)
    try:
        yield
    finally:
        for n in names:
            del sys.modules[n]
        Demo.__module__, Observation.__module__ = saved


def encode_depth(depth_m):
    """RLBench's depth PNG encoding, written from its spec (float_array_to_rgb_image, DEPTH_SCALE)."""
    n = np.round((depth_m - NEAR) / (FAR - NEAR) * DEPTH_SCALE).astype(np.int64)
    return np.stack([(n >> 16) & 255, (n >> 8) & 255, n & 255], -1).astype(np.uint8)


def to_pyrep(K, T_wc):
    """Our OpenCV camera -> PyRep's: negative focal lengths, x and y camera axes flipped."""
    K, T = K.copy(), T_wc.copy()
    K[0, 0], K[1, 1] = -K[0, 0], -K[1, 1]
    T[:3, :2] *= -1
    return K, T


def write_episode(folder, variation=3, protocol=4, seed=0):
    """A 30-step RLBench episode of the fixture box scene with cameras 'front' and 'left' (16 x 16)."""
    folder.mkdir(parents=True)
    demo = make_demo(T=30, size=SIZE, seed=seed)
    demo.ee_quat[0] = QUAT_Z90
    misc = {}
    for cam in ("front", "left"):
        K, T_wc = camera(cam, SIZE)
        rgb, depth = render(K, T_wc, SIZE)
        (folder / f"{cam}_rgb").mkdir()
        (folder / f"{cam}_depth").mkdir()
        for t in range(30):
            Image.fromarray(rgb).save(folder / f"{cam}_rgb" / f"{t}.png")
            Image.fromarray(encode_depth(depth)).save(folder / f"{cam}_depth" / f"{t}.png")
        K_p, T_p = to_pyrep(K, T_wc)
        misc.update(
            {
                f"{cam}_camera_intrinsics": K_p,
                f"{cam}_camera_extrinsics": T_p,
                f"{cam}_camera_near": NEAR,
                f"{cam}_camera_far": FAR,
            }
        )
    observations = [
        Observation(
            gripper_pose=np.concatenate([demo.ee_position[t], demo.ee_quat[t]]),
            gripper_open=float(demo.gripper_open[t]),
            joint_positions=demo.joint_positions[t],
            joint_velocities=demo.joint_velocities[t],
            ignore_collisions=np.array(demo.ignore_collisions[t], dtype=np.float64),
            misc=dict(misc),
            front_rgb=None,
            task_low_dim_state=np.zeros(3),
        )
        for t in range(30)
    ]
    with rlbench_modules():
        with open(folder / "low_dim_obs.pkl", "wb") as f:
            pickle.dump(Demo(observations), f, protocol=protocol)
        with open(folder / "variation_descriptions.pkl", "wb") as f:
            pickle.dump(["open the box", "lift the lid"], f)
        with open(folder / "variation_number.pkl", "wb") as f:
            pickle.dump(np.int64(variation), f, protocol=protocol)
    return demo


@pytest.fixture
def rlbench_root(tmp_path):
    root = tmp_path / "rlbench"
    episodes = root / "open_box" / "variation3" / "episodes"
    demos = [
        write_episode(episodes / "episode0", protocol=2),
        write_episode(episodes / "episode1", protocol=5, seed=1),
    ]
    return root, demos


def test_import_converts_poses_depth_and_cameras(rlbench_root, tmp_path):
    root, demos = rlbench_root
    dst = tmp_path / "out.hdf5"
    summary = import_rlbench(root, dst, progress=False)
    assert summary.written == [0, 1]
    assert validate_file(dst) == []
    with DemoReader(dst) as r:
        d = r.demo(0)
    assert (d.task, d.variation, d.instructions) == ("open_box", 3, ["open the box", "lift the lid"])
    assert d.keypose_indices.tolist() == [6, 12, 20, 27, 29]
    assert d.frame_indices.tolist() == [0, 6, 12, 20, 27, 29]  # step 0 and keyposes only
    assert (
        np.allclose(d.ee_position, demos[0].ee_position)
        and d.gripper_open.tolist() == demos[0].gripper_open.tolist()
    )
    # RLBench quaternions are xyzw, like ours: the 90-degree yaw maps x onto y
    assert np.allclose(d.ee_quat[0], QUAT_Z90)
    assert np.allclose(geometry.quat_to_matrix(d.ee_quat[0]) @ [1, 0, 0], [0, 1, 0])
    assert d.ignore_collisions.tolist() == demos[0].ignore_collisions.tolist()
    for cam in ("front", "left"):
        K, T_wc = camera(cam, SIZE)
        frames = d.cameras[cam]
        assert np.allclose(frames.intrinsics[0], K) and np.allclose(frames.extrinsics[0], T_wc)
        _, depth = render(K, T_wc, SIZE)
        assert np.allclose(frames.depth[2], depth, atol=1e-5)  # 24-bit PNG decoded to metres
        # lifted with the converted cameras, the red pixels land on the box top
        xyz, valid = geometry.lift_depth(frames.depth[2], frames.intrinsics[2], frames.extrinsics[2])
        red = np.all(frames.rgb[2] == RED, -1)
        assert valid.all() and red.sum() > 5
        assert np.allclose(xyz[red][:, 2], BOX_HEIGHT, atol=1e-4)
        assert np.all(np.abs(xyz[red][:, :2] - BOX_CENTER[:2]) <= BOX_HALF + 1e-4)
        assert np.allclose(xyz[~red][:, 2], 0.0, atol=1e-4)


def test_all_frames_and_camera_selection(rlbench_root):
    root, _ = rlbench_root
    d = load_episode(
        root / "open_box" / "variation3" / "episodes" / "episode1", cameras=["left"], all_frames=True
    )
    assert list(d.cameras) == ["left"] and d.frame_indices.tolist() == list(range(30))
    with pytest.raises(DataError, match=r"camera\(s\) \['wrist'\] not found"):
        load_episode(root / "open_box" / "variation3" / "episodes" / "episode1", cameras=["wrist"])


class Evil:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.mkdir, (self.marker,))


def test_unexpected_pickle_class_is_refused_and_earlier_demos_kept(rlbench_root, tmp_path):
    root, _ = rlbench_root
    bad = root / "open_box" / "variation3" / "episodes" / "episode1" / "low_dim_obs.pkl"
    marker = tmp_path / "pwned"
    bad.write_bytes(pickle.dumps(Evil(str(marker))))
    dst = tmp_path / "out.hdf5"
    with pytest.raises(
        DataError,
        match=r"episode .*episode1: cannot read .*low_dim_obs.pkl: refusing to unpickle "
        r"posix.mkdir",
    ):
        import_rlbench(root, dst, progress=False)
    assert not marker.exists()
    with DemoReader(dst) as r:
        assert len(r) == 1 and r[0].metadata["source"].endswith("episode0")
    assert validate_file(dst) == []


def test_wrong_png_size_names_file_and_episode_then_import_resumes(rlbench_root, tmp_path):
    root, _ = rlbench_root
    png = root / "open_box" / "variation3" / "episodes" / "episode1" / "front_depth" / "6.png"
    good = png.read_bytes()
    Image.fromarray(np.zeros((SIZE - 1, SIZE, 3), np.uint8)).save(png)
    dst = tmp_path / "out.hdf5"
    with pytest.raises(DataError, match=r"episode1: .*front_depth/6.png is 16x15 \(WxH\), expected 16x16"):
        import_rlbench(root, dst, progress=False)
    png.write_bytes(good)
    summary = import_rlbench(root, dst, progress=False)  # resumes: episode0 is not imported twice
    assert summary.written == [1] and len(summary.skipped) == 1
    with DemoReader(dst) as r:
        assert [v.metadata["source"][-8:] for v in r] == ["episode0", "episode1"]


def test_zero_observation_episode(tmp_path):
    folder = tmp_path / "t" / "variation0" / "episodes" / "episode0"
    write_episode(folder)
    with rlbench_modules(), open(folder / "low_dim_obs.pkl", "wb") as f:
        pickle.dump(Demo([]), f)
    with pytest.raises(DataError, match=r"episode .*episode0: low_dim_obs.pkl holds no observations"):
        load_episode(folder)


def run_cli(argv):
    parser = argparse.ArgumentParser(prog="act3d")
    commands.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.func(args)


def test_cli_import_inspect_validate(rlbench_root, tmp_path, capsys):
    root, _ = rlbench_root
    dst = tmp_path / "out.hdf5"
    assert run_cli(["data", "import-rlbench", str(root), str(dst), "--cameras", "front"]) == 0
    assert "wrote 2 demos" in capsys.readouterr().out
    assert run_cli(["data", "inspect", str(dst)]) == 0
    out = capsys.readouterr().out
    assert "2 demos, tasks: open_box" in out and "keyposes [6, 12, 20, 27, 29]" in out
    assert "task open_box: variations [3]" in out and "workspace bounds (margin 0.04 m): lower [" in out
    assert run_cli(["data", "validate", str(dst)]) == 0
    import h5py

    with h5py.File(dst, "r+") as f:
        del f["data/demo_1/obs/front_rgb"]
    assert run_cli(["data", "validate", str(dst)]) == 1
    assert "demo_1: missing key 'obs/front_rgb'" in capsys.readouterr().out
