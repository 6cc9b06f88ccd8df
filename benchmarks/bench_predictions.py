"""The shipped checkpoints' outputs on fixed simulator observations, as JSON, optionally against another checkout
of act3d: the way to show that a change which should not change what is computed (a refactor) does not.

For each shipped checkpoint and a few of its tasks, one observation (evaluation seed ``--seed``, variation 0) goes
through ``Act3DPolicy.predict_batch`` (inference: every stage's ghost-point scores, the keypose) and through the
model in training mode with a fixed target and generator (training: every stage's scores, position and rotation).
Each implementation runs in its own subprocess (its ``src`` first on ``PYTHONPATH``); printed: per checkpoint and
task the largest absolute difference of every output between this checkout and the reference (0 = bit-identical).

    python benchmarks/bench_predictions.py --reference /tmp/act3d-old
    python benchmarks/bench_predictions.py            # this checkout only: the outputs' sizes, as a smoke test
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from checkouts import env_with_src, implementations

ROOT = Path(__file__).resolve().parents[1]
#: checkpoint -> tasks (a few per checkpoint, its render quality)
CASES = {"cpu-quickstart": ["reach_target", "push_button", "pick_and_lift"],
         "cpu-benchmark": ["put_nut_on_peg", "stack_blocks_on_block", "open_drawer"],
         "cpu-peract18": ["meat_off_grill", "close_jar"]}

SNAPSHOT = """
import sys, numpy as np, torch
from act3d.policy import Act3DPolicy
from act3d.sim.env import EnvConfig, SimEnv
try:
    from act3d.sim.world.render_quality import checkpoint_render_quality
except ImportError:  # a checkout from before the sim sub-packages (c4151be)
    from act3d.sim.render_quality import checkpoint_render_quality
cases, seed, out = {cases!r}, {seed}, {out!r}
arrays = {{}}
for name, tasks in cases.items():
    policy = Act3DPolicy.from_checkpoint({root!r} + "/pretrained/" + name)
    quality = checkpoint_render_quality(policy.model.config.extra)
    for task in tasks:
        env = SimEnv(task, EnvConfig(image_size=policy.image_size[0], render_quality=quality))
        obs = env.reset(seed, 0)
        policy.reset()
        k = policy.predict_batch([obs], with_stages=True)[0]
        key = name + "/" + task
        arrays[key + "/position"], arrays[key + "/quat"] = k.position, k.quat
        for s, stage in enumerate(k.info["stages"]):
            arrays[key + f"/stage{{s}}_scores"] = stage["scores"]
        model = policy.model.train()
        o = model(policy.inputs([obs]), target_position=torch.tensor([[0.1, 0.0, 0.9]]),
                  generator=torch.Generator().manual_seed(5))
        model.eval()
        arrays[key + "/train_position"], arrays[key + "/train_quat"] = o.position.detach(), o.quat.detach()
        for s, stage in enumerate(o.stages):
            arrays[key + f"/train_stage{{s}}_scores"] = stage.scores.detach()
        env.close()
np.savez(out, **{{k: np.asarray(v, dtype=np.float64) for k, v in arrays.items()}})
"""


def snapshot(src: Path, seed: int, out: Path) -> dict:
    """Run the snapshot with ``src`` first on PYTHONPATH; its arrays."""
    import numpy as np

    code = SNAPSHOT.format(cases=CASES, seed=seed, out=str(out), root=str(ROOT))
    done = subprocess.run([sys.executable, "-c", code], env=env_with_src(src), capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"snapshot with {src} failed:\n{done.stderr[-3000:]}")
    with np.load(out) as data:
        return {k: data[k] for k in data.files}


def main() -> None:
    import numpy as np

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--reference", default=None, help="root of another act3d checkout to compare with")
    parser.add_argument("--seed", type=int, default=1_000_123, help="simulator seed of the observations")
    args = parser.parse_args()
    impls = implementations(parser, args.reference)
    with tempfile.TemporaryDirectory() as tmp:
        outs = {name: snapshot(src, args.seed, Path(tmp) / f"{name}.npz") for name, src in impls.items()}
    this = outs["this"]
    report: dict = {"seed": args.seed, "outputs": len(this)}
    if "reference" in outs:
        ref = outs["reference"]
        report["same_outputs"] = sorted(this) == sorted(ref)
        report["max_abs_difference"] = {k: float(np.max(np.abs(this[k] - ref[k]))) for k in sorted(this) if k in ref}
        report["bit_identical"] = report["same_outputs"] and all(v == 0 for v in report["max_abs_difference"].values())
    else:
        report["shapes"] = {k: list(v.shape) for k, v in sorted(this.items())}
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
