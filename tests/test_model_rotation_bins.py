"""Rotation as Euler-angle bins (``rotation_bins``): the decomposition against scipy, the decoder, the loss,
and the reason it exists: one mode where a folded grasp yaw jumps from +45 to -45 degrees."""

import math

import pytest
import torch
from scipy.spatial.transform import Rotation

from act3d.model import Act3DConfig, Targets, act3d_loss
from act3d.model.losses import quaternion_loss, rotation_angle
from act3d.model.rotation_bins import (
    decode_bins,
    euler_xyz_to_quat,
    logits_to_quat,
    quat_to_euler_xyz,
    rotation_bin_loss,
    soft_bin_targets,
)


def _random_quats(n: int, seed: int = 0) -> torch.Tensor:
    return torch.tensor(Rotation.random(n, random_state=seed).as_quat(), dtype=torch.float32)


def test_euler_angles_match_scipy_and_round_trip():
    quat = _random_quats(500)
    euler = quat_to_euler_xyz(quat)
    reference = torch.tensor(Rotation.from_quat(quat.numpy()).as_euler("xyz"), dtype=torch.float32)
    wrapped = torch.remainder(euler - reference + math.pi, 2 * math.pi) - math.pi
    assert wrapped.abs().max() < 1e-4
    assert rotation_angle(euler_xyz_to_quat(euler), quat).max() < 2e-3  # float32 arccos near 1


@pytest.mark.parametrize("bins", [36, 72])
def test_decoding_the_soft_target_returns_the_angle_within_a_fraction_of_a_bin(bins):
    angles = torch.linspace(-math.pi, math.pi, 1001)[:-1]
    decoded = decode_bins(torch.log(soft_bin_targets(angles, bins)))
    error = torch.remainder(decoded - angles + math.pi, 2 * math.pi) - math.pi
    assert error.abs().max() < 0.1 * (2 * math.pi / bins)
    # the targets are circular: an angle just below +pi and one just above -pi share their mass
    near = soft_bin_targets(torch.tensor([math.pi - 1e-3, -math.pi + 1e-3]), bins)
    assert torch.allclose(near[0], near[1], atol=1e-2)


def test_the_decoder_takes_one_of_two_modes_and_never_their_midpoint():
    bins = 72
    two_modes = soft_bin_targets(torch.tensor(math.radians(44.0)), bins) \
        + 0.9 * soft_bin_targets(torch.tensor(math.radians(-44.0)), bins)
    decoded = math.degrees(float(decode_bins(torch.log(two_modes))))
    assert decoded == pytest.approx(44.0, abs=1.0)


def test_the_loss_is_lowest_at_the_target_and_reaches_the_model_loss():
    quat = _random_quats(8, seed=1)
    at_target = torch.log(soft_bin_targets(quat_to_euler_xyz(quat), 72).clamp_min(1e-6))
    elsewhere = torch.log(soft_bin_targets(quat_to_euler_xyz(_random_quats(8, seed=2)), 72).clamp_min(1e-6))
    assert (rotation_bin_loss(at_target, quat) < rotation_bin_loss(elsewhere, quat)).all()
    from act3d.model.inputs import Act3DOutput, StageOutput

    position = torch.zeros(8, 3)
    stage = StageOutput(torch.zeros(8, 5, 3), torch.zeros(8, 5), position, None)
    output = Act3DOutput(position, logits_to_quat(at_target), torch.zeros(8), torch.zeros(8), [stage] * 3,
                         at_target)
    terms = act3d_loss(output, Targets(position, quat, torch.ones(8), torch.zeros(8)), Act3DConfig(rotation_bins=72))
    assert float(terms["rotation"]) == pytest.approx(float(rotation_bin_loss(at_target, quat).mean()))


def _yaw_quats(yaw_deg: torch.Tensor) -> torch.Tensor:
    """Top-down gripper orientations (roll pi, then the yaw about world z) as xyzw quaternions."""
    zeros = torch.zeros_like(yaw_deg)
    return euler_xyz_to_quat(torch.stack([zeros + math.pi, zeros, torch.deg2rad(yaw_deg)], -1))


def _fit(head_size: int, loss, decode, steps: int = 600):
    """A small MLP from a square block's appearance (its yaw a modulo 90 degrees, as cos 4a, sin 4a) to the
    expert's grasp yaw folded into [-45, 45); returns the decoded orientations' error modulo the block's
    quarter turn (degrees) on blocks 40-50 degrees from the axes, where the folded target jumps."""
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(2, 64), torch.nn.ReLU(), torch.nn.Linear(64, 64), torch.nn.ReLU(),
                              torch.nn.Linear(64, head_size))
    optimiser = torch.optim.Adam(net.parameters(), lr=3e-3)
    gen = torch.Generator().manual_seed(0)

    def appearance(yaw):
        a = torch.deg2rad(yaw)
        return torch.stack([torch.cos(4 * a), torch.sin(4 * a)], -1)

    for _ in range(steps):
        yaw = torch.rand(128, generator=gen) * 90
        optimiser.zero_grad()
        loss(net(appearance(yaw)), _yaw_quats(torch.remainder(yaw + 45, 90) - 45)).mean().backward()
        optimiser.step()
    yaw = torch.linspace(40, 50, 101)
    with torch.no_grad():
        predicted = decode(net(appearance(yaw)))
    errors = [torch.rad2deg(rotation_angle(predicted, _yaw_quats(yaw + 90 * k))) for k in range(4)]
    return torch.stack(errors).min(0).values


def test_bins_pick_one_grasp_where_the_folded_yaw_jumps_and_a_regressed_quaternion_blends_them():
    regressed = _fit(4, quaternion_loss, lambda out: torch.nn.functional.normalize(out, dim=-1))
    binned = _fit(3 * 72, lambda out, q: rotation_bin_loss(out.unflatten(-1, (3, 72)), q),
                  lambda out: logits_to_quat(out.unflatten(-1, (3, 72))))
    assert regressed.max() > 20.0  # the regression's blend of +45 and -45 near the jump
    assert binned.max() < 10.0 and binned.mean() < 4.0
