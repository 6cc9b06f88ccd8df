"""Demo recording: expert episodes into the project's HDF5 format, images only where training
needs them, and the file passes the format's validator."""

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("h5py")

from act3d.data.file_check import validate_file  # noqa: E402
from act3d.data.store import DemoReader  # noqa: E402
from act3d.sim.env import EVAL_SEED_OFFSET, EnvConfig  # noqa: E402
from act3d.sim.runner.expert_demos import record_demos  # noqa: E402


@pytest.fixture(scope="module")
def demo_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("demos") / "demos.hdf5"
    stats = record_demos(["pick_and_lift", "open_drawer"], 2, str(path), seed=0, config=EnvConfig(image_size=64))
    return path, stats


def test_demo_file_round_trips_through_the_validator(demo_file):
    path, stats = demo_file
    assert all(s["succeeded"] == 2 and s["success_rate"] == 1.0 for s in stats.values())
    assert validate_file(path) == []
    with DemoReader(path) as reader:
        assert len(reader) == 4
        demo = reader.demo(0)
    assert demo.task == "pick_and_lift" and demo.instructions
    assert set(demo.cameras) == {"front", "left_shoulder", "right_shoulder", "wrist"}
    # images only at frame 0 and at the keyposes; low-dimensional state at every control step
    assert np.array_equal(demo.frame_indices, np.concatenate([[0], demo.keypose_indices]))
    assert demo.cameras["front"].rgb.shape == (len(demo.frame_indices), 64, 64, 3)
    assert demo.num_steps > 4 * len(demo.frame_indices)
    assert demo.joint_positions.shape == (demo.num_steps, 7)
    assert demo.metadata["seed"] == 0 and demo.metadata["expert_keyposes"] == len(demo.keypose_indices)
    assert demo.metadata["expert_version"] == 1  # pick_and_lift's expert is the first version


def test_stored_frames_show_the_keypose_state(demo_file):
    """The re-rendered keypose frames match the recorded state: the wrist camera sits on the hand."""
    path, _ = demo_file
    with DemoReader(path) as reader:
        demo = reader.demo(1)
    for j, t in enumerate(demo.frame_indices):
        T = demo.cameras["wrist"].extrinsics[j]
        assert np.linalg.norm(T[:3, 3] - demo.ee_position[t]) < 0.15


def test_training_seeds_stay_below_the_evaluation_offset(tmp_path):
    with pytest.raises(ValueError, match="training seeds"):
        record_demos(["reach_target"], 2, str(tmp_path / "x.hdf5"), seed=EVAL_SEED_OFFSET - 1)


@pytest.mark.slow
def test_worker_processes_record_the_same_demos(tmp_path):
    a, b = tmp_path / "a.hdf5", tmp_path / "b.hdf5"
    cfg = EnvConfig(image_size=32)
    record_demos(["reach_target"], 2, str(a), seed=3, workers=1, config=cfg)
    record_demos(["reach_target"], 2, str(b), seed=3, workers=2, config=cfg)
    with DemoReader(a) as ra, DemoReader(b) as rb:
        for i in range(2):
            da, db = ra.demo(i), rb.demo(i)
            assert np.array_equal(da.joint_positions, db.joint_positions)
            assert np.array_equal(da.cameras["front"].rgb, db.cameras["front"].rgb)


def test_cli_demos_records_and_reports(tmp_path, capsys):
    from act3d.cli import main

    out = tmp_path / "cli.hdf5"
    args = ["sim", "demos", "--tasks", "reach_target", "--episodes", "1", "--image-size", "32", "--out", str(out)]
    assert main(args) == 0
    assert "reach_target" in capsys.readouterr().out
    assert validate_file(out) == []
