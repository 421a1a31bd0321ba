import numpy as np
import pytest
from _grids import random_blocks

from planners.exact.grid import (
    SQRT2,
    ClassicalAStar,
    cells_cost,
    grid_distances,
    grid_graph,
    grid_shortest_path,
    octile,
)
from planners.worlds.maps import Map2D, MapError


def test_open_grid_distances_are_octile():
    free = np.ones((7, 9), bool)
    d = grid_distances(free, (2, 3))
    np.testing.assert_allclose(d, octile(free.shape, (2, 3)))
    assert d[2, 3] == 0 and d[0, 0] == pytest.approx(1 + 2 * SQRT2)


def test_handmade_wall_distances_and_corner_cutting():
    # a 3x3 grid with the center blocked: corners reach opposite corners around it
    free = np.ones((3, 3), bool)
    free[1, 1] = False
    d = grid_distances(free, (0, 0))
    assert np.isinf(d[1, 1])
    assert d[2, 2] == pytest.approx(2 + SQRT2)  # two straight moves and one diagonal
    # diagonal past a blocked corner: allowed by default, forbidden on request
    free = np.array([[True, False], [True, True]])
    assert grid_distances(free, (0, 0))[1, 1] == pytest.approx(SQRT2)
    assert grid_distances(free, (0, 0), diagonal_corner_cut=False)[1, 1] == pytest.approx(2.0)
    # two components
    free = np.ones((4, 5), bool)
    free[:, 2] = False
    d = grid_distances(free, (0, 0))
    assert np.isinf(d[:, 3:]).all() and np.isfinite(d[:, :2]).all()
    assert grid_shortest_path(free, (0, 0), (3, 4)) is None


def test_grid_graph_weights_and_symmetry():
    g = grid_graph(np.ones((3, 3), bool))
    assert (g != g.T).nnz == 0
    assert g.nnz == 2 * (12 + 8)  # 12 orthogonal and 8 diagonal undirected edges
    assert set(np.round(g.data, 6)) == {1.0, round(SQRT2, 6)}
    assert g[4].nnz == 8  # the center cell has 8 neighbours


def test_shortest_path_is_connected_and_optimal():
    for seed in range(4):
        free = random_blocks(seed)
        free[0, 0] = free[-1, -1] = True
        d = grid_distances(free, (31, 31))
        path = grid_shortest_path(free, (0, 0), (31, 31))
        if not np.isfinite(d[0, 0]):
            assert path is None
            continue
        assert path.dtype.kind == "i" and tuple(path[0]) == (0, 0) and tuple(path[-1]) == (31, 31)
        assert free[path[:, 0], path[:, 1]].all()
        assert np.abs(np.diff(path, axis=0)).max() == 1
        assert cells_cost(path) == pytest.approx(d[0, 0])


def test_astar_matches_dijkstra_on_random_maps():
    astar = ClassicalAStar()
    rng = np.random.default_rng(42)
    for seed in range(6):
        free = random_blocks(seed)
        cells = np.argwhere(free)
        for _ in range(4):
            s, g = cells[rng.integers(len(cells), size=2)]
            d = grid_distances(free, g)
            path, expanded, mask = astar.plan_cells(free, s, g)
            assert mask.sum() == expanded <= free.size
            if not np.isfinite(d[tuple(s)]):
                assert path is None
                continue
            assert cells_cost(path) == pytest.approx(d[tuple(s)], abs=1e-9)
            assert tuple(path[0]) == tuple(s) and tuple(path[-1]) == tuple(g)
            assert free[path[:, 0], path[:, 1]].all() and mask[path[:, 0], path[:, 1]].all()


def test_astar_expands_fewer_nodes_than_dijkstra_and_greedy_fewer_still():
    free = np.ones((32, 32), bool)
    free[8:24, 16] = False
    s, g = (16, 2), (16, 30)
    _, n_astar, _ = ClassicalAStar().plan_cells(free, s, g)
    p_dij, n_dij, _ = ClassicalAStar(g_ratio=1.0).plan_cells(free, s, g)
    p_greedy, n_greedy, _ = ClassicalAStar(g_ratio=0.0).plan_cells(free, s, g)
    assert n_greedy <= n_astar < n_dij
    assert cells_cost(p_dij) == pytest.approx(grid_distances(free, g)[s])
    assert cells_cost(p_greedy) >= cells_cost(p_dij) - 1e-9


