"""data.keypose_focus: after each validation, a demo's keyposes are drawn by how often validation misses
them; the weighted draw, its weights, and a focused run that resumes exactly."""

import collections

import pytest
import torch
from fixtures_train import interrupt_after, tiny_config, write_demos

from act3d.train import loop
from act3d.train.checkpoint import list_checkpoints, read_keypose_misses
from act3d.train.config import ConfigError, load_train_config
from act3d.train.data import prepare_data
from act3d.train.loop import train
from act3d.train.sampling import StepBatches, focus_weights, keypose_misses, sampling_groups


def test_weighted_step_batches_draw_members_by_weight_and_stay_a_function_of_the_step():
    groups, weights = [[0, 1, 2], [3]], [[1.0, 4.0, 1.0], [2.0]]
    batches = StepBatches(groups, 2, seed=3, start=0, stop=3000, weights=weights)
    seen = collections.Counter(i for batch in batches for _, i in batch)
    assert seen[3] == 3000  # every group still once per epoch
    assert seen[0] + seen[1] + seen[2] == 3000
    assert 0.62 < seen[1] / 3000 < 0.71 and 0.13 < seen[0] / 3000 < 0.2 and 0.13 < seen[2] / 3000 < 0.2  # 4/6, 1/6
    assert list(StepBatches(groups, 2, seed=3, start=100, stop=120, weights=weights)) == list(batches)[100:120]
    with pytest.raises(ConfigError, match="one value per group member"):
        StepBatches(groups, 2, seed=3, start=0, stop=1, weights=[[1.0, 1.0], [1.0]])
    with pytest.raises(ConfigError, match="positive and finite"):
        StepBatches(groups, 2, seed=3, start=0, stop=1, weights=[[1.0, 0.0, 1.0], [1.0]])


def test_focus_weights_follow_the_validation_miss_rates(tmp_path):
    lift, push = write_demos(tmp_path / "lift.hdf5", 2, "lift_box"), write_demos(tmp_path / "push.hdf5", 2, "push_box")
    data = prepare_data(tiny_config([lift, push], tmp_path / "o"))
    metrics = {"position_within_2cm": 0.5, "lift_box/position_within_2cm": 0.5,
               "lift_box/keypose1/position_within_2cm": 0.0, "lift_box/keypose2/position_within_2cm": 0.75,
               "lift_box/keypose1/position_error": 0.3, "push_box/keypose0/position_within_2cm": 1.0}
    misses = keypose_misses(metrics)
    assert misses == {"lift_box": {1: 1.0, 2: 0.25}, "push_box": {0: 0.0}}
    groups = sampling_groups(data, "episode")
    weights = focus_weights(data, groups, misses, 0.25)
    for group, w in zip(groups, weights, strict=True):
        episode = data.train.episodes[data.train.items[group[0]][0]]
        expected = {1: 1.25, 2: 0.5} if episode.task == "lift_box" else {}
        assert w == [expected.get(data.train.items[i][1], 0.25) for i in group]


def test_keypose_focus_needs_episode_sampling_and_validation():
    with pytest.raises(ConfigError, match=r"data\.keypose_focus: needs validation data"):
        load_train_config("paper-single-task", ["data.sample_by=episode", "data.keypose_focus=0.25"])
    with pytest.raises(ConfigError, match=r"data\.keypose_focus=True"):
        load_train_config("paper-single-task", ["data.sample_by=episode", "data.keypose_focus=true"])


def test_a_focused_run_reweights_after_validation_saves_the_rates_and_resumes_exactly(tmp_path, monkeypatch, capsys):
    """Validation at steps 2 and 4 sets the weights (here a fixed table, so that they are far from equal);
    a run interrupted at step 3 and resumed draws what the straight run drew: same losses, same weights."""
    train_file = write_demos(tmp_path / "train.hdf5", n=5)
    table = {"lift_box": {0: 1.0, 3: 0.5}}
    monkeypatch.setattr(loop, "keypose_misses", lambda metrics: table if metrics else {})
    extra = ("data.val_fraction=0.2", "data.sample_by=episode", "data.keypose_focus=0.1", "optim.steps=6",
             "log.val_every=2", "checkpoint.every=3")
    straight = train(tiny_config(train_file, tmp_path / "a", *extra))
    assert "keypose focus: lift_box keypose 0 (100% missed, x11.0); lift_box keypose 3 (50% missed, x6.0)" in (
        capsys.readouterr().out)
    plain = train(tiny_config(train_file, tmp_path / "p", *extra[:2], *extra[3:]))
    assert plain.losses[:2] == straight.losses[:2] and plain.losses[2:] != straight.losses[2:]  # drawn otherwise
    config = tiny_config(train_file, tmp_path / "b", *extra)
    train(config)
    assert [read_keypose_misses(c) for c in list_checkpoints(tmp_path / "b")] == [table, table]  # steps 3, 6
    interrupt_after(tmp_path / "b", 3)
    resumed = train(config, resume=True)
    assert resumed.losses == straight.losses[3:]
    a, b = straight.model.state_dict(), resumed.model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
