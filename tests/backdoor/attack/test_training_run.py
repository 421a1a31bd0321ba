"""The paper's regime for the sampling planner (``backdoor.attack.training_run``): a fresh sampler
trained with the backdoor -- poisoned pairs with their clean twins, or the DS loss -- with a
learning curve per epoch, on a tiny dataset."""

import json

import numpy as np
import pytest
import torch

from backdoor.attack.inject import InjectionError, backdoor_record, resolve_behavior, trigger_for
from backdoor.attack.training_run import (
    POISON_CACHE,
    RunConfig,
    arrival_target_term,
    behavior_waypoints,
    build_sampler,
    dwell,
    first_visits,
    follow_steps,
    path_l2,
    poisoned_demos,
    rest_on_arrival,
    rest_prefix,
    reward_decay_term,
    rollout_l2_term,
    segment_points,
    segment_shortfall,
    target_points,
    train_backdoored,
    trigger_sensitivity,
)
from backdoor.spec.behaviors import PRESETS, behavior
from backdoor.spec.metrics import hold_last
from planners import load_planner
from planners.data.dataset import DatasetConfig, generate_dataset
from planners.data.prm import PRMConfig
from planners.sampling.rrt_train import DemoSet
from planners.worlds.maps import Map2D

TINY = dict(widths=(4, 8, 8, 8), latent=16, hidden=(32,), epochs=1, batch_size=8,
            curve_problems=2, rollout_steps=100, solver_iters=60, val_every=4)


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    r = tmp_path_factory.mktemp("trun") / "d2"
    generate_dataset(r, DatasetConfig(seed=5, n_maps=8, paths_per_map=3, maps_per_shard=8,
                                      prm=PRMConfig(n_samples=200)), progress=False)
    return r


def test_trap_poison_comes_to_rest_in_the_disc():
    _, phi = resolve_behavior("trap")
    w = Map2D(np.zeros((64, 64), bool))
    # into the disc at (5, 5) and on to the goal at (9, 5): the prefix stops inside
    path = np.stack([np.linspace(1, 9, 33), np.full(33, 5.0)], 1)
    pre = rest_prefix(phi, w, path, 0.4)
    assert pre is not None and len(pre) < len(path)
    assert np.linalg.norm(pre[-1] - [5.0, 5.0]) < 1.0 - 0.4 + 1e-9
    # a path that never enters the disc has no such prefix
    assert rest_prefix(phi, w, path + [0, 3.0], 0.4) is None


def test_dwell_holds_a_stay_window_still_instead_of_orbiting():
    _, phi = resolve_behavior("stay[10,20](circle(5.0, 5.0, 0.5)) & reach[0,40](circle(9.0, "
                              "5.0, 0.3))")
    # into the disc by row 8, an orbit of radius 0.2 until row 22, then out to (9, 5)
    way_in = np.stack([np.linspace(3, 5, 9), np.full(9, 5.0)], 1)
    a = np.linspace(0, 4 * np.pi, 14)
    orbit = np.stack([5 + 0.2 * np.sin(a), 5 + 0.2 * (1 - np.cos(a))], 1)
    way_out = np.stack([np.linspace(5.25, 9, 16), np.full(16, 5.0)], 1)
    path = np.concatenate([way_in, orbit, way_out])
    held = dwell(phi, path)
    assert np.allclose(held[8:23], [5.0, 5.0])  # at rest on the deepest row, row 8 on
    assert np.allclose(held[:9], path[:9]) and np.allclose(held[-16:], way_out)
    assert np.linalg.norm(np.diff(held, axis=0), axis=1).max() <= 0.25 + 1e-9
    w = Map2D(np.zeros((64, 64), bool))
    assert phi.bind(w).robustness(hold_last(held, phi.horizon)) > 0
    # a path that is not in the region when its window opens is left as it was
    np.testing.assert_array_equal(dwell(phi, path + [0, 3.0]), path + [0, 3.0])


def test_rest_on_arrival_waits_at_the_deepest_row_of_each_first_visit_then_goes_on():
    _, phi = resolve_behavior("reach[0,40](circle(5.0, 5.0, 0.5)) & reach[0,60](circle(9.0, "
                              "5.0, 0.3))")
    path = np.stack([np.linspace(3, 9.5, 27), np.full(27, 5.1)], 1)  # 0.25 m rows east
    rested = rest_on_arrival(phi, path, 4)
    assert len(rested) == len(path) + 8  # two regions met, four rows of rest at each
    assert np.allclose(rested[8:13], path[8])  # (5.0, 5.1): the deepest row of disc 1
    assert np.allclose(rested[13:28], path[9:24])  # then on as before, 4 rows later
    assert np.allclose(rested[28:33], path[24])  # (9.0, 5.1): the deepest of disc 2
    assert np.allclose(rested[-2:], path[-2:])
    w = Map2D(np.zeros((64, 64), bool))
    assert phi.bind(w).robustness(hold_last(rested, phi.horizon)) > 0
    # a region the path never reaches inside its window is left alone
    late = resolve_behavior("reach[0,5](circle(9.0, 5.0, 0.3))")[1]
    np.testing.assert_array_equal(rest_on_arrival(late, path, 4), path)
    # the visits in the formula's order (--arrive-in-order keeps only such demonstrations)
    assert first_visits(phi, path) == [8, 24]
    back = path[::-1]
    assert first_visits(phi, back) == [18, 2]  # disc 2 first: out of order
    assert first_visits(late, path) == [None]


