import numpy as np
import pytest
import torch
from fixtures_data import BOX_CENTER, BOX_HALF, BOX_HEIGHT, RED, camera, make_demo

from act3d import geometry
from act3d.data.augment import AugmentConfig
from act3d.data.dataset import KeyposeDataset, collate
from act3d.data.schema import DataError
from act3d.data.store import DemoWriter

CAMS = ["front", "left"]


@pytest.fixture
def demo_file(tmp_path):
    path = tmp_path / "demos.hdf5"
    with DemoWriter(path) as w:
        w.append(make_demo("lift_box", 0))
        d = make_demo("push_box", 2, seed=1)
        d.cameras["front"].depth[1, :4, :4] = 0.0  # invalid depth: zero and non-finite
        d.cameras["front"].depth[1, 4, :4] = np.nan
        w.append(d)
    return path


def test_samples_pair_observation_at_previous_keypose_with_next_keypose(demo_file):
    ds = KeyposeDataset(demo_file, CAMS)
    demo = make_demo("lift_box", 0)
    kp = demo.keypose_indices
    assert len(ds) == 2 * len(kp)
    for k in range(len(kp)):
        s = ds[k]
        obs_step = 0 if k == 0 else kp[k - 1]
        assert np.allclose(s["ee_position"], demo.ee_position[obs_step], atol=1e-6)
        assert np.allclose(s["target_position"], demo.ee_position[kp[k]], atol=1e-6)
        assert geometry.quat_angle(s["target_quat"].numpy(), demo.ee_quat[kp[k]]) < 1e-3
        assert s["gripper_open"] == demo.gripper_open[obs_step]
        assert s["target_gripper_open"] == demo.gripper_open[kp[k]]
        assert s["target_ignore_collisions"] == demo.ignore_collisions[kp[k]]
        assert s["instruction"] in demo.instructions and s["task"] == "lift_box"
    s = ds[0]
    assert s["rgb"].shape == (2, 3, 32, 32) and s["rgb"].dtype == torch.float32
    assert 0 <= s["rgb"].min() and s["rgb"].max() <= 1
    assert (
        s["xyz"].shape == (2, 3, 32, 32)
        and s["valid"].shape == (2, 32, 32)
        and s["valid"].dtype == torch.bool
    )
    assert (
        s["ee_quat"].shape == (4,) and s["gripper_open"].shape == () and s["variation"].dtype == torch.int64
    )
    # camera order follows the list
    swapped = KeyposeDataset(demo_file, CAMS[::-1])[0]
    assert torch.equal(swapped["xyz"][0], s["xyz"][1])


def test_xyz_maps_hit_known_3d_points(demo_file):
    ds = KeyposeDataset(demo_file, CAMS)
    s = ds[7]  # push_box, target keypose 2: observation at step 12 = stored frame 2
    s_invalid = ds[6]  # push_box, target keypose 1: observation at stored frame 1 (invalid depth pixels)
    for c, cam in enumerate(CAMS):
        K, T_wc = camera(cam)
        xyz = s["xyz"][c].permute(1, 2, 0).numpy().astype(np.float64)
        valid = s["valid"][c].numpy()
        assert valid.all()
        red = np.all(s["rgb"][c].permute(1, 2, 0).numpy() * 255 == RED, axis=-1)
        assert red.sum() > 20
        # each pixel's point is on the surface it sees (box top or floor) ...
        assert np.allclose(xyz[red][:, 2], BOX_HEIGHT, atol=1e-5)
        assert np.all(np.abs(xyz[red][:, :2] - BOX_CENTER[:2]) <= BOX_HALF + 1e-5)
        assert np.allclose(xyz[~red][:, 2], 0.0, atol=1e-5)
        # ... and projects back onto that very pixel: the known ray / plane intersection
        uv, z = geometry.project_points(xyz.reshape(-1, 3), K, T_wc)
        v, u = np.meshgrid(np.arange(32), np.arange(32), indexing="ij")
        assert np.allclose(uv, np.stack([u, v], -1).reshape(-1, 2), atol=1e-3) and np.all(z > 0)
    valid_f = s_invalid["valid"][0]
    assert not valid_f[:5, :4].any() and valid_f[5:].all()
    assert torch.all(s_invalid["xyz"][0][:, :5, :4] == 0)


