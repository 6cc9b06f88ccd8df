"""Synthetic table-top scenes for model tests: coloured boxes seen by one top-down camera.

Each scene: a grey table plane (z = 0) over x, y in [-0.3, 0.3] metres, three boxes of distinct
colours (red, green, blue) with their top faces at z = 0.05 m, at random non-overlapping positions.
The instruction names one colour; the target is the centre of that box's top face.
"""

from __future__ import annotations

import numpy as np
import torch

from act3d.model import Act3DInputs

COLOURS = {"red": (0.9, 0.1, 0.1), "green": (0.1, 0.8, 0.1), "blue": (0.1, 0.2, 0.9)}
EXTENT = 0.3  # table half-size, metres
BOX_HALF = 0.04  # box half-size, metres
BOX_TOP = 0.05  # box top height, metres
WORKSPACE = ((-0.35, -0.35, -0.05), (0.35, 0.35, 0.3))


def make_scenes(n: int, size: int = 64, seed: int = 0) -> dict:
    """n scenes -> dict with rgb (n,1,3,S,S), xyz (n,1,3,S,S), valid, instructions, target (n,3)."""
    rng = np.random.default_rng(seed)
    coords = np.linspace(-EXTENT, EXTENT, size)
    gx, gy = np.meshgrid(coords, coords, indexing="xy")  # image row = y, column = x
    rgb = np.zeros((n, 1, 3, size, size), np.float32)
    xyz = np.zeros((n, 1, 3, size, size), np.float32)
    instructions, targets = [], []
    names = list(COLOURS)
    for i in range(n):
        img = np.full((size, size, 3), 0.5, np.float32)
        z = np.zeros((size, size), np.float32)
        centres = []
        while len(centres) < 3:
            c = rng.uniform(-EXTENT + BOX_HALF, EXTENT - BOX_HALF, size=2)
            if all(np.linalg.norm(c - o) > 3 * BOX_HALF for o in centres):
                centres.append(c)
        for name, c in zip(names, centres, strict=True):
            inside = (np.abs(gx - c[0]) <= BOX_HALF) & (np.abs(gy - c[1]) <= BOX_HALF)
            img[inside] = COLOURS[name]
            z[inside] = BOX_TOP
        k = rng.integers(3)
        rgb[i, 0] = img.transpose(2, 0, 1)
        xyz[i, 0] = np.stack([gx, gy, z])
        instructions.append(f"move the gripper to the {names[k]} box")
        targets.append([centres[k][0], centres[k][1], BOX_TOP])
    return {
        "rgb": torch.from_numpy(rgb),
        "xyz": torch.from_numpy(xyz),
        "valid": torch.ones(n, 1, size, size, dtype=torch.bool),
        "instructions": instructions,
        "target": torch.tensor(targets, dtype=torch.float32),
    }


def scene_inputs(model, scenes: dict, index) -> Act3DInputs:
    """Model inputs for scenes[index] (a slice or index tensor); the gripper rests above the table."""
    rgb = scenes["rgb"][index]
    B = rgb.shape[0]
    instructions = [scenes["instructions"][i] for i in torch.arange(len(scenes["instructions"]))[index]]
    tokens, mask = model.encode_instructions(instructions)
    return Act3DInputs(
        rgb=rgb,
        xyz=scenes["xyz"][index],
        valid=scenes["valid"][index],
        ee_position=torch.tensor([[0.0, 0.0, 0.25]]).expand(B, 3).contiguous(),
        ee_quat=torch.tensor([[1.0, 0.0, 0.0, 0.0]]).expand(B, 4).contiguous(),
        gripper_open=torch.ones(B),
        instruction_tokens=tokens,
        instruction_mask=mask,
    )


def train_on_scenes(model, scenes: dict, steps: int, lr: float = 1e-3, batch: int = 16, seed: int = 0,
                    on_step=None) -> None:
    """Fit ``model`` to ``scenes`` with AdamW (weight decay 5e-4): ``steps`` batches drawn with ``seed``.
    ``on_step(step)`` (1-based) is called after each update."""
    from act3d.model import Targets, act3d_loss

    opt = torch.optim.AdamW(model.trainable_parameters(), lr=lr, weight_decay=5e-4)
    g = torch.Generator().manual_seed(seed)
    n = len(scenes["instructions"])
    identity = torch.tensor([[1.0, 0.0, 0.0, 0.0]]).expand(batch, 4)
    for step in range(1, steps + 1):
        model.train()
        idx = torch.randint(0, n, (batch,), generator=g)
        target = scenes["target"][idx]
        out = model(scene_inputs(model, scenes, idx), target_position=target)
        targets = Targets(target, identity, torch.ones(batch), torch.zeros(batch))
        loss = act3d_loss(out, targets, model.config)["total"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        if on_step is not None:
            on_step(step)


def held_out_errors(model, scenes: dict) -> torch.Tensor:
    """(n,) distance in metres between the predicted position and the named box, in eval mode."""
    model.eval()
    with torch.no_grad():
        out = model(scene_inputs(model, scenes, slice(None)), generator=torch.Generator().manual_seed(0))
    return (out.position - scenes["target"]).norm(dim=-1)
