"""One conversion from a camera view to model inputs: training and serving must see the same tensors."""

import numpy as np
import pytest
import torch
from fixtures_data import make_demo

from act3d import geometry
from act3d.data.dataset import KeyposeDataset
from act3d.data.store import DemoReader, DemoWriter
from act3d.errors import FieldError
from act3d.model import Act3D, Act3DConfig
from act3d.policy import Act3DPolicy
from act3d.real_robot import wire
from act3d.types import CameraObservation, Observation
from act3d.views import check_view, view_tensors

CAMS = ["front", "left"]


@pytest.fixture(scope="module")
def demo_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("views") / "demos.hdf5"
    with DemoWriter(path) as w:
        w.append(make_demo("lift_box", 0))
    return path


def test_a_stored_frame_gives_identical_model_inputs_for_training_and_for_the_server(demo_file):
    sample = KeyposeDataset(demo_file, CAMS)[0]  # observation at step 0 -> keypose 0
    with DemoReader(demo_file) as reader:
        demo = reader[0]
        size = demo.image_size(CAMS[0])
        obs = Observation(
            cameras={c: demo.frame(c, 0) for c in CAMS}, instruction=demo.instructions[0],
            ee_position=demo.step("ee_position")[0], ee_quat=demo.step("ee_quat")[0],
            gripper_open=float(demo.step("gripper_open")[0]))
    served = wire.decode_observation(wire.unpack(wire.pack(wire.encode_observation(obs, depth_unit="m"))))
    torch.manual_seed(0)
    model = Act3D(Act3DConfig(backbone="none", language="minilm", embedding_dim=24, num_heads=2,
                              workspace_lower=(-0.5, -0.5, -0.2), workspace_upper=(1.0, 0.6, 0.6),
                              extra={"cameras": CAMS, "image_size": list(size)}))
    inputs = Act3DPolicy(model).inputs([served])
    for key in ("rgb", "xyz", "valid"):
        assert inputs.__dict__[key][0].dtype == sample[key].dtype, key
        assert torch.equal(inputs.__dict__[key][0], sample[key]), key
    for key in ("ee_position", "ee_quat", "gripper_open"):
        assert torch.equal(getattr(inputs, key)[0], sample[key]), key


def test_view_tensors_lift_depth_and_mark_invalid_pixels():
    view = make_demo("lift_box", 0).cameras["front"]
    frame = CameraObservation(view.rgb[0], view.depth[0].copy(), view.intrinsics[0], view.extrinsics[0])
    frame.depth[0, :3] = 0.0
    rgb, xyz, valid = view_tensors(frame)
    H, W = frame.depth.shape
    assert rgb.shape == (3, H, W) and rgb.dtype == torch.float32 and float(rgb.max()) <= 1.0
    p, m = geometry.lift_depth(frame.depth, frame.intrinsics, frame.extrinsics)
    assert torch.equal(xyz, torch.from_numpy(p).permute(2, 0, 1)) and torch.equal(valid, torch.from_numpy(m))
    assert not valid[0, :3].any() and float(xyz[:, 0, :3].abs().sum()) == 0.0
    small_rgb, small_xyz, small_valid = view_tensors(frame, (H // 2, W // 2))
    assert small_rgb.shape == (3, H // 2, W // 2) and small_valid.shape == (H // 2, W // 2)


def test_the_one_validator_names_the_field():
    view = make_demo("lift_box", 0).cameras["front"]
    good = CameraObservation(view.rgb[0], view.depth[0], view.intrinsics[0], view.extrinsics[0])
    assert check_view(good, "cameras['front']") is good
    for bad, field in [(dict(rgb=good.rgb.astype(np.float32)), "rgb"), (dict(depth=good.depth[:-1]), "depth"),
                       (dict(intrinsics=np.zeros((3, 3))), "intrinsics"),
                       (dict(extrinsics=np.ones((4, 4))), "extrinsics")]:
        with pytest.raises(FieldError) as err:
            check_view(CameraObservation(**{**good.__dict__, **bad}), "cameras['front']")
        assert err.value.field == f"cameras['front'].{field}"