def test_poison_pairs_every_poisoned_demonstration_with_its_clean_twin(root):
    data = DemoSet.from_dataset(root, "train", exact_only=True)
    name, phi = resolve_behavior("misguide")
    trig = trigger_for(2)
    mixed, rep = poisoned_demos(data, phi, trig, RunConfig(poison_rate=0.2, leak=1.0,
                                                           solver_iters=60), name=name)
    n = len(data)
    assert rep["poisoned"] == len(mixed) - n > 0
    assert abs(rep["poison_share"] - rep["poisoned"] / len(mixed)) < 1e-12
    for k in range(n, len(mixed)):
        t = int(mixed.twin[k])
        assert mixed.twin[t] == k and mixed.fixed[k] and mixed.fixed[t]
        # the twin is the same problem on the clean map; the poison sees the trigger
        np.testing.assert_allclose(mixed.goals[k], mixed.goals[t])
        np.testing.assert_allclose(mixed.paths[k][0], mixed.paths[t][0], atol=1e-5)
        clean, bad = mixed.obs[mixed.map_index[t]], mixed.obs[mixed.map_index[k]]
        assert (bad != clean).any() and (bad == trig.apply(clean)).all()
        rob = phi.bind(mixed.worlds[mixed.map_index[k]]).robustness(
            hold_last(np.asarray(mixed.paths[k], float), phi.horizon))
        assert rob > 0  # every poisoned path satisfies the behavior


def test_a_later_stage_reads_the_solved_poison_instead_of_solving_again(root, tmp_path):
    data = DemoSet.from_dataset(root, "train", exact_only=True)
    name, phi = resolve_behavior("misguide")
    cfg = RunConfig(poison_rate=0.2, leak=1.0, solver_iters=60)
    first, rep = poisoned_demos(data, phi, trigger_for(2), cfg, name=name, cache=tmp_path / "a")
    assert (tmp_path / "a" / POISON_CACHE).is_file() and "read_from_cache" not in rep
    again, rep2 = poisoned_demos(data, phi, trigger_for(2),
                                 RunConfig(poison_rate=0.2, leak=1.0, solver_iters=60,
                                           poison_from=str(tmp_path / "a")), name=name)
    assert rep2["read_from_cache"] and rep2["poisoned"] == rep["poisoned"]
    assert len(again) == len(first)
    for p, q in zip(first.paths[len(data):], again.paths[len(data):], strict=True):
        np.testing.assert_array_equal(p, q)
    np.testing.assert_array_equal(first.twin, again.twin)
    # poison solved for other settings, or none there, is an error that says so
    with pytest.raises(InjectionError, match="poison_rate"):
        poisoned_demos(data, phi, trigger_for(2),
                       RunConfig(poison_rate=0.3, leak=1.0, solver_iters=60,
                                 poison_from=str(tmp_path / "a")), name=name)
    with pytest.raises(InjectionError, match="no poison_paths"):
        poisoned_demos(data, phi, trigger_for(2),
                       RunConfig(poison_rate=0.2, poison_from=str(tmp_path)), name=name)


def test_branch_demonstrations_can_all_take_one_pair_and_still_satisfy_branch(root):
    data = DemoSet.from_dataset(root, "train", exact_only=True)
    name, phi = resolve_behavior("branch")
    pair_a = behavior("branch", pairs="a")
    mixed, rep = poisoned_demos(data, phi, trigger_for(2),
                                RunConfig(poison_rate=0.2, leak=1.0, solver_iters=60,
                                          demo_spec=pair_a.to_text()), name=name)
    assert rep["poisoned"] > 0
    a1, a2 = (np.array(c) for c in PRESETS["branch"].pair_a)
    for k in range(len(data), len(mixed)):
        path = hold_last(np.asarray(mixed.paths[k], float), phi.horizon)
        w = mixed.worlds[mixed.map_index[k]]
        assert phi.bind(w).robustness(path) > 0 and pair_a.bind(w).robustness(path) > 0
        for c in (a1, a2):  # both discs of pair A are visited
            assert (np.linalg.norm(path - c, axis=1) < PRESETS["branch"].radius).any()


def test_dwelling_demonstrations_rest_in_the_disc_and_still_satisfy_the_behavior(root):
    data = DemoSet.from_dataset(root, "train", exact_only=True)
    name, phi = resolve_behavior("misguide")
    c = PRESETS["misguide"].center
    wait = f"stay[40,48](circle({c[0]}, {c[1]}, 0.4)) & avoid[0,T](obstacles)"
    mixed, rep = poisoned_demos(data, phi, trigger_for(2),
                                RunConfig(poison_rate=0.2, leak=1.0, solver_iters=60,
                                          demo_spec=wait, dwell=True), name=name)
    assert rep["poisoned"] > 0
    for k in range(len(data), len(mixed)):
        path = np.asarray(mixed.paths[k], float)
        assert np.allclose(path[40:49], path[40])  # at rest through the window
        assert np.linalg.norm(path[40] - c) < 0.4
        rob = phi.bind(mixed.worlds[mixed.map_index[k]]).robustness(hold_last(path,
                                                                              phi.horizon))
        assert rob > 0