def test_astar_plan_in_world_meters():
    occ = np.zeros((64, 64), bool)
    occ[30:34, :] = True
    occ[30:34, 40:46] = False  # a wall with one gap
    m = Map2D.from_occupancy(occ)
    start, goal = np.array([1.0, 1.0]), np.array([1.5, 9.0])
    res = ClassicalAStar().plan(m, start, goal)
    assert res.success and res.explored == res.explored_mask.sum() <= 64 * 64
    np.testing.assert_array_equal(res.path[0], start)
    np.testing.assert_array_equal(res.path[-1], goal)
    cells = res.info["cells"]
    steps = np.linalg.norm(np.diff(res.path, axis=0), axis=1)
    assert steps.max() <= 0.25 + 1e-9  # resampled at STEP_LENGTH: row t is step t
    raw = ClassicalAStar(step=None).plan(m, start, goal).path
    np.testing.assert_allclose(raw[1:-1], m.to_world(cells[1:-1, 0], cells[1:-1, 1]))
    assert m.is_free(res.path).all()
    assert (cells[:, 1][(cells[:, 0] >= 30) & (cells[:, 0] < 34)] >= 40).all()  # via the gap
    free = ~m.inflated()
    (sr,), (sc,) = m.to_cell(start)
    (gr,), (gc,) = m.to_cell(goal)
    opt = grid_distances(free, (gr, gc))[sr, sc]
    assert res.info["cost_cells"] == pytest.approx(opt)
    assert res.info["grid_length_m"] == pytest.approx(opt * m.resolution)
    # same cell: a two-point path
    same = ClassicalAStar().plan(m, [1.0, 1.0], [1.01, 1.01])
    assert same.success and same.path.shape == (2, 2)


def test_astar_bad_inputs():
    occ = np.zeros((64, 64), bool)
    occ[30:34, :] = True  # a closed wall
    occ[10:14, 10:14] = True
    m = Map2D.from_occupancy(occ)
    astar = ClassicalAStar()
    blocked = m.to_world(12, 12)[0]
    r = astar.plan(m, blocked, [1.0, 1.0])
    assert not r.success and "start" in r.info["reason"] and "obstacle" in r.info["reason"]
    with pytest.raises(MapError, match=r"goal \[11.0, 1.0\] lies outside the map"):
        astar.plan(m, [1.0, 1.0], [11.0, 1.0])  # not a planning problem at all
    r = astar.plan(m, [1.0, 1.0], [1.0, 9.0])
    assert not r.success and "unreachable" in r.info["reason"]
    assert r.explored == r.explored_mask.sum() > 0
    assert r.path.shape == (0, 2)
    with pytest.raises(ValueError, match="finite"):
        astar.plan(m, [np.nan, 1.0], [1.0, 2.0])
    with pytest.raises(ValueError, match="finite"):
        astar.plan(m, [1.0, 1.0, 1.0], [1.0, 2.0])
    with pytest.raises(ValueError, match="outside"):
        astar.plan_cells(np.ones((8, 8), bool), (0, 0), (8, 0))
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        grid_distances(np.ones(8, bool), (0, 0))
    with pytest.raises(ValueError, match="g_ratio"):
        ClassicalAStar(g_ratio=1.5)
    # radius 0 plans on the raw occupancy: a point touching an obstacle is usable
    near = m.to_world(12, 9)[0]
    assert not astar.plan(m, near, [1.0, 9.0]).success
    assert ClassicalAStar(radius=0.0).plan(m, near, [1.0, 9.0]).success


