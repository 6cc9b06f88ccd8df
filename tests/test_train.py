"""Training: demos -> train -> checkpoint -> resume (exactly) -> held-out evaluation; sampling,
schedule, feature cache, command line."""

import collections
import math

import numpy as np
import pytest
import torch
from fixtures_train import interrupt_after, tiny_config, write_demos

from act3d import cli
from act3d.model import Act3D
from act3d.policy import Act3DPolicy
from act3d.train.checkpoint import latest_checkpoint, list_checkpoints, read_train_config
from act3d.train.config import ConfigError, TrainConfig
from act3d.train.loop import train
from act3d.train.optim import learning_rate
from act3d.train.resume import extend_run, resume_config
from act3d.train.sampling import StepBatches, sampling_groups
from act3d.train.training_data import prepare_data
from act3d.train.validation import evaluate, task_names


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    folder = tmp_path_factory.mktemp("data")
    return write_demos(folder / "train.hdf5", n=5), write_demos(folder / "val.hdf5", n=2, task="lift_box")


def weights(model: Act3D) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


def test_end_to_end_train_checkpoint_resume_evaluate(tmp_path, demos):
    train_file, val_file = demos
    out = tmp_path / "run"
    config = tiny_config(train_file, out, f"data.val_paths={val_file}", "optim.steps=4", "log.val_every=2",
                         "checkpoint.keep_last=1")
    first = train(config)
    assert first.step == 4 and len(first.losses) == 4 and all(math.isfinite(v) for v in first.losses)
    assert first.checkpoint == out / "checkpoints" / "000004"
    assert [p.name for p in list_checkpoints(out)] == ["000004"]  # keep_last=1
    assert set(first.val_metrics) >= {"position_error", "position_error_stage0", "rotation_error_deg",
                                      "gripper_accuracy"}
    assert 0 <= first.val_metrics["gripper_accuracy"] <= 1 and first.val_metrics["position_error"] < 1.0
    # one task in the validation file: its breakdown is the overall figure
    assert first.val_metrics["lift_box/position_error"] == pytest.approx(first.val_metrics["position_error"])
    assert first.val_metrics["lift_box/position_within_2cm"] == pytest.approx(first.val_metrics["position_within_2cm"])
    # per keypose index (each held-out demo has the same 5 keyposes): together they are the overall figures
    for name, overall in (("position_error", "position_error"), ("rotation_error_deg", "rotation_error_deg"),
                          ("position_within_5mm", "position_within_5mm")):
        per_keypose = [first.val_metrics[f"lift_box/keypose{k}/{name}"] for k in range(5)]
        assert np.mean(per_keypose) == pytest.approx(first.val_metrics[overall], rel=1e-4, abs=1e-6)
    assert not any(k.startswith("lift_box/keypose5/") for k in first.val_metrics)
    assert task_names(first.val_metrics) == ["lift_box"]  # per-keypose groups are not tasks
    # continue to 6 steps with --resume: only the step count may change
    config.optim.steps = 6
    second = train(config, resume=True)
    assert second.step == 6 and len(second.losses) == 2 and latest_checkpoint(out).name == "000006"
    # the checkpoint is a complete policy: cameras, image size and bounds travel with it
    policy = Act3DPolicy.from_checkpoint(second.checkpoint / "pretrained_model")
    assert policy.cameras == ["front", "left"] and policy.image_size == (64, 64)
    assert policy.model.config.workspace_lower == second.config.model.workspace_lower
    # held-out evaluation from the checkpoint gives the training run's final validation numbers
    val = prepare_data(second.config).val
    metrics = evaluate(policy.model, val, range(len(val)), 4, torch.device("cpu"), seed=second.config.seed)
    assert metrics == pytest.approx(second.val_metrics)
    # TensorBoard has every loss term, the per-stage position error and validation metrics
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tags = set()
    for events in (out / "logs").iterdir():
        acc = EventAccumulator(str(events))
        acc.Reload()
        tags |= set(acc.Tags()["scalars"])
    expected = {"train/loss/total", "train/loss/position_stage0", "train/loss/position_stage2", "train/loss/rotation",
                "train/loss/gripper", "train/loss/collision", "train/position_error_stage0",
                "train/position_error_stage2", "train/samples_per_s", "train/lr", "val/position_error",
                "val/rotation_error_deg", "val/gripper_accuracy"}
    assert expected <= tags


