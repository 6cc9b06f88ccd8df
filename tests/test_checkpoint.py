"""Checkpoints: LeRobot-style layout, atomic writes, ``last``, keeping the newest N, exact reload."""

import os

import pytest
import torch

import act3d.train.checkpoint as ckpt_module
from act3d.model import Act3D, Act3DConfig
from act3d.train.checkpoint import (
    latest_checkpoint,
    list_checkpoints,
    load_checkpoint,
    read_train_config,
    resolve_pretrained_model,
    save_checkpoint,
)


def tiny_model(seed=0) -> Act3D:
    torch.manual_seed(seed)
    return Act3D(Act3DConfig(backbone="none", language="none", embedding_dim=24, num_heads=2,
                             extra={"cameras": ["front"], "image_size": [64, 64]}))


def stepped_optimizer(model: Act3D) -> torch.optim.AdamW:
    opt = torch.optim.AdamW(model.trainable_parameters(), lr=1e-3)
    sum(p.sum() for p in model.trainable_parameters()).backward()
    opt.step()
    return opt


def test_layout_last_and_keep_last(tmp_path):
    model = tiny_model()
    opt = stepped_optimizer(model)
    for step in (2, 4, 6):
        path = save_checkpoint(tmp_path, step, model, opt, {"seed": step}, keep_last=2)
    assert path == tmp_path / "checkpoints" / "000006"
    assert sorted(os.listdir(path / "pretrained_model")) == ["config.json", "model.safetensors"]
    assert sorted(os.listdir(path / "training_state")) == [
        "optimizer.pt", "rng_state.pt", "train_config.json", "training_step.json"]
    assert [p.name for p in list_checkpoints(tmp_path)] == ["000004", "000006"]  # the newest 2 kept
    assert os.readlink(tmp_path / "checkpoints" / "last") == "000006"  # relative: the folder can move
    assert latest_checkpoint(tmp_path) == path.resolve() and read_train_config(path) == {"seed": 6}
    # nothing half-written is left behind (temp folders are renamed into place)
    assert sorted(os.listdir(tmp_path / "checkpoints")) == ["000004", "000006", "last"]
    assert oct((path).stat().st_mode & 0o777) != oct(0o700)  # not mkdtemp's private mode
    # the model part is a plain pretrained model
    assert Act3D.from_pretrained(path / "pretrained_model").config.extra["cameras"] == ["front"]


def test_checkpoints_and_pretrained_models_get_the_umask_modes_not_private_ones(tmp_path):
    """mkdtemp and safetensors create 0700 / 0600 entries: a checkpoint on a shared disk would be
    unreadable to everyone but its writer."""
    old = os.umask(0o022)
    try:
        model = tiny_model()
        path = save_checkpoint(tmp_path / "run", 1, model, stepped_optimizer(model), {})
        bare = model.save_pretrained(tmp_path / "bare")
    finally:
        os.umask(old)
    for folder in (path, bare):
        entries = [folder] + list(folder.rglob("*"))
        assert len(entries) >= 3
        for entry in entries:
            want = 0o755 if entry.is_dir() else 0o644
            assert entry.stat().st_mode & 0o777 == want, entry


def test_reload_restores_weights_optimizer_and_rng(tmp_path):
    model = tiny_model(seed=0)
    opt = stepped_optimizer(model)
    torch.manual_seed(123)
    path = save_checkpoint(tmp_path, 1, model, opt, {})
    expected_draw = torch.rand(3)
    other = tiny_model(seed=1)
    other_opt = torch.optim.AdamW(other.trainable_parameters(), lr=1e-3)
    assert load_checkpoint(path, other, other_opt) == 1
    assert torch.equal(torch.rand(3), expected_draw)  # global RNG as at save time
    for a, b in zip(model.state_dict().values(), other.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    sa, sb = opt.state_dict()["state"], other_opt.state_dict()["state"]
    assert all(torch.equal(sa[k]["exp_avg"], sb[k]["exp_avg"]) for k in sa)


def test_pointer_file_where_symlinks_fail(tmp_path, monkeypatch):
    def no_symlink(*args, **kwargs):
        raise OSError("symlinks not supported")

    monkeypatch.setattr(ckpt_module.os, "symlink", no_symlink)
    model = tiny_model()
    opt = stepped_optimizer(model)
    save_checkpoint(tmp_path, 3, model, opt, {})
    path = save_checkpoint(tmp_path, 5, model, opt, {})
    assert (tmp_path / "checkpoints" / "last").read_text().strip() == "000005"
    assert latest_checkpoint(tmp_path) == path


def test_overwriting_a_step_is_atomic(tmp_path):
    model = tiny_model()
    opt = stepped_optimizer(model)
    save_checkpoint(tmp_path, 2, model, opt, {"v": 1})
    path = save_checkpoint(tmp_path, 2, model, opt, {"v": 2})
    assert read_train_config(path) == {"v": 2}
    assert sorted(os.listdir(tmp_path / "checkpoints")) == ["000002", "last"]


def test_resolve_pretrained_model_layouts_and_error(tmp_path):
    model = tmp_path / "run" / "checkpoints" / "000010" / "pretrained_model"
    model.mkdir(parents=True)
    for name in ("config.json", "model.safetensors"):
        (model / name).write_text("{}")
    state = model.parent / "training_state"
    state.mkdir()
    (state / "training_step.json").write_text('{"step": 10}')
    (tmp_path / "run" / "checkpoints" / "last").symlink_to("000010")
    assert resolve_pretrained_model(model) == model.resolve()
    assert resolve_pretrained_model(model.parent) == model.resolve()
    assert resolve_pretrained_model(tmp_path / "run") == model.resolve()
    with pytest.raises(FileNotFoundError, match="no config.json"):
        resolve_pretrained_model(tmp_path)


def _dead_pid() -> int:
    import subprocess
    import sys

    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def test_stale_temporaries_of_interrupted_writes_are_removed_at_the_next_save(tmp_path):
    root = tmp_path / "checkpoints"
    root.mkdir()
    dead = _dead_pid()
    stale = [root / f".000004.{dead}.k2j3x1", root / ".000002.q8w7e6r5"]  # a dead writer's; the older naming
    for folder in stale:
        (folder / "pretrained_model").mkdir(parents=True)
    os.symlink("000004", root / f".last.{dead}")
    live = root / f".000006.{os.getpid()}.a1b2c3"  # a writer still running (this process): kept
    live.mkdir()
    (root / "notes.txt").write_text("mine")  # not a temporary of ours: kept
    model = tiny_model()
    save_checkpoint(tmp_path, 8, model, stepped_optimizer(model), {})
    assert sorted(p.name for p in root.iterdir()) == sorted([live.name, "notes.txt", "000008", "last"])
    assert ckpt_module.remove_stale_temporaries(root) == []  # nothing left to remove
