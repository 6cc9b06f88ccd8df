"""The network on disk: a folder with ``config.json`` (:class:`Act3DConfig`) and ``model.safetensors``
(the trainable weights and buffers; the frozen encoders are rebuilt from their own source, not saved).

The layout is LeRobot's ``pretrained_model`` folder; :meth:`Act3D.save_pretrained` and
:meth:`Act3D.from_pretrained` call the two functions here.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import torch

from act3d.atomic import replace_directory, usual_modes

from .config import Act3DConfig, ConfigError

CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"


def saved_state(model) -> dict[str, torch.Tensor]:
    """``model``'s trainable weights and buffers (CPU, contiguous); frozen encoders are left out."""
    frozen = ("backbone.", "text_encoder.") if model.config.backbone != "none" else ("text_encoder.",)
    return {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items() if not k.startswith(frozen)}


def save_pretrained(model, directory: str | Path) -> Path:
    """Write ``config.json`` + ``model.safetensors`` of ``model`` into ``directory`` atomically (temp + rename)."""
    from safetensors.torch import save_file

    directory = Path(directory)
    directory.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{directory.name}.", dir=directory.parent))
    model.config.save(tmp / CONFIG_NAME)
    save_file(saved_state(model), str(tmp / WEIGHTS_NAME), metadata={"format": "pt"})
    usual_modes(tmp)
    replace_directory(tmp, directory)
    return directory


def load_pretrained(cls, directory: str | Path, config: Act3DConfig | None = None, map_location: str = "cpu"):
    """An instance of ``cls`` (:class:`Act3D`) loaded from ``directory``. With ``config``, the saved config must
    match it (except ``extra``); a mismatch, a missing file or weights of other shapes raise
    :class:`ConfigError` / :class:`FileNotFoundError` naming what is wrong."""
    from safetensors.torch import load_file

    directory = Path(directory)
    for name in (CONFIG_NAME, WEIGHTS_NAME):
        if not (directory / name).is_file():
            raise FileNotFoundError(f"{directory / name}: missing (not an Act3D checkpoint directory?)")
    saved = Act3DConfig.load(directory / CONFIG_NAME)
    if config is not None:
        diff = config.differences(saved)
        if diff:
            details = ", ".join(f"{k}: checkpoint {getattr(saved, k)!r} vs given {getattr(config, k)!r}"
                                for k in diff)
            raise ConfigError(f"checkpoint {directory} was saved with a different config: {details}")
    model = cls(saved)
    state = load_file(str(directory / WEIGHTS_NAME), device=map_location)
    expected = saved_state(model)
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing or unexpected:
        raise ConfigError(f"{directory / WEIGHTS_NAME}: weights do not match the config "
                          f"(missing {missing[:5]}, unexpected {unexpected[:5]})")
    for k, v in state.items():
        if v.shape != expected[k].shape:
            raise ConfigError(f"{directory / WEIGHTS_NAME}: {k} has shape {tuple(v.shape)}, "
                              f"config expects {tuple(expected[k].shape)}")
    model.load_state_dict(state, strict=False)
    return model.to(map_location)
