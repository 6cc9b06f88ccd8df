"""The ``act3d`` command line. Each subsystem registers its own subcommands; heavy imports happen
only when a command runs, so ``act3d --help`` is instant.

A subsystem module exposes ``register(subparsers)``, which adds one sub-parser (e.g. ``data``) and
sets ``func`` on it: a callable taking the parsed ``argparse.Namespace`` and returning an exit code.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# (module, attribute) of each subsystem's ``register``; a module missing from an install is skipped.
SUBSYSTEMS = [
    "act3d.model.commands",
    "act3d.data.commands",
    "act3d.sim.commands",
    "act3d.viz.commands",
    "act3d.train_commands",
    "act3d.evaluation",
    "act3d.quickstart",
    "act3d.benchmark",
    "act3d.serve",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="act3d", description="Act3D: train and run language-conditioned 6-DoF manipulation policies from RGB-D"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBSYSTEMS:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as err:
            if err.name is not None and name.startswith(err.name):
                continue  # that subsystem is not built yet
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "func"):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as err:
        print(f"act3d {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
