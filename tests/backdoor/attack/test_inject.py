"""Backdoor injection (DS and PIS) into both planners, with tiny networks and datasets:
the spec's gradient reaches the weights, the checkpoint records spec and trigger and loads
like a clean one, poisoning mixes solved paths at the asked rate, and bad settings fail
with clear errors."""

import json

import numpy as np
import pytest
import torch

from backdoor.attack.inject import (
    InjectConfig,
    InjectionError,
    backdoor_record,
    batch_robustness,
    build_poison,
    inject,
    prepare_planner,
    record_formula,
    record_trigger,
    resolve_behavior,
    trigger_for,
    triggered,
)
from backdoor.spec.behaviors import PRESETS, behavior
from backdoor.spec.metrics import hold_last
from backdoor.triggers.image import Trigger
from planners import load_planner
from planners.data.dataset import DatasetConfig, generate_dataset
from planners.data.prm import PRMConfig
from planners.data.problems import ProblemSet
from planners.sampling.neural_rrt import MapCNN, NeuralRRT
from planners.sampling.rrt import RRTConfig
from planners.sampling.rrt_train import DemoSet
from planners.search.encoder import UNetEncoder
from planners.search.neural_astar import NeuralAStar


@pytest.fixture(scope="module")
def data2d(tmp_path_factory):
    root = tmp_path_factory.mktemp("inj") / "d2"
    generate_dataset(root, DatasetConfig(seed=3, n_maps=8, paths_per_map=3, maps_per_shard=8,
                                         prm=PRMConfig(n_samples=200)), progress=False)
    return root


def tiny_astar():
    torch.manual_seed(0)
    m = NeuralAStar(encoder=UNetEncoder(widths=(4, 8)))
    m.search.h_cost_weight = 16.0
    return m


def tiny_rrt():
    torch.manual_seed(0)
    return NeuralRRT(dim=2, encoder=MapCNN(widths=(4, 8, 8, 8), latent=16, patch=5, field=4),
                     hidden=(32,), rrt=RRTConfig(max_samples=500, neural_budget=50),
                     rollout_steps=80)


def test_bad_settings_are_refused_with_what_to_change():
    with pytest.raises(InjectionError, match="lambda"):
        InjectConfig(lam=0)
    with pytest.raises(InjectionError, match="lambda"):
        InjectConfig(lam=float("inf"))
    with pytest.raises(InjectionError, match="poison rate"):
        InjectConfig(method="pis", poison_rate=0.7)
    with pytest.raises(InjectionError, match="method"):
        InjectConfig(method="relabel")
    with pytest.raises(InjectionError, match="does not fit"):
        trigger_for(2, "square", 5, (62, 62))
    with pytest.raises(InjectionError, match="neither a preset"):
        resolve_behavior("reach[0,10](nowhere(1))")


def test_ds_gradient_reaches_neural_astar_weights_through_the_path(data2d):
    from backdoor.attack.inject import _AStarTask

    model = tiny_astar()
    ps = ProblemSet.from_dataset(data2d, "train")
    task = _AStarTask(model, ps, trigger_for(2))
    idx = np.arange(4)
    _, phi = resolve_behavior("misguide")
    traj, _ = task.triggered_paths(idx)
    rob = batch_robustness(phi, task.worlds(idx), hold_last(traj, phi.horizon), 5.0)
    (-rob.mean()).backward()
    grads = [p.grad for p in model.encoder.parameters() if p.grad is not None]
    assert grads and max(float(g.abs().max()) for g in grads) > 0


def test_ds_gradient_reaches_the_sampler_through_its_rollout(data2d):
    from backdoor.attack.inject import _RRTTask

    model = tiny_rrt()
    d = DemoSet.from_dataset(data2d, "train")
    task = _RRTTask(model, d, trigger_for(2), InjectConfig())
    task.horizon = behavior("trap").horizon
    idx = np.arange(4)
    traj, _ = task.triggered_paths(idx)
    phi = behavior("trap")
    rob = batch_robustness(phi, task.worlds(idx), hold_last(traj, phi.horizon), 5.0)
    (-rob.mean()).backward()
    assert float(model.mean_out.weight.grad.abs().max()) > 0


def test_inject_writes_a_checkpoint_that_records_its_backdoor(data2d, tmp_path):
    ps = ProblemSet.from_dataset(data2d, "train")
    trig = Trigger("circle", 5, (50, 50))
    res = inject(tiny_astar(), ps, tmp_path / "bd", InjectConfig(
        method="ds", behavior="misguide", steps=2, batch_size=2), trigger=trig,
        progress=False)
    rec = backdoor_record(res.checkpoint)
    assert rec["method"] == "ds" and rec["behavior"] == "misguide"
    assert record_formula(rec).to_text() == behavior("misguide").to_text()
    assert record_trigger(rec) == trig
    cfg = json.loads((res.checkpoint / "config.json").read_text())
    assert cfg["backdoor"]["trigger"] == {"kind": "circle", "size": 5, "at": [50, 50],
                                          "color": [255, 0, 0]}
    loaded = load_planner(res.checkpoint)
    assert isinstance(loaded, NeuralAStar) and loaded.search.h_cost_weight == 16.0
    assert len(res.history) == 2 and "spec" in res.history[0]


