"""Synthetic demonstrations for the data tests: a red box on a grey floor seen by analytic cameras,
and a gripper trajectory whose keyposes are known by construction."""

from __future__ import annotations

import numpy as np

from act3d import geometry
from act3d.data.schema import CameraFrames, Demo
from act3d.types import CameraObservation, Observation

BOX_CENTER = np.array([0.5, 0.1, 0.0])  # floor-level centre; the top face is at z = BOX_HEIGHT
BOX_HALF = 0.1
BOX_HEIGHT = 0.08
RED = np.array([220, 20, 20], dtype=np.uint8)
GREY = np.array([120, 120, 120], dtype=np.uint8)

CAMERA_EYES = {"front": (1.3, 0.0, 0.9), "left": (0.4, 0.8, 0.9)}


def camera(name: str, size: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """(K, T_world_camera) of a named test camera looking at the box."""
    K = geometry.intrinsics_from_fovy(40.0, size, size)
    return K, geometry.look_at(CAMERA_EYES[name], BOX_CENTER)


def render(K: np.ndarray, T_wc: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Ray-cast the box top (z = BOX_HEIGHT) and floor (z = 0): rgb (H, W, 3) uint8, depth (H, W) float32."""
    v, u = np.meshgrid(np.arange(size), np.arange(size), indexing="ij")
    rays_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1)
    R, eye = T_wc[:3, :3], T_wc[:3, 3]
    rays = rays_cam @ R.T  # world direction per unit camera z
    rgb = np.empty((size, size, 3), np.uint8)
    depth = np.zeros((size, size), np.float32)
    t_top = (BOX_HEIGHT - eye[2]) / rays[..., 2]
    hit = eye + t_top[..., None] * rays
    on_box = np.all(np.abs(hit[..., :2] - BOX_CENTER[:2]) <= BOX_HALF, axis=-1) & (t_top > 0)
    t_floor = -eye[2] / rays[..., 2]
    depth[:] = np.where(on_box, t_top, t_floor)  # t is the camera-z depth since rays have z = 1
    depth[t_floor <= 0] = 0.0
    rgb[:] = GREY
    rgb[on_box] = RED
    return rgb, depth


def trajectory(T: int = 30, J: int = 7):
    """Gripper open/joint velocities with known keyposes. Returns (gripper_open, velocities, keyposes).

    Motion everywhere except pauses at steps 6 and 20; the gripper closes at step 12;
    the last step is 29, preceded by a stop at 28 that must be dropped (adjacent final keyposes).
    """
    vel = np.full((T, J), 0.5)
    vel[6] = 0.0  # pause -> keypose 6 (cooldown then blocks 7..10)
    vel[7] = 0.0  # inside cooldown: not a keypose
    vel[20] = 0.05  # below threshold 0.1 -> keypose 20
    vel[27:] = 0.0  # 27 is still and steady -> keypose; 28 = T - 2 never; 29 last
    grip = np.ones(T, np.float32)
    grip[12:] = 0.0  # change at 12 -> keypose
    return grip, vel, np.array([6, 12, 20, 27, 29])


def make_demo(
    task: str = "lift_box",
    variation: int = 0,
    T: int = 30,
    size: int = 32,
    cameras=("front", "left"),
    all_frames: bool = False,
    seed: int = 0,
) -> Demo:
    """A valid demo of the box scene. Keyposes [6, 12, 20, 27, 29] (12 = grasp at the box top centre);
    frames stored at step 0 and every keypose (or every step when ``all_frames``)."""
    rng = np.random.default_rng(seed)
    grip, vel, keyposes = trajectory(T)
    top = BOX_CENTER + [0, 0, BOX_HEIGHT]
    waypoints = {
        0: top + [-0.2, -0.2, 0.3],
        6: top + [0, 0, 0.15],
        12: top,
        20: top + [0, 0, 0.2],
        27: top + [0.1, 0.1, 0.25],
        29: top + [0.1, 0.1, 0.26],
    }
    steps = sorted(waypoints)
    pos = np.stack([np.interp(np.arange(T), steps, [waypoints[s][i] for s in steps]) for i in range(3)], -1)
    pos += rng.normal(scale=1e-4, size=pos.shape)
    yaws = np.linspace(0.0, 0.5, T)
    quat = np.stack([geometry.quat_multiply(geometry.yaw_quat(y), [1.0, 0, 0, 0]) for y in yaws])
    frame_indices = np.arange(T) if all_frames else np.concatenate([[0], keyposes])
    cams = {}
    for name in cameras:
        K, T_wc = camera(name, size)
        rgb, depth = render(K, T_wc, size)
        F = len(frame_indices)
        cams[name] = CameraFrames(
            rgb=np.repeat(rgb[None], F, 0),
            depth=np.repeat(depth[None], F, 0),
            intrinsics=np.repeat(K[None], F, 0),
            extrinsics=np.repeat(T_wc[None], F, 0),
        )
    return Demo(
        task=task,
        variation=variation,
        instructions=[f"{task.replace('_', ' ')} (variation {variation})", "do the task"],
        ee_position=pos,
        ee_quat=quat,
        gripper_open=grip,
        joint_positions=np.cumsum(vel, 0) * 0.05,
        joint_velocities=vel,
        ignore_collisions=(np.arange(T) >= 20).astype(np.float32),
        frame_indices=frame_indices.astype(np.int64),
        cameras=cams,
        keypose_indices=keyposes.astype(np.int64),
        metadata={"seed": seed, "success": True},
    )


def scene_observation(size: int = 32, instruction: str = "touch the red box", ee_position=(0.4, 0.0, 0.3),
                      cameras=tuple(CAMERA_EYES)) -> Observation:
    """One observation of the box scene from ``cameras`` at ``size`` px (what a robot would send)."""
    views = {}
    for name in cameras:
        K, T = camera(name, size)
        rgb, depth = render(K, T, size)
        views[name] = CameraObservation(rgb, depth, K, T)
    return Observation(views, instruction, np.array(ee_position, dtype=np.float64), np.array([1.0, 0, 0, 0]), 1.0)
