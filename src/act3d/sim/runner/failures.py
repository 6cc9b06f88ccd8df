"""Why a failed evaluation episode failed: one category per episode, from the policy's keyposes and
the task's scripted expert keyposes for the same episode (tasks are deterministic under a seed).

Rules (metres, radians):

- The expert's keyposes ``E`` and the positions of the task's objects of interest (the centres of
  each object's geoms, :data:`RULES`) are taken right after reset.
- A policy keypose *matches* ``E[j]`` when its position is within the task's ``position_tol``, its
  rotation within ``rotation_tol`` (modulo the task's symmetry about the gripper axis; not compared
  where the task ignores rotation), and its gripper state is the same (``ignore_collisions`` is not
  compared). Walking through the executed policy keyposes with a pointer ``k`` (start 0): a keypose that
  matches some ``E[j]``, ``j >= k`` (the first such ``j``; expert keyposes may be skipped), and was
  executed without error moves ``k`` to ``j + 1``.
- The *decisive* keypose is the first one issued after the last move of ``k`` that is not a repeat of
  ``E[k - 1]`` (if every such keypose repeats it, the first of them); it is judged against ``E[k]``,
  in this order: ``invalid_keypose`` (not a finite position / unit quaternion); ``wrong_object`` (more
  than ``position_tol`` off, and either ``E[k]`` lies within :data:`OBJECT_RADIUS` of an object and the
  predicted position lies within it of a different nearest object, or the predicted position is nearer
  keypose ``k`` of a *distractor expert* than ``E[k]``: the expert's keyposes had a distractor been the
  named object, :meth:`act3d.sim.tasks.base.Task.distractor_experts`, e.g. slide_block_to_target's point
  behind the block, opposite the target, which lies at no object); ``position`` (more than ``position_tol``
  off); ``rotation``; ``gripper_timing`` (open/closed differs); otherwise the keypose matched and its
  execution failed: the executor's reason (``ik_failed``, ``goal_in_collision``, ``no_path``,
  ``tracking_error``). A deviating keypose is categorised by its deviation even when the planner then
  failed on it.
- No decisive keypose (every expert keypose was matched, or the episode ended right after the last
  match): ``out_of_keyposes``.
- Tasks with interchangeable choices (e.g. which block to stack first) list the other ways to solve the
  episode (:meth:`act3d.sim.tasks.base.Task.equivalent_experts`); the walk is done against each of them and
  the expert's own keyposes, and the episode is judged against the one that the most keyposes matched (among
  those tied, the one whose next keypose lies nearest the decisive keypose; then the expert's own), so taking another
  block than the expert's is not by itself a ``wrong_object``. The result's ``plan`` says which was followed.

Model-free: the simulator never imports :mod:`act3d.model`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from act3d.geometry import is_unit_quat, quat_angle, quat_from_axis_angle, quat_multiply, quat_to_matrix
from act3d.types import Keypose

#: Deviations (the policy's fault), then execution failures of matching keyposes, then no error found.
CATEGORIES = (
    "wrong_object", "position", "rotation", "gripper_timing",
    "ik_failed", "goal_in_collision", "no_path", "tracking_error", "invalid_keypose",
    "out_of_keyposes",
)

#: An expert keypose farther than this (metres) from every object's geom centres targets no object.
OBJECT_RADIUS = 0.15
#: Default rotation tolerance, radians.
ROTATION_TOL = np.deg2rad(15.0)


@dataclass(frozen=True)
class TaskRules:
    """objects: bodies of the task's objects of interest (each with the geoms of its subtree).
    position_tol: metres. symmetry: rotation about the gripper's z axis (radians) that leaves the
    task unchanged (pi: the gripper's own; pi/2: square blocks); 0 = any rotation about that axis
    (only the approach direction is compared); None = rotation is not compared."""

    objects: tuple[str, ...]
    position_tol: float
    symmetry: float | None = np.pi
    rotation_tol: float = ROTATION_TOL


RULES: dict[str, TaskRules] = {
    # success needs the grip site within 3 cm of the ball; any orientation
    "reach_target": TaskRules(("target0", "target1", "target2"), 0.03, None),
    # a 1.8 cm-radius cap pressed by the closed fingers: any yaw
    "push_button": TaskRules(("button0", "button1", "button2"), 0.015, 0.0),
    # 4 cm blocks between fingers opening 8 cm
    "pick_and_lift": TaskRules(("block0", "block1", "block2"), 0.015, np.pi / 2),
    "slide_block_to_target": TaskRules(("block", "target0", "target1"), 0.02),
    "put_block_in_container": TaskRules(("block0", "block1", "container0", "container1"), 0.02, np.pi / 2),
    # success needs 2 cm of alignment
    "stack_blocks_on_block": TaskRules(("block0", "block1", "block2", "block3"), 0.01, np.pi / 2),
    "open_drawer": TaskRules(("drawer0", "drawer1", "drawer2"), 0.015),
    # 6-8 mm of clearance around the peg
    "put_nut_on_peg": TaskRules(("nut0", "nut1", "peg0", "peg1"), 0.006),
    # peract18 tasks
    "slide_block_to_color_target": TaskRules(("block", "target0", "target1", "target2", "target3"), 0.02),
    "meat_off_grill": TaskRules(("chicken", "steak", "grill"), 0.015),
    # the fingers close across a 1.6 cm bar; the turn is a rotation
    "turn_tap": TaskRules(("tap_left", "tap_right"), 0.01),
    # a round lid with 4 mm of clearance over the neck: any yaw
    "close_jar": TaskRules(("lid", "jar0", "jar1"), 0.006, 0.0),
    "push_buttons": TaskRules(("button0", "button1", "button2"), 0.015, 0.0),
    # a square ring: a quarter turn leaves it the same
    "insert_onto_square_peg": TaskRules(("ring", "spoke0", "spoke1", "spoke2"), 0.01, np.pi / 2),
    "reach_and_drag": TaskRules(("stick", "cube", "target"), 0.015),
    # success needs 2 cm of alignment with the square
    "stack_blocks": TaskRules(("square",) + tuple(f"block{i}" for i in range(8)), 0.01, np.pi / 2),
    # a 4 cm cube (a quarter turn leaves it the same); the handle grasp is open_drawer's
    "put_item_in_drawer": TaskRules(("item", "drawer0", "drawer1", "drawer2"), 0.015, np.pi / 2),
    # holes 4 mm wider than their shapes; the shapes' own symmetries differ, so the gripper's pi only
    "place_shape_in_shape_sorter": TaskRules(("cube", "cylinder", "triangular_prism", "star", "moon", "sorter"),
                                             0.008),
    # a round bulb (any yaw at the grasp; the turn is a rotation) in a socket 2.5 mm wider than its base
    "light_bulb_in": TaskRules(("bulb0", "bulb1", "holder0", "holder1", "lamp"), 0.006),
    # the fingers close across a 1.6 cm handle; the dirt particles are alike, so only the dustpans are told apart
    "sweep_to_dustpan_of_size": TaskRules(("broom", "dustpan_tall", "dustpan_short"), 0.015),
    # the fingers close on a 6 mm rim from 8 cm open; the cup self-centres down its 12-degree taper
    "stack_cups": TaskRules(("cup0", "cup1", "cup2"), 0.01),
    "place_cups": TaskRules(("cup0", "cup1", "cup2", "holder"), 0.01),
    # items 3.6-5 cm across between fingers opening 8 cm; the cupboard 28 cm wide inside
    "put_groceries_in_cupboard": TaskRules(tuple(f"item{i}" for i in range(9)) + ("cupboard",), 0.015),
    # a 5 cm bottle between fingers opening 8 cm, cradles with 6 mm clearance either side
    "place_wine_at_rack_location": TaskRules(("wine_bottle", "rack"), 0.01),
    # a 6 cm wide stack of notes between fingers opening 8 cm; the shelves are 11 cm apart
    "put_money_in_safe": TaskRules(("money", "shelf0", "shelf1", "shelf2"), 0.015),
}


#: One line per category, for reports.
DEFINITIONS = {
    "wrong_object": "the decisive keypose went to a different object than the expert's keypose (the nearest "
                    f"object of interest within {100 * OBJECT_RADIUS:.0f} cm of each position differs; where blocks "
                    "are interchangeable, the expert's keyposes in the order of blocks the policy followed), or nearer "
                    "the keypose the expert would have issued had a distractor been the named object (e.g. "
                    "slide_block_to_target's point behind the block, opposite the other target)",
    "position": "the decisive keypose's position was off the expert's by more than the task's tolerance ("
                + ", ".join(f"{t} {100 * r.position_tol:.1f} cm" for t, r in RULES.items()) + ")",
    "rotation": f"position within tolerance, rotation off by more than {np.rad2deg(ROTATION_TOL):.0f} degrees "
                "(modulo the task's symmetry about the gripper axis)",
    "gripper_timing": "position and rotation within tolerance, gripper open/closed differs from the expert's",
    "ik_failed": "the keypose matched the expert's but inverse kinematics found no solution",
    "goal_in_collision": "the keypose matched the expert's but every IK solution collides",
    "no_path": "the keypose matched the expert's but no collision-free path was found",
    "tracking_error": "the keypose matched the expert's but the arm did not reach it (blocked)",
    "invalid_keypose": "the decisive keypose had a non-finite position or a non-unit quaternion",
    "out_of_keyposes": "no detectable error: every expert keypose was matched, or the episode ended right after "
                       "the last match (keypose budget or early stop)",
}


def rules_for(task: str) -> TaskRules:
    if task not in RULES:
        raise ValueError(f"task {task!r}: no failure rules (known: {', '.join(sorted(RULES))})")
    return RULES[task]


def object_points(task: str, env) -> dict[str, np.ndarray]:
    """Object name -> (n, 3) world positions (metres) of the centres of its geoms, now, for the objects of
    interest of ``task`` in ``env`` (a :class:`act3d.sim.env.SimEnv`)."""
    return env.object_centres(rules_for(task).objects)


def nearest_object(objects: dict[str, np.ndarray], position: np.ndarray) -> str | None:
    """The object whose nearest geom centre is closest to ``position`` (3,), if within OBJECT_RADIUS."""
    best, dist = None, OBJECT_RADIUS
    for name, pts in objects.items():
        dd = float(np.min(np.linalg.norm(pts - position, axis=1))) if len(pts) else np.inf
        if dd <= dist:
            best, dist = name, dd
    return best


def _valid(k: Keypose) -> bool:
    p, q = np.asarray(k.position, dtype=float).reshape(-1), np.asarray(k.quat, dtype=float).reshape(-1)
    return p.shape == (3,) and q.shape == (4,) and bool(np.all(np.isfinite(p))) and is_unit_quat(q, 0.05)


def rotation_error(rules: TaskRules, predicted: np.ndarray, expected: np.ndarray) -> float:
    """Radians between two xyzw quaternions under the task's symmetry (0 when not compared)."""
    if rules.symmetry is None:
        return 0.0
    if rules.symmetry == 0.0:
        za, zb = quat_to_matrix(predicted)[:, 2], quat_to_matrix(expected)[:, 2]
        return float(np.arccos(np.clip(np.dot(za, zb), -1.0, 1.0)))
    n = max(1, round(2 * np.pi / rules.symmetry))
    z = np.array([0.0, 0.0, 1.0])
    return float(min(quat_angle(predicted, quat_multiply(expected, quat_from_axis_angle(z, i * rules.symmetry)))
                     for i in range(n)))


def compare(rules: TaskRules, predicted: Keypose, expected: Keypose) -> tuple[float, float, bool]:
    """(position error m, rotation error rad, same gripper) of a valid keypose against the expert's."""
    pos = float(np.linalg.norm(np.asarray(predicted.position, float) - np.asarray(expected.position, float)))
    return pos, rotation_error(rules, predicted.quat, expected.quat), bool(predicted.gripper_open) == bool(
        expected.gripper_open)


def _matches(rules: TaskRules, predicted: Keypose, expected: Keypose) -> bool:
    pos, rot, grip = compare(rules, predicted, expected)
    return pos <= rules.position_tol and rot <= rules.rotation_tol and grip


def _nearer_a_distractor(kp: Keypose, expected: Keypose, distractor_experts: Sequence[Sequence[Keypose]],
                         k: int) -> bool:
    """Whether ``kp``'s position is nearer keypose ``k`` of some distractor expert than ``expected``'s."""
    p = np.asarray(kp.position, float)
    own = float(np.linalg.norm(p - np.asarray(expected.position, float)))
    return any(k < len(alt) and float(np.linalg.norm(p - np.asarray(alt[k].position, float))) < own
               for alt in distractor_experts)


def _walk(rules: TaskRules, plan: Sequence[Keypose], keyposes: Sequence[Keypose],
          reasons: Sequence[str | None]) -> tuple[int, int, int]:
    """(k, last_move, matched): how far the executed ``keyposes`` matched ``plan`` (module docstring), the index
    of the keypose that last moved the pointer (-1: none did) and how many keyposes moved it."""
    k, last_move, matched = 0, -1, 0
    for i, (kp, reason) in enumerate(zip(keyposes, reasons, strict=True)):
        if reason is not None or k >= len(plan) or not _valid(kp):
            continue
        j = next((j for j in range(k, len(plan)) if _matches(rules, kp, plan[j])), None)
        if j is not None:
            k, last_move, matched = j + 1, i, matched + 1
    return k, last_move, matched


def _decisive(rules: TaskRules, plan: Sequence[Keypose], keyposes: Sequence[Keypose], k: int,
              last_move: int) -> int | None:
    """Index of the decisive keypose after ``last_move`` against ``plan[k]`` (None: there is none)."""
    later = list(range(last_move + 1, len(keyposes)))
    if k >= len(plan) or not later:
        return None
    fresh = [i for i in later if not (k > 0 and _valid(keyposes[i]) and _matches(rules, keyposes[i], plan[k - 1]))]
    return (fresh or later)[0]


def categorise(
    task: str, expert: Sequence[Keypose], objects: dict[str, np.ndarray], keyposes: Sequence[Keypose],
    reasons: Sequence[str | None], distractor_experts: Sequence[Sequence[Keypose]] = (),
    equivalent_experts: Sequence[Sequence[Keypose]] = (),
) -> dict:
    """The category of a failed episode (rules in the module docstring).

    expert: the expert's keyposes for the episode. objects: :func:`object_points` at reset.
    keyposes: the executed policy keyposes, in order; reasons: each one's execution failure (None = ok).
    distractor_experts: the task's :meth:`~act3d.sim.tasks.base.Task.distractor_experts` at reset.
    equivalent_experts: the task's :meth:`~act3d.sim.tasks.base.Task.equivalent_experts` at reset.
    Returns ``{"category", "keypose" (index into keyposes, or None), "expert_keypose" (k), "plan" (0: the
    expert's keyposes, i: ``equivalent_experts[i - 1]``), "position_error" (m), "rotation_error" (degrees)}``;
    errors are None where not measured.
    """
    if len(keyposes) != len(reasons):
        raise ValueError(f"reasons: {len(reasons)} for {len(keyposes)} keyposes")
    if not expert or any(not plan for plan in equivalent_experts):
        raise ValueError("expert: no keyposes" if not expert else "equivalent_experts: a plan has no keyposes")
    rules = rules_for(task)
    plans = [expert, *equivalent_experts]
    walks = [_walk(rules, plan, keyposes, reasons) for plan in plans]
    decisive = [_decisive(rules, plan, keyposes, k, last_move)
                for plan, (k, last_move, _) in zip(plans, walks, strict=True)]

    def off(p: int) -> float:  # how far plan p's decisive keypose lies from the plan's next keypose
        i = decisive[p]
        if i is None or not _valid(keyposes[i]):
            return np.inf
        next_position = np.asarray(plans[p][walks[p][0]].position, float)
        return float(np.linalg.norm(np.asarray(keyposes[i].position, float) - next_position))

    # the plan the most keyposes matched; among those, the one whose next keypose lies nearest the decisive
    # keypose; then the first, so the expert's own keyposes where nothing tells them apart
    plan = min(range(len(plans)), key=lambda p: (-walks[p][2], off(p), p))
    e_plan, (k, _, _), i = plans[plan], walks[plan], decisive[plan]
    out = {"category": "out_of_keyposes", "keypose": None, "expert_keypose": min(k, len(e_plan) - 1), "plan": plan,
           "position_error": None, "rotation_error": None}
    if i is None:
        return out
    kp, e = keyposes[i], e_plan[k]
    out["keypose"] = i
    if not _valid(kp):
        out["category"] = "invalid_keypose"
        return out
    pos, rot, grip = compare(rules, kp, e)
    out["position_error"], out["rotation_error"] = pos, float(np.rad2deg(rot))
    if pos > rules.position_tol:
        target = nearest_object(objects, np.asarray(e.position, float))
        went = nearest_object(objects, np.asarray(kp.position, float))
        other_object = target is not None and went is not None and went != target
        out["category"] = "wrong_object" if other_object or _nearer_a_distractor(kp, e, distractor_experts, k) \
            else "position"
    elif rot > rules.rotation_tol:
        out["category"] = "rotation"
    elif not grip:
        out["category"] = "gripper_timing"
    else:
        out["category"] = reasons[i] or "out_of_keyposes"
    return out
