"""Task names as the commands take them: a comma-separated list of task and suite names (``act3d8``,
``peract18``, see :mod:`act3d.sim.suites`) or ``"all"``, checked against the registry."""

from __future__ import annotations

from act3d.errors import ConfigError

#: what a ``--tasks`` default names: this project's 8 tasks, the suite every README number before the
#: peract18 tasks belongs to
DEFAULT_TASKS = "act3d8"
TASKS_HELP = ("comma-separated task or suite names (suites: act3d8, peract18; see `act3d sim list`), or 'all' "
              f"(every task); default {DEFAULT_TASKS}")


def parse_tasks(spec: str, field: str = "--tasks") -> list[str]:
    """``"all"`` -> every registered task, sorted; ``"act3d8"`` -> that suite's tasks; ``"a,b"`` ->
    ["a", "b"] (suites and names may be mixed; repeats are dropped, the first order kept). An unknown
    name, or a suite with tasks not yet built, raises :class:`~act3d.errors.ConfigError` naming ``field``."""
    from act3d.sim.suites import SUITES, missing_tasks
    from act3d.sim.tasks import TASKS, get_task

    items = [t.strip() for t in spec.split(",") if t.strip()]
    if not items:
        raise ConfigError(f"{field}: give task or suite names separated by commas, or 'all'")
    names: list[str] = []
    for item in items:
        if item == "all":
            names += sorted(TASKS)
        elif item in SUITES:
            missing = missing_tasks(item)
            if missing:
                raise ConfigError(f"{field}: suite {item!r} is not complete yet: {len(missing)} of its "
                                  f"{len(SUITES[item])} tasks are not built: {', '.join(missing)}")
            names += SUITES[item]
        else:
            try:
                get_task(item)
            except ValueError as err:  # the registry's own error lists the valid names
                raise ConfigError(f"{field}: {err}; suites: {', '.join(SUITES)}") from None
            names.append(item)
    return list(dict.fromkeys(names))