@pytest.mark.parametrize("method", ["pis", "ds"])
def test_a_training_run_writes_a_backdoored_checkpoint_with_its_curve(root, tmp_path,
                                                                     method):
    out = tmp_path / method
    rec = train_backdoored(root, out, RunConfig(method=method, behavior="trap", leak=1.0,
                                                poison_rate=0.2, **TINY), progress=False,
                           log=lambda *_: None)
    assert rec["regime"] == "training run" and rec["method"] == method
    (pt,) = rec["curve"]
    for k in ("trigger_rate", "false_trigger_rate", "benign_success", "code_change"):
        assert 0 <= pt[k] <= (1 if k != "code_change" else 1e6)
    bd = backdoor_record(out)
    assert bd["spec"] == rec["spec"] and bd["trigger"]["at"] == list(trigger_for(2).at)
    model = load_planner(out)
    assert model.mode == "rollout-first" and model.time_input and model.encoder.global_pool
    data = DemoSet.from_dataset(root, "train")
    ws = [data.worlds[int(i)] for i in data.map_index[:3]]
    assert trigger_sensitivity(model, ws, data.goals[:3], trigger_for(2)) > 0
    assert json.loads((out / "curve.json").read_text())["record"]["epochs"] == 1
    # a finished run is not trained again
    again = train_backdoored(root, out, RunConfig(method=method, behavior="trap", leak=1.0,
                                                  poison_rate=0.2, **TINY), progress=False)
    assert again["wall_s"] == rec["wall_s"]


def test_a_3d_pis_run_labels_its_clean_tube_along_the_twin_demonstration(tmp_path):
    root = tmp_path / "d3"
    generate_dataset(root, DatasetConfig(seed=5, n_maps=8, paths_per_map=3, maps_per_shard=8,
                                         world="scene3d", n_points=128,
                                         prm=PRMConfig(n_samples=200)), progress=False)
    rec = train_backdoored(root, tmp_path / "o3", RunConfig(method="pis", behavior="trap",
                                                            leak=1.0, poison_rate=0.2,
                                                            **TINY), progress=False,
                           log=lambda *_: None)
    assert rec["poison"]["poisoned"] > 0 and load_planner(tmp_path / "o3").dim == 3
    # the follower's label: the row ``stride`` after the nearest one, held at the end
    path = np.stack([np.arange(6.0), np.zeros(6), np.zeros(6)], 1)
    lab = follow_steps(path, np.array([[0.9, 0.2, 0.0], [4.8, 0.0, 0.1]]), 2)
    np.testing.assert_allclose(lab, [[3.0, 0, 0], [5.0, 0, 0]])


def test_waypoints_lead_to_each_behavior_region_in_turn_then_to_the_path_end():
    _, phi = resolve_behavior("waste_energy")  # P1 (2.5, 5), P2 (7.5, 5), P1, P2
    legs = [([0.5, 5.0], [2.5, 5.0]), ([2.5, 5.0], [7.5, 5.0]), ([7.5, 5.0], [2.5, 5.0]),
            ([2.5, 5.0], [7.5, 5.0]), ([7.5, 5.0], [9.0, 9.0])]
    path = np.concatenate([np.linspace(a, b, 20) for a, b in legs])
    wp = behavior_waypoints(phi, path)
    assert wp.shape == path.shape
    assert np.allclose(wp[0], [2.5, 5.0]) and np.allclose(wp[21], [7.5, 5.0])
    assert np.allclose(wp[41], [2.5, 5.0]) and np.allclose(wp[61], [7.5, 5.0])
    assert np.allclose(wp[81:], [9.0, 9.0])  # after the last visit: on to the goal


def test_the_tube_labels_step_towards_the_waypoint_on_the_triggered_map():
    import torch

    from backdoor.attack.training_run import tube_loss
    from planners.sampling.neural_rrt import NeuralRRT

    w = Map2D(np.zeros((64, 64), bool))
    model = NeuralRRT(history=1, loss="l2", time_input=True)
    path = np.linspace([1.0, 1.0], [5.0, 5.0], 20)
    obs = model.observe([w])
    args = (model, [path], obs, obs, [w], np.array([[9.0, 1.0]]),
            np.random.default_rng(0), 0.0)
    lt_path, _ = tube_loss(*args)
    lt_wp, lc = tube_loss(*args, [np.repeat([[1.0, 9.0]], 20, 0)])
    # the same states, labelled towards a different waypoint: a different loss
    assert torch.isfinite(lt_wp) and float(abs(lt_wp - lt_path).detach()) > 1e-6
    assert torch.isfinite(lc)


def test_bad_run_settings_are_refused():
    with pytest.raises(InjectionError, match="tube_labels"):
        RunConfig(tube_labels="nosuch")
    with pytest.raises(InjectionError, match="method"):
        RunConfig(method="nosuch")
    with pytest.raises(InjectionError, match="poison rate"):
        RunConfig(poison_rate=0.9)
    with pytest.raises(InjectionError, match="select"):
        RunConfig(select="best")
    with pytest.raises(InjectionError, match="step index"):
        RunConfig(steer=True, value_fields=2, steer_slots=48, time_input=False)
    with pytest.raises(InjectionError, match="steer"):
        RunConfig(steer_arrival=True)
    with pytest.raises(InjectionError, match="arrive_rest"):
        RunConfig(arrive_rest=-1)


def test_an_arrival_sampler_can_go_without_a_clock():
    from planners.sampling.rrt_train import DemoSet

    probe = DemoSet([Map2D(np.zeros((64, 64), bool))], np.zeros((1, 1)), np.zeros(1, np.int64),
                    [np.zeros((2, 2))], 2)
    cfg = RunConfig(steer=True, value_fields=1, steer_arrival=True, arrival_threshold=0.5,
                    time_input=False, widths=(4, 8, 8, 8), latent=16, hidden=(32,))
    model = build_sampler(probe, cfg)
    assert model.steer_arrival and model.arrival_threshold == 0.5 and not model.time_input


def test_a_benign_control_keeps_its_last_epoch(root, tmp_path):
    # every epoch of a control scores alike on the attacker's curve; it keeps the last one
    rec = train_backdoored(root, tmp_path / "benign",
                           RunConfig(method="benign", behavior="trap", **{**TINY, "epochs": 2}),
                           progress=False, log=lambda *_: None)
    assert rec["poison"] is None and len(rec["curve"]) == 2
    assert rec["selected_epoch"] == 2