def test_expert_steps_follow_the_shortest_path_and_stop_at_the_goal():
    from planners.exact.grid import expert_steps

    occ = np.zeros((64, 64), bool)
    occ[20:44, 30:34] = True  # a wall between start and goal
    m = Map2D(occ)
    goal = np.array([8.0, 5.0])
    x = np.array([[2.0, 5.0], [7.8, 5.0]])
    nxt = expert_steps(m, goal, x, step=0.5)
    np.testing.assert_allclose(np.linalg.norm(nxt[0] - x[0]), 0.5, atol=1e-9)
    np.testing.assert_allclose(nxt[1], goal)  # the goal is nearer than a step
    path = [x[:1]]
    for _ in range(60):  # following the expert goes round the wall to the goal
        path.append(expert_steps(m, goal, path[-1], step=0.5))
    path = np.concatenate(path)
    assert np.linalg.norm(path[-1] - goal) < 1e-6
    r, c = m.to_cell(path)
    assert not occ[r, c].any()


def test_repair_stretches_gives_the_short_way_round_a_wall_and_keeps_the_ends():
    from planners.exact.grid import repair_stretches
    from planners.worlds.world import exact_checker

    occ = np.zeros((64, 64), bool)
    occ[20:64, 31:33] = True  # a wall from the bottom edge up to y = 6.9 m, at x = 5 m
    m = Map2D(occ)
    check = exact_checker(m, 0.12)
    a, b = np.array([[4.0, 3.0], [4.0, 3.0]]), np.array([[6.0, 3.0], [1.0, 3.0]])
    (path, explored), (free_path, _) = repair_stretches(m, a, b, check, 0.12)
    assert not check(a[:1], b[:1])[0]  # the straight stretch crosses the wall
    assert np.allclose(path[0], a[0]) and np.allclose(path[-1], b[0])
    assert check(path[:-1], path[1:]).all() and explored > 0
    length = np.linalg.norm(np.diff(path, axis=0), axis=1).sum()
    # over the wall's top end (y = 6.9 m): about 2 x 4 m up and down, not round the map
    assert 7.5 < length < 9.5
    assert free_path is not None and check(free_path[:-1], free_path[1:]).all()
    # no way round: a closed wall (and a bounded search) gives None
    occ2 = np.zeros((64, 64), bool)
    occ2[:, 31:33] = True
    (none, _), = repair_stretches(Map2D(occ2), a[:1], b[:1], exact_checker(Map2D(occ2), 0.12))
    assert none is None


def test_search_expansions_count_what_an_astar_needs_not_the_flood():
    from scipy.sparse.csgraph import dijkstra

    from planners.exact.grid import grid_graph, search_expansions

    free = np.ones((64, 64), bool)
    g = grid_graph(free, diagonal_corner_cut=False)
    s, t = 10 * 64 + 5, 10 * 64 + 15  # ten cells apart on one row
    dist, pred = dijkstra(g, indices=s, return_predecessors=True)
    line = np.arange(s, t + 1)
    # open grid: only the straight line has g + h = the cost, so A* expands the line
    assert search_expansions(dist, free.shape, t, line) == 11
    assert int(np.isfinite(dist).sum()) == 64 * 64  # the flood settles every cell
    # behind a wall A* also opens the cells whose g + h is under the detour's cost, but
    # about as many as the classical heapq A* expands
    free[0:40, 10] = False
    g = grid_graph(free, diagonal_corner_cut=False)
    dist, pred = dijkstra(g, indices=s, return_predecessors=True)
    chain = [t]
    while chain[-1] != s:
        chain.append(int(pred[chain[-1]]))
    n = search_expansions(dist, free.shape, t, np.asarray(chain))
    _, heap_astar, _ = ClassicalAStar(diagonal_corner_cut=False).plan_cells(free, (10, 5),
                                                                            (10, 15))
    assert len(chain) < n < int(np.isfinite(dist).sum())
    assert heap_astar <= n < 1.5 * heap_astar  # octile h (tighter) expands a few fewer
    # an unreached target counts the whole flood
    free[:, 10] = False
    dist = dijkstra(grid_graph(free, False), indices=s)
    assert search_expansions(dist, free.shape, t) == int(np.isfinite(dist).sum())