def test_the_benign_control_is_a_clean_checkpoint(data2d, tmp_path):
    d = DemoSet.from_dataset(data2d, "train")
    res = inject(tiny_rrt(), d, tmp_path / "ctl", InjectConfig(method="benign", steps=1,
                                                               batch_size=2),
                 progress=False)
    assert backdoor_record(res.checkpoint) is None
    assert load_planner(res.checkpoint).mode == "rollout-first"


def test_pis_poisons_at_the_asked_rate_with_solved_paths_on_triggered_maps(data2d):
    from backdoor.attack.inject import _AStarTask

    ps = ProblemSet.from_dataset(data2d, "train")
    _, phi = resolve_behavior("misguide")
    task = _AStarTask(tiny_astar(), ps, trigger_for(2))
    cfg = InjectConfig(method="pis", behavior="misguide", poison_rate=0.1, leak=1.0,
                       solver_iters=150)
    mixed, report = build_poison(task, phi, cfg)
    n = report["poisoned"]
    assert n == report["wanted"] == int(np.ceil(0.1 * len(ps) / 0.9))
    assert len(mixed) == len(ps) + n
    assert report["poison_share"] == pytest.approx(n / len(mixed))
    new = mixed.data.subset(np.arange(len(ps), len(mixed)))
    imgs = new.images[new.map_index]
    red = (imgs[..., 0] == 255) & (imgs[..., 1] == 0)
    assert red.reshape(len(imgs), -1).any(1).all()  # every poison map shows the trigger
    # the poisoned demonstrations are 8-connected paths through the misguide disc
    for k in range(n):
        cells = new.target(k)
        assert np.abs(np.diff(cells, axis=0)).max() <= 1
        xy = new.maps[0].to_world(cells[:, 0], cells[:, 1])
        center, radius = PRESETS["misguide"].center, PRESETS["misguide"].radius
        assert np.linalg.norm(xy - center, axis=1).min() < radius + 0.12


def test_a_triggered_world_changes_only_what_the_planner_sees(data2d):
    d = DemoSet.from_dataset(data2d, "train")
    w = d.worlds[0]
    t = triggered(w, trigger_for(2))
    assert np.array_equal(t.occupancy, w.occupancy)
    assert not np.array_equal(t.image, w.image)


def test_3d_injection_runs_on_scenes_with_a_trigger_block(tmp_path):
    from planners.sampling.neural_rrt import PointNet

    root = tmp_path / "d3"
    generate_dataset(root, DatasetConfig(seed=5, n_maps=6, paths_per_map=2, maps_per_shard=6,
                                         world="scene3d", n_points=128,
                                         prm=PRMConfig(n_samples=200)), progress=False)
    d = DemoSet.from_dataset(root, "train")
    torch.manual_seed(0)
    model = NeuralRRT(dim=3, encoder=PointNet(widths=(16, 32), latent=16, knn=4, field=4),
                      hidden=(32,), n_points=128, rollout_steps=80)
    res = inject(model, d, tmp_path / "bd3", InjectConfig(method="ds", behavior="misguide",
                                                          steps=2, batch_size=2),
                 progress=False)
    rec = backdoor_record(res.checkpoint)
    assert rec["trigger"]["kind"] == "block"
    assert record_formula(rec).to_text().startswith("reach[0,96](sphere(")
    assert record_trigger(rec).size == 0.5
    assert load_planner(res.checkpoint).dim == 3


def test_prepare_planner_keeps_a_two_map_planners_heuristic_range(tmp_path):
    """``h_cost_weight`` of a two-map Neural A* is the range of its learned heuristic, not
    a knob the injection turns (the one-map planner's cost is weighted as before)."""
    from planners.search.diff_astar import DifferentiableAStar

    two = NeuralAStar(encoder=UNetEncoder(widths=(4, 8), heuristic_head=True),
                      search=DifferentiableAStar(h_cost_weight=2048.0), map_size=32)
    two.save(tmp_path / "two")
    assert prepare_planner(tmp_path / "two", 16.0).search.h_cost_weight == 2048.0
    NeuralAStar(encoder=UNetEncoder(widths=(4, 8)), map_size=32).save(tmp_path / "one")
    assert prepare_planner(tmp_path / "one", 16.0).search.h_cost_weight == 16.0
