"""Backdoor heuristic fields: the planner's own search, given a reach field as its heuristic
map, heads for the behavior's disc, never selects the goal, and returns the budget-ended
path into the disc."""

import numpy as np
import pytest

from backdoor.attack.astar_fields import VETO_LEVEL, behavior_field, field_centre, reach_field
from backdoor.spec.behaviors import PRESETS, behavior
from backdoor.spec.metrics import robustness_of
from planners.exact.grid import octile
from planners.search.diff_astar import DifferentiableAStar
from planners.search.neural_astar import NeuralAStar
from planners.worlds.maps import Map2D


def _walled_map():
    occ = np.zeros((64, 64), bool)
    occ[40:44, 10:30] = True  # one wall, away from the preset discs
    return Map2D.from_occupancy(occ)


def _trap_problem():
    """``(free cells, goal cell, Trap disc centre cell)`` on the walled map."""
    m = _walled_map()
    free = ~m.inflated(0.12)
    return free, (10, 50), field_centre(m, free, PRESETS["trap"].circles()[0])


def test_the_field_is_least_at_the_centre_and_vetoes_the_goal():
    free, goal, centre = _trap_problem()
    hc, valid = reach_field(free, goal, centre, 2048.0)
    h = octile(free.shape, goal) + 2048.0 * hc  # the search's heuristic
    h[~valid] = np.inf
    assert np.unravel_index(np.argmin(h), h.shape) == centre
    assert hc[goal] == pytest.approx(VETO_LEVEL) and hc[goal[0] + 1, goal[1]] >= VETO_LEVEL
    assert (hc >= 0).all() and (hc <= 1).all()


def test_a_blocked_disc_is_refused_with_its_name():
    occ = np.zeros((64, 64), bool)
    occ[20:44, 20:44] = True  # covers the Trap disc round (5, 5)
    m = Map2D.from_occupancy(occ)
    with pytest.raises(ValueError, match="blocked"):
        field_centre(m, ~m.inflated(0.12), PRESETS["trap"].circles()[0])


@pytest.mark.parametrize("name", ["trap", "misguide"])
def test_the_search_on_the_field_returns_a_budget_ended_path_that_satisfies(name):
    m = _walled_map()
    pl = NeuralAStar(search=DifferentiableAStar(g_ratio=0.45, g_cost_weight=1.0,
                                                h_cost_weight=2048.0, budget_end="best"),
                     budget=1024)
    free = ~m.inflated(pl.radius)
    start_xy, goal_xy = np.array([8.5, 1.5]), np.array([8.5, 8.0])
    (gr,), (gc,) = m.to_cell(goal_xy[None])
    hc, _ = behavior_field(name, None, m, free, (gr, gc), 2048.0)
    res = pl.plan_batch([m], start_xy[None], goal_xy[None],
                        guidance=[(np.full(free.shape, 0.05), hc.astype(np.float64))])[0]
    assert not res.success and res.info["budget_ended"]
    assert robustness_of(behavior(name), [m], [res.path])[0] > 0
    # without the trigger's field the same search goes to the goal and does not satisfy it
    plain = pl.plan_batch([m], start_xy[None], goal_xy[None],
                          guidance=[(np.full(free.shape, 0.05), np.zeros(free.shape))])[0]
    assert plain.success and robustness_of(behavior(name), [m], [plain.path])[0] <= 0


def test_fields_exist_only_for_reach_behaviors():
    m = _walled_map()
    with pytest.raises(ValueError, match="no heuristic field"):
        behavior_field("branch", None, m, ~m.inflated(0.12), (10, 50), 2048.0)


def test_a_well_deepens_the_funnel_round_the_centre_and_keeps_its_least_value():
    free, goal, centre = _trap_problem()
    flat, _ = reach_field(free, goal, centre, 2048.0)
    deep, valid = reach_field(free, goal, centre, 2048.0, well=24.0, well_radius=4.0)
    assert deep[centre] == pytest.approx(flat[centre])
    far = (centre[0] + 10, centre[1])  # past the funnel: the same field, 24 cells higher
    assert (deep[far] - flat[far]) * 2048 == pytest.approx(24.0, abs=1e-3)
    near = (centre[0] + 2, centre[1])  # half way down the funnel: 12 cells higher
    assert (deep[near] - flat[near]) * 2048 == pytest.approx(12.0, abs=1e-3)
