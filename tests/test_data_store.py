import os
import pickle
import subprocess
import sys
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest
from fixtures_data import make_demo

from act3d.data.file_check import validate_file
from act3d.data.schema import KEYS, DataError, key_table_markdown, validate_demo
from act3d.data.store import DemoReader, DemoWriter

TESTS = Path(__file__).parent
SRC = TESTS.parent / "src"


def assert_demo_equal(a, b):
    assert (a.task, a.variation, a.instructions, a.metadata) == (
        b.task,
        b.variation,
        b.instructions,
        b.metadata,
    )
    for name in (
        "ee_position",
        "ee_quat",
        "gripper_open",
        "joint_positions",
        "joint_velocities",
        "ignore_collisions",
        "frame_indices",
        "keypose_indices",
    ):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and np.array_equal(x, y), name
    assert list(a.cameras) == list(b.cameras)
    for cam in a.cameras:
        for f in ("rgb", "depth", "intrinsics", "extrinsics"):
            assert np.array_equal(getattr(a.cameras[cam], f), getattr(b.cameras[cam], f)), (cam, f)


def test_round_trip_lazy_access_and_key_table(tmp_path):
    path = tmp_path / "demos.hdf5"
    demos = [make_demo("lift_box", 0), make_demo("push_box", 3, all_frames=True, seed=1)]
    with DemoWriter(path) as w:
        assert [w.append(d) for d in demos] == [0, 1]
    with DemoReader(path) as r:
        assert len(r) == 2 and r.tasks() == ["lift_box", "push_box"]
        for i, d in enumerate(demos):
            assert_demo_equal(r.demo(i), d)
        view = r[1]
        assert (view.num_steps, view.num_frames, view.image_size("left")) == (30, 30, (32, 32))
        frame = view.frame("left", 7)
        assert np.array_equal(frame.rgb, demos[1].cameras["left"].rgb[7])
        assert np.array_equal(frame.extrinsics, demos[1].cameras["left"].extrinsics[7])
        # the reader survives pickling (DataLoader workers re-open the file)
        assert pickle.loads(pickle.dumps(r)).demo(0).task == "lift_box"
    with h5py.File(path) as f:
        g = f["data/demo_0"]
        assert g["obs/front_rgb"].compression == "gzip" and g["obs/front_depth"].compression == "gzip"
        written = set()
        g.visititems(lambda name, obj: written.add(name) if isinstance(obj, h5py.Dataset) else None)
        documented = {k.path.format(cam=c) for k in KEYS if k.kind == "dataset" for c in ("front", "left")}
        assert written == documented
        assert {k.path for k in KEYS if k.kind == "attr"} == set(g.attrs)
    table = key_table_markdown()
    assert all(f"`{k.path}`" in table for k in KEYS)
    docs = Path(__file__).resolve().parents[1] / "docs" / "data.md"
    assert table in docs.read_text(), "docs/data.md: the demo key table differs from key_table_markdown()"


def test_append_to_existing_file_keeps_earlier_demos(tmp_path):
    path = tmp_path / "demos.hdf5"
    first = make_demo("a")
    with DemoWriter(path) as w:
        w.append(first)
    size = path.stat().st_size
    with DemoWriter(path) as w:
        assert w.append(make_demo("b")) == 1
    assert path.stat().st_size < 2.6 * size  # appended, not rewritten twice over
    with DemoReader(path) as r:
        assert len(r) == 2
        assert_demo_equal(r.demo(0), first)
    assert validate_file(path) == []


def test_writer_accepts_castable_dtypes_and_rejects_lossy_ones(tmp_path):
    d = make_demo()
    d.ee_position = d.ee_position.astype(np.float32)
    d.gripper_open = d.gripper_open > 0.5
    d.keypose_indices = d.keypose_indices.astype(np.int32)
    with DemoWriter(tmp_path / "x.hdf5") as w:
        w.append(d)
        with DemoReader(tmp_path / "x.hdf5") as r:
            assert (
                r[0].step("ee_position").dtype == np.float64 and r[0].step("gripper_open").dtype == np.float32
            )
        bad = make_demo()
        bad.cameras["front"].rgb = bad.cameras["front"].rgb / 255.0
        with pytest.raises(DataError, match=r"demo_1.*front_rgb: dtype float64 cannot be converted to uint8"):
            w.append(bad)


def test_zero_frame_demo_is_rejected_and_file_intact(tmp_path):
    path = tmp_path / "demos.hdf5"
    with DemoWriter(path) as w:
        w.append(make_demo())
        empty = make_demo()
        empty.frame_indices = empty.frame_indices[:0]
        for cam in empty.cameras.values():
            cam.rgb, cam.depth = cam.rgb[:0], cam.depth[:0]
            cam.intrinsics, cam.extrinsics = cam.intrinsics[:0], cam.extrinsics[:0]
        with pytest.raises(DataError, match=rf"(?s){path.name}: demo_1 .*zero stored frames"):
            w.append(empty)
        assert w.append(make_demo("next")) == 1  # the failed demo took no index
    assert validate_file(path) == []
    with DemoReader(path) as r:
        assert [v.task for v in r] == ["lift_box", "next"]


def mutate(demo, how):
    if how == "shape":
        demo.ee_position = demo.ee_position[:, :2]
    elif how == "dtype":
        demo.joint_positions = demo.joint_positions.astype(np.float32)
    elif how == "nonfinite":
        demo.joint_velocities[3, 1] = np.nan
    elif how == "quat":
        demo.ee_quat[5] *= 1.5
    elif how == "extrinsics":
        demo.cameras["left"].extrinsics[2, :3, :3] *= 1.1
    elif how == "frames":
        demo.cameras["front"].depth = demo.cameras["front"].depth[:-1]
    elif how == "keyposes":
        demo.keypose_indices = np.array([3, 2, 99])
    return demo


