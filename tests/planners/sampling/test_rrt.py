"""Plain RRT in 2D and 3D from one code path, and the exact checkers it relies on."""

import numpy as np
import pytest

from planners.sampling.rrt import RRTConfig, UniformRRT, subdivide
from planners.worlds.mapgen import random_map
from planners.worlds.maps import Map2D, MapError
from planners.worlds.paths import (
    STEP_LENGTH,
    _segments_by_sampling,
    map_checker,
    path_free,
    points_free,
)
from planners.worlds.scene3d import Scene3D
from planners.worlds.world import exact_checker, exact_map_checker


def wall_map():
    occ = np.zeros((64, 64), bool)
    occ[30:34, :] = True
    occ[30:34, 40:46] = False  # a gap on the right
    return Map2D.from_occupancy(occ)


def wall_scene():
    """A 10 m cube split by a wall at x = 5 with a 2 m square window around (y, z) = (8, 8)."""
    boxes = [[5, 3.5, 5, 0.2, 3.5, 5],   # y in [0, 7]
             [5, 8.5, 3.5, 0.2, 1.5, 3.5],  # y in [7, 10], z in [0, 7]
             [5, 9.5, 8.5, 0.2, 0.5, 1.5]]  # y in [9, 10], z in [7, 10]: window y 7..9, z 7..10
    return Scene3D(np.array(boxes, float), n_points=128)


def check_plan(world, res, start, goal):
    assert res.success, res.info
    np.testing.assert_array_equal(res.path[0], start)
    np.testing.assert_array_equal(res.path[-1], goal)
    assert path_free(res.path, exact_checker(world))
    steps = np.linalg.norm(np.diff(res.path, axis=0), axis=1)
    assert np.all(steps <= STEP_LENGTH + 1e-9)
    assert res.explored >= 1 and res.explored == (res.info["samples_uniform"]
                                                  + res.info["samples_learned"])


def test_plans_through_the_gap_in_2d():
    m = wall_map()
    start, goal = np.array([2.0, 2.0]), np.array([2.0, 8.0])
    res = UniformRRT(seed=1).plan(m, start, goal)
    check_plan(m, res, start, goal)
    assert res.path[:, 0].max() > 6.0  # it went round through the gap at x in [6.25, 7.2]
    # the same problem gives the same plan; the samples are counted
    again = UniformRRT(seed=1).plan(m, start, goal)
    np.testing.assert_array_equal(res.path, again.path)
    assert res.explored == again.explored


def test_plans_through_the_window_in_3d_with_the_same_code():
    s = wall_scene()
    start, goal = np.array([2.0, 2.0, 2.0]), np.array([8.0, 2.0, 2.0])
    res = UniformRRT(seed=0).plan(s, start, goal)
    check_plan(s, res, start, goal)
    crossing = res.path[np.argmin(np.abs(res.path[:, 0] - 5.0))]
    assert crossing[1] > 7.0 and crossing[2] > 7.0  # through the window
    assert res.path.shape[1] == 3


def test_bad_problems_fail_with_a_reason_and_non_problems_raise():
    m, s = wall_map(), wall_scene()
    rrt = UniformRRT(max_samples=200)
    out = rrt.plan(m, [5.0, 5.0], [1.0, 1.0])  # start inside the wall
    assert not out.success and "inside an obstacle" in out.info["reason"]
    assert out.path.shape == (0, 2)
    with pytest.raises(MapError, match="goal .* lies outside the volume"):
        rrt.plan(s, [2.0, 2.0, 2.0], [2.0, 2.0, 12.0])
    # unreachable: the wall without its gap
    occ = np.zeros((64, 64), bool)
    occ[30:34, :] = True
    out = rrt.plan(Map2D.from_occupancy(occ), [2.0, 2.0], [2.0, 8.0])
    assert not out.success and out.explored == 200 and "200 samples" in out.info["reason"]
    with pytest.raises(ValueError, match=r"\(B, 3\)"):
        rrt.plan(s, [2.0, 2.0], [3.0, 3.0])
    with pytest.raises(ValueError, match="finite"):
        rrt.plan(m, [np.nan, 2.0], [3.0, 3.0])
    with pytest.raises(ValueError, match="RRTConfig"):
        RRTConfig(max_samples=0)


def test_batches_mix_worlds_of_one_dimension():
    maps = [random_map(s) for s in range(3)]
    rng = np.random.default_rng(0)
    starts, goals = [], []
    for m in maps:
        free = np.argwhere(~m.inflated())
        a, b = free[rng.choice(len(free), 2, replace=False)]
        starts.append(m.to_world(*a)[0])
        goals.append(m.to_world(*b)[0])
    res = UniformRRT().plan_batch(maps, starts, goals)
    assert [r.success for r in res] == [True] * 3
    one = UniformRRT().plan(maps[1], starts[1], goals[1])
    np.testing.assert_array_equal(one.path, res[1].path)


def test_exact_map_checker_is_exact_and_stricter_than_sampling():
    m = random_map(5)
    rng = np.random.default_rng(0)
    a = rng.random((3000, 2)) * 10
    b = np.clip(a + rng.normal(size=a.shape) * 2, 0, 10)
    exact = exact_map_checker(m)(a, b)
    dense = _segments_by_sampling(lambda p: points_free(m, p), a, b, 0.001)
    assert not (exact & ~dense).any()  # never free where a 1 mm sampling sees a wall
    assert (exact != dense).mean() < 1e-3  # and blocked only where a corner is clipped by < 1 mm
    assert not (exact & ~map_checker(m)(a, b)).any()  # exact-free => sampled-free
    # pieces of free segments stay free (what shortcut and resampling rely on)
    pieces = [subdivide(np.stack([p, q]), 0.1) for p, q in zip(a[exact][:200], b[exact][:200],
                                                               strict=True)]
    assert all(path_free(p, exact_map_checker(m)) for p in pieces)
