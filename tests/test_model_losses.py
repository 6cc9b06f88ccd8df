"""Losses: per-stage soft targets, and the offline precision metrics."""

import pytest
import torch
import torch.nn.functional as F

from act3d.model import Act3DConfig, Targets, act3d_loss, prediction_errors
from act3d.model.inputs import Act3DOutput, StageOutput


def _output(ghost_points: torch.Tensor, scores: torch.Tensor, position: torch.Tensor, stages: int) -> Act3DOutput:
    B = ghost_points.shape[0]
    stage = StageOutput(ghost_points, scores, position, None)
    return Act3DOutput(position, torch.tensor([[0.0, 0.0, 0.0, 1.0]]).expand(B, 4), torch.zeros(B), torch.zeros(B),
                       [stage] * stages)


def _targets(position: torch.Tensor) -> Targets:
    B = position.shape[0]
    return Targets(position, torch.tensor([[0.0, 0.0, 0.0, 1.0]]).expand(B, 4), torch.ones(B), torch.zeros(B))


def test_each_stage_uses_its_own_target_temperature():
    gen = torch.Generator().manual_seed(0)
    ghost = torch.rand(2, 50, 3, generator=gen) * 0.04
    scores = torch.randn(2, 50, generator=gen)
    target = torch.full((2, 3), 0.02)
    config = Act3DConfig(target_temperature=(0.01, 0.005, 0.0025))
    terms = act3d_loss(_output(ghost, scores, target, 3), _targets(target), config)
    distance = (ghost - target[:, None]).norm(dim=-1)
    for s, temperature in enumerate((0.01, 0.005, 0.0025)):
        expected = -(torch.softmax(-distance / temperature, -1) * F.log_softmax(scores, -1)).sum(-1).mean()
        assert float(terms[f"position_stage{s}"]) == pytest.approx(float(expected), rel=1e-5)
    # the sharper the temperature, the more of the target's mass sits on the nearest ghost point
    nearest = distance.argmin(dim=1)
    mass = [torch.softmax(-distance / t, -1)[torch.arange(2), nearest].mean() for t in (0.01, 0.005, 0.0025)]
    assert mass[0] < mass[1] < mass[2]
    # one value means every stage: the same loss as that value written once per stage
    output, truth = _output(ghost, scores, target, 3), _targets(target)
    one = act3d_loss(output, truth, Act3DConfig(target_temperature=0.005))
    three = act3d_loss(output, truth, Act3DConfig(target_temperature=(0.005,) * 3))
    assert float(one["position"]) == pytest.approx(float(three["position"]))


def test_precision_metrics_count_positions_within_5mm_and_2cm():
    target = torch.zeros(4, 3)
    position = torch.tensor([[0.001, 0, 0], [0.004, 0, 0], [0.010, 0, 0], [0.030, 0, 0]])
    errors = prediction_errors(_output(torch.zeros(4, 1, 3), torch.zeros(4, 1), position, 1), _targets(target))
    assert float(errors["position_within_5mm"]) == pytest.approx(0.5)
    assert float(errors["position_within_2cm"]) == pytest.approx(0.75)
