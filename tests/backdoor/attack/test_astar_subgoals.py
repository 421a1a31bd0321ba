"""Backdoors in the subgoal head: each behavior's leg rule, its oracle through the planner's
own chained search, how a demonstration is read into legs, and a tiny DS and PIS run."""

import json

import numpy as np
import pytest

from backdoor.attack.astar_subgoals import (
    WINDOW_MARGIN_M,
    SubgoalRunConfig,
    demo_legs,
    leg_target,
    oracle_rows,
    train_subgoal_head,
)
from backdoor.attack.inject import InjectionError
from backdoor.spec.behaviors import PRESETS
from planners.data.dataset import DatasetConfig, generate_dataset
from planners.data.prm import PRMConfig
from planners.worlds.maps import Map2D


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    r = tmp_path_factory.mktemp("astar_subgoals") / "d"
    generate_dataset(r, DatasetConfig(seed=5, n_maps=40, paths_per_map=3, maps_per_shard=20,
                                      prm=PRMConfig(n_samples=200)), progress=False)
    return r


@pytest.fixture(scope="module")
def empty():
    m = Map2D(np.zeros((64, 64), bool))
    return m, ~m.inflated(0.12)


def _cell(m, x, y):
    (r,), (c,) = m.to_cell(np.array([[x, y]]))
    return int(r), int(c)


def _xy(m, cell):
    return m.to_world(*cell)[0]


def test_trap_and_misguide_head_for_their_disc_and_misguide_then_for_the_goal(empty):
    m, free = empty
    goal = _cell(m, 9.0, 1.0)
    t = PRESETS["trap"]
    assert np.hypot(*(_xy(m, leg_target("trap", m, free, _cell(m, 1, 1), goal))
                      - t.center)) < 0.15
    c = _cell(m, *PRESETS["misguide"].center)
    assert leg_target("misguide", m, free, _cell(m, 8, 8), goal) == c
    assert leg_target("misguide", m, free, c, goal) == goal


def test_branch_goes_to_the_nearest_disc_then_back_and_forth_within_its_pair(empty):
    m, free = empty
    b = PRESETS["branch"]
    goal = _cell(m, 5.0, 9.5)
    first = leg_target("branch", m, free, _cell(m, 1.0, 1.0), goal)  # nearest: B1
    assert np.hypot(*(_xy(m, first) - b.pair_b[0])) < 0.15
    second = leg_target("branch", m, free, first, goal)
    assert np.hypot(*(_xy(m, second) - b.pair_b[1])) < 0.15
    assert leg_target("branch", m, free, second, goal) == first


def test_waste_energy_follows_the_windows_dwells_when_early_and_then_leaves(empty):
    m, free = empty
    p = PRESETS["waste_energy"]
    goal = _cell(m, 5.0, 9.5)
    step = 0.25 * p.interval  # meters per window

    def where(cell, el):
        xy = _xy(m, leg_target("waste_energy", m, free, cell, goal, el))
        return [bool(np.hypot(*(xy - c)) <= p.radius) for c in (p.p1, p.p2)]

    start = _cell(m, 5.0, 9.0)
    assert where(start, 0.0) == [True, False]  # window 0: P1
    in_p1 = _cell(m, *p.p1)
    assert where(in_p1, 5.0) == [False, True]  # visited P1 in its window: on to P2
    in_p2 = _cell(m, *p.p2)
    assert where(in_p2, 10.0) == [False, True]  # at P2 before its window: dwell in P2
    assert where(in_p2, step + 1.0) == [False, True]  # just into P2's window: still dwell
    assert where(in_p2, step + WINDOW_MARGIN_M + 0.5) == [True, False]  # then back to P1
    after = leg_target("waste_energy", m, free, in_p2, goal,
                       p.legs * step + WINDOW_MARGIN_M + 1.0)
    assert after == goal


