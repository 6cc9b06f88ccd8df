"""One (observation, ground-truth keypose) pair from a stored demo, paired as in
:class:`act3d.data.dataset.KeyposeDataset`: the observation at keypose k - 1 (or at step 0 for
k = 0) and the target = keypose k. No model and no torch needed."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from act3d import geometry
from act3d.data.store import DemoView
from act3d.types import Keypose, Observation
from act3d.viz.checks import VizError


@dataclass
class DemoSample:
    """observation: at control step ``obs_step`` (its stored frame ``frame``); truth: keypose k at
    control step ``target_step``."""

    observation: Observation
    truth: Keypose
    obs_step: int
    target_step: int
    frame: int


def stored_frame(view: DemoView, step: int) -> int | None:
    """Index j of the stored frame at control ``step``, or None when that step has no images."""
    frames = np.asarray(view.frame_indices)
    j = int(np.searchsorted(frames, step))
    return j if j < len(frames) and int(frames[j]) == step else None


def demo_sample(view: DemoView, k: int, cameras: list[str] | None = None) -> DemoSample:
    """The pair for target keypose ``k`` (0 <= k < K) of one demo; ``cameras`` defaults to all.
    The instruction is the demo's first one."""
    keyposes = np.asarray(view.keypose_indices, dtype=np.int64)
    if not 0 <= k < len(keyposes):
        raise VizError(f"keypose: {k} out of range, {view.where} has {len(keyposes)} keyposes (0..{len(keyposes) - 1})")
    cameras = list(view.cameras if cameras is None else cameras)
    missing = [c for c in cameras if c not in view.cameras]
    if missing:
        raise VizError(f"cameras: {view.where} has no camera {missing} (has {view.cameras})")
    obs_step = 0 if k == 0 else int(keyposes[k - 1])
    target = int(keyposes[k])
    j = stored_frame(view, obs_step)
    if j is None:
        raise VizError(f"keypose: {view.where} stores no images at control step {obs_step}, the observation "
                       f"for keypose {k}")
    pos, quat = view.step("ee_position"), view.step("ee_quat")
    grip, ignore = view.step("gripper_open"), view.step("ignore_collisions")
    obs = Observation(
        cameras={c: view.frame(c, j) for c in cameras},
        instruction=view.instructions[0],
        ee_position=np.asarray(pos[obs_step], dtype=np.float64),
        ee_quat=geometry.quat_normalize(quat[obs_step]),
        gripper_open=float(grip[obs_step]),
    )
    truth = Keypose(
        position=np.asarray(pos[target], dtype=np.float64),
        quat=geometry.quat_normalize(quat[target]),
        gripper_open=bool(grip[target] >= 0.5),
        ignore_collisions=bool(ignore[target] >= 0.5),
    )
    return DemoSample(obs, truth, obs_step, target, j)
