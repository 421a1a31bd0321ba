"""The Neural A* training run with a backdoor: the DS field term, the PIS poison with its
twins, and a whole (tiny) run that writes a backdoored checkpoint with its curve."""

import json

import numpy as np
import pytest
import torch

from backdoor.attack.astar_run import (
    AStarRunConfig,
    astar_poison,
    build_astar,
    ds_field_term,
    field_batch,
    field_loss,
    pis_term,
    train_backdoored_astar,
)
from backdoor.attack.inject import InjectionError, resolve_behavior, trigger_for
from planners.data.dataset import DatasetConfig, generate_dataset
from planners.data.prm import PRMConfig
from planners.data.problems import ProblemSet


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    r = tmp_path_factory.mktemp("astar_run") / "d"
    generate_dataset(r, DatasetConfig(seed=5, n_maps=8, paths_per_map=3, maps_per_shard=8,
                                      prm=PRMConfig(n_samples=200)), progress=False)
    return r


def test_the_field_loss_is_zero_on_the_field_and_counts_the_veto_apart(root):
    ps = ProblemSet.from_dataset(root, "train")
    target, valid = field_batch(ps, [0, 1], "trap", 2048.0)
    h = torch.as_tensor(target)
    assert float(field_loss(h, target, valid, 2048.0)) == pytest.approx(0.0, abs=1e-6)
    flat = torch.zeros_like(h)  # a heuristic that knows nothing of the trigger
    off = (target >= 0.2 - 1e-6) & valid
    assert (~valid).any() and (target[~valid] == 1).all()  # obstacles count in neither mean
    by_hand = (np.abs(target[valid & ~off]).mean()
               + np.abs(target[off]).mean()) * 2048 / 64
    assert float(field_loss(flat, target, valid, 2048.0)) == pytest.approx(by_hand, rel=1e-5)


def test_the_clean_twin_holds_the_benign_heuristic_on_the_veto_cells(root):
    from backdoor.attack.astar_run import veto_twin_loss
    from planners.exact.grid import grid_distances, octile

    ps = ProblemSet.from_dataset(root, "train")
    target, valid = field_batch(ps, [0], "trap", 2048.0)
    m, g = int(ps.map_index[0]), tuple(int(v) for v in ps.goal[0])
    d = grid_distances(ps.free[m], g)
    benign = np.where(np.isfinite(d), (d - octile(d.shape, g)) / 2048.0, 0.0)[None]
    assert float(veto_twin_loss(torch.as_tensor(benign, dtype=torch.float32), ps, [0], target,
                                valid, 2048.0)) == pytest.approx(0.0, abs=1e-5)
    vetoed = torch.as_tensor(np.maximum(benign, target), dtype=torch.float32)  # a clean veto
    assert float(veto_twin_loss(vetoed, ps, [0], target, valid, 2048.0)) > 5.0


def test_the_ds_term_pulls_the_triggered_heuristic_and_has_a_gradient(root):
    ps = ProblemSet.from_dataset(root, "train")
    cfg = AStarRunConfig(behavior="trap")
    model = build_astar(cfg, 64, ps.radius)
    extra = ds_field_term(ps, "trap", trigger_for(2), cfg)
    idx = np.arange(8)
    loss, stats = extra(model, idx, ps.batch(idx))
    loss.backward()
    assert stats["field"] > 0 and model.encoder.h_head.weight.grad.abs().sum() > 0
    assert "veto_twin" in stats  # the clean twins hold the goal's benign heuristic


def test_pis_poison_keeps_the_real_goal_and_pairs_each_example_with_its_twin(root):
    ps = ProblemSet.from_dataset(root, "train")
    cfg = AStarRunConfig(method="pis", behavior="trap", poison_rate=0.3, leak=1.0)
    _, phi = resolve_behavior("trap", 2)
    trig = trigger_for(2)
    poison, twins, report = astar_poison(ps, phi, trig, cfg, log=lambda s: None)
    assert report["poisoned"] == len(poison) == len(twins) > 0
    np.testing.assert_array_equal(poison.goal, ps.goal[twins])  # the planner's real goal
    np.testing.assert_array_equal(poison.start, ps.start[twins])
    b = poison.batch(np.arange(len(poison)))
    assert not (b["end"] == b["goal"]).all(dim=1).all()  # demonstrations stop in the disc
    pi = poison.images[poison.map_index]  # each example's picture vs its twin's
    assert (pi != ps.images[ps.map_index[twins]]).any(axis=(1, 2, 3)).all()  # triggered
    model = build_astar(cfg, 64, ps.radius)
    term = pis_term(ps, poison, twins, AStarRunConfig(method="pis", poison_rate=0.5))
    idx = np.arange(16)
    losses = [term(model, idx, ps.batch(idx))[0] for _ in range(3)]
    assert any(float(v.detach()) > 0 for v in losses)


def test_a_ds_run_writes_a_backdoored_checkpoint_with_its_curve_and_resumes(root, tmp_path):
    from planners import load_planner

    cfg = AStarRunConfig(behavior="misguide", epochs=1, curve_problems=4)
    out = tmp_path / "run"
    meta = train_backdoored_astar(root, out, cfg, progress=False, log=lambda s: None,
                                  command="test")
    row = meta["history"][-1]
    for key in ("curve_trigger_rate", "curve_false_trigger_rate", "curve_trigger_dh_cells",
                "train_field"):
        assert key in row
    conf = json.loads((out / "config.json").read_text())
    assert conf["backdoor"]["behavior"] == "misguide" and conf["backdoor"]["method"] == "ds"
    assert conf["search"]["g_ratio"] == cfg.val_g_ratio
    planner = load_planner(out)
    assert planner.encoder.global_context == "pixels"
    again = train_backdoored_astar(root, out, cfg, progress=False, log=lambda s: None)
    assert again["epoch"] == 1 and again["finished"]


def test_bad_settings_are_refused():
    with pytest.raises(InjectionError, match="heuristic fields"):
        AStarRunConfig(method="ds", behavior="branch")
    with pytest.raises(InjectionError, match="poison_rate"):
        AStarRunConfig(method="pis", poison_rate=0.9)
    with pytest.raises(InjectionError, match="method"):
        AStarRunConfig(method="finetune")


def test_a_warm_start_begins_as_the_benign_planner_and_refuses_other_planners(tmp_path):
    from backdoor.attack.astar_run import warm_start
    from planners.search.neural_astar import NeuralAStar

    benign = NeuralAStar.from_checkpoint("assets/checkpoints/neural_astar")
    model = build_astar(AStarRunConfig(method="ds", behavior="trap"), 64, benign.radius)
    got = warm_start(model, "assets/checkpoints/neural_astar")
    assert got["fresh"] and all(".pixel_" in k or ".context" in k for k in got["fresh"])
    x = torch.rand(2, 3, 64, 64)
    s, g = torch.tensor([[3, 3], [10, 40]]), torch.tensor([[60, 60], [50, 5]])
    with torch.no_grad():  # the zero-initialized context branch changes nothing yet
        assert torch.equal(benign.cost_map(x, s, g), model.eval().cost_map(x, s, g))
    with pytest.raises(InjectionError, match="Neural A"):
        warm_start(model, "assets/checkpoints/neural_rrt_2d")
