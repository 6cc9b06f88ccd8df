"""RLBench's light_bulb_in (PerAct's suite): two bulb holders, one of the named colour and one of
another, each hold a light bulb upright; take the bulb from the named holder and screw it into the
lamp. Success (as RLBench's: that bulb is in the lamp's socket and nothing is grasped): the named
bulb sits in the socket, centred and down on its floor, and the gripper is open.

A bulb is a metal base (a cylinder) under a glass capsule; a holder is a coloured pedestal with a
shallow cup around the bulb's base; the lamp is a foot, a stem and, on top, a socket: a cup
(eight boxes around a floor) whose inside is :data:`CLEARANCE` wider than the bulb's base, so a
seated bulb is held upright in it.

Adapted from RLBench: there is no thread. The bulb is lowered into the socket until its base is on
the socket's floor and then turned a quarter turn clockwise (seen from above) by the wrist, RLBench's
"screw it down", before it is let go; the socket holds it by its sides. Which holder is the named
one and where holders and lamp stand are drawn per episode (RLBench draws their places too).

9 keyposes: pick (above, down, close, lift) + above the socket, down into it, the turn, open,
retreat; the insertion, the turn and the release ignore collisions (the base touches the socket).
"""

from __future__ import annotations

import numpy as np

from act3d.sim.tasks.base import (
    PALETTE20_NAMES,
    TABLE_TOP_Z,
    ColourTask,
    distractor_colours,
    keypose,
    palette_rgba,
    pick_keyposes,
    sample_positions,
    top_down_quat,
)

N_BULBS = 2
BASE_R, BASE_H = 0.011, 0.012  # the bulb's metal base: radius, half height (metres)
GLASS_R, GLASS_L = 0.02, 0.008  # its glass capsule: radius, half length of the straight part
GLASS_Z = 2 * BASE_H + GLASS_L + GLASS_R - 0.004  # the glass's centre above the bulb's bottom (overlapping the base)
PEDESTAL_R, PEDESTAL_H = 0.03, 0.01  # a holder's pedestal: radius, half height
CLEARANCE = 0.0025  # socket / cup inside radius minus the base's radius
CUP_WALL = 0.004  # radial half thickness of a cup's (and the socket's) wall
HOLDER_CUP_H = 0.006  # half height of a holder's cup
SOCKET_H = 0.009  # half height of the socket's wall: it covers 3/4 of the base
SOCKET_FLOOR = 0.1  # the socket's floor above the table
FOOT_R, FOOT_H = 0.05, 0.006  # the lamp's foot
STEM_R = 0.01
SIDES = 8
TURN = -np.pi / 2  # the wrist's turn in the socket: clockwise seen from above
GRASP_YAW = np.pi / 4  # the gripper's yaw at the grasp (the turn ends at -pi/4)


def _ring(name: str, z: float, half_height: float, rgba: str) -> str:
    """Eight wall boxes of a cup around the bulb's base, centred ``z`` above the body's origin."""
    inner = BASE_R + CLEARANCE
    tangent = (inner + 2 * CUP_WALL) * np.tan(np.pi / SIDES)
    return "".join(
        f'<geom name="{name}{k}" type="box" pos="{(inner + CUP_WALL) * np.cos(a):.5f} '
        f'{(inner + CUP_WALL) * np.sin(a):.5f} {z:.5f}" size="{CUP_WALL} {tangent:.5f} {half_height}" '
        f'euler="0 0 {a:.5f}" rgba="{rgba}"/>'
        for k, a in enumerate(np.arange(SIDES) * 2 * np.pi / SIDES)
    )


def _bulb_xml(i: int) -> str:
    """A free bulb whose origin is the centre of its base's bottom."""
    grip = 'friction="1 0.005 0.0001" condim="4"'
    return (
        f'<body name="bulb{i}" pos="0 0 -1"><freejoint/>'
        f'<geom name="bulb{i}_base" type="cylinder" pos="0 0 {BASE_H}" size="{BASE_R} {BASE_H}" mass="0.01" '
        f'rgba="0.6 0.6 0.62 1" {grip}/>'
        f'<geom name="bulb{i}_glass" type="capsule" pos="0 0 {GLASS_Z}" size="{GLASS_R} {GLASS_L}" mass="0.02" '
        f'rgba="0.95 0.95 0.85 1" {grip}/></body>'
    )


