"""Keypose discovery: which control steps of a demonstration are the targets the policy learns.

Rule (the Act3D paper's, as the public reference implementation applies it): step t > 0 is a keypose if
- the gripper open state changes at t (differs from step t - 1), or
- every joint velocity is near zero (``|v| <= velocity_threshold``), the gripper state is the same
  over steps t - 2 .. t + 1, t is not the second-to-last step, and no velocity keypose happened in
  the previous ``cooldown`` steps, or
- t is the last step.
If the last two keyposes are adjacent steps, the earlier is dropped.

Differences from the reference: gripper values are binarised at 0.5 (the reference compares floats
exactly), and the window t - 2 .. t + 1 is clamped at the start (the reference wraps to the end).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from act3d.data.schema import DataError


@dataclass
class KeyposeConfig:
    """velocity_threshold: rad/s below which (inclusive) every joint counts as stopped.
    cooldown: steps after a velocity keypose during which no other velocity keypose is taken."""

    velocity_threshold: float = 0.1
    cooldown: int = 4

    def __post_init__(self):
        if not self.velocity_threshold >= 0:
            raise DataError(f"KeyposeConfig.velocity_threshold must be >= 0, got {self.velocity_threshold}")
        if self.cooldown < 0:
            raise DataError(f"KeyposeConfig.cooldown must be >= 0, got {self.cooldown}")


def detect_keyposes(
    gripper_open: np.ndarray, joint_velocities: np.ndarray, config: KeyposeConfig | None = None
) -> np.ndarray:
    """Keypose step indices of one demonstration.

    Args:
        gripper_open: (T,) 1 = open, 0 = closed (binarised at 0.5).
        joint_velocities: (T, J) rad/s.
    Returns:
        (K,) int64 strictly increasing step indices; the last is always T - 1 (empty when T <= 1).
    """
    config = config or KeyposeConfig()
    grip = np.asarray(gripper_open, dtype=np.float64)
    vel = np.asarray(joint_velocities, dtype=np.float64)
    if grip.ndim != 1:
        raise DataError(f"gripper_open must be (T,), got shape {grip.shape}")
    if vel.ndim != 2 or vel.shape[0] != grip.shape[0]:
        raise DataError(f"joint_velocities must be (T, J) with T = {grip.shape[0]}, got shape {vel.shape}")
    T = grip.shape[0]
    is_open = grip > 0.5
    still = np.all(np.abs(vel) <= config.velocity_threshold, axis=1)

    keyposes: list[int] = []
    cooldown_left = 0
    for t in range(T):
        window = is_open[max(t - 2, 0) : t + 2]
        gripper_steady = t < T - 2 and bool(np.all(window == is_open[t]))
        stopped = cooldown_left <= 0 and still[t] and gripper_steady
        cooldown_left = config.cooldown if stopped else cooldown_left - 1
        changed = t > 0 and is_open[t] != is_open[t - 1]
        if t > 0 and (changed or stopped or t == T - 1):
            keyposes.append(t)
    if len(keyposes) > 1 and keyposes[-1] - 1 == keyposes[-2]:
        keyposes.pop(-2)
    return np.asarray(keyposes, dtype=np.int64)


def motion_span(gripper_open, joint_velocities, config: KeyposeConfig | None = None, trim_start: bool = True) -> slice:
    """The steps of a recording worth keeping: without the rest after the last motion (kept: its first
    still step and the one after it) and, with ``trim_start``, the rest before the first motion (kept: the
    step just before it), so that waiting at either end does not become keyposes.

    gripper_open: (T,) 1 = open (binarised at 0.5); joint_velocities: (T, J) rad/s. Returns a slice of steps.
    """
    config = config or KeyposeConfig()
    v = np.abs(np.asarray(joint_velocities, dtype=np.float64)).max(axis=1, initial=0.0)
    g = np.asarray(gripper_open, dtype=np.float64) > 0.5
    still = config.velocity_threshold
    first = 0
    while trim_start and first + 1 < len(v) and v[first + 1] <= still and g[first + 1] == g[first]:
        first += 1
    end = len(v) - 1
    while end > first and v[end - 1] <= still and g[end - 1] == g[end]:
        end -= 1
    return slice(first, min(len(v), end + 2))
