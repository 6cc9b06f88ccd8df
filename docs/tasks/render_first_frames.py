"""Writes ``docs/tasks/<task>.png``: each task's first frame from the front camera (seed 0, variation 0,
256 x 256), the pictures of ``docs/tasks.md``.

    python docs/tasks/render_first_frames.py [--tasks TASK,TASK] [--out DIR]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from PIL import Image

from act3d.sim.env import EnvConfig, SimEnv
from act3d.sim.tasks import TASKS


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", default=",".join(TASKS), help="comma-separated task names (default: every task)")
    p.add_argument("--out", default=str(Path(__file__).parent), help="folder for the PNG files")
    args = p.parse_args()
    for task in args.tasks.split(","):
        env = SimEnv(task, EnvConfig(image_size=256))
        obs = env.reset(0, 0)
        Image.fromarray(obs.cameras["front"].rgb).save(Path(args.out) / f"{task}.png")
        print(f"{task}: {env.instruction!r}")
        env.close()


if __name__ == "__main__":
    main()