def _holder_xml(i: int) -> str:
    rgba = "1 0 0 1"
    return (
        f'<body name="holder{i}" pos="0 0 -1">'
        f'<geom name="holder{i}_pedestal" type="cylinder" pos="0 0 {PEDESTAL_H}" size="{PEDESTAL_R} {PEDESTAL_H}" '
        f'rgba="{rgba}"/>{_ring(f"holder{i}_cup", 2 * PEDESTAL_H + HOLDER_CUP_H, HOLDER_CUP_H, rgba)}</body>'
    )


def _lamp_xml() -> str:
    metal = "0.25 0.25 0.28 1"
    stem_h = (SOCKET_FLOOR - 2 * FOOT_H) / 2
    return (
        f'<body name="lamp" pos="0 0 -1">'
        f'<geom name="lamp_foot" type="cylinder" pos="0 0 {FOOT_H}" size="{FOOT_R} {FOOT_H}" rgba="{metal}"/>'
        f'<geom name="lamp_stem" type="cylinder" pos="0 0 {2 * FOOT_H + stem_h - 0.003}" size="{STEM_R} {stem_h}" '
        f'rgba="{metal}"/>'
        f'<geom name="lamp_floor" type="cylinder" pos="0 0 {SOCKET_FLOOR - 0.003}" '
        f'size="{BASE_R + CLEARANCE + 2 * CUP_WALL} 0.003" rgba="{metal}"/>'
        f'{_ring("lamp_socket", SOCKET_FLOOR + SOCKET_H, SOCKET_H, "0.8 0.7 0.3 1")}</body>'
    )


class LightBulbIn(ColourTask):
    name = "light_bulb_in"
    templates = (
        "screw the {color} holder's bulb into the lamp",
        "take the light bulb out of the {color} holder and put it in the lamp",
        "pick the bulb off the {color} stand and turn it clockwise into the lamp's socket",
        "fit the lamp with the light bulb from the {color} holder",
    )
    colour_of = "holder"
    palette = PALETTE20_NAMES

    @classmethod
    def objects_xml(cls) -> str:
        return "".join(_holder_xml(i) + _bulb_xml(i) for i in range(N_BULBS)) + _lamp_xml()

    def reset(self, scene, rng, variation):
        named = self.palette[variation]
        self.bulb = int(rng.integers(N_BULBS))
        other = distractor_colours(rng, named, 1)[0]
        lamp = sample_positions(rng, 1, 0.0, region=((0.58, 0.64), (-0.12, 0.12)))[0]
        holders = sample_positions(rng, N_BULBS, 0.12, region=((0.4, 0.5), (-0.2, 0.2)), avoid=[lamp])
        scene.set_fixed_body("lamp", [lamp[0], lamp[1], TABLE_TOP_Z], [0, 0, 0, 1])
        for i, (x, y) in enumerate(holders):
            scene.set_fixed_body(f"holder{i}", [x, y, TABLE_TOP_Z], [0, 0, 0, 1])
            rgba = palette_rgba(named if i == self.bulb else other)
            scene.set_geom_rgba(f"holder{i}_pedestal", rgba)
            for k in range(SIDES):
                scene.set_geom_rgba(f"holder{i}_cup{k}", rgba)
            scene.set_free_body(f"bulb{i}", [x, y, TABLE_TOP_Z + 2 * PEDESTAL_H], [0, 0, 0, 1])
        return self.variation_args(variation)

    def expert(self, scene):
        bulb = scene.body_pose(f"bulb{self.bulb}")[0]
        socket = scene.body_pose("lamp")[0][:2]
        grasp = bulb + [0, 0, GLASS_Z]
        seated = np.r_[socket, TABLE_TOP_Z + SOCKET_FLOOR + GLASS_Z + 0.002]
        q, q_turned = top_down_quat(GRASP_YAW), top_down_quat(GRASP_YAW + TURN)
        return pick_keyposes(grasp, GRASP_YAW, approach=0.1, lift=0.12) + [
            keypose(seated + [0, 0, 0.05], q, False),
            keypose(seated, q, False, ignore_collisions=True),
            keypose(seated, q_turned, False, ignore_collisions=True),
            keypose(seated, q_turned, True, ignore_collisions=True),
            keypose(seated + [0, 0, 0.08], q_turned, True),
        ]

    def success(self, scene) -> bool:
        bulb = scene.body_pose(f"bulb{self.bulb}")[0]
        socket = scene.body_pose("lamp")[0]
        centred = np.linalg.norm((bulb - socket)[:2]) < CLEARANCE + 0.001
        down = abs(bulb[2] - (socket[2] + SOCKET_FLOOR)) < 0.003
        return bool(centred and down and scene.finger_opening() > 0.05)
