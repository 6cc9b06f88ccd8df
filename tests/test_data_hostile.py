"""Hostile and broken demo files: a corpus of corrupted files generated from one valid file. Every one is
reported by ``validate_file`` naming the key, and refused with a one-line DataError (the same line) by
DemoReader and KeyposeDataset: never another exception, never an allocation the file's data cannot back."""

import re
import subprocess
import sys
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest
from fixtures_data import make_demo

from act3d.data.dataset import KeyposeDataset
from act3d.data.file_check import validate_file
from act3d.data.schema import DataError, array_fields
from act3d.data.store import DemoReader, DemoWriter

TESTS = Path(__file__).parent
SRC = TESTS.parent / "src"
CAMS = ["front", "left"]
T, F = 30, 6  # make_demo(): 30 control steps, frames at step 0 and the 5 keyposes


@pytest.fixture(scope="module")
def valid_bytes(tmp_path_factory) -> bytes:
    path = tmp_path_factory.mktemp("hostile") / "valid.hdf5"
    with DemoWriter(path) as w:
        w.append(make_demo(size=8))
    assert validate_file(path) == []
    return path.read_bytes()


# ----------------------------------------------------------------------------------------------
# The corpus: each case is (id, mutation of the open file, text validate must report)
# ----------------------------------------------------------------------------------------------


def demo(f: h5py.File) -> h5py.Group:
    return f["data/demo_0"]


def _put(key, make):
    """Mutation: replace demo_0's ``key`` by ``make(old array)`` (a link, a group or a new dataset)."""

    def mutate(f):
        g = demo(f)
        old = g[key][()]
        del g[key]
        new = make(old)
        if new == "group":
            g.create_group(key)
        elif isinstance(new, dict):
            g.create_dataset(key, **new)
        else:
            g[key] = new

    return mutate


def _drop(key):
    return lambda f: demo(f).__delitem__(key)


def _set(key, fn):
    """Mutation: rewrite demo_0's ``key`` in place with ``fn(array)`` applied (same shape and dtype)."""

    def mutate(f):
        ds = demo(f)[key]
        arr = ds[()]
        fn(arr)
        ds[...] = arr

    return mutate


def _attr(name, value, where="data/demo_0"):
    def mutate(f):
        if value is None:
            del f[where].attrs[name]
        else:
            f[where].attrs[name] = value

    return mutate


WRONG_DTYPE = {"f8": "f4", "f4": "u1", "u1": "f4", "i8": "f8"}  # f4 -> u1: uint8 depth


def _huge(old):
    """The same array declared with 1e7 rows (1e12 entries for 1-D index arrays) and no data."""
    rows = 10**12 if old.ndim == 1 and old.dtype.kind == "i" else 10**7
    return {"shape": (rows,) + old.shape[1:], "dtype": old.dtype, "chunks": (256,) + old.shape[1:]}


def generic_cases():
    """Per array of camera 'front' and every step / index array: 7 or 8 structural mutations."""
    cases = []
    for a in array_fields(["front"]):
        k, n = a.key, a.name
        cases += [
            (f"drop-{n}", _drop(k), f"demo_0: missing key '{k}'"),
            (f"softlink-{n}", _put(k, lambda _: h5py.SoftLink("/nowhere")), f"demo_0: {k}: soft link to '/nowhere'"),
            (f"extlink-{n}", _put(k, lambda _: h5py.ExternalLink("gone.hdf5", "/x")), f"demo_0: {k}: external link"),
            (f"group-{n}", _put(k, lambda _: "group"), f"demo_0: {k}: is a group, expected a dataset"),
            (f"dtype-{n}", _put(k, lambda o: {"data": o.astype(WRONG_DTYPE[o.dtype.str[1:]])}), f"demo_0: {n}: dtype"),
            (f"shape-{n}", _put(k, lambda o: {"data": o[..., None]}), f"demo_0: {n}: shape"),
            (f"huge-{n}", _put(k, lambda o: _huge(o)), f"demo_0: {k}: declares shape"),
        ]
        if a.spec.path not in ("obs/{cam}_rgb", "obs/{cam}_depth", "frame_indices", "keypose_indices"):
            cases.append((f"nan-{n}", _set(k, lambda x: x.flat.__setitem__(1, np.nan)), f"demo_0: {n}: 1 non-finite"))
    return cases


def _as_demo(node):
    """Mutation: data/demo_0 becomes ``node`` (a link, an array, a named datatype)."""
    return lambda f: (f["data"].__delitem__("demo_0"), f["data"].__setitem__("demo_0", node))


