"""``act3d viz``: what a checkpoint sees and predicts for one observation, from a demo file or from a
live simulator episode; or, with ``--robot``, the calibration check of a live robot (no checkpoint).

    act3d viz --checkpoint DIR --data FILE --demo I --keypose K --out DIR
    act3d viz --checkpoint DIR --sim TASK --seed S [--variation V] --out DIR
    act3d viz --robot package.module:factory --out DIR       # DIR/calibration.html + DIR/<camera>.png

writes DIR/scene.html (interactive, works offline) and DIR/<camera>.png (predicted and true
positions projected). From a demo file, the observation is the one the policy would act on before
keypose K (step 0 for K = 0, else keypose K - 1) and the ground truth is keypose K. From the simulator,
the observation is the first of the episode and the ground truth is the scripted expert's first keypose.
"""

from __future__ import annotations

import argparse


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "viz", help="interactive 3D page + per-camera PNGs of a checkpoint's prediction on one demo observation"
    )
    p.add_argument("--checkpoint",
                   help="checkpoint directory (config.json + model.safetensors, or a folder holding pretrained_model/);"
                        " required with --data and --sim")
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--data", help="demo file (.hdf5)")
    source.add_argument("--sim", metavar="TASK", help="a live simulator episode of TASK (see `act3d sim list`)")
    source.add_argument("--robot", metavar="SPEC",
                        help="calibration check of a live robot ('package.module:factory' or 'sim:TASK', as act3d "
                             "record): every camera's point cloud in the base frame, fused, and the end effector "
                             "drawn into every image")
    p.add_argument("--seed", type=int, default=0, help="--sim: episode seed (default 0)")
    p.add_argument("--variation", type=int, default=None, help="--sim: task variation (default: by seed)")
    p.add_argument("--demo", type=int, default=0, help="demo index in the file (default 0)")
    p.add_argument("--keypose", type=int, default=0,
                   help="target keypose index K: observe at keypose K-1 (step 0 for K=0), compare with K (default 0)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--max-points", type=int, default=30000, help="scene points drawn (default 30000)")
    p.add_argument("--device", default="cpu", help="torch device for the policy (default cpu)")
    p.set_defaults(func=_viz)


def _sim_observation(policy, task: str, seed: int, variation: int | None):
    """First observation of a simulator episode (rendered at the policy's resolution) and the scripted
    expert's first keypose as the ground truth."""
    from act3d.sim.env import EnvConfig, SimEnv
    from act3d.sim.runner.expert_policy import ExpertPolicy
    from act3d.sim.world.render_quality import checkpoint_render_quality

    quality = checkpoint_render_quality(policy.model.config.extra)
    env = SimEnv(task, EnvConfig(image_size=policy.image_size[0], render_quality=quality))
    try:
        observation = env.reset(seed, variation)
        truth = ExpertPolicy(env).predict(observation)
    finally:
        env.close()
    note = f"sim {task} seed {seed} variation {env.variation}: truth = the scripted expert keypose 1"
    return observation, truth, note


def _viz(args: argparse.Namespace) -> int:
    from act3d.data.store import DemoReader
    from act3d.train.checkpoint import resolve_pretrained_model
    from act3d.viz.checks import VizError
    from act3d.viz.demo_sample import demo_sample

    if args.sim:
        from act3d.sim.task_names import parse_tasks

        parse_tasks(args.sim, "--sim")
    if args.max_points < 1:
        raise VizError(f"--max-points: expected >= 1, got {args.max_points}")
    if args.robot:
        return _robot_check(args)
    if not args.checkpoint:
        raise VizError("--checkpoint: required with --data and --sim")
    try:
        checkpoint = resolve_pretrained_model(args.checkpoint)
    except FileNotFoundError as err:
        raise VizError(f"--checkpoint: {err}") from err
    from act3d.policy import Act3DPolicy
    from act3d.viz.prediction import visualize_prediction

    policy = Act3DPolicy.from_checkpoint(checkpoint, device=args.device)
    if args.sim:
        observation, truth, source = _sim_observation(policy, args.sim, args.seed, args.variation)
    else:
        with DemoReader(args.data) as reader:
            if not 0 <= args.demo < len(reader):
                raise VizError(f"--demo: {args.demo} out of range, {args.data} holds {len(reader)} demos")
            sample = demo_sample(reader[args.demo], args.keypose, cameras=policy.cameras)
        observation, truth = sample.observation, sample.truth
        source = (f"data {args.data} demo {args.demo}: observation at step {sample.obs_step}, "
                  f"true keypose {args.keypose} at step {sample.target_step}")
    result = visualize_prediction(policy, observation, args.out, truth=truth, max_points=args.max_points,
                                  notes=[f"checkpoint {checkpoint}; {source}"])
    print(f"wrote {result.html}")
    for path in result.images.values():
        print(f"wrote {path}")
    return 0


def _robot_check(args: argparse.Namespace) -> int:
    from act3d.cli.record import load_robot
    from act3d.viz.calibration_check import calibration_check

    robot = load_robot(args.robot)
    try:
        observation = robot.get_observation()
    finally:
        if callable(getattr(robot, "close", None)):
            robot.close()
    result = calibration_check(observation, args.out, max_points=args.max_points)
    print(f"wrote {result.page}")
    for path in result.images.values():
        print(f"wrote {path}")
    return 0
