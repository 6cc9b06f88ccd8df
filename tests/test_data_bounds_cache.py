import json
import os

import numpy as np
import pytest
import torch
from fixtures_data import make_demo

from act3d.data.bounds import WorkspaceBounds, compute_bounds
from act3d.data.feature_cache import FeatureCacheStore, cache_key
from act3d.data.schema import DataError
from act3d.data.store import DemoReader, DemoWriter


def shifted(task, offset, seed=0):
    d = make_demo(task, seed=seed)
    d.ee_position = d.ee_position + offset
    return d


def test_bounds_per_task_union_and_margin(tmp_path):
    a, b = tmp_path / "a.hdf5", tmp_path / "b.hdf5"
    da, db = shifted("a", 0.0), shifted("b", np.array([0.3, -0.2, 0.1]))
    with DemoWriter(a) as w:
        w.append(da)
    with DemoWriter(b) as w:
        w.append(db)
    bounds = compute_bounds([a, b], margin=0.04)
    assert set(bounds.tasks) == {"a", "b"}
    assert np.allclose(bounds.tasks["a"].lower, da.ee_position.min(0) - 0.04)
    assert np.allclose(bounds.tasks["b"].upper, db.ee_position.max(0) + 0.04)
    both = np.concatenate([da.ee_position, db.ee_position])
    assert np.allclose(bounds.lower, both.min(0) - 0.04) and np.allclose(bounds.upper, both.max(0) + 0.04)
    assert bounds.contains(both).all() and not bounds.contains(both.max(0) + 0.05)
    # stored with the model config as JSON, read back identical
    back = WorkspaceBounds.from_dict(json.loads(json.dumps(bounds.to_dict())))
    assert np.array_equal(back.lower, bounds.lower) and np.array_equal(
        back.tasks["b"].upper, bounds.tasks["b"].upper
    )
    with DemoReader(a) as r:
        flat = compute_bounds(r, margin=0.0, per_task=False)
    assert flat.tasks == {} and np.allclose(flat.center, (da.ee_position.min(0) + da.ee_position.max(0)) / 2)


def test_bounds_bad_input():
    with pytest.raises(DataError, match="lower .* exceeds upper"):
        WorkspaceBounds([0, 0, 1], [1, 1, 0])
    with pytest.raises(DataError, match="need 'lower' and 'upper'"):
        WorkspaceBounds.from_dict({"lower": [0, 0, 0]})


def test_cache_key_changes_with_every_input(tmp_path):
    path = tmp_path / "d.hdf5"
    with DemoWriter(path) as w:
        w.append(make_demo())
    base = cache_key(path, "clip_rn50", 256, ["front", "left"])
    assert base == cache_key(path, "clip_rn50", (256, 256), ["front", "left"])
    others = {
        cache_key(path, "efficientnet_lite0", 256, ["front", "left"]),
        cache_key(path, "clip_rn50", 128, ["front", "left"]),
        cache_key(path, "clip_rn50", 256, ["left", "front"]),
    }
    assert base not in others and len(others) == 3
    with DemoWriter(path) as w:
        w.append(make_demo())
    assert cache_key(path, "clip_rn50", 256, ["front", "left"]) != base


def test_store_round_trip_build_and_invalidation(tmp_path):
    path = tmp_path / "d.hdf5"
    with DemoWriter(path) as w:
        w.append(make_demo())
    key = cache_key(path, "clip_rn50", 256, ["front"])
    store = FeatureCacheStore(tmp_path / "cache", key)
    calls = []

    def compute(name):
        calls.append(name)
        return {"coarse": torch.full((2, 3), float(len(name))), "fine": torch.arange(4)}

    assert store.build(["demo_0.k0", "demo_0.k1"], compute, progress=False) == 2
    assert store.build(["demo_0.k0", "demo_0.k1", "demo_0.k2"], compute, progress=False) == 1
    assert calls == ["demo_0.k0", "demo_0.k1", "demo_0.k2"]
    got = store.get("demo_0.k1")
    assert torch.equal(got["coarse"], torch.full((2, 3), 9.0)) and torch.equal(got["fine"], torch.arange(4))
    assert store.get("absent") is None
    assert not [p for p in os.listdir(store.dir) if p.endswith(".tmp")]  # atomic writes leave no temp file
    # the data changes: a new key, an empty cache; prune drops the stale one (and nothing else)
    with DemoWriter(path) as w:
        w.append(make_demo())
    (tmp_path / "cache" / "notes").mkdir()
    fresh = FeatureCacheStore(tmp_path / "cache", cache_key(path, "clip_rn50", 256, ["front"]))
    assert fresh.key != key and "demo_0.k0" not in fresh
    assert fresh.prune() == [key] and not store.dir.exists() and (tmp_path / "cache" / "notes").exists()
    with pytest.raises(DataError, match="entry name"):
        fresh.put("../escape", {"x": torch.zeros(1)})