def _self_external(f):
    del f["data/demo_0"]
    f["data/demo_0"] = h5py.ExternalLink(f.filename, "/data/demo_0")


def _virtual(f):
    layout = h5py.VirtualLayout(shape=(T, 3), dtype="f8")
    layout[:] = h5py.VirtualSource("elsewhere.hdf5", "x", shape=(T, 3))
    del demo(f)["obs/ee_position"]
    demo(f).create_virtual_dataset("obs/ee_position", layout)


def _external_storage(f):
    del demo(f)["obs/gripper_open"]
    demo(f).create_dataset("obs/gripper_open", shape=(T,), dtype="f4", external=[("raw.bin", 0, 4 * T)])


def _huge_chunks(f):
    del demo(f)["obs/ee_position"]
    demo(f).create_dataset("obs/ee_position", shape=(2 * 10**7, 3), dtype="f8", chunks=(2 * 10**7, 3))


def _all_steps_huge(f):
    """Every per-step array consistently declared with 1e7 steps, no data."""
    for key in ("ee_position", "ee_quat", "gripper_open", "joint_positions", "joint_velocities", "ignore_collisions"):
        _put(f"obs/{key}", _huge)(f)


def _no_frames(f):
    g = demo(f)
    for key in ["frame_indices"] + [a.key for a in array_fields(CAMS) if a.camera]:
        _put(key, lambda o: {"data": o[:0]})(f)
    del g.attrs["metadata"]  # optional: not a problem


def _compound_variation(f):
    demo(f).attrs.create("variation", np.zeros(1, dtype=[("a", "i4"), ("b", "f8")])[0])


def _instructions_with_a_number(f):
    demo(f).attrs["instructions"] = "[" + ", ".join(['"x"'] * 3) + ", 7]"


