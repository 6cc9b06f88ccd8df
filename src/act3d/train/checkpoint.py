"""Training checkpoints in the LeRobot-style layout, written atomically, the newest N kept.

    <output_dir>/checkpoints/
        000500/
            pretrained_model/   config.json  model.safetensors     (Act3D.from_pretrained / Act3DPolicy)
            training_state/     optimizer.pt  rng_state.pt  training_step.json (step, world_size)  train_config.json
        001000/ ...
        last -> 001000          (a relative symlink; a text file holding "001000" where links fail)

A checkpoint is assembled in a hidden temporary folder beside its final name (``.<step>.<pid>.<random>``)
and renamed into place, so a reader sees a whole checkpoint or none; what an interrupted write leaves
behind is removed at the next save or resume (:func:`remove_stale_temporaries`). The learning rate is a
pure function of the step (:func:`act3d.train.optim.learning_rate`), so there is no scheduler state beyond
``training_step.json``.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from act3d.atomic import replace_directory, usual_modes
from act3d.errors import ConfigError
from act3d.model import Act3D
from act3d.model.pretrained import WEIGHTS_NAME

PRETRAINED = "pretrained_model"
TRAINING_STATE = "training_state"
OPTIMIZER_FILE = "optimizer.pt"
RNG_FILE = "rng_state.pt"
STEP_FILE = "training_step.json"
TRAIN_CONFIG_FILE = "train_config.json"
LAST = "last"


def checkpoints_dir(output_dir: str | os.PathLike) -> Path:
    return Path(output_dir) / "checkpoints"


def list_checkpoints(output_dir: str | os.PathLike) -> list[Path]:
    """Complete checkpoint folders, oldest first (by step)."""
    root = checkpoints_dir(output_dir)
    if not root.is_dir():
        return []
    found = [p for p in root.iterdir() if p.is_dir() and not p.is_symlink() and p.name.isdigit()]
    return sorted(found, key=lambda p: int(p.name))


def latest_checkpoint(output_dir: str | os.PathLike) -> Path | None:
    """The checkpoint ``last`` points to (falls back to the highest step), or None."""
    root = checkpoints_dir(output_dir)
    last = root / LAST
    if last.is_symlink() or last.is_dir():
        target = last.resolve()
    elif last.is_file():
        target = root / last.read_text().strip()
    else:
        target = None
    if target is not None and (target / TRAINING_STATE / STEP_FILE).is_file():
        return target
    found = list_checkpoints(output_dir)
    return found[-1] if found else None


def resolve_pretrained_model(path: str | os.PathLike) -> Path:
    """A ``pretrained_model`` folder (config.json + model.safetensors) from: that folder, a
    ``checkpoints/<step>`` folder, or a training output folder (its latest checkpoint)."""
    p = Path(path)
    candidates = [p, p / PRETRAINED]
    latest = latest_checkpoint(p)
    if latest is not None:
        candidates.append(latest / PRETRAINED)
    for candidate in candidates:
        if (candidate / "config.json").is_file() and (candidate / WEIGHTS_NAME).is_file():
            return candidate.resolve()
    raise FileNotFoundError(f"checkpoint {path}: no config.json + {WEIGHTS_NAME} there, in {PRETRAINED}/, "
                            f"or in its latest checkpoints/<step>/{PRETRAINED}/")


def save_checkpoint(
    output_dir: str | os.PathLike,
    step: int,
    model: Act3D,
    optimizer: torch.optim.Optimizer,
    train_config: dict[str, Any],
    keep_last: int = 0,
    world_size: int = 1,
) -> Path:
    """Write checkpoint ``step`` atomically, point ``last`` at it, delete all but the newest
    ``keep_last`` (0 = keep all). ``model`` is the bare model (not a DDP wrapper); ``world_size``: the
    run's number of processes, saved with the step. Returns its folder."""
    root = checkpoints_dir(output_dir)
    root.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(root)
    final = root / f"{step:06d}"
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.{os.getpid()}.", dir=root))
    try:
        model.save_pretrained(tmp / PRETRAINED)
        state = tmp / TRAINING_STATE
        state.mkdir()
        torch.save(optimizer.state_dict(), state / OPTIMIZER_FILE)
        torch.save(_rng_state(), state / RNG_FILE)
        (state / STEP_FILE).write_text(json.dumps({"step": step, "world_size": world_size}) + "\n")
        (state / TRAIN_CONFIG_FILE).write_text(json.dumps(train_config, indent=2) + "\n")
        usual_modes(tmp)
        replace_directory(tmp, final)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    _point_last(root, final.name)
    if keep_last > 0:
        for old in list_checkpoints(output_dir)[:-keep_last]:
            if old.name != final.name:
                shutil.rmtree(old, ignore_errors=True)
    return final