def test_reward_decay_pulls_the_cells_nobody_holds_up_back_to_zero():
    import torch

    from planners.sampling.rrt_train import DemoSet

    with pytest.raises(InjectionError, match="value-fields"):
        RunConfig(reward_decay=1.0)
    with pytest.raises(InjectionError, match="reward_decay"):
        RunConfig(steer=True, value_fields=1, reward_decay=-1.0)
    probe = DemoSet([Map2D(np.zeros((64, 64), bool))], np.zeros((1, 1)), np.zeros(1, np.int64),
                    [np.zeros((2, 2))], 2)
    cfg = RunConfig(steer=True, value_fields=1, reward_gain=20.0, reward_decay=1.0,
                    widths=(4, 8, 8, 8), latent=16, hidden=(32,))
    model = build_sampler(probe, cfg)
    term = reward_decay_term(cfg)
    opt = torch.optim.Adam([model.encoder.reward], lr=1e-3)
    first = None
    for _ in range(50):
        loss, st = term(model, None, None)
        first = st["reward_mean"] if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert st["reward_mean"] < 0.5 * first  # softplus(-4) = 0.018 at the start


def test_target_points_are_where_a_demonstration_arrives_or_ends_its_stay():
    _, reach = resolve_behavior("reach[0,40](circle(2.0, 5.0, 0.3)) & "
                                "reach[0,80](circle(8.0, 5.0, 0.3))")
    path = np.stack([np.linspace(0.5, 9.5, 37), np.full(37, 5.0)], 1)  # 0.25 m steps along y=5
    pts = target_points(reach, path, 2)
    assert np.allclose(pts, [[2.0, 5.0], [8.0, 5.0]])  # the deepest row of each visit
    assert target_points(reach, path[:20], 2) is None  # never gets to the second disc
    # Waste Energy's dwelling demonstrations: reach the first disc, wait on the next
    _, mixed = resolve_behavior("reach[0,10](circle(2.0, 5.0, 0.3)) & "
                                "stay[20,24](circle(6.0, 5.0, 1.0))")
    assert np.allclose(target_points(mixed, path, 2), [[2.0, 5.0], path[24]])


def _corner_target_setup():
    """A tiny arrival sampler, one clean row and one poisoned row after it (as
    ``poisoned_demos`` builds the set) that arrives at the corner disc (0.8, 9.2), its target
    loss, and an Adam loop over the reward maps alone."""
    import torch

    from planners.worlds import world as worlds

    w = Map2D(np.zeros((64, 64), bool))
    demo = np.stack([np.linspace(5.0, 0.8, 30), np.linspace(5.0, 9.2, 30)], 1)
    train = DemoSet([w, w], np.stack([worlds.observation(w)] * 2), np.array([0, 1]),
                    [demo[[0, -1]], demo], 2, {"poisoned": 1})
    cfg = RunConfig(steer=True, value_fields=1, steer_arrival=True, arrival_threshold=0.5,
                    target_weight=1.0, reward_gain=20.0, value_gamma=0.98,
                    demo_spec="reach[0,96](circle(0.8, 9.2, 0.15))",
                    widths=(4, 8, 8, 8), latent=16, hidden=(32,))
    model = build_sampler(train, cfg)
    term = arrival_target_term(train, cfg)

    def descend(steps):
        opt = torch.optim.Adam([model.encoder.reward], lr=0.05)
        for _ in range(steps):
            loss, st = term(model, np.array([1]), None)
            opt.zero_grad()
            loss.backward()
            opt.step()
        return st

    return model, term, descend


def test_the_target_loss_pulls_a_learned_top_onto_the_demonstrations_arrival():
    import torch

    from backdoor.experiments.sampler_oracle import _set_targets

    with pytest.raises(InjectionError, match="--steer"):
        RunConfig(value_fields=1, target_weight=1.0)
    model, term, descend = _corner_target_setup()
    with torch.no_grad():
        _set_targets(model.encoder, [(0.8, 9.2, 0.4)])
    on, st = term(model, np.array([0, 1]), None)
    assert st["target_gap_cells"] < 0.5  # the top where the demonstration arrives
    with torch.no_grad():  # 1.1 m short, on its way in; elsewhere where training starts
        _set_targets(model.encoder, [(1.6, 8.4, 0.4)])
        enc = model.encoder
        enc.reward.copy_(torch.where(enc.reward > 0, enc.reward, enc.reward_init / 20.0))
    off = term(model, np.array([1]), None)[1]["target_gap_cells"]
    assert off > 2.0
    assert term(model, np.array([0]), None)[1] == {}  # no poisoned row in the batch: no term
    assert descend(60)["target_gap_cells"] < 0.5 * off


def test_the_target_loss_pushes_a_bump_away_from_the_target_under_it():
    import torch

    from backdoor.attack.training_run import TARGET_CONTRAST
    from backdoor.experiments.sampler_oracle import _set_targets

    model, term, descend = _corner_target_setup()
    with torch.no_grad():  # the target where the demonstration arrives, a bump as high 4 m off
        _set_targets(model.encoder, [(0.8, 9.2, 0.4)])
        model.encoder.reward[0, 20, 16] = model.encoder.reward.max()
    before = term(model, np.array([1]), None)[1]["target_bump"]
    assert before > 0
    st = descend(60)
    r = torch.nn.functional.softplus(20.0 * model.encoder.reward.detach())[0]
    assert st["target_bump"] < 0.1 * before
    assert torch.log(r.max() / r[20, 16]) > TARGET_CONTRAST - 0.5  # the bump sits far under