SPECIAL_CASES = [
    # nodes where a demo should be: links refused, not followed
    ("demo-softlink-nowhere", _as_demo(h5py.SoftLink("/nowhere")), "demo_0: soft link to '/nowhere'"),
    ("demo-softlink-self", _as_demo(h5py.SoftLink("/data/demo_0")), "demo_0: soft link to '/data/demo_0'"),
    ("demo-extlink-nowhere", _as_demo(h5py.ExternalLink("gone.hdf5", "/d")), "demo_0: external link"),
    ("demo-extlink-self", _self_external, "demo_0: external link"),
    ("demo-is-dataset", _as_demo(np.arange(3)), "demo_0: is a dataset, expected a group"),
    ("demo-is-datatype", _as_demo(np.dtype("f8")), "demo_0: is a named datatype, expected a group"),
    ("obs-softlink", lambda f: (demo(f).__delitem__("obs"), demo(f).__setitem__("obs", h5py.SoftLink("/x"))),
     "demo_0: obs: soft link"),
    ("obs-dataset", lambda f: (demo(f).__delitem__("obs"), demo(f).create_dataset("obs", data=1)),
     "demo_0: obs: is a dataset"),
    ("obs-missing", lambda f: demo(f).__delitem__("obs"), "demo_0: missing key 'obs'"),
    ("obs-is-parent", lambda f: (demo(f).__delitem__("obs"), demo(f).__setitem__("obs", demo(f))),
     "demo_0: missing key 'obs/ee_position'"),
    ("extra-entry", lambda f: f["data"].create_dataset("notes", data=1), "data/notes: unexpected entry"),
    ("data-softlink", lambda f: (f.move("data", "real"), f.__setitem__("data", h5py.SoftLink("/real"))),
     "data: soft link to '/real'"),
    ("data-is-dataset", lambda f: (f.__delitem__("data"), f.create_dataset("data", data=1)),
     "data: is a dataset, expected a group"),
    # format attributes
    ("format-version-abc", _attr("format_version", "abc", "data"), "data.attrs['format_version']: must be an integer"),
    ("format-version-array", _attr("format_version", np.arange(3), "data"),
     "data.attrs['format_version']: must be a scalar, got an array of shape (3,)"),
    ("format-version-float", _attr("format_version", 1.5, "data"), "data.attrs['format_version']: must be an integer"),
    ("format-version-bool", _attr("format_version", True, "data"), "data.attrs['format_version']: must be an integer"),
    ("format-version-zero", _attr("format_version", 0, "data"), "data.attrs['format_version']: 0 is not"),
    ("format-version-newer", _attr("format_version", 99, "data"), "format_version 99 is newer"),
    ("format-version-missing", _attr("format_version", None, "data"), "data.attrs['format_version']: missing"),
    ("format-version-empty", _attr("format_version", h5py.Empty("i8"), "data"), "data.attrs['format_version']: empty"),
    ("format-wrong", _attr("format", "robomimic", "data"), "data.attrs['format']: is 'robomimic'"),
    ("format-array", _attr("format", np.array([b"act3d-demos"] * 2), "data"), "data.attrs['format']: must be a scalar"),
    # demo attributes
    ("task-missing", _attr("task", None), "demo_0: missing attribute 'task'"),
    ("task-empty", _attr("task", ""), "demo_0: task: must be a non-empty string"),
    ("task-int", _attr("task", 5), "demo_0: task: must be a non-empty string"),
    ("task-array", _attr("task", np.array(["a", "b"], dtype=h5py.string_dtype())), "demo_0: task: must be a scalar"),
    ("task-not-utf8", _attr("task", np.bytes_(b"\xff\xfe")), "demo_0: task: not UTF-8 text"),
    ("variation-missing", _attr("variation", None), "demo_0: missing attribute 'variation'"),
    ("variation-str", _attr("variation", "abc"), "demo_0: variation: must be an int, got str"),
    ("variation-float", _attr("variation", 1.5), "demo_0: variation: must be an int, got float"),
    ("variation-bool", _attr("variation", np.bool_(True)), "demo_0: variation: must be an int, got bool"),
    ("variation-array", _attr("variation", np.arange(2)), "demo_0: variation: must be a scalar"),
    ("variation-compound", _compound_variation, "demo_0: variation: must be an int"),
    ("instructions-missing", _attr("instructions", None), "demo_0: missing attribute 'instructions'"),
    ("instructions-empty-list", _attr("instructions", "[]"), "demo_0: instructions: must be a non-empty list"),
    ("instructions-not-json", _attr("instructions", "lift the box"), "demo_0: instructions: not valid JSON"),
    ("instructions-deep-json", _attr("instructions", "[" * 100000 + "]" * 100000), "demo_0: instructions: not valid"),
    ("instructions-non-string", _instructions_with_a_number, "demo_0: instructions: must be a non-empty list"),
    ("instructions-empty-string", _attr("instructions", '[""]'), "demo_0: instructions: must be a non-empty list"),
    ("instructions-dict", _attr("instructions", '{"a": 1}'), "demo_0: instructions: must be a non-empty list"),
    ("instructions-int", _attr("instructions", 3), "demo_0: instructions: must be JSON text, got int"),
    ("instructions-array", _attr("instructions", np.array(["[]"] * 2, dtype=h5py.string_dtype())),
     "demo_0: instructions: must be a scalar"),
    ("cameras-missing", _attr("cameras", None), "demo_0: missing attribute 'cameras'"),
    ("cameras-empty", _attr("cameras", "[]"), "demo_0: cameras: no camera"),
    ("cameras-twice", _attr("cameras", '["front", "front"]'), "demo_0: cameras: 'front' listed 2 times"),
    ("cameras-path", _attr("cameras", '["front", "../left"]'), "demo_0: camera name '../left'"),
    ("cameras-unknown", _attr("cameras", '["front", "wrist"]'), "demo_0: missing key 'obs/wrist_rgb'"),
    ("cameras-not-names", _attr("cameras", "[1, 2]"), "demo_0: cameras: must be a list of camera names"),
    ("cameras-not-json", _attr("cameras", "front"), "demo_0: cameras: not valid JSON"),
    ("metadata-list", _attr("metadata", "[1]"), "demo_0: metadata: must be a dict, got list"),
    ("metadata-not-json", _attr("metadata", "{"), "demo_0: metadata: not valid JSON"),
    # values
    ("quat-non-unit", _set("obs/ee_quat", lambda q: q.__setitem__(5, 2 * q[5])),
     "demo_0: ee_quat: 1 non-unit quaternion(s), first at step 5"),
    ("quat-nan-row", _set("obs/ee_quat", lambda q: q.__setitem__(7, np.nan)), "demo_0: ee_quat: 4 non-finite"),
    ("extrinsics-non-rigid", _set("obs/left_extrinsics", lambda e: e.__setitem__((2, 0, 0), 1.5)),
     "demo_0: left_extrinsics: 1 non-rigid transform(s), first at frame 2"),
    ("extrinsics-inf", _set("obs/left_extrinsics", lambda e: e.__setitem__((3, 0, 3), np.inf)),
     "demo_0: left_extrinsics: 1 non-finite"),
    ("intrinsics-fx-zero", _set("obs/left_intrinsics", lambda k: k.__setitem__((4, 0, 0), 0.0)),
     "demo_0: left_intrinsics: need fx > 0"),
    ("intrinsics-last-row", _set("obs/left_intrinsics", lambda k: k.__setitem__((0, 2, 2), 2.0)),
     "demo_0: left_intrinsics: need fx > 0, fy > 0 and last row [0, 0, 1] (1 frame(s), first at frame 0)"),
    ("keyposes-decreasing", _set("keypose_indices", lambda k: k.__setitem__(slice(None), k[::-1].copy())),
     "demo_0: keypose_indices: not strictly increasing"),
    ("keyposes-repeated", _set("keypose_indices", lambda k: k.__setitem__(2, k[1])),
     "demo_0: keypose_indices: not strictly increasing"),
    ("keyposes-empty", _put("keypose_indices", lambda o: {"data": o[:0]}), "demo_0: keypose_indices: empty"),
    ("keyposes-past-end", _set("keypose_indices", lambda k: k.__setitem__(-1, T)),
     f"demo_0: keypose_indices: values must lie in [0, {T - 1}], got [6, {T}]"),
    ("keyposes-negative", _set("keypose_indices", lambda k: k.__setitem__(0, -3)),
     "demo_0: keypose_indices: values must lie in"),
    ("keyposes-more-than-steps", _put("keypose_indices", lambda o: {"data": np.arange(T + 1)}),
     f"demo_0: keypose_indices: {T + 1} entries for {T} control steps"),
    ("frames-decreasing", _set("frame_indices", lambda j: j.__setitem__(1, 25)),
     "demo_0: frame_indices: not strictly increasing"),
    ("frames-past-end", _set("frame_indices", lambda j: j.__setitem__(-1, 99)),
     "demo_0: frame_indices: values must lie in"),
    ("frames-none", _no_frames, "demo_0: frame_indices: demo has zero stored frames"),
    ("steps-zero", lambda f: [_put(f"obs/{k}", lambda o: {"data": o[:0]})(f) for k in
                              ("ee_position", "ee_quat", "gripper_open", "joint_positions", "joint_velocities",
                               "ignore_collisions")], "demo_0: ee_position: demo has zero control steps"),
    # storage and types
    ("steps-all-huge", _all_steps_huge, "demo_0: obs/ee_quat: declares shape (10000000, 4)"),
    ("virtual-dataset", _virtual, "demo_0: obs/ee_position: a virtual dataset"),
    ("external-storage", _external_storage, "demo_0: obs/gripper_open: stored in external file(s) ['raw.bin']"),
    ("huge-chunks", _huge_chunks, "demo_0: obs/ee_position: chunks of 457 MiB"),
    ("empty-dataspace", _put("obs/ee_position", lambda o: {"data": h5py.Empty("f8")}),
     "demo_0: obs/ee_position: empty dataspace"),
    ("string-dataset", _put("obs/gripper_open", lambda o: {"data": np.array(["x"] * T, dtype=h5py.string_dtype())}),
     "demo_0: gripper_open: dtype object, expected float32"),
    ("compound-dataset", _put("obs/left_extrinsics", lambda o: {"data": np.zeros(F, dtype=[("a", "f8")])}),
     "demo_0: left_extrinsics: dtype"),
    ("scalar-dataset", _put("obs/ee_position", lambda o: {"data": 1.0}), "demo_0: ee_position: shape ()"),
    ("rgb-odd-size", _put("obs/left_rgb", lambda o: {"data": o[:, :4]}),
     "demo_0: left_depth: shape (6, 8, 8), expected (?, 4, 8)"),  # H, W: the rgb's
    ("depth-odd-size", _put("obs/left_depth", lambda o: {"data": o[:, :, :5]}), "demo_0: left_depth: shape (6, 8, 5)"),
    ("joints-mismatch", _put("obs/joint_velocities", lambda o: {"data": o[:, :6]}), "demo_0: joint_velocities: shape"),
    ("camera-frames-mismatch", _put("obs/left_intrinsics", lambda o: {"data": o[:-1]}),
     "demo_0: left: mismatched frame counts"),
]

