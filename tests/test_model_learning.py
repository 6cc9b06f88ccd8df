"""Learning: a small Act3D fits a language-conditioned synthetic task on the CPU.

Three coloured boxes on a table; the instruction names one colour; the target is that box's top.
Ignoring the instruction would reach at most ~1/3 of held-out scenes, so >= 80% within 2 cm shows
the model uses vision, 3D positions and language together. (Training takes ~40 s on an idle 2-core
CPU; the time is printed, not asserted.)
"""

import time

import pytest
import torch
from synthetic_scenes import WORKSPACE, make_scenes, scene_inputs

from act3d.model import Act3D, Act3DConfig, Targets, act3d_loss


@pytest.mark.slow
def test_small_model_learns_to_reach_the_named_box():
    torch.manual_seed(0)
    cfg = Act3DConfig(
        backbone="none", language="minilm", embedding_dim=48, num_heads=4,
        num_ghost_points_train=300, num_ghost_points_eval=3000,
        workspace_lower=WORKSPACE[0], workspace_upper=WORKSPACE[1], rotation_loss_weight=0.0,
    )
    model = Act3D(cfg)
    train, test = make_scenes(256, seed=1), make_scenes(64, seed=2)
    opt = torch.optim.AdamW(model.trainable_parameters(), lr=1e-3, weight_decay=5e-4)
    g = torch.Generator().manual_seed(0)
    identity = torch.tensor([[1.0, 0.0, 0.0, 0.0]]).expand(16, 4)
    start = time.time()
    model.train()
    for _ in range(250):
        idx = torch.randint(0, 256, (16,), generator=g)
        target = train["target"][idx]
        out = model(scene_inputs(model, train, idx), target_position=target)
        loss = act3d_loss(out, Targets(target, identity, torch.ones(16), torch.zeros(16)), cfg)["total"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    train_seconds = time.time() - start
    model.eval()
    with torch.no_grad():
        out = model(scene_inputs(model, test, slice(0, 64)), generator=torch.Generator().manual_seed(0))
    error = (out.position - test["target"]).norm(dim=-1)
    within = (error < 0.02).float().mean().item()
    print(f"trained {train_seconds:.0f} s; held-out within 2 cm: {within:.2f}; median {error.median():.4f} m")
    assert within >= 0.8
