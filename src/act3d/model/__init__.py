"""The Act3D policy network (``Act3D``), its configuration, inputs/outputs and losses.

- :mod:`act3d.model.act3d`       the network: scene tokens, coarse-to-fine ghost points, the action head
- :mod:`act3d.model.inputs`      what it reads (``Act3DInputs`` and its check) and returns
- :mod:`act3d.model.pretrained`  the network on disk (``config.json`` + ``model.safetensors``)
- :mod:`act3d.model.config`      ``Act3DConfig``: every hyper-parameter and ablation of the paper
"""

from act3d.errors import InputError

from .act3d import Act3D
from .config import Act3DConfig, ConfigError
from .inputs import Act3DInputs, Act3DOutput, StageOutput
from .losses import Targets, act3d_loss, prediction_errors

__all__ = [
    "Act3D",
    "Act3DConfig",
    "Act3DInputs",
    "Act3DOutput",
    "ConfigError",
    "InputError",
    "StageOutput",
    "Targets",
    "act3d_loss",
    "prediction_errors",
]