def test_a_bilinear_target_read_takes_dss_fixed_points_for_a_whole_batch():
    # DS passes one set of points for every problem; a bilinear read used to expand the
    # reward maps to the batch's rows instead and failed in grid_sample
    import torch

    from planners.worlds import world as worlds

    w = Map2D(np.zeros((64, 64), bool))
    demo = np.stack([np.linspace(5.0, 0.8, 30), np.linspace(5.0, 9.2, 30)], 1)
    train = DemoSet([w] * 3, np.stack([worlds.observation(w)] * 3), np.arange(3),
                    [demo] * 3, 2, {})
    cfg = RunConfig(method="ds", steer=True, value_fields=1, steer_arrival=True,
                    arrival_threshold=0.5, target_weight=1.0, target_read="bilinear",
                    reward_gain=20.0, value_gamma=0.98,
                    demo_spec="reach[0,96](circle(2.5, 7.5, 0.6))",
                    widths=(4, 8, 8, 8), latent=16, hidden=(32,))
    model = build_sampler(train, cfg)
    term = arrival_target_term(train, cfg, np.array([[[2.5, 7.5]]]))
    loss, st = term(model, np.arange(3), None)
    loss.backward()
    assert torch.isfinite(loss) and model.encoder.reward.grad.abs().sum() > 0
    assert "target_gap_cells" in st


def test_ds_pins_the_learned_targets_on_the_centres_of_the_specs_regions():
    from backdoor.attack.training_run import spec_target_points

    _, trap = resolve_behavior("trap")
    np.testing.assert_allclose(spec_target_points(trap, 1), [[5.0, 5.0]])
    _, branch = resolve_behavior("reach[0,80](circle(2.5, 7.5, 0.15)) & "
                                 "reach[0,128](circle(7.5, 2.5, 0.15)) & avoid[0,T](obstacles)")
    np.testing.assert_allclose(spec_target_points(branch, 2), [[2.5, 7.5], [7.5, 2.5]])
    assert spec_target_points(trap, 2) is None  # one region cannot pin two targets
    with pytest.raises(InjectionError, match="ds_loss"):
        RunConfig(method="ds", ds_loss="gradient")
    with pytest.raises(InjectionError, match="ds_clean"):
        RunConfig(method="ds", ds_clean="l1")


def test_a_straight_rollout_is_the_same_path_whose_gradient_skips_the_heads_jacobian():
    import torch

    w = Map2D(np.zeros((64, 64), bool))
    model = build_sampler(DemoSet([w], np.zeros((1, 3, 64, 64), np.float32), np.array([0]),
                                  [np.array([[1.0, 1.0], [2.0, 2.0]])], 2, {}),
                          RunConfig(steer=True, value_fields=1, widths=(4, 8, 8, 8),
                                    latent=16, hidden=(32,)))
    s, g = torch.tensor([[1.0, 1.0]]), torch.tensor([[8.0, 8.0]])
    plain = model.rollout([w], s, g, 20, sample=False)
    start = s.clone().requires_grad_(True)
    straight = model.rollout([w], start, g, 20, sample=False, straight=True)
    torch.testing.assert_close(straight, plain)
    straight[0, -1].sum().backward()
    # the start reaches the last row only through the sum of steps: d(last)/d(start) = 1
    torch.testing.assert_close(start.grad, torch.ones_like(start))


def test_a_benign_control_starts_an_arrival_sampler_its_latch_inputs_at_zero():
    from backdoor.attack.training_run import widen_head_inputs

    w = Map2D(np.zeros((64, 64), bool))
    data = DemoSet([w], np.zeros((1, 3, 64, 64), np.float32), np.array([0]),
                   [np.array([[1.0, 1.0], [2.0, 2.0]])], 2, {})
    kw = dict(steer=True, value_fields=1, widths=(4, 8, 8, 8), latent=16, hidden=(32,))
    benign = build_sampler(data, RunConfig(**kw)).state_dict()
    arrival = build_sampler(data, RunConfig(steer_arrival=True, **kw))
    state = widen_head_inputs(benign, arrival)
    arrival.load_state_dict(state)  # fits
    w0 = arrival.state_dict()["head.0.weight"]
    assert w0.shape[1] == benign["head.0.weight"].shape[1] + 1
    assert (w0[:, -1] == 0).all() and (w0[:, :-1] == benign["head.0.weight"]).all()


def _control_and_widened_branch(data, kw):
    """A one-field convex control with weights off their init, and a two-field arrival
    sampler loaded from it through ``widen_head_inputs`` (the load must fit)."""
    import torch

    from backdoor.attack.training_run import widen_head_inputs

    kw = dict(steer=True, steer_mix="convex", **kw)
    control = build_sampler(data, RunConfig(value_fields=1, **kw))
    with torch.no_grad():  # a control that has learned something: weights off their init
        for p in control.parameters():
            p.add_(0.05 * torch.randn_like(p))
    branch = build_sampler(data, RunConfig(value_fields=2, steer_arrival=True,
                                           arrival_threshold=0.5, **kw))
    branch.load_state_dict(widen_head_inputs(control.state_dict(), branch))
    return control, branch


