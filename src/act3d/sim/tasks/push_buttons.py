"""RLBench's push_buttons (PerAct's suite): push one, two or three of three buttons in the named
order. Variation ``v`` (50 of them, as RLBench defines them): the colours of the buttons to push
are the ``v // 3``-th ordered triple of RLBench's 18 button colours (its palette without red and
lime), and ``1 + v % 3`` of them are pushed; the buttons not to push get other colours. Presses are
latched in the order they happen. 1 + 3 keyposes per button."""

from __future__ import annotations

import itertools

from act3d.sim.tasks.base import (
    PALETTE20_NAMES,
    TABLE_TOP_Z,
    Task,
    keypose,
    palette_rgba,
    sample_positions,
    top_down_quat,
)
from act3d.sim.tasks.push_button import BASE_HALF_H, CAP_HALF_H, N_BUTTONS, PRESSED, TRAVEL, PushButton

BUTTON_COLOURS = tuple(c for c in PALETTE20_NAMES if c not in ("red", "lime"))
N_VARIATIONS = 50


def _sequence(variation: int) -> tuple[tuple[str, ...], int]:
    """(colours of the three buttons in push order, how many to push) of a variation."""
    triple = next(itertools.islice(itertools.permutations(BUTTON_COLOURS, N_BUTTONS), variation // N_BUTTONS, None))
    return triple, 1 + variation % N_BUTTONS


def _say(colours, first: str, then: str) -> str:
    return ", then ".join([first.format(colours[0])] + [then.format(c) for c in colours[1:]])


class PushButtons(Task):
    name = "push_buttons"
    templates = ("{push}", "{press}", "{push_down}")
    variations = tuple(" then ".join(t[:n]) for t, n in map(_sequence, range(N_VARIATIONS)))

    @classmethod
    def variation_args(cls, variation: int) -> dict:
        triple, n = _sequence(variation)
        pushed = triple[:n]
        return {
            "push": _say(pushed, "push the {} button", "push the {} button"),
            "press": _say(pushed, "press the {} button", "press the {} button"),
            "push_down": _say(pushed, "push down the button with the {} base", "the {} one"),
        }

    @classmethod
    def objects_xml(cls) -> str:
        return PushButton.objects_xml()

    def reset(self, scene, rng, variation):
        triple, self.n = _sequence(variation)
        spare = [c for c in BUTTON_COLOURS if c not in triple[: self.n]]
        colours = list(triple[: self.n]) + [str(c) for c in rng.choice(spare, N_BUTTONS - self.n, replace=False)]
        for i, (c, p) in enumerate(zip(colours, sample_positions(rng, N_BUTTONS, 0.12), strict=True)):
            scene.set_fixed_body(f"button{i}", [p[0], p[1], TABLE_TOP_Z + BASE_HALF_H], [0, 0, 0, 1])
            scene.set_geom_rgba(f"button{i}_geom", palette_rgba(c))
        self._pressed: list[int] = []  # buttons in the order they were first pressed
        return self.variation_args(variation)

    def expert(self, scene):
        home, home_quat = scene.ee_pose()
        q = top_down_quat(0.0)
        out = [keypose(home, home_quat, False)]
        for i in range(self.n):
            top = scene.body_pose(f"button{i}_cap")[0] + [0, 0, CAP_HALF_H]
            # the closed fingertips reach ~1 cm below the grip site
            out += [
                keypose(top + [0, 0, 0.08], q, False),
                keypose(top + [0, 0, 0.006 - TRAVEL], q, False, ignore_collisions=True),
                keypose(top + [0, 0, 0.05], q, False, ignore_collisions=True),
            ]
        return out

    def success(self, scene) -> bool:
        for i in range(N_BUTTONS):
            if i not in self._pressed and scene.joint_qpos(f"button{i}_joint") < -PRESSED:
                self._pressed.append(i)
        # the buttons to push, first pressed in their order (a press of another button is no failure, as in RLBench)
        return [i for i in self._pressed if i < self.n] == list(range(self.n))
