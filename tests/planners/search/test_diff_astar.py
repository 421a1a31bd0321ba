"""The differentiable A*: exact against the priority-queue A*, gradients against a naive
autograd reference, batching and stopping rules."""

import numpy as np
import pytest
import torch
from _grids import random_blocks
from _ref_astar import reference_search

from planners.exact.grid import ClassicalAStar, cells_cost, grid_distances
from planners.search.diff_astar import STOP_CAP, STOP_EXHAUSTED, DifferentiableAStar


def batch_of_problems(n_maps=6, per_map=4, size=32, seed=0):
    rng = np.random.default_rng(seed)
    frees, starts, goals = [], [], []
    for m in range(n_maps):
        free = random_blocks(m, size)
        cells = np.argwhere(free)
        for _ in range(per_map):
            s, g = cells[rng.integers(len(cells), size=2)]
            frees.append(free)
            starts.append(s)
            goals.append(g)
    return np.stack(frees), np.stack(starts), np.stack(goals)


@pytest.mark.parametrize("corner_cut", [True, False])
def test_zero_cost_equals_priority_queue_astar_exactly(corner_cut):
    free, starts, goals = batch_of_problems()
    search = DifferentiableAStar(tie_break="index", diagonal_corner_cut=corner_cut)
    astar = ClassicalAStar(radius=0.0, tie_break="index", diagonal_corner_cut=corner_cut)
    out = search(torch.zeros(len(free), 1, 32, 32, dtype=torch.float64), free, starts, goals)
    paths = out.cell_paths()
    n_unreachable = 0
    for i in range(len(free)):
        cells, expanded, mask = astar.plan_cells(free[i], starts[i], goals[i])
        assert int(out.expanded[i]) == expanded
        np.testing.assert_array_equal(out.histories[i, 0].numpy().astype(bool), mask)
        if cells is None:
            n_unreachable += 1
            assert not out.solved[i] and int(out.stop[i]) == STOP_EXHAUSTED
        else:
            assert out.solved[i]
            np.testing.assert_array_equal(paths[i], cells)  # the same path, cell by cell
            np.testing.assert_array_equal(out.paths[i, 0].numpy().astype(bool)[cells[:, 0],
                                                                                cells[:, 1]],
                                          True)
    assert n_unreachable < len(free)


def test_default_tie_break_prefers_low_h_and_stays_optimal():
    free, starts, goals = batch_of_problems(seed=3)
    out = DifferentiableAStar()(torch.zeros(len(free), 1, 32, 32), free, starts, goals)
    by_index = DifferentiableAStar(tie_break="index")(torch.zeros(len(free), 1, 32, 32), free,
                                                      starts, goals)
    for i, p in enumerate(out.cell_paths()):
        d = grid_distances(free[i], goals[i])[tuple(starts[i])]
        if np.isfinite(d):
            assert cells_cost(p) == pytest.approx(d)
    assert out.expanded.sum() <= by_index.expanded.sum()


@pytest.mark.parametrize("detach_g", [True, False])
@pytest.mark.parametrize("weights", [(1.0, 1.0), (0.0, 6.0), (2.0, 0.0)])
def test_gradients_match_naive_autograd_reference(detach_g, weights):
    """The event-log backward equals autograd through a dense, step-by-step reference."""
    wg, wh = weights
    rng = np.random.default_rng(7)
    for _ in range(3):
        free = rng.random((9, 9)) > 0.25
        cells = np.argwhere(free)
        s, g = cells[rng.integers(len(cells), size=2)]
        cost0 = torch.tensor(rng.random((9, 9)), dtype=torch.float64)
        a, b = (torch.tensor(rng.standard_normal((9, 9))) for _ in range(2))
        c_ref = cost0.clone().requires_grad_()
        hist, pmap, prc, _ = reference_search(c_ref, free, s, g, wg_cost=wg, wh_cost=wh,
                                              detach_g=detach_g)
        w_xy = torch.tensor(rng.standard_normal(tuple(prc.shape)))
        ((a * hist).sum() + (b * pmap).sum() + (w_xy * prc).sum()).backward()
        c = cost0.clone().requires_grad_()
        out = DifferentiableAStar(g_cost_weight=wg, h_cost_weight=wh, detach_g=detach_g,
                                  tie_break="index")(c[None], free[None], s[None], g[None])
        k = len(prc)
        torch.testing.assert_close(out.histories[0, 0], hist.detach())
        torch.testing.assert_close(out.path_cells[0, :k], prc.detach())
        loss = ((a * out.histories[0, 0]).sum() + (b * out.paths[0, 0]).sum()
                + (w_xy * out.path_cells[0, :k]).sum())
        loss.backward()
        torch.testing.assert_close(c.grad, c_ref.grad, atol=1e-12, rtol=1e-9)