def test_resume_in_the_middle_of_the_cosine_decay_is_exact(tmp_path, demos):
    """A run interrupted at step 3 of 6 (learning rate mid-decay) and resumed == the run straight:
    same losses, same weights."""
    train_file, _ = demos
    extra = ("data.augment=true", "optim.steps=6", "optim.warmup_steps=1", "optim.schedule=cosine",
             "checkpoint.every=3", "log.every=4")
    straight = train(tiny_config(train_file, tmp_path / "a", *extra))
    config = tiny_config(train_file, tmp_path / "b", *extra)
    assert 0.1 * config.optim.lr < learning_rate(3, config) < 0.9 * config.optim.lr  # mid-decay
    train(config)
    interrupt_after(tmp_path / "b", 3)
    resumed = train(config, resume=True)
    assert resumed.losses == straight.losses[3:]
    a, b = weights(straight.model), weights(resumed.model)
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_changing_the_cosine_length_on_resume_is_refused_and_extend_restarts_it(tmp_path, demos, capsys):
    train_file, _ = demos
    extra = ("optim.warmup_steps=1", "optim.schedule=cosine", "checkpoint.every=2")
    out = tmp_path / "run"
    config = tiny_config(train_file, out, "optim.steps=4", *extra)
    train(config)
    longer = tiny_config(train_file, out, "optim.steps=8", *extra)
    with pytest.raises(ConfigError, match=r"optim\.steps=8: .*optim\.steps=4.*--extend"):
        train(longer, resume=True)
    extended = extend_run(longer)
    assert extended.optim.restart_step == 4 and longer.optim.restart_step == 0  # a copy
    assert learning_rate(3, config) < 0.3 * config.optim.lr  # the 4-step run ended low ...
    assert learning_rate(4, extended) == extended.optim.lr  # ... the extension restarts at lr ...
    rates = [learning_rate(s, extended) for s in range(4, 8)]
    assert rates == sorted(rates, reverse=True) and rates[-1] < 0.2 * extended.optim.lr  # ... and decays again
    capsys.readouterr()
    result = train(extended, resume=True)
    assert result.step == 8 and "extending the run at step 4 to 8" in capsys.readouterr().out
    saved = TrainConfig.from_dict(read_train_config(result.checkpoint))
    assert saved.optim.restart_step == 4 and saved.optim.steps == 8
    # the extended run, interrupted at step 6 and resumed as saved, continues exactly
    interrupt_after(out, 6)
    again = train(resume_config(out), resume=True)
    assert again.losses == result.losses[2:]
    a, b = weights(result.model), weights(again.model)
    assert all(torch.equal(a[k], b[k]) for k in a)
    with pytest.raises(ConfigError, match="more steps than the checkpoint's 8"):
        extend_run(resume_config(out))


def test_resume_rejects_a_changed_config_and_fresh_runs_refuse_old_output(tmp_path, demos):
    train_file, _ = demos
    out = tmp_path / "run"
    train(tiny_config(train_file, out, "optim.steps=2"))
    with pytest.raises(ConfigError, match="optim.lr"):
        train(tiny_config(train_file, out, "optim.steps=4", "optim.lr=5e-4"), resume=True)
    with pytest.raises(ConfigError, match="--resume"):
        train(tiny_config(train_file, out, "optim.steps=4"))
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        train(tiny_config(train_file, tmp_path / "empty"), resume=True)


def test_step_batches_shard_disjointly_and_cover_each_epoch():
    indices = list(range(100, 130))  # 30 items, each its own group
    groups = [[i] for i in indices]
    ranks = [StepBatches(groups, 3, seed=7, start=0, stop=10, rank=r, world=2) for r in range(2)]
    batches = [list(s) for s in ranks]
    # global batch s = rank 0's 3 items then rank 1's; 5 steps of 6 items = one epoch
    epoch0 = [i for s in range(5) for r in range(2) for (e, i) in batches[r][s]]
    assert sorted(epoch0) == indices and all(e == 0 for r in range(2) for s in range(5) for e, _ in batches[r][s])
    assert {e for r in range(2) for s in range(5, 10) for e, _ in batches[r][s]} == {1}
    assert epoch0 != [i for s in range(5, 10) for r in range(2) for (_, i) in batches[r][s]]  # reshuffled
    # a pure function of (seed, step, rank): resuming at step 4 gives the same batches
    assert list(StepBatches(groups, 3, seed=7, start=4, stop=10, rank=1, world=2)) == batches[1][4:]
    assert list(StepBatches(groups, 3, seed=8, start=0, stop=10, rank=1, world=2)) != batches[1]


def test_episode_sampling_visits_every_demo_once_per_epoch_whatever_its_keypose_count():
    # demo 0 has 1 keypose, demo 1 has 6, demo 2 has 3 (item indices into the dataset)
    groups = [[0], [1, 2, 3, 4, 5, 6], [7, 8, 9]]
    batches = StepBatches(groups, 3, seed=1, start=0, stop=600)
    seen = collections.Counter()
    for step, batch in enumerate(batches):
        assert [e for e, _ in batch] == [step] * 3  # 3 groups, batch 3: one epoch per step
        demo_of = [next(g for g, members in enumerate(groups) if i in members) for _, i in batch]
        assert sorted(demo_of) == [0, 1, 2]
        seen.update(i for _, i in batch)
    # each demo 600 times in all; a demo's keyposes share its visits about equally
    assert seen[0] == 600
    assert all(60 <= seen[i] <= 140 for i in groups[1]) and all(150 <= seen[i] <= 250 for i in groups[2])
    assert list(StepBatches(groups, 3, seed=1, start=10, stop=20)) == list(batches)[10:20]


