"""Learning: a small Act3D fits a language-conditioned synthetic task on the CPU.

Three coloured boxes on a table; the instruction names one colour; the target is that box's top.
Ignoring the instruction would reach at most ~1/3 of held-out scenes, so >= 80% within 2 cm shows
the model uses vision, 3D positions and language together. (Training takes ~40 s on an idle 2-core
CPU; the time is printed, not asserted.)
"""

import time

import pytest
import torch
from synthetic_scenes import WORKSPACE, held_out_errors, make_scenes, train_on_scenes

from act3d.model import Act3D, Act3DConfig


@pytest.mark.slow
@pytest.mark.parametrize("token_colour,token_norm", [(False, False), (True, False), (True, True)])
def test_small_model_learns_to_reach_the_named_box(token_colour, token_norm):
    torch.manual_seed(0)
    cfg = Act3DConfig(
        backbone="none", language="minilm", embedding_dim=48, num_heads=4, token_colour=token_colour,
        token_norm=token_norm, num_ghost_points_train=300, num_ghost_points_eval=3000,
        workspace_lower=WORKSPACE[0], workspace_upper=WORKSPACE[1], rotation_loss_weight=0.0,
    )
    model = Act3D(cfg)
    start = time.time()
    train_on_scenes(model, make_scenes(256, seed=1), steps=250)
    error = held_out_errors(model, make_scenes(64, seed=2))
    within = (error < 0.02).float().mean().item()
    print(f"trained {time.time() - start:.0f} s; held-out within 2 cm: {within:.2f}; median {error.median():.4f} m")
    assert within >= 0.8