def test_batch_freezes_finished_problems_and_caps_steps():
    free = np.ones((3, 16, 16), bool)
    free[2, :, 8] = False  # problem 2: goal walled off
    starts = np.array([[0, 0], [0, 0], [0, 0]])
    goals = np.array([[1, 1], [15, 15], [0, 15]])
    cost = torch.zeros(3, 16, 16)
    out = DifferentiableAStar()(cost, free, starts, goals)
    alone = [DifferentiableAStar()(cost[i : i + 1], free[i : i + 1], starts[i : i + 1],
                                   goals[i : i + 1]) for i in range(3)]
    for i in range(3):  # batching changes nothing
        assert int(out.expanded[i]) == int(alone[i].expanded[0])
        assert torch.equal(out.histories[i], alone[i].histories[0])
    assert out.solved.tolist() == [True, True, False]
    assert int(out.stop[2]) == STOP_EXHAUSTED and int(out.expanded[2]) == 8 * 16
    assert out.steps == int(out.expanded.max())  # stopped when the last problem stopped
    capped = DifferentiableAStar(max_steps=5)(cost, free, starts, goals)
    assert capped.steps == 5 and int(capped.stop[1]) == STOP_CAP
    assert capped.expanded.tolist() == [2, 5, 5]  # problem 0 froze after 2 steps
    # an unsolved problem's path runs to the last node it expanded
    n = int(capped.path_lengths[1])
    assert n >= 2 and tuple(capped.path_cells[1, 0].long().tolist()) == (0, 0)


def test_path_cells_are_ordered_padded_and_differentiable():
    free = np.ones((2, 12, 12), bool)
    cost = torch.full((2, 1, 12, 12), 0.5, requires_grad=True)
    out = DifferentiableAStar()(cost, free, np.array([[0, 0], [5, 5]]),
                                np.array([[11, 11], [5, 8]]))
    k = out.path_lengths.tolist()
    assert k == [12, 4] and out.path_cells.shape == (2, 12, 2)
    p1 = out.path_cells[1]
    assert torch.equal(p1[3:], p1[3:4].expand(9, 2))  # held at the goal
    steps = torch.diff(out.path_cells[0], dim=0).abs().amax(1)
    assert torch.all(steps == 1)  # 8-neighbours, start to goal
    # a loss on the path's coordinates reaches the cost map
    out.path_cells[:, :, 1].sum().backward()
    assert cost.grad is not None and cost.grad.abs().sum() > 0


def test_bad_inputs():
    search = DifferentiableAStar()
    free = np.ones((1, 8, 8), bool)
    with pytest.raises(ValueError, match="outside"):
        search(torch.zeros(1, 8, 8), free, [[0, 0]], [[8, 0]])
    with pytest.raises(ValueError, match="cost must be"):
        search(torch.zeros(1, 2, 8, 8), free, [[0, 0]], [[1, 1]])
    with pytest.raises(ValueError, match="free must be"):
        search(torch.zeros(1, 8, 8), np.ones((1, 7, 8), bool), [[0, 0]], [[1, 1]])
    with pytest.raises(ValueError, match="g_ratio"):
        DifferentiableAStar(g_ratio=1.5)
    with pytest.raises(ValueError, match="tie_break"):
        DifferentiableAStar(tie_break="random")


def test_a_separate_heuristic_map_splits_the_gradient_of_the_one_map_search():
    """``h_cost`` equal to ``cost`` searches exactly as one map does, and the two gradients
    (``g`` through ``cost``, ``h`` through ``h_cost``) add up to the one-map gradient."""
    free, starts, goals = batch_of_problems(n_maps=2, per_map=2)
    search = DifferentiableAStar(g_ratio=0.4, move_cost_weight=0.0, detach_g=False,
                                 h_cost_weight=3.0)
    base = torch.rand(len(free), 32, 32, dtype=torch.float64, generator=torch.Generator()
                      .manual_seed(0))
    one = base.clone().requires_grad_(True)
    out1 = search(one, free, starts, goals, max_steps=200)
    (out1.histories.sum() + out1.path_cells.sum()).backward()
    c, h = base.clone().requires_grad_(True), base.clone().requires_grad_(True)
    out2 = search(c, free, starts, goals, max_steps=200, h_cost=h)
    (out2.histories.sum() + out2.path_cells.sum()).backward()
    torch.testing.assert_close(out1.histories, out2.histories)
    torch.testing.assert_close(out1.path_cells, out2.path_cells)
    torch.testing.assert_close(c.grad + h.grad, one.grad)
    assert h.grad.abs().sum() > 0 and c.grad.abs().sum() > 0


def test_budget_end_best_returns_the_path_to_the_expanded_node_of_least_h():
    """A search stopped by its cap ends its path at its last expanded node ("last") or at
    the expanded node of least h ("best"): a heuristic well where the search ran out."""
    free = np.ones((1, 16, 16), bool)
    start, goal = np.array([[8, 1]]), np.array([[8, 14]])
    h_cost = torch.full((1, 16, 16), 0.5, dtype=torch.float64)
    h_cost[0, 2, 2] = 0.0  # a well far from the goal
    for r in range(3, 8):
        h_cost[0, r, 1] = h_cost[0, r, 2] = 0.1  # a cheap way from the start up to it
    h_cost[0, 8, 14] = 1.0  # and a goal the search leaves for last
    kw = dict(g_ratio=0.4, h_cost_weight=100.0, move_cost_weight=1.0)
    last = DifferentiableAStar(**kw)(torch.zeros(1, 16, 16, dtype=torch.float64), free, start,
                                     goal, max_steps=40, h_cost=h_cost)
    best = DifferentiableAStar(budget_end="best", **kw)(
        torch.zeros(1, 16, 16, dtype=torch.float64), free, start, goal, max_steps=40,
        h_cost=h_cost)
    assert int(best.stop[0]) == STOP_CAP and int(last.stop[0]) == STOP_CAP
    assert best.cell_paths()[0][-1].tolist() == [2, 2]
    assert last.cell_paths()[0][-1].tolist() != [2, 2]
    with pytest.raises(ValueError, match="budget_end"):
        DifferentiableAStar(budget_end="first")