@pytest.mark.parametrize(
    "how, message",
    [
        ("shape", r"ee_position: shape \(30, 2\), expected \(30, 3\)"),
        ("dtype", r"joint_positions: dtype float32, expected float64"),
        ("nonfinite", r"joint_velocities: 1 non-finite value"),
        ("quat", r"ee_quat: 1 non-unit quaternion\(s\), first at step 5"),
        ("extrinsics", r"left_extrinsics: 1 non-rigid transform\(s\), first at frame 2"),
        ("frames", r"front: mismatched frame counts \(rgb=6, depth=5"),
        ("keyposes", r"keypose_indices: not strictly increasing"),
    ],
)
def test_validate_demo_one_message_per_problem(how, message):
    assert validate_demo(make_demo()) == []
    problems = validate_demo(mutate(make_demo(), how))
    assert len([p for p in problems if __import__("re").search(message, p)]) == 1, problems


def test_validate_file_names_demo_and_key(tmp_path):
    path = tmp_path / "demos.hdf5"
    with DemoWriter(path) as w:
        w.append(make_demo())
        w.append(make_demo())
    with h5py.File(path, "r+") as f:
        del f["data/demo_1/obs/left_depth"]
        f["data/demo_0/obs/ee_quat"][4] = [0, 0, 0, 2.0]
    problems = validate_file(path)
    assert any("demo_1: missing key 'obs/left_depth'" in p for p in problems)
    assert any("demo_0: ee_quat: 1 non-unit" in p for p in problems)
    assert len(problems) == 2
    with DemoReader(path) as r, pytest.raises(DataError, match="demo_1: missing key 'obs/left_depth'"):
        r.demo(1)


@pytest.mark.parametrize("damage", ["truncate", "garbage"])
def test_corrupt_file_gives_clear_error_and_is_not_touched(tmp_path, damage):
    path = tmp_path / "demos.hdf5"
    with DemoWriter(path) as w:
        w.append(make_demo())
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2] if damage == "truncate" else os.urandom(4096))
    before = path.read_bytes()
    with pytest.raises(DataError, match=rf"{path.name}: cannot open as HDF5"):
        DemoReader(path)
    with pytest.raises(DataError, match=rf"{path.name}: cannot open as HDF5"):
        DemoWriter(path)
    assert validate_file(path)[0].startswith(f"{path}: cannot open")
    assert path.read_bytes() == before


def test_foreign_hdf5_file_is_refused(tmp_path):
    path = tmp_path / "other.hdf5"
    with h5py.File(path, "w") as f:
        f["x"] = 1
    with pytest.raises(DataError, match="no 'data' group"):
        DemoWriter(path)
    with pytest.raises(FileNotFoundError):
        DemoReader(tmp_path / "missing.hdf5")


# A writer process that appends 2 demos, then is SIGKILLed while writing the third after the
# KILL_AT-th dataset (or, for KILL_AT = -1, after the rename but before the flush).
CRASH_SCRIPT = textwrap.dedent(
    """
    import os, signal, sys
    import h5py, numpy as np
    sys.path[:0] = [{tests!r}, {src!r}]
    from fixtures_data import make_demo
    from act3d.data.store import DemoWriter
    kill_at = int(sys.argv[2])
    w = DemoWriter(sys.argv[1])
    w.append(make_demo("a"))
    w.append(make_demo("b"))
    big = make_demo("killed", all_frames=True, size=96)
    for cam in big.cameras.values():  # incompressible, so chunks reach the disk before the kill
        cam.rgb = np.random.default_rng(0).integers(0, 255, cam.rgb.shape, dtype=np.uint8)
    count = [0]
    create = h5py.Group.create_dataset
    def create_then_maybe_die(self, *a, **k):
        out = create(self, *a, **k)
        count[0] += 1
        if count[0] == kill_at:
            os.kill(os.getpid(), signal.SIGKILL)
        return out
    h5py.Group.create_dataset = create_then_maybe_die
    move = h5py.Group.move
    def move_then_die(self, *a):
        move(self, *a)
        os.kill(os.getpid(), signal.SIGKILL)
    if kill_at == -1:
        h5py.Group.move = move_then_die
    w.append(big)
    """
)


@pytest.mark.parametrize("kill_at", [1, 11, 16, -1])
def test_writer_killed_mid_demo_leaves_every_completed_demo(tmp_path, kill_at):
    path = tmp_path / "demos.hdf5"
    script = tmp_path / "writer.py"
    script.write_text(CRASH_SCRIPT.format(tests=str(TESTS), src=str(SRC)))
    proc = subprocess.run(
        [sys.executable, str(script), str(path), str(kill_at)], capture_output=True, text=True
    )
    assert proc.returncode == -9, proc.stderr  # really killed, mid-write
    assert validate_file(path) == []
    with DemoReader(path) as r:
        assert [v.task for v in r] == ["a", "b"]
        assert_demo_equal(r.demo(1), make_demo("b"))
    with DemoWriter(path) as w:  # the file stays appendable; the partial group is cleaned up
        assert w.append(make_demo("c")) == 2
    with h5py.File(path) as f:
        assert sorted(f["data"]) == ["demo_0", "demo_1", "demo_2"]
    assert validate_file(path) == []
