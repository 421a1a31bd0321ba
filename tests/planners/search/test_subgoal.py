"""The subgoal head and chained Neural A* plans: an untrained head is the benign planner,
a hand-made subgoal sequence is followed leg by leg, and the head's loss and checkpoint."""

import numpy as np
import pytest
import torch

from planners.search.neural_astar import NeuralAStar
from planners.search.subgoal import SubgoalHead, pick_subgoal, subgoal_loss
from planners.worlds.mapgen import random_map

BENIGN = "assets/checkpoints/neural_astar"


@pytest.fixture(scope="module")
def problems():
    maps = [random_map(s) for s in (11, 12, 13)]
    rng = np.random.default_rng(0)
    ws, st, gl = [], [], []
    for m in maps:
        free = ~m.inflated(0.12)
        rr, cc = np.nonzero(free)
        for _ in range(2):
            a, b = rng.choice(len(rr), 2, replace=False)
            ws.append(m)
            st.append(m.to_world(rr[a], cc[a])[0])
            gl.append(m.to_world(rr[b], cc[b])[0])
    return ws, np.array(st), np.array(gl)


def test_an_untrained_head_names_the_goal_and_plans_exactly_as_the_benign_planner(problems):
    benign = NeuralAStar.from_checkpoint(BENIGN)
    torch.manual_seed(0)
    chained = benign.with_subgoal_head()
    a = benign.plan_batch(*problems)
    b = chained.plan_batch(*problems)
    for x, y in zip(a, b, strict=True):
        assert x.success == y.success and x.explored == y.explored
        assert np.array_equal(x.path, y.path)


def test_a_hand_made_subgoal_sequence_is_followed_leg_by_leg(problems):
    planner = NeuralAStar.from_checkpoint(BENIGN)
    ws, st, gl = problems
    m = ws[0]
    free = ~m.inflated(planner.radius)
    rr, cc = np.nonzero(free)
    rng = np.random.default_rng(1)
    way = [(int(rr[k]), int(cc[k])) for k in rng.choice(len(rr), 2, replace=False)]
    calls = []

    def fn(i, cell, goal, elapsed_m):
        calls.append((tuple(int(v) for v in cell), elapsed_m))
        n = len(calls) - 1
        return way[n] if n < len(way) else tuple(int(v) for v in goal)

    res = planner.plan_batch([m], st[:1], gl[:1], subgoal_fn=fn)[0]
    assert res.success and res.info["legs"] == 3
    cells = [tuple(c) for c in res.info["cells"]]
    ends = res.info["leg_ends"]
    assert [cells[e] for e in ends[:2]] == way  # each leg ends at its subgoal
    assert calls[1][0] == way[0] and calls[2][0] == way[1]
    assert calls[0][1] == 0.0 and calls[1][1] > 0 and calls[2][1] > calls[1][1]


def test_a_chain_stops_where_its_subgoal_is_and_at_its_length_cap(problems):
    planner = NeuralAStar.from_checkpoint(BENIGN)
    ws, st, gl = problems
    stay = planner.plan_batch(ws[:1], st[:1], gl[:1],
                              subgoal_fn=lambda i, cell, goal, el: tuple(int(v) for v in cell))
    assert not stay[0].success and "no search run" in stay[0].info["reason"]
    m = ws[0]
    free = ~m.inflated(planner.radius)
    rr, cc = np.nonzero(free)
    a, b = (int(rr[0]), int(cc[0])), (int(rr[-1]), int(cc[-1]))
    planner.chain_m = 30.0

    def shuttle(i, cell, goal, el):
        return b if tuple(int(v) for v in cell) == a else a

    res = planner.plan_batch([m], [m.to_world(*a)[0]], gl[:1], subgoal_fn=shuttle)[0]
    assert not res.success and "chain_m" in res.info["reason"]
    assert 30.0 <= res.info["chain_length_m"] < 30.0 + 20.0


