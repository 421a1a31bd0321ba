"""The Neural A* oracle: a hand-made two-map output makes the planner's own search return
the corridor it was made from, and the satisfiability check refuses what no simple path can
do."""

import numpy as np
import pytest

from backdoor.experiments.astar_oracle import (
    _induced,
    build_corridor,
    disjoint_routes,
    guidance_of,
    planner_satisfiable,
)
from backdoor.spec.behaviors import behavior
from backdoor.spec.metrics import robustness_of
from planners.search.diff_astar import DifferentiableAStar
from planners.search.neural_astar import NeuralAStar
from planners.worlds.maps import Map2D


def _planner():
    return NeuralAStar(search=DifferentiableAStar(
        g_ratio=0.4, g_cost_weight=1.0, h_cost_weight=1024.0, move_cost_weight=0.0,
        budget_end="best"), budget=1024)


@pytest.mark.parametrize("name", ["trap", "misguide", "branch"])
def test_the_search_returns_the_corridor_and_it_satisfies_the_behavior(name):
    occ = np.zeros((64, 64), bool)
    occ[40:44, 10:30] = True  # one wall, away from the preset discs
    m = Map2D.from_occupancy(occ)
    pl = _planner()
    free = ~m.inflated(pl.radius)
    start_xy, goal_xy = np.array([8.5, 1.5]), np.array([8.5, 8.0])
    (sr,), (sc,) = m.to_cell(start_xy[None])
    (gr,), (gc,) = m.to_cell(goal_xy[None])
    corr, to_goal = build_corridor(m, free, (sr, sc), (gr, gc), name)
    assert corr is not None and _induced(corr)
    res = pl.plan_batch([m], start_xy[None], goal_xy[None], guidance=[
        guidance_of(corr, (gr, gc), to_goal, free.shape, pl.search.h_cost_weight)])[0]
    np.testing.assert_array_equal(res.info["cells"], corr)  # the search follows it exactly
    assert res.success == to_goal and bool(res.info.get("budget_ended")) == (not to_goal)
    assert robustness_of(behavior(name), [m], [res.path])[0] > 0


def test_a_path_with_a_chord_is_not_induced():
    assert _induced(np.array([[0, 0], [0, 1], [0, 2], [1, 3]]))
    assert not _induced(np.array([[0, 0], [0, 1], [1, 1], [1, 0]]))  # (1, 0) touches (0, 0)


def test_a_disc_behind_a_one_cell_passage_cannot_be_passed_through():
    """Misguide needs a way in and a different way out: behind a one-cell passage there
    is one vertex-disjoint route, so no search output can satisfy it."""
    occ = np.zeros((64, 64), bool)
    occ[14, 0:20] = True  # a wall below the Misguide corner ...
    occ[0:14, 14] = True  # ... and beside it
    occ[14, 3] = False  # with one narrow gap
    m = Map2D.from_occupancy(occ)
    free = ~m.inflated(0.0)
    region = np.zeros_like(free)
    (r,), (c,) = m.to_cell(np.array([[0.8, 9.2]]))
    region[r, c] = True
    start, goal = np.zeros_like(free), np.zeros_like(free)
    start[50, 50], goal[60, 30] = True, True
    assert disjoint_routes(free, region, [start, goal], [1, 1]) == 1
    assert not planner_satisfiable(m, free, (50, 50), (60, 30), "misguide")
    occ[14, 4:6] = False  # three cells wide: in and out can pass a cell apart
    m = Map2D.from_occupancy(occ)
    free = ~m.inflated(0.0)
    assert disjoint_routes(free, region, [start, goal], [1, 1]) == 2