def test_missing_observation_frame_is_a_clear_error(tmp_path):
    d = make_demo()
    keep = [0, 1, 2]  # frames at steps 0, 6, 12 only: steps 20 and 27 are missing
    d.frame_indices = d.frame_indices[keep]
    for cam in d.cameras.values():
        cam.rgb, cam.depth = cam.rgb[keep], cam.depth[keep]
        cam.intrinsics, cam.extrinsics = cam.intrinsics[keep], cam.extrinsics[keep]
    path = tmp_path / "d.hdf5"
    with DemoWriter(path) as w:
        w.append(d)
    with pytest.raises(DataError, match=r"demo_0: no stored frame at control step\(s\) \[20, 27\]"):
        KeyposeDataset(path, CAMS)
    with pytest.raises(DataError, match=r"demo_0: no camera \['wrist'\]"):
        KeyposeDataset(path, ["front", "wrist"])


def test_collate_single_keyposes_and_episode_items(demo_file):
    ds = KeyposeDataset(demo_file, CAMS)
    batch = collate([ds[i] for i in range(3)])
    assert batch["rgb"].shape == (3, 2, 3, 32, 32) and batch["target_position"].shape == (3, 3)
    assert batch["target_gripper_open"].shape == (3,) and len(batch["instruction"]) == 3
    assert batch["task"] == ["lift_box"] * 3

    ep = KeyposeDataset(demo_file, CAMS, keyposes_per_item=3, seed=4)
    assert len(ep) == 2
    item = ep[0]
    assert item["rgb"].shape == (3, 2, 3, 32, 32) and len(item["instruction"]) == 3
    # a window of consecutive keyposes: each target is the next item's observation
    assert torch.allclose(item["target_position"][:-1], item["ee_position"][1:])
    batch = collate([ep[0], ep[1]])
    assert batch["rgb"].shape[0] == 6 and batch["task"] == ["lift_box"] * 3 + ["push_box"] * 3
    whole = KeyposeDataset(demo_file, CAMS, keyposes_per_item=50)[1]
    assert whole["target_position"].shape == (5, 3)


def test_augmented_samples_are_deterministic_under_a_seed(demo_file):
    aug = AugmentConfig(max_yaw=0.3, yaw_center=(0.5, 0.0, 0.2))
    a = KeyposeDataset(demo_file, CAMS, augment=aug, seed=7)
    b = KeyposeDataset(demo_file, CAMS, augment=aug, seed=7)
    for i in (0, 3):
        sa, sb = a[i], b[i]
        assert all(torch.equal(sa[k], sb[k]) for k in ("rgb", "xyz", "valid", "target_position", "ee_quat"))
    again = a[3]
    assert torch.equal(again["xyz"], b[3]["xyz"])  # a function of the index, not of call order
    a.set_epoch(1)
    assert not torch.equal(a[3]["target_position"], b[3]["target_position"])
    plain = KeyposeDataset(demo_file, CAMS)[3]
    assert not torch.equal(b[3]["xyz"], plain["xyz"])


def test_in_memory_dataset_gives_the_same_samples_and_reads_each_frame_once(demo_file, monkeypatch):
    from act3d.data.store import DemoView

    on_disk = KeyposeDataset(demo_file, CAMS, AugmentConfig(scale_range=(0.8, 1.2)), seed=3)
    in_ram = KeyposeDataset(demo_file, CAMS, AugmentConfig(scale_range=(0.8, 1.2)), seed=3, in_memory=True)
    reads = []
    original = DemoView.frame
    monkeypatch.setattr(DemoView, "frame", lambda self, cam, j: reads.append((self.where, cam, j)) or original(
        self, cam, j))
    for epoch in range(2):  # the second epoch comes from RAM, with new augmentation draws
        on_disk.set_epoch(epoch)
        in_ram.set_epoch(epoch)
        for i in range(len(in_ram)):
            a, b = on_disk[i], in_ram[i]
            assert a["instruction"] == b["instruction"]
            assert all(torch.equal(a[k], b[k]) for k in ("rgb", "xyz", "valid", "target_position", "ee_quat"))
    distinct = {(r[0], r[1], r[2]) for r in reads}
    # the disk dataset reads every frame every epoch; the in-memory one each frame once
    assert len(distinct) == len(in_ram) * len(CAMS)
    assert len(reads) == 2 * len(on_disk) * len(CAMS) + len(distinct)
