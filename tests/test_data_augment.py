import numpy as np
import pytest
import torch
from fixtures_data import BOX_CENTER, BOX_HALF, BOX_HEIGHT, make_demo

from act3d import geometry
from act3d.data.augment import (
    AugmentConfig,
    augment_batch,
    augment_sample,
    rescale_crop,
    yaw_outside_fraction,
    yaw_rotate,
)
from act3d.data.bounds import WorkspaceBounds
from act3d.data.dataset import KeyposeDataset, collate
from act3d.data.schema import DataError
from act3d.data.store import DemoWriter


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("aug") / "demos.hdf5"
    with DemoWriter(path) as w:
        w.append(make_demo(size=48))
    return KeyposeDataset(path, ["front", "left"])


def red_mask(sample):
    """Pixels clearly red (not blended with the grey floor by bilinear rescaling) with valid depth."""
    rgb = sample["rgb"]
    return (rgb[:, 0] > 0.85) & (rgb[:, 1] < 0.1) & sample["valid"]


def on_box_top(points, tol=1e-4):
    p = np.asarray(points, dtype=np.float64)
    return (np.abs(p[..., 2] - BOX_HEIGHT) < tol) & np.all(
        np.abs(p[..., :2] - BOX_CENTER[:2]) <= BOX_HALF + tol, -1
    )


@pytest.mark.parametrize("scale", [0.75, 1.0, 1.25])
def test_rescale_crop_keeps_rgb_xyz_and_mask_aligned(dataset, scale):
    s = dataset[1]
    gen = torch.Generator().manual_seed(0)
    rgb, xyz, valid = rescale_crop(s["rgb"], s["xyz"], s["valid"], scale, gen)
    assert rgb.shape == s["rgb"].shape and xyz.shape == s["xyz"].shape and valid.shape == s["valid"].shape
    if scale == 1.0:
        assert torch.equal(xyz, s["xyz"]) and torch.equal(valid, s["valid"]) and torch.allclose(rgb, s["rgb"])
        return
    # every output point is an input point (nearest), invalid pixels are zero
    inputs = s["xyz"].permute(0, 2, 3, 1).reshape(-1, 3)
    outputs = xyz.permute(0, 2, 3, 1)[valid]
    assert torch.cdist(outputs.double(), inputs.double()).min(1).values.max() < 1e-6
    assert torch.all(xyz.permute(0, 2, 3, 1)[~valid] == 0)
    if scale < 1:
        assert (~valid).sum() >= 2 * 48 * 48 * (1 - 0.75**2) * 0.9  # zero-padded border
    # pixels that are clearly red (not blended at an edge) see points on the box top
    clearly_red = red_mask({"rgb": rgb, "valid": valid})
    assert clearly_red.sum() > 10
    assert on_box_top(xyz.permute(0, 2, 3, 1)[clearly_red].numpy()).mean() > 0.95


def test_yaw_rotation_keeps_target_on_rotated_object(dataset):
    s = dataset[1]  # target keypose 12: the grasp, at the centre of the box top
    target = s["target_position"].numpy()
    assert on_box_top(target)
    center = (0.4, -0.1, 0.3)
    yaw = 0.7
    out = yaw_rotate(s, yaw, center)
    R = geometry.quat_to_matrix(geometry.yaw_quat(yaw))
    moved = (target - center) @ R.T + center
    assert np.allclose(out["target_position"].numpy(), moved, atol=1e-5)
    # the rotated box-top points surround the rotated target: it is their centre, at their height
    red = red_mask(s)
    box_pts = out["xyz"].permute(0, 2, 3, 1)[red].numpy()
    assert np.allclose(box_pts[:, 2], BOX_HEIGHT, atol=1e-5)
    rel = (box_pts - out["target_position"].numpy()) @ R  # back into the box's own axes
    assert np.all(np.abs(rel[:, :2]) <= BOX_HALF + 1e-4)
    # orientation and proprioception rotate with the scene
    R_ee = geometry.quat_to_matrix(out["ee_quat"].numpy())
    assert np.allclose(R_ee, R @ geometry.quat_to_matrix(s["ee_quat"].numpy()), atol=1e-5)
    assert np.allclose(
        out["ee_position"].numpy(), (s["ee_position"].numpy() - center) @ R.T + center, atol=1e-5
    )
    assert torch.all(out["xyz"].permute(0, 2, 3, 1)[~s["valid"]] == 0)


