"""Task names as the commands take them: ``"all"`` or a comma-separated list, checked against the registry."""

from __future__ import annotations

from act3d.errors import ConfigError


def parse_tasks(spec: str, field: str = "--tasks") -> list[str]:
    """``"all"`` -> every task, sorted; ``"a,b"`` -> ["a", "b"]. An unknown name raises
    :class:`~act3d.errors.ConfigError` naming ``field`` and the known tasks."""
    from act3d.sim.tasks import TASKS, get_task

    names = sorted(TASKS) if spec == "all" else [t.strip() for t in spec.split(",") if t.strip()]
    if not names:
        raise ConfigError(f"{field}: give task names separated by commas, or 'all'")
    for n in names:
        try:
            get_task(n)
        except ValueError as err:  # the registry's own error lists the valid names
            raise ConfigError(f"{field}: {err}") from None
    return names
