"""DDP: two CPU processes (torchrun, gloo) see different data shards and keep identical replicas;
``act3d train --procs 2`` (:func:`train_in_processes`) trains the same way; two torchrun "nodes" on this
machine (c10d rendezvous on 127.0.0.1) train one run; resume checks the number of processes."""

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from fixtures_train import tiny_config, write_demos
from safetensors.torch import load_file

from act3d.train.config import ConfigError
from act3d.train.local_processes import train_in_processes
from act3d.train.loop import train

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


def _two_ranks(tmp_path: Path, script: str) -> tuple[Path, Path]:
    """Run ``script`` (formatted with tests, data, out) as two torchrun processes on 4 synthetic demos; it must
    exit 0. Returns (the demo file, the run folder ``out``)."""
    data = write_demos(tmp_path / "demos.hdf5", n=4)
    out = tmp_path / "run"
    out.mkdir()
    path = tmp_path / "ddp_script.py"
    path.write_text(script.format(tests=str(TESTS), data=str(data), out=str(out)))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "CUDA_VISIBLE_DEVICES": ""}
    proc = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", str(path)],
        env=env, capture_output=True, text=True, timeout=240,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return data, out


def test_two_processes_keep_identical_replicas(tmp_path):
    data, out = _two_ranks(tmp_path, SCRIPT)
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


NODE_SCRIPT = """
import datetime, functools, os, sys, time
import torch
import torch.distributed as dist
sys.path.insert(0, {tests!r})
from fixtures_train import tiny_config
from act3d.train.features import BackboneFeatureCache
from act3d.train.loop import train

# the process group's own timeout made short, and rank 0's feature-cache build longer than it: the other
# rank's wait for the cache must not be bounded by that timeout
dist.init_process_group = functools.partial(dist.init_process_group, timeout=datetime.timedelta(seconds=10))
build = BackboneFeatureCache.build
def slow_build(self, *args, **kwargs):
    time.sleep(15)
    return build(self, *args, **kwargs)
BackboneFeatureCache.build = slow_build

config = tiny_config({data!r}, {out!r}, "optim.steps=3", "checkpoint.every=3", "model.backbone=efficientnet_lite0",
                     "model.backbone_pretrained=false", "data.feature_cache=true")
result = train(config)
rank = int(os.environ["RANK"])
torch.save({{"weights": result.model.state_dict(), "losses": result.losses}}, os.path.join({out!r}, f"rank{{rank}}.pt"))
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_two_nodes_with_c10d_rendezvous_train_one_run_and_outlast_a_long_cache_build(tmp_path):
    data = write_demos(tmp_path / "demos.hdf5", n=4)
    out = tmp_path / "run"
    out.mkdir()
    script = tmp_path / "node_train.py"
    script.write_text(NODE_SCRIPT.format(tests=str(TESTS), data=str(data), out=str(out)))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "CUDA_VISIBLE_DEVICES": ""}
    port = _free_port()
    start = time.perf_counter()
    nodes = [subprocess.Popen(
        [sys.executable, "-m", "torch.distributed.run", "--nnodes=2", f"--node-rank={node}", "--nproc-per-node=1",
         "--rdzv-backend=c10d", f"--rdzv-endpoint=127.0.0.1:{port}", "--rdzv-id=act3d-two-nodes", str(script)],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True) for node in range(2)]
    try:
        logs = [node.communicate(timeout=300)[0] for node in nodes]
    finally:
        for node in nodes:
            node.kill()  # no-op for a finished node; a hung one (a regression) must not outlive the test
    seconds = time.perf_counter() - start
    assert all(node.returncode == 0 for node in nodes), "\n".join(log[-3000:] for log in logs)
    r0, r1 = (torch.load(out / f"rank{r}.pt", weights_only=True) for r in range(2))
    assert r0["losses"] != r1["losses"]  # each node trained on its own shard of every batch
    assert all(torch.equal(r0["weights"][k], r1["weights"][k]) for k in r0["weights"])
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["000003", "last"]  # one checkpoint
    print(f"two-node training: {seconds:.1f} s")  # reported in the README (pytest -s)


def test_resume_refuses_another_number_of_processes(tmp_path):
    data = write_demos(tmp_path / "demos.hdf5", n=4)
    config = tiny_config(data, tmp_path / "run", "optim.steps=2", "checkpoint.every=2")
    train(config)  # one process
    config.optim.steps = 4
    with pytest.raises(ConfigError, match=r"trained by 1 process\(es\), this run has 2"):
        train_in_processes(config, 2, resume=True)