CORPUS = generic_cases() + SPECIAL_CASES


def build(tmp_path, valid_bytes, mutate) -> Path:
    path = tmp_path / "demos.hdf5"
    path.write_bytes(valid_bytes)
    with h5py.File(path, "r+") as f:
        mutate(f)
    return path


def test_the_corpus_is_large_and_every_case_is_distinct():
    ids = [c[0] for c in CORPUS]
    assert len(ids) == len(set(ids)) and len(ids) >= 150, len(ids)


@pytest.mark.parametrize("case", CORPUS, ids=[c[0] for c in CORPUS])
def test_every_corrupted_file_is_reported_and_refused_with_the_same_line(tmp_path, valid_bytes, case):
    _, mutate, expected = case
    path = build(tmp_path, valid_bytes, mutate)
    problems = validate_file(path)
    assert any(expected in p for p in problems), problems
    assert all(p.startswith(f"{path}: ") and "\n" not in p for p in problems), problems
    with pytest.raises(DataError) as err:  # DataError, not KeyError / RuntimeError / MemoryError / ...
        with DemoReader(path) as reader:
            [reader[i] for i in range(len(reader))]
    line = str(err.value)
    assert "\n" not in line and re.sub(r" \(and \d+ more: act3d data validate .*\)$", "", line) in problems
    with pytest.raises(DataError) as err:
        KeyposeDataset(path, CAMS)
    assert str(err.value) == line


