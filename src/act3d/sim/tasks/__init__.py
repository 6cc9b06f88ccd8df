"""The task registry: ``TASKS`` maps a task name to its :class:`~act3d.sim.tasks.base.Task` class."""

from __future__ import annotations

from act3d.sim.tasks.base import Task
from act3d.sim.tasks.close_jar import CloseJar
from act3d.sim.tasks.insert_onto_square_peg import InsertOntoSquarePeg
from act3d.sim.tasks.light_bulb_in import LightBulbIn
from act3d.sim.tasks.meat_off_grill import MeatOffGrill
from act3d.sim.tasks.open_drawer import OpenDrawer
from act3d.sim.tasks.pick_and_lift import PickAndLift
from act3d.sim.tasks.place_cups import PlaceCups
from act3d.sim.tasks.place_shape_in_shape_sorter import PlaceShapeInShapeSorter
from act3d.sim.tasks.place_wine_at_rack_location import PlaceWineAtRackLocation
from act3d.sim.tasks.push_button import PushButton
from act3d.sim.tasks.push_buttons import PushButtons
from act3d.sim.tasks.put_block_in_container import PutBlockInContainer
from act3d.sim.tasks.put_groceries_in_cupboard import PutGroceriesInCupboard
from act3d.sim.tasks.put_item_in_drawer import PutItemInDrawer
from act3d.sim.tasks.put_money_in_safe import PutMoneyInSafe
from act3d.sim.tasks.put_nut_on_peg import PutNutOnPeg
from act3d.sim.tasks.reach_and_drag import ReachAndDrag
from act3d.sim.tasks.reach_target import ReachTarget
from act3d.sim.tasks.slide_block_to_color_target import SlideBlockToColorTarget
from act3d.sim.tasks.slide_block_to_target import SlideBlockToTarget
from act3d.sim.tasks.stack_blocks import StackBlocks
from act3d.sim.tasks.stack_blocks_on_block import StackBlocksOnBlock
from act3d.sim.tasks.stack_cups import StackCups
from act3d.sim.tasks.sweep_to_dustpan_of_size import SweepToDustpanOfSize
from act3d.sim.tasks.turn_tap import TurnTap

TASKS: dict[str, type[Task]] = {
    t.name: t
    for t in (
        ReachTarget, PushButton, PickAndLift, SlideBlockToTarget, PutBlockInContainer, StackBlocksOnBlock, OpenDrawer,
        PutNutOnPeg,
        # RLBench tasks of the peract18 suite (act3d.sim.suites)
        SlideBlockToColorTarget, MeatOffGrill, TurnTap, CloseJar, PushButtons, InsertOntoSquarePeg, ReachAndDrag,
        StackBlocks, PutItemInDrawer, PlaceShapeInShapeSorter, LightBulbIn, SweepToDustpanOfSize, StackCups, PlaceCups,
        PutGroceriesInCupboard, PlaceWineAtRackLocation, PutMoneyInSafe,
    )
}


def get_task(name: str) -> type[Task]:
    """The task class called ``name``; a ValueError lists the valid names otherwise."""
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; valid tasks: {', '.join(sorted(TASKS))}")
    return TASKS[name]
