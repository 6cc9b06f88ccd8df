"""The task registry: ``TASKS`` maps a task name to its :class:`~act3d.sim.tasks.base.Task` class."""

from __future__ import annotations

from act3d.sim.tasks.base import Task
from act3d.sim.tasks.open_drawer import OpenDrawer
from act3d.sim.tasks.pick_and_lift import PickAndLift
from act3d.sim.tasks.push_button import PushButton
from act3d.sim.tasks.put_block_in_container import PutBlockInContainer
from act3d.sim.tasks.put_nut_on_peg import PutNutOnPeg
from act3d.sim.tasks.reach_target import ReachTarget
from act3d.sim.tasks.slide_block_to_target import SlideBlockToTarget
from act3d.sim.tasks.stack_blocks import StackBlocks

TASKS: dict[str, type[Task]] = {
    t.name: t
    for t in (
        ReachTarget, PushButton, PickAndLift, SlideBlockToTarget, PutBlockInContainer, StackBlocks, OpenDrawer,
        PutNutOnPeg,
    )
}


def get_task(name: str) -> type[Task]:
    """The task class called ``name``; a ValueError lists the valid names otherwise."""
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; valid tasks: {', '.join(sorted(TASKS))}")
    return TASKS[name]