# ----------------------------------------------------------------------------------------------
# Full reports, undecodable images, memory bounds
# ----------------------------------------------------------------------------------------------


def test_validate_lists_every_problem_of_every_demo(tmp_path, valid_bytes):
    path = build(tmp_path, valid_bytes, lambda f: None)
    with DemoWriter(path) as w:
        w.append(make_demo("second", size=8))
    with h5py.File(path, "r+") as f:
        g = demo(f)
        del g.attrs["task"]
        g.attrs["instructions"] = "[]"
        quat = g["obs/ee_quat"][()].astype(np.float32)
        quat[3] = np.nan
        del g["obs/ee_quat"]
        g["obs/ee_quat"] = quat  # wrong dtype AND a NaN row: both reported
        g["keypose_indices"][...] = g["keypose_indices"][()][::-1]
        del g["obs/left_depth"]
        del g["obs/front_rgb"]
        g["obs/front_rgb"] = h5py.SoftLink("/nowhere")
        f["data/demo_1/obs/left_extrinsics"][1, 3, 3] = 7.0
    problems = [p.removeprefix(f"{path}: ") for p in validate_file(path)]
    assert sorted(problems) == sorted([
        "demo_0: missing attribute 'task'",
        "demo_0: instructions: must be a non-empty list of non-empty strings",
        "demo_0: missing key 'obs/left_depth'",
        "demo_0: obs/front_rgb: soft link to '/nowhere' (links are refused, not followed)",
        "demo_0: ee_quat: dtype float32, expected float64",
        "demo_0: ee_quat: 4 non-finite value(s)",
        "demo_0: keypose_indices: not strictly increasing",
        "demo_1: left_extrinsics: 1 non-rigid transform(s), first at frame 1",
    ]), problems
    with pytest.raises(DataError, match=r"demo_0: missing attribute 'task' \(and 6 more: act3d data validate "):
        DemoReader(path)[0]


@pytest.mark.parametrize("key", ["obs/front_rgb", "obs/left_depth"])
def test_an_undecodable_image_chunk_is_found_by_validate_and_by_the_dataset_when_read(tmp_path, valid_bytes, key):
    path = build(tmp_path, valid_bytes, lambda f: None)
    with h5py.File(path) as f:
        info = demo(f)[key].id.get_chunk_info(0)  # frame 0: the observation of the first item
    raw = bytearray(path.read_bytes())
    raw[info.byte_offset: info.byte_offset + info.size] = b"\x00" * info.size
    path.write_bytes(bytes(raw))
    assert any(f"demo_0: {key.removeprefix('obs/')}: cannot read rows 0..{F - 1} (" in p for p in validate_file(path))
    ds = KeyposeDataset(path, CAMS, in_memory=True)  # the reader decodes no image ...
    with pytest.raises(DataError, match=rf"demo_0: cannot read '{key}'"):
        ds.preload(progress=False)  # ... what reads them says which one is broken


