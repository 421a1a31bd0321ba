"""Data-parallel training under torchrun (gloo on 2 CPU processes): the same global batch
gives the same loss as one process, rank 0 alone writes a checkpoint that loads, and the
world size is recorded. Plus the single-process ``Replicas`` and ``--device`` checks."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from planners import load_planner
from planners.distributed import Replicas, device_record, resolve_device

LOSS_RTOL = 1e-3
"""Measured on these runs (2026-12-23): Neural A*'s epoch loss is the same to the last
printed digit; the sampler's differs by 1.0e-4 relative, because its loss is a mean over
the valid steps of the whole batch (ranks are weighted by rows, not steps) and each rank
seeds torch on its own. Two processes also sum gradients in another order."""


def npb_train(out, data, nproc: int, *args) -> subprocess.CompletedProcess:
    """``npb train`` in one process, or under ``torchrun --nproc-per-node nproc``."""
    cmd = [sys.executable, "-m", "sim.cli.main", "train", "--data", str(data), "--out", str(out),
           "--quiet", *args]
    if nproc > 1:
        cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone",
               f"--nproc-per-node={nproc}", "-m", "sim.cli.main", *cmd[3:]]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": os.getcwd()}
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)


ASTAR = ["--planner", "neural-astar", "--epochs", "1", "--batch-size", "8", "--limit", "24",
         "--widths", "4,8", "--val-limit", "3", "--threads", "1"]
RRT = ["--planner", "neural-rrt", "--epochs", "1", "--batch-size", "8",
       "--latent", "16", "--plan-eval", "0", "--threads", "1"]


@pytest.mark.parametrize("args", [ASTAR, RRT], ids=["neural-astar", "neural-rrt"])
def test_two_gloo_processes_train_like_one_at_the_same_global_batch(tiny_data, tmp_path,
                                                                      args):
    one, two = tmp_path / "one", tmp_path / "two"
    for out, n in ((one, 1), (two, 2)):
        r = npb_train(out, tiny_data, n, *args)
        assert r.returncode == 0, r.stderr[-3000:]
    h1 = json.loads((one / "history.json").read_text())["history"][0]
    h2 = json.loads((two / "history.json").read_text())["history"][0]
    assert h2["world_size"] == 2 and h1["world_size"] == 1
    print(f"loss one process {h1['loss']!r}, two {h2['loss']!r}")
    assert h2["loss"] == pytest.approx(h1["loss"], rel=LOSS_RTOL)
    info = json.loads((two / "config.json").read_text())["info"]
    assert info["world_size"] == 2 and info["device"] == "cpu"
    planner = load_planner(str(two))  # rank 0's checkpoint is a planner like any other
    a = load_planner(str(one)).state_dict()
    b = planner.state_dict()
    assert a.keys() == b.keys()
    assert not list(two.glob("*.tmp")) and not list(two.glob(".*tmp"))


def test_a_ddp_run_resumes_from_its_training_state(tiny_data, tmp_path):
    out = tmp_path / "run"
    base = ASTAR[:2] + ASTAR[4:]  # all but "--epochs 1"
    assert "--epochs" not in base
    assert npb_train(out, tiny_data, 2, "--epochs", "1", *base).returncode == 0
    r = npb_train(out, tiny_data, 2, "--epochs", "2", *base)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "going on from epoch 1 to 2" in r.stderr
    hist = json.loads((out / "history.json").read_text())["history"]
    assert [h["epoch"] for h in hist] == [1, 2] and all(h["world_size"] == 2 for h in hist)


def test_one_process_is_rank_0_of_1_and_its_calls_change_nothing():
    rep = Replicas()
    assert rep.is_main and not rep.distributed and rep.world_size == 1
    idx = np.arange(7)
    assert rep.share(idx) is idx
    p = torch.nn.Parameter(torch.ones(3))
    p.grad = torch.full((3,), 2.0)
    rep.average_gradients([p], weight=5)
    assert torch.equal(p.grad, torch.full((3,), 2.0)) and rep.mean(1.5, 3) == 1.5
    assert rep.record() == {"world_size": 1, **device_record("cpu")}


def test_shares_of_a_global_batch_cover_it_once():
    idx = np.arange(11)
    parts = [Replicas(rank=r, world_size=3).share(idx) for r in range(3)]
    assert np.array_equal(np.concatenate(parts), idx) and [len(p) for p in parts] == [4, 4, 3]


def test_device_names_are_checked():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(ValueError, match="--device must be one of"):
        resolve_device("tpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="sees no CUDA device"):
            resolve_device("cuda")
