"""Training Neural A* on a tiny PRM dataset: problems, one epoch, resumption after a kill,
validation metrics, and the ``npb train`` / ``npb eval`` commands."""

import json

import numpy as np
import pytest
import torch

from planners.checkpoint import CheckpointError
from planners.data.problems import ProblemSet, rasterize_path
from planners.exact.grid import cells_cost
from planners.search.encoder import UNetEncoder
from planners.search.neural_astar import NeuralAStar
from planners.search.training import train_planner, validate
from planners.train import STATE_NAME, TrainConfig


def tiny_model(seed=0):
    torch.manual_seed(seed)
    return NeuralAStar(encoder=UNetEncoder(widths=(4, 8)), map_size=32)


def test_problem_set_from_a_dataset(tiny_data):
    train = ProblemSet.from_dataset(tiny_data, "train")
    test = ProblemSet.from_dataset(tiny_data, "test")
    assert len(train) == 57 and len(test) == 3 and train.shape == (32, 32)
    rest, held = train.split_maps(10, 5)
    assert len(rest) + len(held) == len(train) and len(held.per_map(1)) == len(set(
        held.map_index.tolist()))
    b = train.batch([0, 1])
    assert b["images"].shape == (2, 32, 32, 3) and b["images"].dtype == torch.uint8
    assert b["target"].shape == (2, 1, 32, 32)
    for k in range(5):  # demonstrations become 8-connected cell paths, start to goal
        c = train.target(k)
        assert tuple(c[0]) == tuple(train.start[k]) and tuple(c[-1]) == tuple(train.goal[k])
        cells_cost(c)  # raises unless consecutive cells are 8-neighbours
    ref = train.reference()
    assert ref["expanded"].shape == (57,) and np.isfinite(ref["opt_cost"]).all()
    assert (train.demo_excess() >= -1e-9).all()


def test_rasterize_a_diagonal_line_gives_a_thin_8_connected_path():
    from planners.worlds.maps import Map2D

    m = Map2D.from_occupancy(np.zeros((32, 32), bool))
    cells = rasterize_path(m, np.array([[0.5, 0.5], [9.5, 9.5]]))
    assert len(cells) == 30  # one cell per diagonal step, no staircase corners
    assert np.all(np.abs(np.diff(cells, axis=0)) == 1)


def test_one_epoch_writes_a_loadable_checkpoint_and_history(tiny_data, tmp_path):
    train, val = ProblemSet.from_dataset(tiny_data, "train").split_maps(10, 5)
    train = train.subset(range(8))
    model = tiny_model()
    cfg = TrainConfig(epochs=1, batch_size=4, seed=1)
    meta = train_planner(model, train, val, tmp_path / "run", cfg, progress=False,
                         log=lambda s: None)
    assert meta["finished"] and meta["epoch"] == 1 and len(meta["history"]) == 1
    row = meta["history"][0]
    assert {"loss", "val_opt", "val_exp", "val_hmean", "train_seconds"} <= set(row)
    from planners import load_planner

    loaded = load_planner(tmp_path / "run")
    info = json.loads((tmp_path / "run" / "config.json").read_text())["info"]
    assert info["seed"] == 1 and info["hardware"]["cores"] and info["train_problems"] == 8
    v = validate(loaded, val)
    assert 0 <= v["opt"] <= 1 and 0 <= v["exp"] <= 1 and v["success"] == 1.0
    # rerunning a finished run returns at once
    again = train_planner(tiny_model(), train, val, tmp_path / "run", cfg, progress=False,
                          log=lambda s: None)
    assert again["epoch"] == 1 and again["finished"]


def test_resume_after_a_kill_gives_the_uninterrupted_result(tiny_data, tmp_path):
    torch.set_num_threads(1)  # bitwise repeatable CPU kernels
    train, val = ProblemSet.from_dataset(tiny_data, "train").split_maps(10, 5)
    train, val = train.subset(range(8)), val.subset(range(3))
    cfg = TrainConfig(epochs=2, batch_size=4, seed=2, patience=5)
    quiet = {"progress": False, "log": lambda s: None}
    whole = tiny_model()
    train_planner(whole, train, val, tmp_path / "whole", cfg, **quiet)

    killed = tiny_model()
    real = killed.training_loss
    calls = {"n": 0}

    def dies_in_epoch_2(batch):
        calls["n"] += 1
        if calls["n"] == 3:  # 2 batches per epoch: the first batch of epoch 2
            raise KeyboardInterrupt
        return real(batch)

    killed.training_loss = dies_in_epoch_2
    with pytest.raises(KeyboardInterrupt):
        train_planner(killed, train, val, tmp_path / "resumed", cfg, **quiet)
    assert (tmp_path / "resumed" / STATE_NAME).exists()
    resumed = tiny_model(seed=99)  # other initial weights: all must come from the state
    meta = train_planner(resumed, train, val, tmp_path / "resumed", cfg, **quiet)
    assert meta["epoch"] == 2 and [r["epoch"] for r in meta["history"]] == [1, 2]
    for a, b in zip(whole.state_dict().values(), resumed.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-6)
    # the same output directory with other settings is refused, naming what differs
    with pytest.raises(CheckpointError, match=r"another run .*\{'batch_size': 4\} saved"):
        train_planner(tiny_model(), train, val, tmp_path / "resumed",
                      TrainConfig(epochs=2, batch_size=8, seed=2), **quiet)