def test_full_augmentation_target_still_on_object_and_seeded(dataset):
    cfg = AugmentConfig(scale_range=(0.75, 1.25), max_yaw=0.5, yaw_center=(0.5, 0.0, 0.2))
    s = dataset[1]
    for seed in range(4):
        out = augment_sample(s, cfg, torch.Generator().manual_seed(seed))
        again = augment_sample(s, cfg, torch.Generator().manual_seed(seed))
        assert all(torch.equal(out[k], again[k]) for k in ("rgb", "xyz", "valid", "target_position"))
        pts = out["xyz"].permute(0, 2, 3, 1)[red_mask(out)].numpy()
        d = np.linalg.norm(pts - out["target_position"].numpy(), axis=-1)
        assert d.min() < 0.03 and np.mean(d <= BOX_HALF * np.sqrt(2) + 1e-4) > 0.95
    assert not torch.equal(augment_sample(s, cfg, torch.Generator().manual_seed(0))["xyz"], s["xyz"])


def test_batch_augmentation_draws_per_item(dataset):
    batch = collate([dataset[1], dataset[1]])
    cfg = AugmentConfig(max_yaw=0.5, yaw_center=(0.5, 0.0, 0.2))
    out = augment_batch(batch, cfg, torch.Generator().manual_seed(3))
    assert out["xyz"].shape == batch["xyz"].shape
    assert not torch.equal(out["target_position"][0], out["target_position"][1])
    assert out["instruction"] == batch["instruction"]


def test_config_errors():
    with pytest.raises(DataError, match="yaw_center"):
        AugmentConfig(max_yaw=0.2)
    with pytest.raises(DataError, match="scale_range"):
        AugmentConfig(scale_range=(1.2, 0.8))


BOX = WorkspaceBounds(lower=[0.2, -0.3, 0.0], upper=[0.6, 0.1, 0.5])  # centre (0.4, -0.1, 0.25)


def test_yaw_outside_fraction_centre_stays_corner_leaves_at_every_nonzero_yaw():
    centre, corner = BOX.center, np.array([0.6 - 1e-6, 0.1 - 1e-6, 0.3])  # a micrometre inside
    assert yaw_outside_fraction(centre[None], BOX, 0.5) == 0.0
    # a corner leaves the box for every yaw but 0, the middle of 21 evenly spaced angles
    assert yaw_outside_fraction(corner[None], BOX, 0.5, num_angles=21) == pytest.approx(20 / 21)
    assert yaw_outside_fraction(corner[None], BOX, 0.0) == 0.0
    # 5 cm from the centre in a box 20 cm from centre to edge: inside for any yaw
    near = BOX.center + np.array([0.05, 0.0, 0.0])
    assert yaw_outside_fraction(np.stack([near, centre]), BOX, np.pi) == 0.0


def test_yaw_outside_fraction_agrees_with_the_augmentation_it_predicts():
    points = np.array([[0.58, 0.05, 0.2], [0.3, -0.2, 0.1], [0.21, 0.09, 0.4]])
    for yaw in (0.1, 0.3, 0.5):
        moved = [yaw_rotate({"xyz": torch.zeros(1, 3, 1, 1), "valid": torch.ones(1, 1, 1, dtype=torch.bool),
                             "ee_position": torch.tensor(p), "target_position": torch.tensor(p),
                             "ee_quat": torch.tensor([0.0, 0, 0, 1]), "target_quat": torch.tensor([0.0, 0, 0, 1])},
                            -yaw, BOX.center)["target_position"].numpy() for p in points]
        expected = np.mean(~BOX.contains(np.stack(moved)))
        # one angle: np.linspace(-yaw, yaw, 1) is [-yaw]
        assert yaw_outside_fraction(points, BOX, yaw, num_angles=1) == pytest.approx(expected)


def test_yaw_outside_fraction_rejects_bad_input():
    with pytest.raises(DataError, match="points"):
        yaw_outside_fraction(np.zeros((4, 2)), BOX, 0.5)
    with pytest.raises(DataError, match="points"):
        yaw_outside_fraction(np.full((1, 3), np.nan), BOX, 0.5)
    with pytest.raises(DataError, match="max_yaw"):
        yaw_outside_fraction(np.zeros((1, 3)), BOX, -0.1)
    with pytest.raises(DataError, match="num_angles"):
        yaw_outside_fraction(np.zeros((1, 3)), BOX, 0.1, num_angles=0)


def test_inspect_prints_the_share_of_targets_a_yaw_moves_out_and_refuses_a_negative_yaw(tmp_path, capsys):
    from act3d.cli import main

    path = tmp_path / "demos.hdf5"
    with DemoWriter(path) as w:
        w.append(make_demo(task="reach", size=16))
    assert main(["data", "inspect", str(path), "--max-yaw", "3.0"]) == 0
    out = capsys.readouterr().out
    assert "keypose targets outside the workspace box under a yaw in +-3.0 rad" in out
    line = next(ln for ln in out.splitlines() if ln.strip().startswith("reach:") and "keyposes" in ln)
    share = float(line.split(":")[1].split("%")[0])
    assert 0.0 < share <= 100.0  # turning a whole scene by up to 3 rad moves some target out of a tight box
    assert main(["data", "inspect", str(path), "--max-yaw", "-0.5"]) == 2
    assert "--max-yaw: must be >= 0" in capsys.readouterr().err
