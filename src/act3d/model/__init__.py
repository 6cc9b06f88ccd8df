"""The Act3D policy network (``Act3D``), its configuration, inputs/outputs and losses."""

from .act3d import Act3D, Act3DInputs, Act3DOutput, InputError, StageOutput
from .config import Act3DConfig, ConfigError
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
