"""What every task provides, and the helpers tasks share (colours, placement, grasp orientations,
MJCF snippets). Positions are metres in the world (= robot base) frame; the table top is at
``TABLE_TOP_Z``.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from act3d.geometry import matrix_to_quat, quat_from_axis_angle, quat_to_matrix
from act3d.sim.world.scene import TABLE_TOP_Z, Scene
from act3d.types import Keypose

#: Colour names and RGBA, as in RLBench's colour variations.
COLORS: dict[str, tuple[float, float, float, float]] = {
    "red": (0.85, 0.1, 0.1, 1.0),
    "green": (0.1, 0.7, 0.15, 1.0),
    "blue": (0.1, 0.25, 0.9, 1.0),
    "yellow": (0.95, 0.85, 0.1, 1.0),
    "purple": (0.55, 0.15, 0.7, 1.0),
    "orange": (1.0, 0.5, 0.05, 1.0),
}
COLOR_NAMES = tuple(COLORS)

#: RLBench's 20-colour palette (name -> RGB, from RLBench's ``rlbench/const.py``), in its order: the
#: colour variations of the ``peract18`` tasks index it.
PALETTE20: dict[str, tuple[float, float, float]] = {
    "red": (1.0, 0.0, 0.0), "maroon": (0.5, 0.0, 0.0), "lime": (0.0, 1.0, 0.0), "green": (0.0, 0.5, 0.0),
    "blue": (0.0, 0.0, 1.0), "navy": (0.0, 0.0, 0.5), "yellow": (1.0, 1.0, 0.0), "cyan": (0.0, 1.0, 1.0),
    "magenta": (1.0, 0.0, 1.0), "silver": (0.75, 0.75, 0.75), "gray": (0.5, 0.5, 0.5), "orange": (1.0, 0.5, 0.0),
    "olive": (0.5, 0.5, 0.0), "purple": (0.5, 0.0, 0.5), "teal": (0.0, 0.5, 0.5), "azure": (0.0, 0.5, 1.0),
    "violet": (0.5, 0.0, 1.0), "rose": (1.0, 0.0, 0.5), "black": (0.0, 0.0, 0.0), "white": (1.0, 1.0, 1.0),
}
PALETTE20_NAMES = tuple(PALETTE20)


def palette_rgba(name: str) -> tuple[float, float, float, float]:
    """RGBA of a :data:`PALETTE20` colour (opaque)."""
    return (*PALETTE20[name], 1.0)


def distractor_colours(rng: np.random.Generator, named: str, n: int, palette=PALETTE20_NAMES) -> list[str]:
    """``n`` distinct colours of ``palette`` other than ``named``, drawn with ``rng``."""
    return [str(c) for c in rng.choice([c for c in palette if c != named], n, replace=False)]

#: Region of the table the robot reaches comfortably (x, y ranges, metres).
WORKSPACE = ((0.40, 0.68), (-0.25, 0.25))

#: Grip-site orientation pointing straight down with zero yaw (fingers open along world y).
_DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def top_down_quat(yaw: float) -> np.ndarray:
    """(4,) xyzw grip orientation pointing down; fingers open along (-sin yaw, cos yaw, 0)."""
    return matrix_to_quat(rot_z(yaw) @ _DOWN)


def pitched_quat(yaw: float, pitch: float) -> np.ndarray:
    """(4,) xyzw grip orientation whose approach (z) points along world yaw ``yaw`` tipped down by
    ``pitch`` radians below horizontal, the fingers opening horizontally across it. Of the two rolls
    about the approach that do this, the one with the hand's x axis to the approach's right: the
    Panda's wrist reaches it with the arm in its usual posture (the other roll twists the base
    joint half a turn)."""
    inward = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    across = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
    approach = np.cos(pitch) * inward - np.sin(pitch) * np.array([0.0, 0.0, 1.0])
    return matrix_to_quat(np.stack([across, np.cross(approach, across), approach], axis=1))


def fold_angle(angle: float, period: float) -> float:
    """``angle`` (radians) moved by whole periods into [-period/2, period/2)."""
    return float((angle + period / 2) % period - period / 2)


def grasp_yaw(object_yaw: float, symmetry: float = np.pi / 2) -> float:
    """Gripper yaw closing across an object whose x axis is at ``object_yaw``, folded by the
    object's rotational ``symmetry`` (and the gripper's own pi) into the range nearest zero."""
    return fold_angle(object_yaw - np.pi / 2, min(symmetry, np.pi))


def yaw_of(quat_xyzw: np.ndarray) -> float:
    """Rotation about world z of a body's x axis, radians."""
    R = quat_to_matrix(quat_xyzw)
    return float(np.arctan2(R[1, 0], R[0, 0]))