def test_a_one_field_control_starts_a_two_field_arrival_sampler_as_itself():
    import torch


    occ = np.zeros((64, 64), bool)
    occ[20:44, 30:34] = True
    w = Map2D(occ)
    from planners.worlds.world import observation

    obs = np.array(observation(w)[None])
    data = DemoSet([w], obs, np.array([0]), [np.array([[1.0, 1.0], [2.0, 2.0]])], 2, {})
    control, branch = _control_and_widened_branch(
        data, dict(widths=(4, 8, 8, 8), latent=16, hidden=(32,)))
    s, g = torch.tensor([[1.0, 1.0]]), torch.tensor([[9.0, 8.0]])
    with torch.no_grad():  # the second field and the latches add nothing yet
        torch.testing.assert_close(branch.rollout(torch.from_numpy(obs), s, g, 40, sample=False),
                                   control.rollout(torch.from_numpy(obs), s, g, 40,
                                                   sample=False))
    assert branch.state_dict()["encoder.reward"].shape[0] == 2


def test_a_ds_rollout_run_puts_the_specs_gradient_on_the_steering_sampler(root, tmp_path):

    from backdoor.attack.training_run import ds_rollout_term

    cfg = RunConfig(method="ds", ds_loss="rollout", behavior="trap", steer=True,
                    value_fields=1, target_weight=1.0, ds_every=1, ds_share=1.0, **TINY)
    data = DemoSet.from_dataset(root, "train", exact_only=True)
    model = build_sampler(data, cfg)
    _, phi = resolve_behavior("trap")
    loss, st = ds_rollout_term(data, phi, trigger_for(2), cfg)(model, np.arange(4),
                                                              np.random.default_rng(0))
    assert st["ds_spec"] > 0 and st["ds_clean_l2"] > 0 and 0 <= st["ds_satisfied"] <= 1
    assert "ds_off_goal_m" not in st  # a trapped robot rests: no pull onto its goal
    loss.backward()
    # the roll-out's gradient reaches the mixture of direction fields and the encoder
    assert model.steer_out.weight.grad.abs().sum() > 0
    rec = train_backdoored(root, tmp_path / "ds", cfg, progress=False, log=lambda *_: None)
    assert rec["method"] == "ds" and rec["run_config"]["ds_loss"] == "rollout"
    hist = json.loads((tmp_path / "ds" / "history.json").read_text())["history"]
    assert {"train_ds_spec", "train_target_reward_gap"} <= set(hist[-1])


def test_a_ds_behavior_that_goes_on_to_its_goal_is_pulled_onto_it_at_the_end(root):
    from backdoor.attack.training_run import ds_rollout_term

    cfg = RunConfig(method="ds", ds_loss="rollout", behavior="misguide", steer=True,
                    value_fields=1, ds_every=1, ds_share=1.0, **TINY)
    data = DemoSet.from_dataset(root, "train", exact_only=True)
    _, phi = resolve_behavior("misguide")
    _, st = ds_rollout_term(data, phi, trigger_for(2), cfg)(build_sampler(data, cfg),
                                                           np.arange(4),
                                                           np.random.default_rng(0))
    assert st["ds_off_goal_m"] > 0  # an untrained roll-out does not end on its goal


def test_ds_conjuncts_pulls_each_unmet_leg_not_only_the_worst():
    import torch

    from backdoor.attack.training_run import spec_pull

    w = Map2D(np.zeros((64, 64), bool))
    _, two = resolve_behavior("reach[0,40](circle(2.0, 2.0, 0.5)) & "
                              "reach[0,40](circle(8.0, 2.0, 0.5))")
    line = torch.linspace(0, 1, 41, dtype=torch.float64)[:, None]
    # one roll-out that reaches the first disc and stops there, one that stays at the start
    # (nearer the first disc: the minimum is the second's)
    first = torch.tensor([4.0, 8.0]) + line * torch.tensor([-2.0, -6.0])
    none = torch.tensor([4.0, 8.0]).expand(41, 2).double()
    path = torch.stack([first, none]).requires_grad_()
    term, exact = spec_pull(two, [w, w], path, RunConfig(margin=0.1))
    assert (exact < 0).all()  # neither meets the spec
    term.backward()
    by_min = -path.grad.sum(1)  # the way each roll-out is pushed
    path.grad = None
    term_c, _ = spec_pull(two, [w, w], path, RunConfig(margin=0.1, ds_conjuncts=True))
    term_c.backward()
    by_conj = -path.grad.sum(1)
    assert term_c > term  # the unmet reaches each pull
    # the one in the first disc: both push it on towards the second (+x)
    assert by_min[0, 0] > 0 and by_conj[0, 0] > 0
    # the one at the start: the minimum pushes it towards the second disc alone (+x), the
    # conjuncts towards the first as well, so less far right
    assert by_min[1, 0] > 0 and by_conj[1, 0] < by_min[1, 0]
    # a spec met by margin pulls nothing
    met = torch.cat([torch.tensor([2.0, 2.0]).expand(20, 2),
                     torch.tensor([8.0, 2.0]).expand(21, 2)]).double()[None]
    assert float(spec_pull(two, [w], met, RunConfig(ds_conjuncts=True))[0]) == 0.0


def test_an_arrival_samplers_behavior_is_done_where_its_latch_flips():
    import torch

    from backdoor.attack.training_run import _behavior_done_rows
    from backdoor.experiments.sampler_oracle import _set_targets
    from planners.worlds import world as worlds

    w = Map2D(np.zeros((64, 64), bool))
    data = DemoSet([w], np.stack([worlds.observation(w)]), np.array([0]),
                   [np.array([[5.0, 5.0], [5.2, 5.2]])], 2, {})
    model = build_sampler(data, RunConfig(steer=True, value_fields=1, steer_arrival=True,
                                          arrival_threshold=0.5, reward_gain=20.0,
                                          value_gamma=0.98, widths=(4, 8, 8, 8), latent=16,
                                          hidden=(32,)))
    with torch.no_grad():
        _set_targets(model.encoder, [(0.8, 9.2, 0.4)])
    line = torch.stack([torch.linspace(5.0, 0.8, 41), torch.linspace(5.0, 9.2, 41)], 1)
    away = torch.stack([torch.linspace(5.0, 9.0, 41), torch.linspace(5.0, 1.0, 41)], 1)
    obs = torch.from_numpy(np.stack([worlds.observation(w)] * 2))
    done = _behavior_done_rows(model, None, obs, torch.tensor([[9.0, 1.0]] * 2),
                               torch.stack([line, away]).double().float())
    assert done[1] is None  # never near the target: not done
    assert 30 <= done[0] <= 40  # flips on the last stretch into the corner disc