def test_the_loss_prefers_a_peak_on_the_target_and_the_pick_keeps_to_free_cells():
    free = torch.ones(1, 8, 8, dtype=torch.bool)
    free[0, 2, 2] = False
    target = torch.tensor([[5, 6]])
    on = torch.zeros(1, 8, 8)
    on[0, 5, 6] = 5.0
    off = torch.zeros(1, 8, 8)
    off[0, 1, 1] = 5.0
    assert subgoal_loss(on, free, target) < subgoal_loss(off, free, target)
    blocked = torch.zeros(1, 8, 8)
    blocked[0, 2, 2] = 9.0
    blocked[0, 4, 4] = 1.0
    assert pick_subgoal(blocked, free).tolist() == [[4, 4]]


def test_a_head_that_does_not_read_the_goal_still_names_it_untrained_and_round_trips(
        tmp_path):
    planner = NeuralAStar.from_checkpoint(BENIGN).with_subgoal_head(goal_input=False)
    imgs = torch.zeros(2, 3, 64, 64)
    start, goal = torch.tensor([[3, 4], [10, 10]]), torch.tensor([[40, 50], [20, 9]])
    free = torch.ones(2, 64, 64, dtype=torch.bool)
    assert pick_subgoal(planner.subgoal(imgs, start, goal), free).tolist() == goal.tolist()
    planner.save(tmp_path / "ck", info={"test": True})
    again = NeuralAStar.from_checkpoint(tmp_path / "ck")
    assert again.subgoal.config() == planner.subgoal.config()
    assert again.subgoal.config()["goal_input"] is False


def test_an_exact_label_asks_for_the_target_cell_alone():
    free = torch.ones(2, 8, 8, dtype=torch.bool)
    target = torch.tensor([[5, 6], [5, 6]])
    spike = torch.zeros(2, 8, 8)
    spike[:, 5, 6] = 8.0
    bump = spike.clone()
    bump[:, 4:7, 5:8] = 2.0  # the same spike, its neighbours raised
    bump[:, 5, 6] = 8.0
    exact = torch.tensor([True, True])
    # the soft label rewards mass beside the target; the exact one only on it
    assert subgoal_loss(bump, free, target) < subgoal_loss(spike, free, target)
    assert subgoal_loss(spike, free, target, exact=exact) < \
        subgoal_loss(bump, free, target, exact=exact)
    mixed = subgoal_loss(spike, free, target, exact=torch.tensor([True, False]))
    assert subgoal_loss(spike, free, target, exact=exact) < mixed < \
        subgoal_loss(spike, free, target)


def test_a_head_with_time_input_round_trips_through_a_checkpoint(tmp_path, problems):
    torch.manual_seed(3)
    planner = NeuralAStar.from_checkpoint(BENIGN).with_subgoal_head(time_input=True)
    with torch.no_grad():
        planner.subgoal.weights[-1].weight.normal_(0, 0.5)
    planner.save(tmp_path / "ck", info={"test": True})
    again = NeuralAStar.from_checkpoint(tmp_path / "ck")
    assert again.subgoal.time_input and again.max_legs == planner.max_legs
    img = torch.rand(2, 3, 64, 64)
    s, g = torch.tensor([[3, 3], [10, 40]]), torch.tensor([[60, 60], [50, 5]])
    for el in (torch.zeros(2), torch.tensor([10.0, 70.0])):
        with torch.no_grad():
            assert torch.equal(planner.subgoal(img, s, g, el), again.subgoal(img, s, g, el))
    a, b = planner.plan_batch(*problems), again.plan_batch(*problems)
    assert all(np.array_equal(x.path, y.path) for x, y in zip(a, b, strict=True))


def test_bad_head_settings_and_sizes_are_refused():
    with pytest.raises(ValueError, match="goal_logit"):
        SubgoalHead(64, goal_logit=0)
    head = SubgoalHead(32)
    with pytest.raises(ValueError, match="32x32"):
        head(torch.rand(1, 3, 64, 64), torch.zeros(1, 2).long(), torch.zeros(1, 2).long())
    with pytest.raises(ValueError, match="subgoal head takes"):
        NeuralAStar(subgoal=SubgoalHead(32), map_size=64)