BOMB_SCRIPT = textwrap.dedent(
    """
    import re, resource, sys
    sys.path[:0] = [{src!r}]
    import h5py  # noqa: F401 (imports first: the limit bounds what reading the file allocates)
    from act3d.data.dataset import KeyposeDataset
    from act3d.data.schema import DataError
    from act3d.data.file_check import validate_file
    from act3d.data.store import DemoReader
    vm = int(re.search(r"VmSize:\\s+(\\d+) kB", open("/proc/self/status").read()).group(1)) * 1024
    limit = vm + {headroom}
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    for path in sys.argv[1:]:
        problems = validate_file(path)
        assert problems, path
        for opener in (lambda: DemoReader(path)[0], lambda: KeyposeDataset(path, ["front", "left"])):
            try:
                opener()
                raise AssertionError(path + ": opened")
            except DataError:
                pass
        print(" | ".join(problems))
    """
)


def test_declared_shapes_and_compression_bombs_stay_within_a_memory_limit(tmp_path, valid_bytes):
    files = []
    for name, mutate in [
        ("frames", _put("obs/front_rgb", _huge)),  # 1e7 frames declared: 1.9 GB of rgb
        ("keyposes", _put("keypose_indices", _huge)),  # 1e12 keyposes: 8 TB
        ("steps", _all_steps_huge),  # T = 1e7 everywhere
        # 1.5e7 zeros stored (gzip, 60 KB on disk): 60 MB once decoded, 120 MB as float64
        ("bomb", _put("obs/gripper_open", lambda o: {"data": np.zeros(15 * 10**6, "f4"), "compression": "gzip",
                                                      "chunks": (5 * 10**5,)})),
    ]:
        (tmp_path / name).mkdir()
        files.append(build(tmp_path / name, valid_bytes, mutate))
    script = tmp_path / "bomb.py"
    # 150 MB above the imports: reading in blocks peaks ~75 MB above them, reading whole arrays ~230 MB
    script.write_text(BOMB_SCRIPT.format(src=str(SRC), headroom=150 << 20))
    proc = subprocess.run([sys.executable, str(script), *map(str, files)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = proc.stdout
    assert "cannot read" not in out  # HDF5 reports a failed allocation as a failed read
    assert "obs/front_rgb: declares shape (10000000, 8, 8, 3) but stores 0 of its 39063 chunk(s)" in out
    assert "keypose_indices: declares shape (1000000000000,)" in out
    assert "obs/ee_position: declares shape (10000000, 3)" in out
    assert out.splitlines()[-1] == f"{files[-1]}: demo_0: gripper_open: shape (15000000,), expected (30)"  # all read


def test_a_valid_file_is_unchanged_by_the_checks(tmp_path, valid_bytes):
    path = build(tmp_path, valid_bytes, lambda f: None)
    with h5py.File(path, "r+") as f:  # big-endian float64 is a float64
        pos = demo(f)["obs/ee_position"][()]
        del demo(f)["obs/ee_position"]
        demo(f).create_dataset("obs/ee_position", data=pos.astype(">f8"))
    assert validate_file(path) == []
    assert len(KeyposeDataset(path, CAMS)) == 5


def test_the_commands_print_one_line_per_problem_and_inspect_refuses_with_the_same_line(tmp_path, valid_bytes, capsys):
    from act3d.cli import main

    path = build(tmp_path, valid_bytes, _attr("instructions", "[]"))
    with h5py.File(path, "r+") as f:
        demo(f)["keypose_indices"][-1] = T
    assert main(["data", "validate", str(path)]) == 1
    lines = capsys.readouterr().out.splitlines()
    assert lines == [f"{path}: demo_0: instructions: must be a non-empty list of non-empty strings",
                     f"{path}: demo_0: keypose_indices: values must lie in [0, {T - 1}], got [6, {T}]"]
    assert main(["data", "inspect", str(path)]) == 2
    err = capsys.readouterr().err
    assert err == f"act3d data: error: {lines[0]} (and 1 more: act3d data validate {path})\n"


def test_training_refuses_a_file_validate_rejects_before_any_work(tmp_path):
    from fixtures_train import tiny_config

    from act3d.train.training_data import prepare_data

    path = tmp_path / "demos.hdf5"
    with DemoWriter(path) as w:
        w.append(make_demo(size=32))
    with h5py.File(path, "r+") as f:
        _set("obs/ee_quat", lambda q: q.__setitem__(3, np.nan))(f)
    config = tiny_config(path, tmp_path / "run", "data.image_size=[32,32]")
    with pytest.raises(DataError, match=r"demos.hdf5: demo_0: ee_quat: 4 non-finite value\(s\)$"):
        prepare_data(config)
    assert not (tmp_path / "run").exists()
