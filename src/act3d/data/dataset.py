"""Act3D training samples from demo files.

A sample pairs the observation at keypose k - 1 (or at step 0 for k = 0) with the action = keypose k
(the Act3D training pairs). Observations are in the model's input conventions:

    rgb (N, 3, H, W) float32 in [0, 1]      xyz (N, 3, H, W) float32 world metres (0 where invalid)
    valid (N, H, W) bool                    instruction: str        task: str      variation: int64 ()
    keypose_index: int64 () k, 0 = the episode's first keypose
    ee_position (3,) float32 m              ee_quat (4,) float32 xyzw             gripper_open () float32
    target_position (3,) float32 m          target_quat (4,) float32 xyzw
    target_gripper_open () float32          target_ignore_collisions () float32

N = len(cameras), in the order given. With ``keyposes_per_item = n`` an item is instead up to n
consecutive keyposes of one episode (every tensor gets a leading n, strings become lists), as the
reference batches them. :func:`collate` turns a list of items into a batch with a leading B.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from act3d import geometry
from act3d.data.augment import AugmentConfig, augment_sample
from act3d.data.schema import DataError
from act3d.data.store import DemoReader
from act3d.types import CameraObservation
from act3d.views import view_tensors

TENSOR_KEYS = (
    "rgb",
    "xyz",
    "valid",
    "variation",
    "keypose_index",
    "ee_position",
    "ee_quat",
    "gripper_open",
    "target_position",
    "target_quat",
    "target_gripper_open",
    "target_ignore_collisions",
)
STRING_KEYS = ("instruction", "task")


@dataclass
class _Episode:
    reader: int
    demo: int
    task: str
    variation: int
    instructions: list[str]
    steps: dict[str, np.ndarray]  # per-step low-dim arrays
    keyposes: np.ndarray  # (K,)
    obs_frames: np.ndarray  # (K,) stored-frame index of the observation for each keypose target


class KeyposeDataset(torch.utils.data.Dataset):
    """Keypose-prediction samples from one or more demo files.

    Args:
        paths: demo file(s), or already open :class:`DemoReader` objects to share. Every demo is checked
            here (the reader's check: a file ``act3d data validate`` rejects raises :class:`DataError`),
            except that images are decoded only when read: an undecodable one raises :class:`DataError`
            then (:meth:`preload` reads every image the items use).
        cameras: camera names to use, in this order (every demo must have them, all of one image size).
        augment: :class:`AugmentConfig`, or None for none.
        keyposes_per_item: None = one keypose per item; n = up to n consecutive keyposes of one
            episode per item (the window start is random).
        seed: with :meth:`set_epoch`, makes every draw (instruction choice, augmentation, window)
            a function of (seed, epoch, index): deterministic, independent of worker count.
        in_memory: keep every decoded camera frame (uint8 RGB, float32 depth, K, T) in RAM after its
            first read, so later epochs skip the gzip HDF5 reads: 7 bytes x H x W per camera and stored
            frame (0.46 MB for 4 cameras at 128x128). The samples are the same.
    """

    def __init__(
        self,
        paths: str | os.PathLike | DemoReader | Sequence[str | os.PathLike | DemoReader],
        cameras: Sequence[str],
        augment: AugmentConfig | None = None,
        keyposes_per_item: int | None = None,
        seed: int = 0,
        in_memory: bool = False,
    ):
        paths = [paths] if isinstance(paths, str | os.PathLike | DemoReader) else list(paths)
        if not paths:
            raise DataError("KeyposeDataset: no demo file given")
        if not cameras:
            raise DataError("KeyposeDataset: no camera selected")
        if keyposes_per_item is not None and keyposes_per_item < 1:
            raise DataError(f"KeyposeDataset: keyposes_per_item must be >= 1, got {keyposes_per_item}")
        self.cameras = list(cameras)
        self.augment = augment
        self.keyposes_per_item = keyposes_per_item
        self.seed = seed
        self.epoch = 0
        self._frames: dict[tuple[int, int, int, str], CameraObservation] | None = {} if in_memory else None
        self.readers = [p if isinstance(p, DemoReader) else DemoReader(p) for p in paths]
        self.episodes = [ep for r in range(len(self.readers)) for ep in self._index(r)]
        if not self.episodes:
            raise DataError(f"KeyposeDataset: no demo in {[str(r.path) for r in self.readers]}")
        self.items = (
            [(e, k) for e, ep in enumerate(self.episodes) for k in range(len(ep.keyposes))]
            if keyposes_per_item is None
            else [(e, None) for e in range(len(self.episodes))]
        )

    def _index(self, r: int) -> list[_Episode]:
        episodes = []
        size = None
        for d, view in enumerate(self.readers[r]):
            missing = [c for c in self.cameras if c not in view.cameras]
            if missing:
                raise DataError(f"{view.where}: no camera {missing} (has {view.cameras})")
            for cam in self.cameras:
                if size is None:
                    size = view.image_size(cam)
                elif view.image_size(cam) != size:
                    raise DataError(
                        f"{view.where}: camera {cam!r} is {view.image_size(cam)}, others are {size}"
                    )
            keyposes = view.keypose_indices.astype(np.int64)  # checked by the reader: non-empty, increasing, < T
            frames = view.frame_indices
            obs_steps = np.concatenate([[0], keyposes[:-1]])
            pos = np.searchsorted(frames, obs_steps)
            pos_c = np.minimum(pos, len(frames) - 1)
            absent = obs_steps[frames[pos_c] != obs_steps]
            if absent.size:
                raise DataError(
                    f"{view.where}: no stored frame at control step(s) {absent.tolist()}; training needs "
                    "frames at step 0 and at every keypose but the last"
                )
            steps = {n: view.step(n) for n in ("ee_position", "ee_quat", "gripper_open", "ignore_collisions")}
            episodes.append(
                _Episode(r, d, view.task, view.variation, view.instructions, steps, keyposes, pos_c)
            )
        return episodes

    def preload(self, indices: Sequence[int] | None = None, progress: bool = True) -> None:
        """With ``in_memory``: read the stored frames of items ``indices`` (default all) into RAM now,
        so that no training step waits for the disk."""
        if self._frames is None:
            raise DataError("KeyposeDataset.preload: needs in_memory=True")
        from act3d.progress import progress_bar

        keys = {}
        for index in range(len(self)) if indices is None else indices:
            e, k = self.items[index]
            ks = range(len(self.episodes[e].keyposes)) if k is None else [k]
            for kk in ks:
                keys[(e, int(self.episodes[e].obs_frames[kk]))] = None
        for e, j in progress_bar(list(keys), desc="loading frames", unit="frame", disable=not progress):
            for cam in self.cameras:
                self._frame(self.episodes[e], j, cam)

    def set_epoch(self, epoch: int) -> None:
        """Change the random draws for a new epoch (call before each epoch, as with DistributedSampler)."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.items)

    def _generator(self, index: int) -> torch.Generator:
        seed = np.random.SeedSequence([self.seed, self.epoch, index]).generate_state(1, np.uint64)[0]
        return torch.Generator().manual_seed(int(seed))

    def __getitem__(self, index: int) -> dict:
        e, k = self.items[index]
        ep = self.episodes[e]
        gen = self._generator(index)
        if k is not None:
            return self._sample(ep, k, gen)
        n = min(self.keyposes_per_item, len(ep.keyposes))
        start = int(torch.randint(0, len(ep.keyposes) - n + 1, (), generator=gen))
        samples = [self._sample(ep, k, gen) for k in range(start, start + n)]
        return _merge(samples, torch.stack)

    def _frame(self, ep: _Episode, j: int, cam: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Stored frame ``j`` of one camera through :func:`act3d.views.view_tensors` (the policy's conversion):
        rgb (3, H, W) float32 in [0, 1], xyz (3, H, W) float32 m, valid (H, W) bool. With ``in_memory`` the
        stored arrays come from RAM after the first read (the lifting is redone)."""
        key = (ep.reader, ep.demo, j, cam)
        obs = self._frames.get(key) if self._frames is not None else None
        if obs is None:
            obs = self.readers[ep.reader][ep.demo].frame(cam, j)
            if self._frames is not None:
                self._frames[key] = obs
        return view_tensors(obs)

    def _sample(self, ep: _Episode, k: int, gen: torch.Generator) -> dict:
        j = int(ep.obs_frames[k])
        frames = [self._frame(ep, j, cam) for cam in self.cameras]
        rgb = [f[0] for f in frames]
        xyz, valid = [f[1] for f in frames], [f[2] for f in frames]
        obs_step = 0 if k == 0 else int(ep.keyposes[k - 1])
        tgt = int(ep.keyposes[k])
        s = ep.steps

        def f32(x) -> torch.Tensor:
            return torch.as_tensor(np.asarray(x, dtype=np.float32))

        sample = {
            "rgb": torch.stack(rgb),
            "xyz": torch.stack(xyz),
            "valid": torch.stack(valid),
            "instruction": ep.instructions[int(torch.randint(0, len(ep.instructions), (), generator=gen))],
            "task": ep.task,
            "variation": torch.tensor(ep.variation, dtype=torch.int64),
            "keypose_index": torch.tensor(k, dtype=torch.int64),
            "ee_position": f32(s["ee_position"][obs_step]),
            "ee_quat": f32(geometry.quat_normalize(s["ee_quat"][obs_step])),
            "gripper_open": f32(s["gripper_open"][obs_step]),
            "target_position": f32(s["ee_position"][tgt]),
            "target_quat": f32(geometry.quat_normalize(s["ee_quat"][tgt])),
            "target_gripper_open": f32(s["gripper_open"][tgt]),
            "target_ignore_collisions": f32(s["ignore_collisions"][tgt]),
        }
        if self.augment is not None:
            sample = augment_sample(sample, self.augment, gen)
        return sample


def _merge(samples: list[dict], combine) -> dict:
    out = {k: combine([s[k] for s in samples]) for k in TENSOR_KEYS}
    for k in STRING_KEYS:
        out[k] = [v for s in samples for v in (s[k] if isinstance(s[k], list) else [s[k]])]
    return out


def collate(items: list[dict]) -> dict:
    """Batch of items: tensors get a leading B (stacked; episode items of n keyposes are
    concatenated, B = sum of n), ``instruction`` and ``task`` become lists of B strings."""
    if not items:
        raise DataError("collate: empty list of samples")
    episodes = isinstance(items[0]["instruction"], list)
    return _merge(items, torch.cat if episodes else torch.stack)
