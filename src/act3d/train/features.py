"""Frozen-backbone feature cache for training without augmentation.

The frozen 2D backbone gives the same maps for a stored frame every epoch, so they are computed once
per (demo, stored frame) and kept on disk with :class:`act3d.data.feature_cache.FeatureCacheStore`
(one store per demo file, keyed by the file, backbone, resolution and cameras); training then runs only
the trainable part (``Act3D.forward(..., backbone_features=...)``). Maps are stored in float16
(relative error ~1e-3, far below what training notices) to halve disk and read time.

Entry ``<demo name>.f<stored frame>`` holds ``level<i>``: (n_cam, C_i, H / s_i, W / s_i), s_i the
backbone strides (2, 4, 8, 16, 32).
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

import torch

from act3d.data.dataset import KeyposeDataset
from act3d.data.feature_cache import FeatureCacheStore, cache_key
from act3d.errors import ConfigError
from act3d.model import Act3D, Act3DConfig
from act3d.progress import progress_bar
from act3d.views import rgb_tensor

STORE_DTYPE = torch.float16


def backbone_id(config: Act3DConfig) -> str:
    """Everything about the backbone its outputs depend on, as one string for the cache key."""
    weights = "pretrained" if config.backbone_pretrained else "random"
    if config.backbone_weights:
        weights = str(Path(config.backbone_weights).resolve())
    return f"{config.backbone}:{weights}:{str(STORE_DTYPE).removeprefix('torch.')}"


class BackboneFeatureCache:
    """Backbone maps for the items of a :class:`KeyposeDataset` (one keypose per item).

    dataset: a dataset whose images are not augmented (a yaw rotation is fine: it keeps the images);
    root: cache folder; config: the model config (backbone id).
    in_memory: keep each entry in RAM (float16, as stored) after its first read: about 0.9 MB per stored
    frame for EfficientNet-Lite0 with 4 cameras at 128x128.
    """

    def __init__(self, dataset: KeyposeDataset, root: str | os.PathLike, config: Act3DConfig,
                 image_size: tuple[int, int], in_memory: bool = False):
        if dataset.keyposes_per_item is not None or (dataset.augment is not None and dataset.augment.changes_images):
            raise ConfigError("BackboneFeatureCache: needs one keypose per item and no augmentation of the images")
        self.dataset = dataset
        self._entries: dict[tuple[int, str], dict[str, torch.Tensor]] | None = {} if in_memory else None
        ident = backbone_id(config)
        self.stores = [
            FeatureCacheStore(root, cache_key(r.path, ident, tuple(image_size), dataset.cameras))
            for r in dataset.readers
        ]

    def _entry(self, index: int) -> tuple[int, int, int, str]:
        """Dataset item -> (reader, demo, stored frame, entry name) of its observation."""
        e, k = self.dataset.items[index]
        ep = self.dataset.episodes[e]
        j = int(ep.obs_frames[k])
        return ep.reader, ep.demo, j, f"{self.dataset.readers[ep.reader].names[ep.demo]}.f{j}"

    @torch.no_grad()
    def build(self, model: Act3D, indices: Iterable[int], device: torch.device, progress: bool = True) -> int:
        """Compute the missing entries for dataset items ``indices`` with ``model``'s backbone
        (:meth:`Act3D.backbone_maps`, the path of its forward pass) on ``device``, where ``model`` is;
        returns how many were computed."""
        todo: dict[int, dict[str, tuple[int, int]]] = {}
        for index in indices:
            r, demo, j, name = self._entry(index)
            todo.setdefault(r, {})[name] = (demo, j)
        count = 0
        for r, names in todo.items():
            reader = self.dataset.readers[r]

            def compute(name: str, reader=reader, names=names) -> dict[str, torch.Tensor]:
                demo, j = names[name]
                view = reader[demo]
                rgb = torch.stack([rgb_tensor(view.frame(cam, j).rgb) for cam in self.dataset.cameras])
                maps = model.backbone_maps(rgb[None].to(device))  # a batch of one: (n_cam, C_i, h_i, w_i)
                return {f"level{i}": m.to(STORE_DTYPE).contiguous() for i, m in enumerate(maps)}

            count += self.stores[r].build(sorted(names), compute, progress=progress)
        return count

    def preload(self, indices: Iterable[int], progress: bool = True) -> None:
        """With ``in_memory``: read the entries of dataset items ``indices`` into RAM now."""
        if self._entries is None:
            raise ConfigError("BackboneFeatureCache.preload: needs in_memory=True")
        for index in progress_bar(list(indices), desc="loading feature cache", unit="entry", disable=not progress):
            self.features(index)

    def features(self, index: int) -> list[torch.Tensor]:
        """The cached maps of dataset item ``index``: list of (n_cam, C_i, h_i, w_i), float16 as stored
        (callers convert once per batch, see ``act3d.train.training_data.batch_to_model``; callers must not
        modify them)."""
        r, _, _, name = self._entry(index)
        entry = self._entries.get((r, name)) if self._entries is not None else None
        if entry is None:
            entry = self.stores[r].get(name)
            if entry is None:
                raise KeyError(f"feature cache {self.stores[r].dir}: no entry {name!r} (call build first)")
            if self._entries is not None:
                self._entries[(r, name)] = entry
        return [entry[f"level{i}"] for i in range(len(entry))]
