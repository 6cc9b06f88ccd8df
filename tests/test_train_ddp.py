"""DDP: two CPU processes (torchrun, gloo) see different data shards and keep identical replicas;
``act3d train --procs 2`` (:func:`train_in_processes`) trains the same way."""

import os
import subprocess
import sys
from pathlib import Path

import torch
from fixtures_train import tiny_config, write_demos
from safetensors.torch import load_file

from act3d.train.local_processes import train_in_processes

TESTS = Path(__file__).resolve().parent

SCRIPT = """
import os, sys
import torch
sys.path.insert(0, {tests!r})
from fixtures_train import tiny_config
from act3d.train.loop import train

config = tiny_config({data!r}, {out!r}, "optim.steps=3", "checkpoint.every=3", "data.augment=true")
result = train(config)
rank = int(os.environ["RANK"])
torch.save({{"weights": result.model.state_dict(), "losses": result.losses}}, os.path.join({out!r}, f"rank{{rank}}.pt"))
"""


def test_two_processes_keep_identical_replicas(tmp_path):
    data = write_demos(tmp_path / "demos.hdf5", n=4)
    out = tmp_path / "run"
    out.mkdir()
    script = tmp_path / "ddp_train.py"
    script.write_text(SCRIPT.format(tests=str(TESTS), data=str(data), out=str(out)))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "CUDA_VISIBLE_DEVICES": ""}
    proc = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", str(script)],
        env=env, capture_output=True, text=True, timeout=240,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    r0, r1 = (torch.load(out / f"rank{r}.pt", weights_only=True) for r in range(2))
    assert r0["losses"] != r1["losses"]  # each rank trained on its own shard of every batch
    assert r0["weights"].keys() == r1["weights"].keys()
    assert all(torch.equal(r0["weights"][k], r1["weights"][k]) for k in r0["weights"])
    # rank 0 wrote the checkpoint, which holds those same weights
    saved = load_file(out / "checkpoints" / "000003" / "pretrained_model" / "model.safetensors")
    assert saved and all(torch.equal(v, r1["weights"][k]) for k, v in saved.items())

    # the in-Python launcher (act3d train --procs 2) runs the same two-process training: same weights
    config = tiny_config(data, tmp_path / "procs", "optim.steps=3", "checkpoint.every=3", "data.augment=true")
    result = train_in_processes(config, 2)
    assert result.step == 3 and result.model is None and len(result.losses) == 3
    assert result.losses == r0["losses"]  # rank 0's result comes back
    launched = load_file(result.checkpoint / "pretrained_model" / "model.safetensors")
    assert launched.keys() == saved.keys()
    assert all(torch.allclose(launched[k], saved[k], atol=1e-6) for k in saved)
