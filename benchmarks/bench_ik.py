"""Speed of the planner's inverse kinematics (``act3d.sim.motion.ik.SiteIK.solve``), as JSON, optionally against
another checkout of act3d on the same problems: the way to show that an IK speed-up leaves every solution
as it was.

The problems are seeded: start configurations (half uniform within the joint limits, half near home) and
target poses of the grip site around its home position (a third with a random orientation, the rest near
the gripper pointing down), solved with the planner's settings (150 iterations, 1 mm, 0.01 rad). Each
(implementation, round) is one subprocess with that checkout's ``src`` first on ``PYTHONPATH``, the order
alternating by round; the first solve of each is run before the clock starts (it loads the compiled
kernel). Printed: per implementation and round the seconds, microseconds per iteration and converged
count; whether every problem converged in both or in neither, the largest difference between the two
implementations' solutions (radians), and the median time ratio reference / this.

    python benchmarks/bench_ik.py --problems 200
    python benchmarks/bench_ik.py --problems 200 --rounds 2 --reference /tmp/act3d-old
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from checkouts import env_with_src, implementations

ITERATIONS, POSITION_TOL, ROTATION_TOL = 150, 1e-3, 1e-2


def solve_all(problems: int, seed: int, out: Path) -> None:
    """Worker: solve the seeded problems with the act3d on ``sys.path``; write solutions and times to ``out``."""
    import act3d.sim  # noqa: F401  (headless rendering setup before mujoco models are built)
    from act3d.sim.motion.ik import SiteIK
    from act3d.sim.world.scene import GRIP_SITE, HOME_QPOS, robot_model

    model = robot_model()
    ik = SiteIK(model, GRIP_SITE)
    rng = np.random.default_rng(seed)
    lo, hi = model.jnt_range.T
    home = np.concatenate([HOME_QPOS, [0.02, -0.02]]).clip(lo, hi)  # arm, then fingers
    ik.set_configuration(home)
    start = ik.site_pose()[0].copy()
    cases = []
    for i in range(problems):
        q0 = rng.uniform(lo, hi) if i % 2 else (home + rng.uniform(-0.4, 0.4, len(home))).clip(lo, hi)
        quat = rng.normal(size=4) if i % 3 == 0 else np.array([0.0, 1.0, 0.0, 0.0]) + rng.normal(scale=0.2, size=4)
        cases.append((q0, start + rng.uniform(-0.25, 0.25, 3), quat / np.linalg.norm(quat)))
    ik.solve(*cases[0], ITERATIONS, POSITION_TOL, ROTATION_TOL)  # load (or compile) before timing
    iterations = [0]
    set_configuration = ik.set_configuration

    def counted(q):  # one call per iteration, plus one at the start of each solve
        iterations[0] += 1
        set_configuration(q)

    ik.set_configuration = counted
    t = time.perf_counter()
    solutions = [ik.solve(q0, p, quat, ITERATIONS, POSITION_TOL, ROTATION_TOL) for q0, p, quat in cases]
    seconds = time.perf_counter() - t
    n = model.nq
    np.savez(out, seconds=seconds, iterations=iterations[0] - problems,
             inputs=np.concatenate([np.concatenate(c) for c in cases]),
             solutions=np.stack([s if s is not None else np.full(n, np.nan) for s in solutions]))


def run(src: Path, problems: int, seed: int, out: Path) -> dict:
    env = env_with_src(src)
    cmd = [sys.executable, __file__, "--worker", str(out), "--problems", str(problems), "--seed", str(seed)]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"the IK worker from {src} failed ({done.returncode}):\n{done.stderr[-2000:]}")
    return dict(np.load(out))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--problems", type=int, default=200, help="IK problems (default 200)")
    p.add_argument("--seed", type=int, default=0, help="problem seed (default 0)")
    p.add_argument("--rounds", type=int, default=1, help="rounds; with --reference the order alternates (default 1)")
    p.add_argument("--reference", default=None, metavar="PATH",
                   help="another act3d checkout (its src/ is used) to time on the same problems")
    p.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.problems < 1 or args.rounds < 1:
        p.error("--problems and --rounds must be >= 1")
    if args.worker is not None:
        solve_all(args.problems, args.seed, Path(args.worker))
        return
    impls = implementations(p, args.reference)
    rounds, results = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            row = {}
            for name in (list(impls) if r % 2 == 0 else list(reversed(impls))):
                res = results[name] = run(impls[name], args.problems, args.seed, Path(tmp) / f"{name}{r}.npz")
                row[name] = {"seconds": round(float(res["seconds"]), 3), "iterations": int(res["iterations"]),
                             "us_per_iteration": round(1e6 * float(res["seconds"]) / int(res["iterations"]), 1),
                             "converged": int(np.sum(~np.isnan(res["solutions"][:, 0])))}
                print(f"round {r + 1}, {name}: {row[name]['seconds']:.2f} s", file=sys.stderr, flush=True)
            rounds.append(row)
    out = {"problems": args.problems, "seed": args.seed, "rounds": rounds}
    if "reference" in impls:
        a, b = results["this"], results["reference"]
        if not np.array_equal(a["inputs"], b["inputs"]):
            raise SystemExit("the two checkouts generated different problems (robot model or HOME_QPOS differ)")
        sa, sb = a["solutions"], b["solutions"]
        both = ~np.isnan(sa[:, 0]) & ~np.isnan(sb[:, 0])
        out["same_convergence"] = bool(np.array_equal(np.isnan(sa[:, 0]), np.isnan(sb[:, 0])))
        out["max_solution_difference"] = float(np.max(np.abs(sa[both] - sb[both]))) if both.any() else None
        out["median_ratio_reference_over_this"] = round(statistics.median(
            row["reference"]["seconds"] / row["this"]["seconds"] for row in rounds), 3)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
