import numpy as np
import pytest

from planners.exact.grid import grid_distances
from planners.worlds.maps import Map2D
from planners.worlds.paths import STEP_LENGTH, map_checker, path_length
from planners.data.prm import PRMConfig, build_roadmap, expert_paths

GAP = (40, 46)  # free columns of the wall


def open_map():
    return Map2D.from_occupancy(np.zeros((64, 64), bool))


def wall_map():
    occ = np.zeros((64, 64), bool)
    occ[30:34, :] = True
    occ[30:34, GAP[0] : GAP[1]] = False
    return Map2D.from_occupancy(occ)


DEFAULT = PRMConfig()


def grid_optimum_m(m, start, goal):
    """Exact 8-connected grid path length (m) between the cells of start and goal."""
    (sr,), (sc,) = m.to_cell(start)
    (gr,), (gc,) = m.to_cell(goal)
    return grid_distances(~m.inflated(), (gr, gc))[sr, sc] * m.resolution


def check_demo(m, start, goal, path, cfg=DEFAULT):
    np.testing.assert_array_equal(path[0], start)
    np.testing.assert_array_equal(path[-1], goal)
    assert np.linalg.norm(goal - start) >= cfg.min_start_goal_dist
    assert map_checker(m, cfg.radius)(path[:-1], path[1:]).all()
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    # equal arc-length steps: every step is STEP_LENGTH except the last (shorter) and the few
    # chords that cut a corner of the smoothed polyline (a bit shorter)
    assert np.all(steps <= cfg.step + 1e-9) and steps[-1] > 0
    assert np.isclose(steps[:-1], cfg.step).mean() >= 0.8
    return steps


def test_roadmap_nodes_free_and_edges_collision_free():
    m = wall_map()
    rm = build_roadmap(m, np.random.default_rng(0), PRMConfig(n_samples=300))
    assert rm.nodes.shape == (300, 2)
    assert m.is_free(rm.nodes).all()
    assert map_checker(m)(rm.nodes[rm.edges[:, 0]], rm.nodes[rm.edges[:, 1]]).all()
    assert (rm.graph != rm.graph.T).nnz == 0
    assert rm.n_components >= 1 and rm.labels.shape == (300,)


def test_open_map_paths_are_near_the_grid_optimum():
    m = open_map()
    demos = expert_paths(m, 20, np.random.default_rng(0))
    assert len(demos) == 20
    for start, goal, path in demos:
        steps = check_demo(m, start, goal, path)
        # the open free space is convex: the smoothed path is the straight segment
        np.testing.assert_allclose(steps[:-1], STEP_LENGTH)
        length = path_length(path)
        assert length == pytest.approx(np.linalg.norm(goal - start))
        assert length <= 1.15 * grid_optimum_m(m, start, goal) + m.resolution


def test_wall_with_gap_paths_go_through_the_gap():
    m = wall_map()
    demos = expert_paths(m, 25, np.random.default_rng(3))
    y_lo, y_hi = m.to_world(33, 0)[0, 1], m.to_world(30, 0)[0, 1]
    x_lo, x_hi = m.to_world(0, GAP[0])[0, 0], m.to_world(0, GAP[1] - 1)[0, 0]
    crossing = 0
    for start, goal, path in demos:
        check_demo(m, start, goal, path)
        in_wall_rows = (path[:, 1] >= y_lo) & (path[:, 1] <= y_hi)
        assert np.all((path[in_wall_rows, 0] >= x_lo) & (path[in_wall_rows, 0] <= x_hi))
        crossing += (start[1] - 5.0) * (goal[1] - 5.0) < 0
        assert path_length(path) <= 1.15 * grid_optimum_m(m, start, goal) + m.resolution
    assert crossing > 0  # some demonstrations cross the wall


def test_determinism_and_seed_dependence():
    m = wall_map()
    a = expert_paths(m, 10, np.random.default_rng(5))
    b = expert_paths(m, 10, np.random.default_rng(5))
    c = expert_paths(m, 10, np.random.default_rng(6))
    for (s1, g1, p1), (s2, g2, p2) in zip(a, b, strict=True):
        np.testing.assert_array_equal(s1, s2)
        np.testing.assert_array_equal(g1, g2)
        np.testing.assert_array_equal(p1, p2)
    assert not np.array_equal(a[0][2], c[0][2])


def test_custom_step_and_impossible_maps():
    m = open_map()
    cfg = PRMConfig(n_samples=200, step=0.1)
    for start, goal, path in expert_paths(m, 5, np.random.default_rng(1), cfg):
        check_demo(m, start, goal, path, cfg)
    # free space too small for start/goal pairs 3 m apart
    occ = np.ones((64, 64), bool)
    occ[5:15, 5:15] = False
    with pytest.raises(ValueError, match="could only find"):
        expert_paths(Map2D.from_occupancy(occ), 5, np.random.default_rng(0))
    with pytest.raises(ValueError, match="no free cell"):
        expert_paths(Map2D.from_occupancy(np.ones((64, 64), bool)), 1, np.random.default_rng(0))
    with pytest.raises(ValueError, match="PRMConfig"):
        PRMConfig(k=0)
