"""Which items each step trains on: batch ``s`` of rank ``r`` is a pure function of (seed, s, r), so a
resumed run sees exactly the batches an uninterrupted one would."""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence

import numpy as np
import torch

from act3d.data.dataset import KeyposeDataset, collate
from act3d.errors import ConfigError
from act3d.train.data import TrainData
from act3d.train.features import BackboneFeatureCache


def stream_seed(*parts: int) -> int:
    return int(np.random.SeedSequence(list(parts)).generate_state(1, np.uint64)[0]) >> 1  # < 2**63


class StepBatches:
    """Batch sampler over an endless stream. ``groups``: lists of dataset indices; each epoch visits every
    group once, in a seeded order, taking a seeded random member of it (one index per group: every item once
    per epoch; one group per demo: demos equally often, whatever their keypose counts). ``weights``: per
    group, one positive weight per member (the chance of taking it, once normalised; None = all equal).
    Global batch ``s`` takes stream items [s * G, (s + 1) * G), G = batch_size * world; rank r gets its slice.
    Yields lists of (epoch, dataset index) for steps ``start`` .. ``stop - 1``."""

    def __init__(self, groups: Sequence[Sequence[int]], batch_size: int, seed: int, start: int, stop: int,
                 rank: int = 0, world: int = 1, weights: Sequence[Sequence[float]] | None = None):
        self.groups = [list(g) for g in groups]
        if not self.groups or not all(self.groups):
            raise ConfigError("StepBatches: needs at least one group, and no empty group")
        self._cumulative = None
        if weights is not None:
            if [len(w) for w in weights] != [len(g) for g in self.groups]:
                raise ConfigError("StepBatches: weights must have one value per group member")
            if not all(v > 0 and math.isfinite(v) for w in weights for v in w):
                raise ConfigError("StepBatches: weights must be positive and finite")
            self._cumulative = [np.cumsum(w) / np.sum(w) for w in weights]
        self.batch_size, self.seed, self.start, self.stop = batch_size, seed, start, stop
        self.rank, self.world = rank, world
        self._epoch: tuple[int, list[int]] | None = None

    def _stream(self, epoch: int) -> list[int]:
        """The dataset indices of ``epoch``, in order (cached for the current epoch)."""
        if self._epoch is None or self._epoch[0] != epoch:
            g = torch.Generator().manual_seed(stream_seed(self.seed, epoch))
            order = torch.randperm(len(self.groups), generator=g).tolist()
            pick = torch.rand(len(self.groups), generator=g, dtype=torch.float64).tolist()
            stream = [self.groups[j][self._member(j, pick[n])] for n, j in enumerate(order)]
            self._epoch = (epoch, stream)
        return self._epoch[1]

    def _member(self, j: int, u: float) -> int:
        """The member of group ``j`` that the uniform draw ``u`` in [0, 1) takes."""
        n = len(self.groups[j])
        if self._cumulative is None:
            return min(int(u * n), n - 1)
        return min(int(np.searchsorted(self._cumulative[j], u, side="right")), n - 1)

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


def sampling_groups(data: TrainData, sample_by: str, task_weights: dict[str, int] | None = None) -> list[list[int]]:
    """Training indices grouped for :class:`StepBatches`: "keypose" = each its own group (every keypose
    equally often); "episode" = one group per demo (every demo equally often, so a task with 1 keypose per
    demo is trained as often as one with 6). ``task_weights`` {task: n}: each group of that task appears n
    times (visited n times per epoch; :func:`act3d.train.data.prepare_data` has checked the names)."""
    weights = task_weights or {}
    if sample_by == "keypose":
        groups = [[i] for i in data.train_indices]
    else:
        by_episode: dict[int, list[int]] = {}
        for i in data.train_indices:
            by_episode.setdefault(data.train.items[i][0], []).append(i)
        groups = list(by_episode.values())
    task_of = [data.train.episodes[data.train.items[g[0]][0]].task for g in groups]
    return [g for g, t in zip(groups, task_of, strict=True) for _ in range(weights.get(t, 1))]


def keypose_misses(metrics: dict[str, float]) -> dict[str, dict[int, float]]:
    """{task: {keypose index k: fraction of its held-out samples more than 2 cm off}} from the
    ``<task>/keypose<k>/position_within_2cm`` entries of :func:`act3d.train.validation.evaluate`'s metrics."""
    out: dict[str, dict[int, float]] = {}
    for key, value in metrics.items():
        parts = key.split("/")
        if len(parts) == 3 and parts[1].startswith("keypose") and parts[2] == "position_within_2cm":
            out.setdefault(parts[0], {})[int(parts[1].removeprefix("keypose"))] = 1.0 - float(value)
    return out


def focus_weights(data: TrainData, groups: Sequence[Sequence[int]], misses: dict[str, dict[int, float]],
                  floor: float) -> list[list[float]]:
    """:class:`StepBatches` weights that draw each group member (item of task t, keypose index k) with weight
    ``floor + misses[t][k]`` (a keypose index absent from ``misses``: ``floor``): inside a demo, the keyposes
    that validation misses are trained more often; each demo, so each task, keeps its share."""
    def weight(i: int) -> float:
        e, k = data.train.items[i]
        return floor + misses.get(data.train.episodes[e].task, {}).get(k, 0.0)

    return [[weight(i) for i in g] for g in groups]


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