def test_sampling_groups_by_keypose_or_by_demo(demos, tmp_path):
    data = prepare_data(tiny_config(demos[0], tmp_path / "o", "data.val_fraction=0.2"))  # 4 of 5 demos train
    assert sampling_groups(data, "keypose") == [[i] for i in data.train_indices]
    by_demo = sampling_groups(data, "episode")
    assert [len(g) for g in by_demo] == [5, 5, 5, 5]  # 5 keyposes per synthetic demo
    assert sorted(i for g in by_demo for i in g) == data.train_indices
    assert all(len({data.train.items[i][0] for i in g}) == 1 for g in by_demo)


def test_learning_rate_warmup_and_schedules():
    config = TrainConfig()
    config.optim.lr, config.optim.steps, config.optim.warmup_steps = 1e-3, 110, 10
    assert learning_rate(0, config) == pytest.approx(1e-4) and learning_rate(9, config) == pytest.approx(1e-3)
    assert learning_rate(60, config) == pytest.approx(1e-3)  # constant
    config.optim.schedule = "cosine"
    assert learning_rate(10, config) == pytest.approx(1e-3)
    assert learning_rate(60, config) == pytest.approx(5e-4)
    assert learning_rate(109, config) < 1e-6


def test_feature_cache_matches_the_full_model(tmp_path, demos):
    """Cached frozen-backbone maps (float16) train like running the backbone every step."""
    train_file, _ = demos
    common = ("model.backbone=efficientnet_lite0", "model.backbone_pretrained=false", "optim.steps=2",
              "data.val_fraction=0.2")
    direct = train(tiny_config(train_file, tmp_path / "direct", *common))
    cached_config = tiny_config(train_file, tmp_path / "cached", *common, "data.feature_cache=true")
    cached = train(cached_config)
    assert np.allclose(cached.losses, direct.losses, rtol=2e-3)
    assert cached.val_metrics["position_error"] == pytest.approx(direct.val_metrics["position_error"], abs=0.02)
    cache_dir = tmp_path / "cached" / "feature_cache"
    (key,) = [p for p in cache_dir.iterdir()]
    # one entry per (demo, observation frame), training and held-out demos alike
    assert len(list(key.glob("*.safetensors"))) == 5 * 5
    # a new run with the same data and backbone reuses the cache
    cached_config.output_dir = str(tmp_path / "again")
    cached_config.data.cache_dir = str(cache_dir)
    before = {p: p.stat().st_mtime_ns for p in key.iterdir()}
    assert train(cached_config).losses == cached.losses
    assert {p: p.stat().st_mtime_ns for p in key.iterdir()} == before


def test_yaw_rotation_trains_with_the_feature_cache(tmp_path, demos):
    """A yaw rotation changes xyz, targets and proprioception but not the images, so the cached maps still
    match: the same losses as running the backbone on every rotated sample, and not those of no rotation."""
    train_file, _ = demos
    common = ("model.backbone=efficientnet_lite0", "model.backbone_pretrained=false", "optim.steps=3")
    yaw = ("data.augment=true", "data.scale_range=null", "data.max_yaw=0.4")
    direct = train(tiny_config(train_file, tmp_path / "direct", *common, *yaw))
    cached = train(tiny_config(train_file, tmp_path / "cached", *common, *yaw, "data.feature_cache=true"))
    plain = train(tiny_config(train_file, tmp_path / "plain", *common, "data.feature_cache=true"))
    assert np.allclose(cached.losses, direct.losses, rtol=2e-3)
    assert not np.allclose(cached.losses, plain.losses, rtol=1e-2)
    with pytest.raises(ConfigError, match=r"data\.feature_cache: needs data\.augment=false or data\.scale_range=null"):
        tiny_config(train_file, tmp_path / "x", *common, "data.augment=true", "data.max_yaw=0.4",
                    "data.feature_cache=true")


def test_command_line(tmp_path, demos, capsys):
    train_file, _ = demos
    config = tiny_config(train_file, tmp_path / "unused", "optim.steps=2")
    path = tmp_path / "tiny.json"
    config.save(path)
    out = tmp_path / "cli"
    assert cli.main(["train", "--config", str(path), "--out", str(out), "--set", "optim.steps=2"]) == 0
    assert latest_checkpoint(out).name == "000002"
    assert "checkpoints ->" in capsys.readouterr().out
    assert cli.main(["train", "--resume", "--out", str(out), "--set", "optim.steps=3"]) == 0  # constant rate
    assert latest_checkpoint(out).name == "000003"
    assert cli.main(["train", "--resume", "--extend", "--out", str(out), "--set", "optim.steps=4"]) == 0
    assert latest_checkpoint(out).name == "000004"
    assert cli.main(["train", "--extend", "--out", str(out), "--set", "optim.steps=5"]) == 2
    assert "--extend: needs --resume" in capsys.readouterr().err
    assert cli.main(["train", "--config", str(path), "--set", "optim.lrr=1"]) == 2
    assert "optim.lrr" in capsys.readouterr().err