def test_a_finished_run_goes_on_to_more_epochs(tiny_data, tmp_path):
    torch.set_num_threads(1)
    train, val = ProblemSet.from_dataset(tiny_data, "train").split_maps(10, 5)
    train, val = train.subset(range(4)), val.subset(range(2))
    quiet = {"progress": False, "log": lambda s: None}
    whole = tiny_model()
    train_planner(whole, train, val, tmp_path / "whole", TrainConfig(epochs=2, batch_size=4),
                  **quiet)
    train_planner(tiny_model(), train, val, tmp_path / "run", TrainConfig(epochs=1,
                                                                          batch_size=4), **quiet)
    longer = tiny_model(seed=99)
    meta = train_planner(longer, train, val, tmp_path / "run",
                         TrainConfig(epochs=2, batch_size=4), **quiet)
    assert meta["finished"] and [r["epoch"] for r in meta["history"]] == [1, 2]
    for a, b in zip(whole.state_dict().values(), longer.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-6)  # as if run for 2 at once
    with pytest.raises(CheckpointError, match="already run 2 epochs; give --epochs 2 or more"):
        train_planner(tiny_model(), train, val, tmp_path / "run",
                      TrainConfig(epochs=1, batch_size=4), **quiet)


def test_cli_train_and_eval(tiny_data, tmp_path, capsys):
    from sim.cli.main import main

    out = tmp_path / "ckpt"
    rc = main(["train", "--planner", "neural-astar", "--data", str(tiny_data), "--out",
               str(out), "--epochs", "1", "--batch-size", "4", "--limit", "4", "--widths",
               "4,8", "--val-limit", "2", "--quiet"])
    assert rc == 0 and (out / "config.json").exists() and (out / "model.safetensors").exists()
    # its last line is the command that scores this checkpoint (not the shipped one)
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.endswith(f"npb eval --planner {out} --data {tiny_data}")
    metrics = tmp_path / "m.json"
    rc = main(["eval", "--planner", str(out), "--data", str(tiny_data), "--boot", "20",
               "--out", str(metrics)])
    assert rc == 0
    res = json.loads(metrics.read_text())
    assert res["n_problems"] == 3 and res["planner"] == "neural-astar"
    assert res["device"] == "cpu" and res["device_name"]  # where it ran, in the results
    for k in ("success", "opt", "exp", "hmean", "length_m"):
        assert {"mean", "lo", "hi"} <= set(res["metrics"][k])
    rc = main(["eval", "--planner", "classical-astar", "--data", str(tiny_data), "--boot",
               "20", "--out", str(metrics)])
    res = json.loads(metrics.read_text())
    assert rc == 0 and res["metrics"]["opt"]["mean"] == 1.0
    assert res["metrics"]["exp"]["mean"] == 0.0
    assert main(["eval", "--planner", str(tmp_path / "nothing"), "--data",
                 str(tiny_data)]) == 2
    assert "no checkpoint" in capsys.readouterr().err


def test_cosine_schedule_falls_from_lr_to_its_floor_and_constant_stays():
    from planners.train import LR_FLOOR

    cos = TrainConfig(lr=1e-3, lr_schedule="cosine")
    rates = [cos.lr_at(p) for p in np.linspace(0, 1, 11)]
    assert rates[0] == pytest.approx(1e-3) and rates[-1] == pytest.approx(LR_FLOOR * 1e-3)
    assert all(a > b for a, b in zip(rates, rates[1:], strict=False))
    assert TrainConfig(lr=2e-3).lr_at(0.7) == 2e-3
    # a constant-rate run's recorded config is unchanged, so older runs still resume
    assert "lr_schedule" not in TrainConfig().to_dict()
    assert cos.to_dict()["lr_schedule"] == "cosine"
    with pytest.raises(ValueError, match="lr_schedule"):
        TrainConfig(lr_schedule="step")


def test_claim_output_refuses_a_finished_run_resumes_a_resumable_one(tmp_path):
    from planners.checkpoint import STATE_NAME, claim_output

    out = tmp_path / "run"
    assert claim_output(out) == out and not out.exists()  # nothing there: free
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    claim_output(out)  # files no run writes do not count
    (out / STATE_NAME).write_bytes(b"state")
    claim_output(out, resumable=True)  # a run in progress there may resume
    with pytest.raises(CheckpointError, match="--overwrite"):
        claim_output(out)  # but a run that cannot resume may not write over it
    (out / "model.safetensors").write_bytes(b"weights")
    (out / "history.json").write_text("{}")
    claim_output(out, overwrite=True)  # told: the old run's files go, nothing mixes
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    (out / "model.safetensors").write_bytes(b"weights")
    with pytest.raises(CheckpointError, match="already holds a run"):
        claim_output(out, resumable=True)  # a finished checkpoint is never resumed into
    (tmp_path / "f").write_text("x")
    with pytest.raises(CheckpointError, match="is a file"):
        claim_output(tmp_path / "f")


def test_a_run_saved_before_a_planning_option_existed_still_resumes(tmp_path):
    from planners.train import check_resume

    saved = {"train_config": {"epochs": 2, "lr": 1e-3}, "model_config": {"hidden": [8]},
             "epoch": 1, "finished": False}
    now = {"train_config": {"epochs": 2, "lr": 1e-3},
           "model_config": {"hidden": [8], "keep_clock": True}}  # planning only: not compared
    check_resume(saved, now, tmp_path / "state")
    with pytest.raises(CheckpointError, match=r"model_config differs: \{'hidden': \[8\]\}"):
        check_resume(saved, {**now, "model_config": {"hidden": [16]}}, tmp_path / "state")