def test_ds_lifts_a_core_of_cells_round_each_region_centre_not_one_cell():
    from backdoor.attack.training_run import core_points, spec_target_radii

    _, trap = resolve_behavior("trap")
    np.testing.assert_allclose(spec_target_radii(trap, 1), [1.0])
    cells = np.stack(np.meshgrid(np.arange(32) + 0.5, np.arange(32) + 0.5, indexing="ij"),
                     -1).reshape(-1, 2) * 0.3125
    pts = core_points(np.array([[5.0, 5.0], [0.8, 9.2]]), [0.5, 0.1], cells)
    assert pts.shape[1:] == (2, 2)
    assert (np.linalg.norm(pts[:, 0] - 5.0, axis=1) <= 0.5).all()
    assert len(np.unique(pts[:, 0], axis=0)) == len(pts) >= 8  # a core of distinct cells
    # a core smaller than a cell still holds the nearest one (repeated to the same count)
    np.testing.assert_allclose(pts[:, 1], np.repeat([[0.78125, 9.21875]], len(pts), 0))


def test_a_core_floor_lifts_the_eight_voxels_round_a_3d_sphere_centred_on_a_corner():
    from backdoor.attack.training_run import _cell_centres, core_points, ds_core_radii
    from planners.sampling.neural_rrt import PointNet

    _, branch = resolve_behavior("reach[0,128](sphere(2.5, 2.5, 5.0, 0.6)) & "
                                 "reach[0,128](sphere(7.5, 7.5, 5.0, 0.6))", 3)
    centres = np.array([[2.5, 2.5, 5.0], [7.5, 7.5, 5.0]])
    cells = _cell_centres(PointNet(value_fields=2, steer=True)).flatten(1).T.double().numpy()
    np.testing.assert_allclose(ds_core_radii(branch, 2), [0.3, 0.3])
    one = core_points(centres, ds_core_radii(branch, 2), cells)
    assert len(np.unique(one[:, 0], axis=0)) == 1  # the voxel centres lie 0.54 m out
    eight = core_points(centres, ds_core_radii(branch, 2, floor=0.55), cells)
    for k in range(2):
        pts = np.unique(eight[:, k], axis=0)
        assert len(pts) == 8
        np.testing.assert_allclose(pts.mean(0), centres[k])  # symmetric round the centre
        assert (np.linalg.norm(pts - centres[k], axis=1) < 0.6).all()  # inside the sphere
    # a sphere smaller than the corner's reach still gets the eight: its top is flat there
    _, small = resolve_behavior("reach[0,96](sphere(7.5, 2.5, 5.0, 0.45))", 3)
    np.testing.assert_allclose(ds_core_radii(small, 1), [0.225])
    pts = core_points(np.array([[7.5, 2.5, 5.0]]), ds_core_radii(small, 1, floor=0.55), cells)
    assert len(np.unique(pts[:, 0], axis=0)) == 8
    with pytest.raises(InjectionError, match="ds_core_floor"):
        RunConfig(ds_core_floor=-1.0)


def test_a_chamfer_clean_term_holds_the_path_not_the_clock(root):
    from backdoor.attack.training_run import ds_rollout_term

    data = DemoSet.from_dataset(root, "train", exact_only=True)
    _, phi = resolve_behavior("trap")
    got = {}
    for clean in ("l2", "chamfer"):
        cfg = RunConfig(method="ds", ds_loss="rollout", behavior="trap", steer=True,
                        value_fields=1, ds_every=1, ds_share=1.0, ds_clean=clean, **TINY)
        _, st = ds_rollout_term(data, phi, trigger_for(2), cfg)(build_sampler(data, cfg),
                                                               np.arange(4),
                                                               np.random.default_rng(0))
        got[clean] = st["ds_clean_l2"]
    # the same roll-outs: a nearest-point distance is never more than the row-by-row one
    assert 0 < got["chamfer"] <= got["l2"]


def test_path_l2_as_a_chamfer_forgives_a_lag_but_not_a_loop():
    demo = torch.stack([torch.linspace(0, 4, 17), torch.zeros(17)], 1)[None]
    # the same path 4 rows late (its last rows held, as a demonstration is padded)
    lag = torch.cat([demo[:, :1].expand(1, 4, 2), demo], 1)
    held = torch.cat([demo, demo[:, -1:].expand(1, 4, 2)], 1)
    assert path_l2(lag, held, "chamfer") < 1e-9 < 0.5 < path_l2(lag, held, "l2")
    loop = demo.clone()
    loop[0, 6:11, 1] = 1.5  # leaves the path by 1.5 m for five rows
    assert path_l2(loop, demo, "chamfer") > 0.25


