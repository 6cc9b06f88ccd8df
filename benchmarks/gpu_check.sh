#!/usr/bin/env bash
# The GPU path in one short run, printing one JSON object at the end (never part of CI):
#   1. the model benchmark at the paper's config on CUDA: training step and 10,000-ghost-point inference,
#      fp32 and bf16 autocast, batch 1 and 2 (benchmarks/bench_model.py --device cuda);
#   2. a 200-step training smoke run of cpu-quickstart on CUDA (bf16 "auto" = on), from 10 fresh demos
#      of each of 2 tasks;
#   3. a 2-episode evaluation of that checkpoint with the policy on CUDA.
# Needs an NVIDIA GPU and act3d installed (make install). About 5-8 minutes on one H100.
#
#   bash benchmarks/gpu_check.sh                 # work files under $WORK (default /tmp/act3d-gpu-check)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
ACT3D=${ACT3D:-.venv/bin/act3d}
WORK=${WORK:-/tmp/act3d-gpu-check}
export MUJOCO_GL=${MUJOCO_GL:-egl} PYOPENGL_PLATFORM=${PYOPENGL_PLATFORM:-egl}

"$PY" -c "import sys, torch; sys.exit(0 if torch.cuda.is_available() else 'gpu_check: no CUDA device here')"
rm -rf "$WORK" && mkdir -p "$WORK"
seconds() { "$PY" -c "import time; print(round(time.time() - $1, 1))"; }

for batch in 1 2; do
  "$PY" benchmarks/bench_model.py --configs paper --variants fp32 bf16 --device cuda --batch "$batch" --repeats 5 \
    > "$WORK/model_batch$batch.json" 2> "$WORK/model_batch$batch.log"
done

start=$(date +%s.%N)
"$ACT3D" sim demos --tasks reach_target,push_button --episodes 10 --workers 8 --out "$WORK/demos.hdf5" \
  > "$WORK/demos.log" 2>&1
demos_s=$(seconds "$start")

start=$(date +%s.%N)
"$ACT3D" train --config cpu-quickstart --out "$WORK/train" --set data.paths="$WORK/demos.hdf5" optim.steps=200 \
  device=cuda log.every=50 log.val_every=200 checkpoint.every=200 > "$WORK/train.log" 2>&1
train_s=$(seconds "$start")

start=$(date +%s.%N)
"$ACT3D" eval "$WORK/train" --tasks reach_target --episodes 2 --device cuda --out "$WORK/eval" > "$WORK/eval.log" 2>&1
eval_s=$(seconds "$start")

"$PY" - "$WORK" "$demos_s" "$train_s" "$eval_s" <<'EOF'
import json, re, sys
from pathlib import Path

import torch

work, demos_s, train_s, eval_s = Path(sys.argv[1]), *map(float, sys.argv[2:])
rates = re.findall(r"([0-9.]+) samples/s", (work / "train.log").read_text())
summary = json.loads((work / "eval" / "results.json").read_text())["summary"]
print(json.dumps({
    "gpu": torch.cuda.get_device_name(0),
    "model": {f"batch{b}": json.loads((work / f"model_batch{b}.json").read_text())["medians"]["paper"]
              for b in (1, 2)},
    "demos": {"episodes": 20, "seconds": demos_s},
    "train_smoke": {"steps": 200, "seconds": train_s, "last_samples_per_s": float(rates[-1]) if rates else None},
    "eval": {"episodes": 2, "seconds": eval_s, "summary": summary},
}, indent=2))
EOF
