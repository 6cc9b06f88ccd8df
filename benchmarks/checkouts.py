"""This act3d checkout and another one, run side by side in subprocesses: the benchmarks' ``--reference``."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

THIS_SRC = Path(__file__).resolve().parents[1] / "src"


def implementations(parser: argparse.ArgumentParser, reference: str | None) -> dict[str, Path]:
    """``{"this": this checkout's src, "reference": the other checkout's src}`` (only ``"this"`` without
    ``reference``); a ``reference`` that is not the root of an act3d checkout is a usage error."""
    impls = {"this": THIS_SRC}
    if reference is not None:
        ref = Path(reference).resolve() / "src"
        if not (ref / "act3d").is_dir():
            parser.error(f"--reference: {ref / 'act3d'} is not a folder (give the root of an act3d checkout)")
        impls["reference"] = ref
    return impls


def env_with_src(src: Path) -> dict[str, str]:
    """This process's environment with ``src`` first on ``PYTHONPATH``."""
    return dict(os.environ, PYTHONPATH=os.pathsep.join([str(src), *filter(None, [os.environ.get("PYTHONPATH")])]))