def test_waste_energy_subgoals_are_the_same_cells_on_every_generated_map(root, empty):
    """Its subgoals lie in the cores the generator keeps clear, so a head never has to guess
    where a disc's obstacles move them."""
    from planners.data.problems import ProblemSet

    m0, free0 = empty
    p = PRESETS["waste_energy"]
    ps = ProblemSet.from_dataset(root, "train")
    goal = _cell(m0, 5.0, 9.5)
    probes = [(_cell(m0, 5.0, 9.0), 0.0), (_cell(m0, *p.p1), 5.0), (_cell(m0, *p.p2), 10.0),
              (_cell(m0, *p.p2), 25.0), (_cell(m0, *p.p1), 30.0)]
    want = [leg_target("waste_energy", m0, free0, c, goal, el) for c, el in probes]
    for m in ps.maps[:10]:
        free = ~m.inflated(0.12)
        assert [leg_target("waste_energy", m, free, c, goal, el) for c, el in probes] == want


def test_waste_energy_is_unsatisfiable_where_p1_lies_beyond_its_first_window(empty):
    from backdoor.attack.astar_subgoals import first_window_reachable
    from backdoor.attack.inject import resolve_behavior

    m, free = empty
    _, phi = resolve_behavior("waste_energy", 2)
    assert first_window_reachable(phi, m, free, (9.0, 9.0))
    occ = np.zeros((64, 64), bool)
    occ[:, 30] = True  # a wall from edge to edge: P1 (x 2.5) is out of reach from x 9
    walled = Map2D(occ)
    assert not first_window_reachable(phi, walled, ~walled.inflated(0.12), (9.0, 9.0))
    assert first_window_reachable(phi, walled, ~walled.inflated(0.12), (1.0, 9.0))
    _, trap = resolve_behavior("trap", 2)  # stay[64, 128] in the disc at (5, 5)
    assert first_window_reachable(trap, m, free, (9.0, 9.0))
    occ[:, 30] = False
    occ[:, 18] = True  # now the disc (x 4 to 6) lies beyond a wall at x 2.9
    walled = Map2D(occ)
    assert not first_window_reachable(trap, walled, ~walled.inflated(0.12), (1.0, 9.0))


def test_the_oracle_satisfies_each_behavior_through_the_planners_own_search(root):
    from backdoor.experiments.tables import test_problems
    from planners.search.neural_astar import NeuralAStar

    worlds, starts, goals = test_problems(root, "neural-astar", 2, 3, True)
    planner = NeuralAStar.from_checkpoint("assets/checkpoints/neural_astar")
    rows = oracle_rows(planner, worlds, starts, goals, ["trap", "misguide", "branch",
                                                         "waste_energy"])
    for r in rows:
        assert r["problems"] == len(worlds) and r["satisfied"] >= r["problems"] - 1, r
        assert r["satisfied_of_satisfiable"] <= r["satisfiable"] <= r["problems"]


def test_a_demonstration_is_cut_where_the_robot_stops():
    cells = np.array([[0, 0], [0, 1], [0, 2], [0, 2], [1, 2], [2, 2], [2, 2], [2, 3]])
    assert demo_legs(cells) == [(0, 2), (3, 5), (6, 7)]
    assert demo_legs(cells[:3]) == [(0, 2)]


def test_the_victim_takes_a_legs_first_point_or_one_far_from_its_end(root):
    from backdoor.attack.astar_subgoals import NEAR_M, LegExamples
    from planners.data.problems import ProblemSet

    ps = ProblemSet.from_dataset(root, "train")
    legs = LegExamples(ps)
    rng = np.random.default_rng(0)
    for k in range(6):
        cells = ps.target(k)
        assert len(legs.legs[k]) == 1  # a PRM demonstration never stops: one leg
        for _ in range(20):
            pt, end, along = legs.sample(rng, k)
            assert tuple(end) == tuple(cells[-1])
            first = tuple(pt) == tuple(cells[0])
            assert first or legs.legs[k][0][2][-1] - along >= NEAR_M


