"""The errors act3d raises for wrong input, data or configuration. Each message starts with the field it
names (``data.paths[0]='x.hdf5': no such file``, ``cameras['front'].depth: ...``).

Every one derives from :class:`Act3DError`: the ``act3d`` command prints those as one line and exits with
2; any other exception is a bug and keeps its traceback. They also derive from ``ValueError`` (as they
always have), so ``except ValueError`` keeps working.
"""

from __future__ import annotations


class Act3DError(Exception):
    """Base class: a problem with what the user gave (input, data, config, a refused request)."""


class ConfigError(Act3DError, ValueError):
    """A configuration value is invalid; the message names the field."""


class InputError(Act3DError, ValueError):
    """A model input is malformed (shape, NaN / inf, all-invalid depth, ...); the message names the input."""


class DataError(Act3DError, ValueError):
    """Malformed or unreadable demonstration data; the message names the file / demo / field."""


class ObservationError(Act3DError, ValueError):
    """An observation is malformed; the message names the field."""


class FieldError(ObservationError):
    """An input is malformed or unusable. ``field`` names it (e.g. ``cameras['front'].depth``); the
    message starts with it."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field


class OutOfWorkspaceError(FieldError):
    """The scene or the end effector lies outside the workspace box the model was trained on."""


class ActionError(Act3DError, ValueError):
    """An action given to a simulated environment (:mod:`act3d.sim.gym_env`) is invalid. ``field`` names the
    action's entry (``position``, ``quat``, ``gripper_open``, ``ignore_collisions``; None: the action as a whole);
    the message starts with ``action['<field>']`` (or ``action``)."""

    def __init__(self, field: str | None, message: str):
        super().__init__(f"{'action' if field is None else f'action[{field!r}]'}: {message}")
        self.field = field


class VizError(Act3DError, ValueError):
    """Malformed input to a visualisation function; the message names the field."""


class WorkerDiedError(Act3DError):
    """A job's worker process died (a crash, SIGKILL, the out-of-memory killer) more often than the local pool
    runs a job again (:data:`act3d.sim.runner.workers.LOCAL_MAX_RETRIES`). The message names the job and the
    cause (``exit code N`` or ``signal SIGKILL``). ``job`` is that job; ``finished`` holds ``(job, result)`` of the
    jobs after it in job order that had finished when the command stopped (the results before it were all
    yielded), so that a caller can keep them."""

    def __init__(self, message: str, job=None, finished: list | None = None):
        super().__init__(message)
        self.job = job
        self.finished = list(finished or [])