def z_quat(yaw: float) -> np.ndarray:
    return quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), yaw)


def sample_positions(
    rng: np.random.Generator, n: int, min_dist: float, region=WORKSPACE, avoid=(), tries: int = 1000,
    restarts: int = 20,
) -> list[np.ndarray]:
    """``n`` table positions (2,) metres, at least ``min_dist`` apart (and from ``avoid`` points), placed one
    by one from uniform draws in ``region``. Placed greedily, the first objects can leave no room for the
    last: a layout not complete after ``tries`` draws is started again, up to ``restarts`` times (a layout
    that completes in its first ``tries`` draws is the same as without restarts)."""
    fixed = [np.asarray(a)[:2] for a in avoid]
    for _ in range(restarts + 1):
        out: list[np.ndarray] = []
        for _ in range(tries):
            p = np.array([rng.uniform(*region[0]), rng.uniform(*region[1])])
            if all(np.linalg.norm(p - q) >= min_dist for q in out + fixed):
                out.append(p)
                if len(out) == n:
                    return out
    raise RuntimeError(f"could not place {n} objects {min_dist} m apart in {restarts + 1} layouts of {tries} draws")


def named_and_distractor_colors(rng: np.random.Generator, variation: int, n: int) -> list[str]:
    """The variation's colour first, then ``n - 1`` other distinct colours drawn with ``rng``."""
    return [COLOR_NAMES[variation]] + distractor_colours(rng, COLOR_NAMES[variation], n - 1, COLOR_NAMES)


def box_body(name: str, half: float | tuple, rgba=(0.5, 0.5, 0.5, 1), free: bool = True, mass: float = 0.05,
             pos=(0.0, 0.0, -1.0)) -> str:
    """MJCF for a (free) box body ``name`` with geom ``name``_geom."""
    size = " ".join(str(v) for v in (half if isinstance(half, tuple) else (half, half, half)))
    rgba = " ".join(str(v) for v in rgba)
    joint = "<freejoint/>" if free else ""
    return (
        f'<body name="{name}" pos="{pos[0]} {pos[1]} {pos[2]}">{joint}'
        f'<geom name="{name}_geom" type="box" size="{size}" rgba="{rgba}" mass="{mass}" '
        f'friction="1 0.005 0.0001" condim="4"/></body>'
    )


def keypose(position, quat, gripper_open: bool, ignore_collisions: bool = False) -> Keypose:
    return Keypose(np.asarray(position, dtype=np.float64), np.asarray(quat, dtype=np.float64),
                   bool(gripper_open), bool(ignore_collisions))


def pick_keyposes(position: np.ndarray, yaw: float, approach: float = 0.12, lift: float = 0.15,
                  grasp_depth: float = 0.0) -> list[Keypose]:
    """Top-down pick: above (open), down (open), close, lift (closed). 4 keyposes."""
    q = top_down_quat(yaw)
    p = np.asarray(position, dtype=np.float64) + [0, 0, -grasp_depth]
    return [
        keypose(p + [0, 0, approach], q, True),
        keypose(p, q, True),
        keypose(p, q, False),
        keypose(p + [0, 0, lift], q, False),
    ]


def place_keyposes(position: np.ndarray, yaw: float, approach: float = 0.1, retreat: float = 0.1,
                   ignore_collisions: bool = False) -> list[Keypose]:
    """Top-down place: above (closed), down (closed), open, retreat up (open). 4 keyposes."""
    q = top_down_quat(yaw)
    p = np.asarray(position, dtype=np.float64)
    return [
        keypose(p + [0, 0, approach], q, False),
        keypose(p, q, False, ignore_collisions),
        keypose(p, q, True, ignore_collisions),
        keypose(p + [0, 0, retreat], q, True),
    ]