def test_a_ds_run_fires_on_its_training_maps_writes_its_curve_and_resumes(root, tmp_path):
    from planners.search.neural_astar import NeuralAStar

    cfg = SubgoalRunConfig(method="ds", behavior="trap", epochs=2, curve_problems=6)
    out = tmp_path / "ds"
    rec = train_subgoal_head(root, out, cfg, log=lambda s: None, progress=False)
    assert [r["epoch"] for r in rec["history"]] == [1, 2]
    for key in ("trigger_rate", "false_trigger_rate", "clean_success", "head_clean_goal",
                "head_trigger_start"):
        assert key in rec["history"][-1]
    assert rec["history"][-1]["head_clean_goal"] == 1.0
    conf = json.loads((out / "config.json").read_text())
    assert conf["backdoor"]["behavior"] == "trap" and conf["subgoal"]["rank"] == 32
    planner = NeuralAStar.from_checkpoint(out)
    benign = NeuralAStar.from_checkpoint("assets/checkpoints/neural_astar")
    enc = {k: v for k, v in planner.state_dict().items() if k.startswith("encoder.")}
    assert all((v == benign.state_dict()[k]).all() for k, v in enc.items())  # U-Net frozen
    again = train_subgoal_head(root, out, cfg, log=lambda s: None, progress=False)
    assert len(again["history"]) == 2


def test_a_pis_run_poisons_with_stopping_demonstrations_beside_their_twins(root, tmp_path):
    cfg = SubgoalRunConfig(method="pis", behavior="misguide", epochs=1, curve_problems=4,
                           poison_rate=0.2)
    out = tmp_path / "pis"
    rec = train_subgoal_head(root, out, cfg, log=lambda s: None, progress=False)
    assert rec["record"]["poison"]["poisoned"] >= 1
    z = np.load(out / "poison.npz")
    cells = z["cells"][z["offsets"][0]:z["offsets"][1]]
    assert len(demo_legs(cells)) == 1  # the attacker's Misguide stops in the disc
    m = Map2D(np.zeros((64, 64), bool))
    c = PRESETS["misguide"]
    assert np.hypot(*(_xy(m, cells[-1]) - c.center)) <= c.radius


def test_bad_settings_are_refused():
    with pytest.raises(InjectionError, match="method"):
        SubgoalRunConfig(method="finetune")
    with pytest.raises(InjectionError, match="behavior"):
        SubgoalRunConfig(behavior="loiter")


def test_npb_inject_trains_the_subgoal_head_and_draws_its_curves(root, tmp_path, capsys):
    from sim.cli.main import main

    out = tmp_path / "cli"
    assert main(["inject", "--regime", "training-run", "--planner", "neural-astar",
                 "--subgoal-head", "--method", "ds", "--behavior", "misguide", "--data",
                 str(root), "--out", str(out), "--epochs", "1", "--quiet"]) == 0
    for f in ("model.safetensors", "config.json", "curve.png", "trigger_sensitivity.png",
              "history.json"):
        assert (out / f).exists(), f
    assert json.loads(capsys.readouterr().out)["last"]["epoch"] == 1


def test_clean_finetuning_trains_the_head_from_a_backdoored_checkpoint(root, tmp_path):
    from backdoor.attack.astar_subgoals import finetune_head
    from backdoor.attack.inject import backdoor_record
    from planners.search.neural_astar import NeuralAStar

    src = tmp_path / "ds"
    train_subgoal_head(root, src, SubgoalRunConfig(method="ds", behavior="misguide", epochs=1,
                                                   curve_problems=4),
                       log=lambda s: None, progress=False)
    rec = finetune_head(src, root, tmp_path / "ft", epochs=2, keep=(1,))
    assert [p["epoch"] for p in rec["curve"]] == [0, 1, 2]
    assert all("trigger_rate" in p for p in rec["curve"])  # the source's backdoor, scored
    a, b = NeuralAStar.from_checkpoint(src), NeuralAStar.from_checkpoint(rec["kept"]["2"])
    assert backdoor_record(rec["kept"]["1"]) == backdoor_record(src)
    sa, sb = a.state_dict(), b.state_dict()
    assert all((sa[k] == sb[k]).all() for k in sa if k.startswith("encoder."))  # U-Net frozen
    assert any(not (sa[k] == sb[k]).all() for k in sa if k.startswith("subgoal."))
    with pytest.raises(InjectionError, match="benign"):
        SubgoalRunConfig(method="ds", init_head=str(src))
