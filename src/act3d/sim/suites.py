"""Named task suites, accepted wherever a command takes ``--tasks``.

- ``act3d8``: this project's 8 tasks (the "Whole benchmark" results of docs/results/ belong to it).
- ``peract18``: the 18 RLBench tasks PerAct chose for multi-task evaluation (Shridhar et al., CoRL 2022;
  the Act3D paper's multi-task table uses the same 18), rebuilt on this project's MuJoCo scene under
  RLBench's names. A suite whose tasks are not all built yet is refused, naming the missing ones.
"""

from __future__ import annotations

#: the peract18 tasks and their RLBench variation counts (PerAct's task table)
PERACT18_VARIATIONS: dict[str, int] = {
    "open_drawer": 3, "slide_block_to_color_target": 4, "sweep_to_dustpan_of_size": 2, "meat_off_grill": 2,
    "turn_tap": 2, "put_item_in_drawer": 3, "close_jar": 20, "reach_and_drag": 20, "stack_blocks": 60,
    "light_bulb_in": 20, "put_money_in_safe": 3, "place_wine_at_rack_location": 3, "put_groceries_in_cupboard": 9,
    "place_shape_in_shape_sorter": 5, "push_buttons": 50, "insert_onto_square_peg": 20, "stack_cups": 20,
    "place_cups": 3,
}

SUITES: dict[str, tuple[str, ...]] = {
    "act3d8": (
        "open_drawer", "pick_and_lift", "push_button", "put_block_in_container", "put_nut_on_peg", "reach_target",
        "slide_block_to_target", "stack_blocks_on_block",
    ),
    "peract18": tuple(PERACT18_VARIATIONS),
}


def missing_tasks(suite: str) -> list[str]:
    """The tasks of ``suite`` that are not built yet: not in the registry or, for ``peract18``, not
    with RLBench's variation count."""
    from act3d.sim.tasks import TASKS

    counts = PERACT18_VARIATIONS if suite == "peract18" else {}
    return [t for t in SUITES[suite]
            if t not in TASKS or (t in counts and len(TASKS[t].variations) != counts[t])]