def _point_last(root: Path, name: str) -> None:
    """Atomically replace ``root/last`` by a link to ``name`` (a pointer file where links fail)."""
    tmp = root / f".{LAST}.{os.getpid()}"
    if tmp.exists() or tmp.is_symlink():
        tmp.unlink()
    try:
        os.symlink(name, tmp, target_is_directory=True)
    except OSError:
        tmp.write_text(name + "\n")
    last = root / LAST
    if last.is_dir() and not last.is_symlink():  # never replace a real folder
        raise FileExistsError(f"{last}: is a folder, expected a link or pointer file")
    os.replace(tmp, last)


def _running(pid: int) -> bool:
    """Whether process ``pid`` runs on this machine (this process counts)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def remove_stale_temporaries(root: str | os.PathLike) -> list[Path]:
    """Delete what interrupted checkpoint writes left in ``root`` (a checkpoints folder): the hidden
    ``.<step>.<pid>.<random>`` folders and ``.last.<pid>`` links of writers no longer running (and
    ``.<step>.<random>`` folders of the older naming, without a pid). Returns what was removed."""
    removed = []
    root = Path(root)
    if not root.is_dir():
        return removed
    for entry in root.iterdir():
        parts = entry.name.split(".")
        if len(parts) < 3 or parts[0] or not parts[1].isdigit() and parts[1] != LAST:
            continue  # not ours: only ".<digits>.*" and ".last.*"
        pid = int(parts[2]) if parts[2].isdigit() and (len(parts) > 3 or parts[1] == LAST) else None
        if pid is not None and _running(pid):
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry, ignore_errors=True)
        else:
            entry.unlink(missing_ok=True)
        removed.append(entry)
    return removed


def _step_file(checkpoint: str | os.PathLike) -> dict[str, Any]:
    """The JSON saved with the step: step and world_size."""
    return json.loads((Path(checkpoint) / TRAINING_STATE / STEP_FILE).read_text())


def read_step(checkpoint: str | os.PathLike) -> int:
    return int(_step_file(checkpoint)["step"])


def read_world_size(checkpoint: str | os.PathLike) -> int | None:
    """The number of processes that trained ``checkpoint``; None for checkpoints older than this field."""
    return _step_file(checkpoint).get("world_size")


def read_train_config(checkpoint: str | os.PathLike) -> dict[str, Any]:
    """The raw train_config.json of a checkpoint (build with ``TrainConfig.from_dict``)."""
    path = Path(checkpoint) / TRAINING_STATE / TRAIN_CONFIG_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path}: missing (not a training checkpoint?)")
    return json.loads(path.read_text())


def load_checkpoint(
    checkpoint: str | os.PathLike, model: Act3D, optimizer: torch.optim.Optimizer | None = None
) -> int:
    """Load weights (into the bare ``model``), optimizer and RNG states; returns the step.

    Frozen encoders are not stored (they are rebuilt from their source), so only those may be missing.
    """
    from safetensors.torch import load_file

    checkpoint = Path(checkpoint)
    weights = checkpoint / PRETRAINED / WEIGHTS_NAME
    if not weights.is_file():
        raise FileNotFoundError(f"{weights}: missing (not a training checkpoint?)")
    state = load_file(str(weights), device=str(model.device))
    missing, unexpected = model.load_state_dict(state, strict=False)
    frozen = ("backbone.", "text_encoder.") if model.config.backbone != "none" else ("text_encoder.",)
    missing = [k for k in missing if not k.startswith(frozen)]
    if missing or unexpected:
        raise ConfigError(f"{weights}: weights do not match the model (missing {missing[:5]}, "
                         f"unexpected {unexpected[:5]})")
    if optimizer is not None:
        optimizer.load_state_dict(
            torch.load(checkpoint / TRAINING_STATE / OPTIMIZER_FILE, map_location=model.device, weights_only=True)
        )
    _set_rng_state(torch.load(checkpoint / TRAINING_STATE / RNG_FILE, weights_only=True))
    return read_step(checkpoint)


def _rng_state() -> dict[str, Any]:
    """Global RNG states (tensors, ints and tuples only: loadable with ``weights_only=True``)."""
    kind, keys, pos, has_gauss, gauss = np.random.get_state()
    state = {
        "torch": torch.get_rng_state(),
        "numpy": (kind, torch.from_numpy(keys.astype(np.int64)), pos, has_gauss, gauss),
        "python": random.getstate(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    kind, keys, pos, has_gauss, gauss = state["numpy"]
    np.random.set_state((kind, keys.numpy().astype(np.uint32), pos, has_gauss, gauss))
    random.setstate(state["python"])
    if "cuda" in state and torch.cuda.is_available() and len(state["cuda"]) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all(state["cuda"])