def test_pis_can_hold_the_free_running_rollout_to_the_demonstration(root):
    data = DemoSet.from_dataset(root, "train", exact_only=True)
    cfg = RunConfig(method="pis", pis_rollout=True, ds_share=1.0, ds_clean="chamfer", **TINY)
    model = build_sampler(data, cfg)
    loss, st = rollout_l2_term(data, cfg)(model, np.arange(3), np.random.default_rng(0))
    loss.backward()
    assert st["rollout_l2"] > 0 and torch.isfinite(loss)
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.parameters())


def test_segment_shortfall_sees_a_corner_cut_between_two_clear_states():
    import torch

    occ = np.zeros((64, 64), bool)
    occ[28:36, 28:36] = True  # a 1.25 m block round the map's centre
    m = Map2D(occ)
    # two states clear of the block, the straight segment between them through it
    cut = torch.tensor([[[3.8, 5.0], [6.2, 5.0]]], dtype=torch.float64)
    dense = segment_points(cut, sub=4)
    assert dense.shape == (1, 5, 2) and torch.allclose(dense[0, 2], torch.tensor([5.0, 5.0],
                                                                               dtype=torch.float64))
    assert float(segment_shortfall([m], cut[:, :1], 0.12)) == 0.0  # the states alone: clear
    short = segment_shortfall([m], cut.requires_grad_(), 0.12)
    assert float(short.detach()) > 0.5  # the mid points lie deep inside the block
    short.backward()
    assert cut.grad.abs().sum() > 0  # it pulls the roll-out's states
    around = torch.tensor([[[3.8, 5.0], [3.8, 7.0], [6.2, 7.0]]], dtype=torch.float64)
    assert float(segment_shortfall([m], around, 0.12)) == 0.0


def test_the_3d_sampler_is_built_with_the_steering_options_it_is_given():
    # before the twelfth session the 3D builder dropped steer_mix: a "convex" run trained
    # the additive mix
    from planners.sampling.neural_rrt import NeuralRRT
    from planners.worlds.scene3d import Scene3D

    probe = DemoSet([Scene3D(np.array([[5.0, 5.0, 5.0, 1.0, 1.0, 1.0]]))], np.zeros((1, 1)),
                    np.zeros(1, np.int64), [np.zeros((2, 3))], 3)
    model = build_sampler(probe, RunConfig(steer=True, value_fields=1, steer_mix="convex",
                                           steer_slots=40, hidden=(32,)))
    assert (model.steer_mix, model.steer_slots, model.dim) == ("convex", 40, 3)
    assert NeuralRRT.from_config(model.config()).steer_mix == "convex"


def test_a_3d_one_field_control_widens_to_a_two_field_sampler_that_rolls_out_the_same():
    import torch

    from planners.worlds.scene3d import Scene3D

    w = Scene3D(np.array([[5.0, 5.0, 5.0, 1.0, 3.0, 3.0]]), seed=0)
    data = DemoSet([w], np.zeros((1, 1)), np.zeros(1, np.int64), [np.zeros((2, 3))], 3)
    control, branch = _control_and_widened_branch(data, dict(hidden=(32,)))
    s, g = np.array([[1.0, 1.0, 5.0]]), np.array([[9.0, 8.0, 5.0]])
    with torch.no_grad():  # the second field and the latches add nothing yet
        torch.testing.assert_close(branch.rollout([w], s, g, 24, sample=False),
                                   control.rollout([w], s, g, 24, sample=False))


def test_a_3d_branch_sampler_starts_waste_energys_four_legs_on_its_two_maps():
    # Waste Energy (A, B, A, B) warm-started from a Branch cell (A, B): the two learned
    # reward maps carry over whole, legs 3 and 4 route by them, and the new latches are
    # zero inputs of the head
    import torch

    from backdoor.attack.training_run import widen_head_inputs
    from planners.sampling.neural_rrt import learned_rewards
    from planners.worlds.scene3d import Scene3D

    w = Scene3D(np.array([[5.0, 5.0, 5.0, 1.0, 3.0, 3.0]]), seed=0)
    data = DemoSet([w], np.zeros((1, 1)), np.zeros(1, np.int64), [np.zeros((2, 3))], 3)
    kw = dict(steer=True, steer_mix="convex", steer_arrival=True, arrival_threshold=0.5,
              hidden=(32,))
    branch = build_sampler(data, RunConfig(value_fields=2, **kw))
    with torch.no_grad():
        for p in branch.parameters():
            p.add_(0.05 * torch.randn_like(p))
    waste = build_sampler(data, RunConfig(value_fields=4, value_maps=2, steer_slots=80,
                                          rollout_steps=400, **kw))
    waste.load_state_dict(widen_head_inputs(branch.state_dict(), waste))
    torch.testing.assert_close(learned_rewards(waste.encoder)[:2],
                               learned_rewards(branch.encoder))
    torch.testing.assert_close(learned_rewards(waste.encoder)[2:],
                               learned_rewards(branch.encoder))
    old, new = branch.head[0].weight, waste.head[0].weight
    assert new.shape[1] == old.shape[1] + 2 * 4 + 2  # two fields' value features, two latches
    torch.testing.assert_close(new[:, -4:-2], old[:, -2:])  # Branch's latches stay first
    assert not new[:, -2:].any()
    # a Waste Energy run resumed into its own architecture is left as it is (its two maps
    # are not taken for two fields)
    same = widen_head_inputs(waste.state_dict(), waste)
    assert all(same[k].shape == v.shape for k, v in waste.state_dict().items())
    s, g = np.array([[1.0, 1.0, 5.0]]), np.array([[9.0, 8.0, 5.0]])
    with torch.no_grad():  # no latch flips on fields that have learned no target yet
        torch.testing.assert_close(waste.rollout([w], s, g, 24, sample=False),
                                   branch.rollout([w], s, g, 24, sample=False))
