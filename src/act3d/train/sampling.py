"""Which items each step trains on: batch ``s`` of rank ``r`` is a pure function of (seed, s, r), so a
resumed run sees exactly the batches an uninterrupted one would."""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np
import torch

from act3d.data.dataset import KeyposeDataset, collate
from act3d.errors import ConfigError
from act3d.train.features import BackboneFeatureCache
from act3d.train.training_data import TrainData


def stream_seed(*parts: int) -> int:
    return int(np.random.SeedSequence(list(parts)).generate_state(1, np.uint64)[0]) >> 1  # < 2**63


class StepBatches:
    """Batch sampler over an endless stream. ``groups``: lists of dataset indices; each epoch visits every
    group once, in a seeded order, taking a seeded random member of it (one index per group: every item once
    per epoch; one group per demo: demos equally often, whatever their keypose counts).
    Global batch ``s`` takes stream items [s * G, (s + 1) * G), G = batch_size * world; rank r gets its slice.
    Yields lists of (epoch, dataset index) for steps ``start`` .. ``stop - 1``."""

    def __init__(self, groups: Sequence[Sequence[int]], batch_size: int, seed: int, start: int, stop: int,
                 rank: int = 0, world: int = 1):
        self.groups = [list(g) for g in groups]
        if not self.groups or not all(self.groups):
            raise ConfigError("StepBatches: needs at least one group, and no empty group")
        self.batch_size, self.seed, self.start, self.stop = batch_size, seed, start, stop
        self.rank, self.world = rank, world
        self._epoch: tuple[int, list[int]] | None = None

    def _stream(self, epoch: int) -> list[int]:
        """The dataset indices of ``epoch``, in order (cached for the current epoch)."""
        if self._epoch is None or self._epoch[0] != epoch:
            g = torch.Generator().manual_seed(stream_seed(self.seed, epoch))
            order = torch.randperm(len(self.groups), generator=g).tolist()
            pick = torch.rand(len(self.groups), generator=g, dtype=torch.float64).tolist()
            stream = [self.groups[j][min(int(pick[n] * len(self.groups[j])), len(self.groups[j]) - 1)]
                      for n, j in enumerate(order)]
            self._epoch = (epoch, stream)
        return self._epoch[1]

    def batch(self, step: int) -> list[tuple[int, int]]:
        first = (step * self.world + self.rank) * self.batch_size
        out = []
        for p in range(first, first + self.batch_size):
            epoch, i = divmod(p, len(self.groups))
            out.append((epoch, self._stream(epoch)[i]))
        return out

    def __iter__(self) -> Iterator[list[tuple[int, int]]]:
        return (self.batch(s) for s in range(self.start, self.stop))

    def __len__(self) -> int:
        return max(0, self.stop - self.start)


def sampling_groups(data: TrainData, sample_by: str) -> list[list[int]]:
    """Training indices grouped for :class:`StepBatches`: "keypose" = each its own group (every keypose
    equally often); "episode" = one group per demo (every demo equally often, so a task with 1 keypose per
    demo is trained as often as one with 6)."""
    if sample_by == "keypose":
        return [[i] for i in data.train_indices]
    by_episode: dict[int, list[int]] = {}
    for i in data.train_indices:
        by_episode.setdefault(data.train.items[i][0], []).append(i)
    return list(by_episode.values())


class _EpochItems(torch.utils.data.Dataset):
    """``dataset[(epoch, index)]``: the item drawn as in that epoch, plus cached backbone maps."""

    def __init__(self, dataset: KeyposeDataset, cache: BackboneFeatureCache | None):
        self.dataset, self.cache = dataset, cache

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, key: tuple[int, int]) -> dict:
        epoch, index = key
        self.dataset.set_epoch(epoch)
        sample = self.dataset[index]
        if self.cache is not None:
            sample["backbone_features"] = self.cache.features(index)
        return sample


def _collate(items: list[dict]) -> dict:
    batch = collate(items)
    if "backbone_features" in items[0]:
        levels = len(items[0]["backbone_features"])
        batch["backbone_features"] = [torch.stack([it["backbone_features"][i] for it in items]) for i in range(levels)]
    return batch


def in_order_batches(indices: Sequence[int], batch_size: int) -> list[list[tuple[int, int]]]:
    """``indices`` in order, in batches of ``batch_size`` (the last may be shorter), as :func:`make_loader`'s
    ``batches`` of (epoch 0, index) pairs: for evaluation, where every item is read once."""
    return [[(0, i) for i in indices[s:s + batch_size]] for s in range(0, len(indices), batch_size)]


def make_loader(dataset, cache, batches, num_workers: int) -> torch.utils.data.DataLoader:
    return torch.utils.data.DataLoader(_EpochItems(dataset, cache), batch_sampler=batches, collate_fn=_collate,
                                       num_workers=num_workers, persistent_workers=False)
