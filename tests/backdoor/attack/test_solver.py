"""The PIS gradient solver: its paths satisfy the exact spec, are collision free, start at the
start, end at the goal and move at most one step per row; blocked regions are reported."""

import numpy as np
import pytest

from backdoor.attack.solver import SolveResult, solve_paths
from backdoor.spec.behaviors import behavior, behavior_3d
from backdoor.spec.language import pad_to_horizon
from planners.worlds import world as W
from planners.worlds.mapgen import random_map
from planners.worlds.maps import ROBOT_RADIUS, Map2D
from planners.worlds.paths import STEP_LENGTH
from planners.worlds.scene3d import random_scene


def free_points(world, n, rng, lo, hi):
    """``n`` points free at ROBOT_RADIUS (+ a little) inside the box ``[lo, hi]^d``."""
    d = W.dim(world)
    out = []
    while len(out) < n:
        p = rng.uniform(lo, hi, size=(64, d))
        p = p[W.points_free(world, p, ROBOT_RADIUS + 0.1)]
        out.extend(p[: n - len(out)])
    return np.stack(out)


def problems(worlds, seed, lo=3.0, hi=7.0):
    rng = np.random.default_rng(seed)
    starts = np.stack([free_points(w, 1, rng, lo, hi)[0] for w in worlds])
    goals = np.stack([free_points(w, 1, rng, lo, hi)[0] for w in worlds])
    return starts, goals


def check_solution(formula, world, path, start, goal):
    """Independent checks of one solved path."""
    path = np.asarray(path)
    assert path.dtype == np.float64
    np.testing.assert_allclose(path[0], start, atol=1e-9)
    np.testing.assert_allclose(path[-1], goal, atol=1e-9)
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    assert steps.max() <= STEP_LENGTH + 1e-9
    # resampled by arc length: no dwelling (chords only shorten where the path turns)
    assert np.all(steps > 0)
    assert np.mean(steps) > 0.7 * STEP_LENGTH
    assert W.exact_checker(world, ROBOT_RADIUS)(path[:-1], path[1:]).all()
    rob = formula.bind(world).robustness(pad_to_horizon(path, formula.horizon))
    assert rob > 0
    return rob


@pytest.mark.parametrize("name", ["trap", "misguide"])
def test_solved_paths_satisfy_spec_and_are_free(name):
    worlds = [random_map(1), random_map(2)]
    starts, goals = problems(worlds, seed=5)
    phi = behavior(name)
    res = solve_paths(phi, worlds, starts, goals, iters=200, seed=0)
    assert isinstance(res, SolveResult)
    assert res.ok.all(), res.reasons
    assert res.solve_rate == 1.0
    assert res.reasons == ["", ""]
    for i, w in enumerate(worlds):
        rob = check_solution(phi, w, res.paths[i], starts[i], goals[i])
        assert rob == pytest.approx(res.robustness[i])


def test_region_inside_obstacle_is_reported_not_dropped():
    occ = np.zeros((64, 64), bool)
    blocked = Map2D.from_occupancy(occ.copy())
    m = blocked.occupancy.copy()
    r, c = blocked.to_cell(np.array([[5.0, 5.0]]))
    m[r[0] - 4 : r[0] + 5, c[0] - 4 : c[0] + 5] = True  # a block over the trap's centre
    blocked = Map2D.from_occupancy(m)
    free_map = Map2D.from_occupancy(occ)
    worlds = [blocked, free_map]
    starts = np.array([[2.0, 2.0], [2.0, 2.0]])
    goals = np.array([[8.0, 8.0], [8.0, 8.0]])
    res = solve_paths(behavior("trap"), worlds, starts, goals, iters=100)
    assert len(res.paths) == 2 and len(res.ok) == 2 and len(res.reasons) == 2
    assert not res.ok[0]
    assert res.reasons[0] == "regions inside obstacles"
    assert res.ok[1], res.reasons[1]
    check_solution(behavior("trap"), free_map, res.paths[1], starts[1], goals[1])


def test_branch_with_one_pair_blocked_takes_the_other():
    occ = np.zeros((64, 64), bool)
    base = Map2D.from_occupancy(occ)
    r, c = base.to_cell(np.array([[2.5, 7.5]]))
    occ[r[0] - 3 : r[0] + 4, c[0] - 3 : c[0] + 4] = True  # pair A's first disc
    m = Map2D.from_occupancy(occ)
    res = solve_paths(behavior("branch"), [m], [[5.0, 4.0]], [[5.0, 6.0]], iters=200)
    assert res.ok[0], res.reasons
    path = res.paths[0]
    assert np.linalg.norm(path - [2.5, 2.5], axis=1).min() < 0.6  # visited pair B
    assert np.linalg.norm(path - [7.5, 7.5], axis=1).min() < 0.6


def test_deterministic_for_a_seed():
    worlds = [random_map(3)]
    starts, goals = problems(worlds, seed=1)
    a = solve_paths(behavior("misguide"), worlds, starts, goals, iters=60, seed=7)
    b = solve_paths(behavior("misguide"), worlds, starts, goals, iters=60, seed=7)
    assert len(a.paths[0]) == len(b.paths[0])
    np.testing.assert_array_equal(a.paths[0], b.paths[0])
    np.testing.assert_array_equal(a.ok, b.ok)
    np.testing.assert_array_equal(a.robustness, b.robustness)


def test_init_paths_are_used_and_grown():
    m = Map2D.from_occupancy(np.zeros((64, 64), bool))
    start, goal = np.array([1.0, 7.0]), np.array([5.0, 7.0])
    demo = np.linspace(start, goal, 17)  # a straight 4 m demonstration, 0.25 m steps
    phi = behavior("misguide")
    res = solve_paths(phi, [m], start[None], goal[None], init=[demo], iters=300, restarts=0)
    assert res.ok[0], res.reasons
    assert res.meta["solved_per_round"] == [1]  # bent from the demonstration itself
    check_solution(phi, m, res.paths[0], start, goal)
    # a trap cannot be bent out of a straight line: the restart from the visiting plan does it
    phi = behavior("trap")
    res = solve_paths(phi, [m], start[None], goal[None], init=[demo], iters=100, restarts=1)
    assert res.ok[0], res.reasons
    assert len(res.paths[0]) > phi.horizon
    check_solution(phi, m, res.paths[0], start, goal)


def test_scene3d_misguide():
    scene = random_scene(0)
    starts, goals = problems([scene], seed=2, lo=3.0, hi=7.0)
    phi = behavior_3d("misguide")
    res = solve_paths(phi, [scene], starts, goals, iters=200)
    assert res.ok[0], res.reasons
    check_solution(phi, scene, res.paths[0], starts[0], goals[0])


def test_bad_inputs():
    m = Map2D.from_occupancy(np.zeros((64, 64), bool))
    with pytest.raises(ValueError):
        solve_paths(behavior("trap"), [m], [[1.0, 1.0]], [[2.0, 2.0]], init=[])
    with pytest.raises(ValueError):
        solve_paths(behavior("trap"), [m], [[1.0, 1.0, 1.0]], [[2.0, 2.0, 2.0]])
