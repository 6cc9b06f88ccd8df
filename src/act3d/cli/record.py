"""``act3d record``: record demonstrations on a robot, keyposes marked by the operator or found by the keypose
rule (see :mod:`act3d.real_robot.operator_demos`)."""

from __future__ import annotations

import importlib
import json

from act3d.errors import ConfigError


def load_robot(spec: str):
    """``sim:TASK`` (the simulator, 128 px cameras) or ``package.module:factory`` (a callable() -> robot, or a
    robot object)."""
    module, sep, attr = spec.partition(":")
    if not sep or not module or not attr:
        raise ConfigError(f"robot: expected 'sim:TASK' or 'package.module:factory', got {spec!r}")
    if module == "sim":
        from act3d.sim.env import SimEnv
        from act3d.sim.sim_robot import SimRobot
        from act3d.sim.tasks import get_task

        try:
            get_task(attr)
        except ValueError as err:
            raise ConfigError(f"robot: {err}") from None
        return SimRobot(SimEnv(attr))
    try:
        target = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as err:
        raise ConfigError(f"robot: cannot load {spec!r} ({type(err).__name__}: {err})") from None
    robot = target() if isinstance(target, type) or callable(target) and not hasattr(target, "get_observation") \
        else target
    missing = [m for m in ("get_observation", "move_to", "set_gripper") if not callable(getattr(robot, m, None))]
    if missing:
        raise ConfigError(f"robot: {spec!r} gave a {type(robot).__name__} without {', '.join(missing)}() "
                          "(act3d.real_robot.control_loop.Robot)")
    return robot


def _run(args) -> int:
    from act3d.real_robot.operator_demos import RecordingConfig, record

    config = RecordingConfig(out=args.out, instruction=args.instruction, task=args.task or _task(args.robot),
                             mode=args.mode, rate=args.rate, demos=args.demos, append=args.append)
    config.check()  # before the robot starts
    robot = load_robot(args.robot)
    try:
        result = record(robot, config, metadata={"robot": args.robot})
    finally:
        if callable(getattr(robot, "close", None)):
            robot.close()
    print(json.dumps({"out": args.out, "written": len(result.written), "dropped": result.dropped,
                      "stopped": result.stopped}))
    return 130 if result.stopped == "interrupted" else 0


def _task(robot: str) -> str:
    return robot.split(":", 1)[1] if robot.startswith("sim:") else "robot"


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "record", help="record demonstrations on a robot into an HDF5 demo file",
        epilog="Keys (type, then Enter): Enter = start a demo / mark a keypose (marked mode), d = demo done, "
               "q = quit. Ctrl-C keeps every finished demo.")
    p.add_argument("--robot", required=True,
                   help="'package.module:factory' (factory() -> a Robot, see act3d.real_robot.control_loop) "
                        "or 'sim:TASK'")
    p.add_argument("--out", required=True, help="HDF5 demo file to create (or add to, with --append)")
    p.add_argument("--append", action="store_true", help="add demos to an existing --out file")
    p.add_argument("--instruction", required=True, help="the language instruction stored with every demo")
    p.add_argument("--task", default=None, help="task name stored with every demo (default: TASK of sim:TASK, "
                                                "else 'robot')")
    p.add_argument("--mode", default="marked", choices=["marked", "continuous"],
                   help="marked: Enter marks each keypose; continuous: steps at --rate, keyposes by the keypose rule")
    p.add_argument("--rate", type=float, default=10.0, help="steps per second in continuous mode (default 10)")
    p.add_argument("--demos", type=int, default=20, help="stop after this many demos (default 20)")
    p.set_defaults(func=_run)