class Task:
    """One benchmark task. Subclasses set ``name``, ``templates`` and ``variations`` and implement
    :meth:`objects_xml`, :meth:`reset`, :meth:`expert` and :meth:`success`.

    ``variations``: human-readable description of each variation (its index is the variation id).
    ``templates``: instruction templates formatted with the keyword arguments :meth:`reset` returns.
    ``expert_version``: raised whenever the scripted expert (or the reset it sees) changes, so demos
    recorded by an older expert are told apart (stored with every recorded demo; ``act3d benchmark``
    refuses to reuse them, naming the mismatch).
    """

    name: ClassVar[str] = ""
    templates: ClassVar[tuple[str, ...]] = ()
    variations: ClassVar[tuple[str, ...]] = ()
    expert_version: ClassVar[int] = 1

    @classmethod
    def objects_xml(cls) -> str:
        """MJCF ``<body>`` elements of every object any variation may use (compiled once)."""
        raise NotImplementedError

    def reset(self, scene: Scene, rng: np.random.Generator, variation: int) -> dict:
        """Place and colour the objects for a new episode; returns the template arguments."""
        raise NotImplementedError

    def expert(self, scene: Scene) -> list[Keypose]:
        """The scripted keyposes solving the episode, from privileged state (called after reset)."""
        raise NotImplementedError

    def distractor_experts(self, scene: Scene) -> list[list[Keypose]]:
        """The expert's keyposes had each distractor been the named object, one list per distractor (called
        after reset; for :mod:`act3d.sim.runner.failures`). Empty by default: a task implements it where the
        keypose that depends on the choice lies at no object (so a wrong choice cannot be told by the
        nearest object), e.g. the point behind a block, opposite the named target."""
        return []

    def equivalent_experts(self, scene: Scene) -> list[list[Keypose]]:
        """Other keypose lists that solve the episode as well as :meth:`expert`, e.g. the same moves in
        another order of interchangeable objects (called after reset; for :mod:`act3d.sim.runner.failures`, which
        judges an episode on the one that the most of its keyposes matched). Empty by default: one way to solve it."""
        return []

    def success(self, scene: Scene) -> bool:
        raise NotImplementedError

    def instructions(self, args: dict) -> list[str]:
        return [t.format(**args) for t in self.templates]

    @classmethod
    def example_instruction(cls, variation: int = 0) -> str:
        """An instruction for ``variation`` without a scene (for listings)."""
        return cls.templates[0].format(**cls.variation_args(variation))

    @classmethod
    def variation_args(cls, variation: int) -> dict:
        raise NotImplementedError

    # -- shared -------------------------------------------------------------------------------
    @staticmethod
    def on_table(half_height: float) -> float:
        """z of an object's centre resting on the table."""
        return TABLE_TOP_Z + half_height


class ChoiceTask(Task):
    """A task whose variation is one word of its instructions: variation ``i`` fills the template
    argument ``argument`` with ``choices[i]``, and is listed as ``"<choice> <noun>"`` (the choice
    alone when ``noun`` is empty)."""

    argument: ClassVar[str] = ""
    choices: ClassVar[tuple[str, ...]] = ()
    noun: ClassVar[str] = ""

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if "name" not in cls.__dict__:
            return  # a further base class (ColourTask)
        if not cls.argument or not cls.choices:
            raise TypeError(f"{cls.__name__}: set argument (the template argument) and choices")
        cls.variations = tuple(f"{c} {cls.noun}" if cls.noun else c for c in cls.choices)

    @classmethod
    def variation_args(cls, variation: int) -> dict:
        return {cls.argument: cls.choices[variation]}


class ColourTask(ChoiceTask):
    """A task whose variation is the colour of the object it names: ``variations`` are
    ``"<colour> <colour_of>"`` for every colour of ``palette`` (:data:`COLOR_NAMES` by default,
    :data:`PALETTE20_NAMES` for the RLBench tasks); the template argument is ``color``."""

    colour_of: ClassVar[str] = ""
    palette: ClassVar[tuple[str, ...]] = COLOR_NAMES
    argument = "color"

    def __init_subclass__(cls, **kwargs):
        if not cls.colour_of:
            raise TypeError(f"{cls.__name__}: set colour_of (the object the colour names)")
        cls.choices, cls.noun = cls.palette, cls.colour_of
        super().__init_subclass__(**kwargs)
