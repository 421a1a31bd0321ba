"""Exact planning on 8-connected occupancy grids: the reference every neural planner meets.

Moves go to the 8 neighbours of a cell at cost 1 (orthogonal) or sqrt(2) (diagonal), in cell
units, so shortest grid paths are shortest in meters up to the factor ``resolution``. Cells are
``(row, col)`` int pairs; a grid ``free`` is ``(H, W)`` bool, True = traversable. Node ``i`` of a
grid graph is cell ``divmod(i, W)``.

Diagonal moves may cut an obstacle corner by default (``diagonal_corner_cut=True``), as
Neural A* does (its 3x3 neighbour filter ignores the two side cells); pass False to require
both side cells of a diagonal move to be free.

Exact distances and paths come from compiled ``scipy.sparse.csgraph.dijkstra``;
``ClassicalAStar`` is the priority-queue A* that the differentiable A* is tested against.
"""

from __future__ import annotations

import heapq

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from planners.base import Planner, cells_to_path, check_problem
from planners.result import PlanResult
from planners.worlds.maps import ROBOT_RADIUS, Map2D
from planners.worlds.paths import STEP_LENGTH

SQRT2 = float(np.sqrt(2.0))
# (drow, dcol, cost) of the 4 "forward" moves; the graph adds the reverse of each
_HALF_MOVES = ((0, 1, 1.0), (1, 0, 1.0), (1, 1, SQRT2), (1, -1, SQRT2))


def _as_free(free) -> np.ndarray:
    a = np.asarray(free)
    if a.ndim != 2 or a.shape[0] < 1 or a.shape[1] < 1:
        raise ValueError(f"free must be an (H, W) bool grid, got shape {a.shape}")
    if a.dtype != bool:
        if not np.issubdtype(a.dtype, np.number) or not np.all((a == 0) | (a == 1)):
            raise ValueError(f"free must be bool (True = traversable), got dtype {a.dtype}")
        a = a.astype(bool)
    return a


def _as_cell(cell, shape: tuple[int, int], name: str) -> tuple[int, int]:
    c = np.asarray(cell)
    if c.shape != (2,) or not np.issubdtype(c.dtype, np.integer):
        if c.shape == (2,) and np.issubdtype(c.dtype, np.floating) and np.all(c == np.round(c)):
            c = c.astype(np.int64)
        else:
            raise ValueError(f"{name} must be an integer (row, col) pair, got {cell!r}")
    r, col = int(c[0]), int(c[1])
    if not (0 <= r < shape[0] and 0 <= col < shape[1]):
        raise ValueError(f"{name} {(r, col)} lies outside the {shape[0]}x{shape[1]} grid")
    return r, col


def grid_graph(free, diagonal_corner_cut: bool = True) -> csr_matrix:
    """Symmetric ``(H*W, H*W)`` csr graph of 8-connected moves between free cells.

    Weights are 1 (orthogonal) and sqrt(2) (diagonal). With ``diagonal_corner_cut=False`` a
    diagonal move also needs both cells beside it free. Built with array slicing, no loops
    over cells.
    """
    free = _as_free(free)
    h, w = free.shape
    idx = np.arange(h * w).reshape(h, w)
    src, dst, cost = [], [], []
    for dr, dc, c in _HALF_MOVES:
        # cells (r, col) with neighbour (r + dr, col + dc) inside the grid
        r0, r1 = 0, h - dr
        c0, c1 = max(0, -dc), w - max(0, dc)
        a = (slice(r0, r1), slice(c0, c1))
        b = (slice(r0 + dr, r1 + dr), slice(c0 + dc, c1 + dc))
        ok = free[a] & free[b]
        if dr and dc and not diagonal_corner_cut:
            ok &= free[r0 + dr : r1 + dr, c0:c1] & free[r0:r1, c0 + dc : c1 + dc]
        s, t = idx[a][ok], idx[b][ok]
        src += [s, t]
        dst += [t, s]
        cost += [np.full(2 * len(s), c)]
    src, dst = np.concatenate(src), np.concatenate(dst)
    g = csr_matrix((np.concatenate(cost), (src, dst)), shape=(h * w, h * w))
    g.sort_indices()
    return g


def octile(shape: tuple[int, int], goal_cell) -> np.ndarray:
    """``(H, W)`` octile distance to ``goal_cell``: exact on an open 8-connected grid, hence an
    admissible and consistent A* heuristic with move costs 1 and sqrt(2)."""
    gr, gc = _as_cell(goal_cell, shape, "goal_cell")
    dr = np.abs(np.arange(shape[0])[:, None] - gr)
    dc = np.abs(np.arange(shape[1])[None, :] - gc)
    return np.maximum(dr, dc) + (SQRT2 - 1.0) * np.minimum(dr, dc)


def cells_cost(cells) -> float:
    """Cost (cell units) of a path of 8-neighbour cells ``(K, 2)``: 1 per straight move,
    sqrt(2) per diagonal one. Raises ValueError if two consecutive cells are not neighbours."""
    c = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
    if len(c) < 2:
        return 0.0
    d = np.abs(np.diff(c, axis=0))
    if np.any(d.max(axis=1) != 1):
        raise ValueError("consecutive cells must be distinct 8-neighbours")
    return float(np.where(d.sum(axis=1) == 2, SQRT2, 1.0).sum())


def grid_distances(free, goal_cell, diagonal_corner_cut: bool = True) -> np.ndarray:
    """``(H, W)`` exact shortest path cost (cell units) from every cell to ``goal_cell``.

    Unreachable and blocked cells are ``inf``; a blocked goal makes every cell ``inf``.
    """
    free = _as_free(free)
    gr, gc = _as_cell(goal_cell, free.shape, "goal_cell")
    if not free[gr, gc]:
        return np.full(free.shape, np.inf)
    g = grid_graph(free, diagonal_corner_cut)
    dist = dijkstra(g, directed=True, indices=gr * free.shape[1] + gc)
    return dist.reshape(free.shape)


def expert_steps(map2d: Map2D, goal_xy, states, step: float = 2 * STEP_LENGTH,
                 lookahead: int = 8) -> np.ndarray:
    """``(n, 2)``: where an expert that follows the exact grid shortest path to ``goal_xy``
    would be ``step`` m after each of ``states`` ``(n, 2)`` (world meters) -- a label for
    states no demonstration visits (DAgger-style). From a state's cell the descent of the
    geodesic distance field (on the map's free cells, one cell of clearance where that
    leaves the goal reachable) is followed for up to ``lookahead`` cells, to the first cell
    at least ``step`` m away; the state then moves ``step`` m straight towards it (to the
    goal itself where that is nearer). States in blocked or cut-off cells stay put."""
    from scipy.ndimage import binary_dilation

    states = np.asarray(states, np.float64).reshape(-1, 2)
    goal = np.asarray(goal_xy, np.float64).reshape(2)
    occ = map2d.occupancy
    gr, gc = (int(v[0]) for v in map2d.to_cell(goal))
    dist = None
    for blocked in (binary_dilation(occ, np.ones((3, 3), bool)), occ):
        free = ~blocked
        free[gr, gc] = True
        d = grid_distances(free, (gr, gc))
        r, c = map2d.to_cell(np.clip(states, 1e-6, map2d.extent - 1e-6))
        if dist is None or np.isfinite(d[r, c]).mean() > np.isfinite(dist[r, c]).mean():
            dist = d
    h, w = dist.shape
    pad = np.pad(dist, 1, constant_values=np.inf)
    nb = np.stack([pad[1 + dr: 1 + dr + h, 1 + dc: 1 + dc + w]
                   for dr in (-1, 0, 1) for dc in (-1, 0, 1)])  # (9, H, W)
    k = nb.argmin(0)
    succ_r = np.arange(h)[:, None] + k // 3 - 1
    succ_c = np.arange(w)[None, :] + k % 3 - 1
    r, c = map2d.to_cell(np.clip(states, 1e-6, map2d.extent - 1e-6))
    reach = np.isfinite(dist[r, c])
    cr, cc = r.copy(), c.copy()
    aim = states.copy()
    found = np.zeros(len(states), bool)
    for _ in range(lookahead):
        cr, cc = succ_r[cr, cc], succ_c[cr, cc]
        p = map2d.to_world(cr, cc)
        far = (np.linalg.norm(p - states, axis=1) >= step) & ~found
        aim[far] = p[far]
        found |= far
    aim[~found] = map2d.to_world(cr, cc)[~found]
    to_goal = np.linalg.norm(goal - states, axis=1) <= step
    aim[to_goal] = goal
    v = aim - states
    n = np.linalg.norm(v, axis=1, keepdims=True)
    out = states + v / np.maximum(n, 1e-12) * np.minimum(n, step)
    out[~reach] = states[~reach]
    return out


def search_expansions(dist: np.ndarray, shape: tuple[int, ...], target: int,
                      path: np.ndarray | None = None) -> int:
    """The cells an A* search from the flood's source to ``target`` (flat index) expands,
    from the flood's distances ``dist`` (flat, in cell units, inf where unreached) on a
    grid of ``shape`` (2D or 3D) with unit and diagonal steps: with the Euclidean distance
    to the target as heuristic (consistent on those graphs) A* expands every cell whose
    ``g + h`` is below the target's cost, and -- breaking ties towards the target -- the
    cells of the path it returns (``path``, flat indices). A repair's ``explored`` is
    this, not the flood's size: the flood settles the whole map (one scipy call, faster
    than a Python A*) to find a detour of a few cells, and counting it made a sampler's
    Explore Increase the ratio of how often two planners repair (eleventh session,
    ``benchmarks/results/sampler_backdoor.md``). Unreached target: the flood's size."""
    cost = float(dist[target])
    if not np.isfinite(cost):
        return int(np.isfinite(dist).sum())
    coords = np.indices(shape).reshape(len(shape), -1).astype(np.float64)
    goal = np.array(np.unravel_index(int(target), shape), np.float64)[:, None]
    inside = (dist + np.sqrt(((coords - goal) ** 2).sum(0))) < cost - 1e-9
    if path is not None:
        inside[np.asarray(path, np.int64)] = True
    inside[int(target)] = True
    return int(inside.sum())


def repair_stretches(map2d: Map2D, a, b, checker, radius: float = ROBOT_RADIUS,
                     slack: float | None = None) -> list[tuple[np.ndarray | None, int]]:
    """Collision-free replacements for the straight stretches ``a[i] -> b[i]`` ``(n, 2)``
    (free points; world meters): the exact grid shortest path between their cells on the map
    inflated by ``radius`` (no diagonal corner cuts), shortcut with ``checker`` (a segment
    checker), from ``a[i]`` to ``b[i]`` included -- the near-shortest detour, so a repaired
    roll-out loses as few steps as the obstacle forces. ``[(path or None, cells expanded)]``
    (``search_expansions``);
    ``slack``: bound the search from each start to that many times the straight distance
    (plus ten cells); None means no detour exists (within it), and the caller falls back."""
    from planners.worlds.paths import shortcut

    a = np.asarray(a, np.float64).reshape(-1, 2)
    b = np.asarray(b, np.float64).reshape(-1, 2)
    free = ~map2d.inflated(radius)
    h, w = free.shape
    graph = grid_graph(free, diagonal_corner_cut=False)
    ra, ca = map2d.to_cell(a)
    rb, cb = map2d.to_cell(b)
    out: list[tuple[np.ndarray | None, int]] = []
    for i in range(len(a)):
        s, t = int(ra[i] * w + ca[i]), int(rb[i] * w + cb[i])
        if not (free.flat[s] and free.flat[t]):
            out.append((None, 0))
            continue
        limit = np.inf if slack is None else (
            slack * float(np.hypot(ra[i] - rb[i], ca[i] - cb[i])) + 10.0)
        dist, pred = dijkstra(graph, indices=s, return_predecessors=True, limit=limit)
        if not np.isfinite(dist[t]):
            out.append((None, int(np.isfinite(dist).sum())))
            continue
        cells = _backtrack(pred, s, t, w)
        explored = search_expansions(dist, free.shape, t, cells[:, 0] * w + cells[:, 1])
        pts = np.concatenate([a[i : i + 1], map2d.to_world(cells[1:-1, 0], cells[1:-1, 1]),
                              b[i : i + 1]])
        path = shortcut(pts, checker=checker, rng=np.random.default_rng(i))
        ok = bool(np.all(checker(path[:-1], path[1:])))
        out.append((path if ok else None, explored))
    return out


def grid_shortest_path(
    free, start_cell, goal_cell, diagonal_corner_cut: bool = True
) -> np.ndarray | None:
    """Exact shortest ``(K, 2)`` int cell path from start to goal (both included), or None
    when no path exists (blocked endpoint or separate components)."""
    free = _as_free(free)
    h, w = free.shape
    sr, sc = _as_cell(start_cell, free.shape, "start_cell")
    gr, gc = _as_cell(goal_cell, free.shape, "goal_cell")
    if not (free[sr, sc] and free[gr, gc]):
        return None
    s, t = sr * w + sc, gr * w + gc
    dist, pred = dijkstra(
        grid_graph(free, diagonal_corner_cut), indices=s, return_predecessors=True
    )
    if not np.isfinite(dist[t]):
        return None
    return _backtrack(pred, s, t, w)


def _backtrack(pred, s: int, t: int, w: int) -> np.ndarray:
    nodes = [t]
    while nodes[-1] != s:
        nodes.append(int(pred[nodes[-1]]))
    nodes = np.asarray(nodes[::-1], dtype=np.int64)
    return np.stack([nodes // w, nodes % w], axis=1)


TIE_BREAKS = ("h", "index")


class ClassicalAStar(Planner):
    """Priority-queue (heapq) A* on the 8-connected grid; exact with the default ``g_ratio``.

    Node priority is ``f = g_ratio * g + (1 - g_ratio) * h`` with ``h`` the octile distance
    (Neural A*'s weighting; ``g_ratio = 0.5`` ranks like ``g + h``, so the path is optimal
    because ``h`` is consistent). Other ratios give weighted A* (no node is reopened, so the
    path may be suboptimal for ``g_ratio < 0.5``). Ties (``tie_break``): ``"h"`` (default):
    lower ``f``, then lower ``h``, then the earlier push; ``"index"``: lower ``f``, then the
    lower flat cell index ``row * W + col`` -- the order the dense differentiable A* of
    ``planners.search.diff_astar`` uses, so the two can be compared exactly. ``explored`` counts
    expanded (closed) nodes, the goal included.

    ``plan`` works on the free space of ``map2d.inflated(radius)`` (``radius=0``: the raw
    occupancy) and resamples the path to ``step`` meters per row (None: one row per cell), so
    that step ``t`` of a spec means the same for every planner.
    """

    def __init__(
        self,
        radius: float = ROBOT_RADIUS,
        g_ratio: float = 0.5,
        diagonal_corner_cut: bool = True,
        step: float | None = STEP_LENGTH,
        tie_break: str = "h",
    ):
        if tie_break not in TIE_BREAKS:
            raise ValueError(f"tie_break must be one of {TIE_BREAKS}, got {tie_break!r}")
        self.tie_break = tie_break
        if step is not None and not step > 0:
            raise ValueError(f"step must be a positive length in meters or None, got {step!r}")
        self.step = step
        if not (np.isfinite(radius) and radius >= 0):
            raise ValueError(f"radius must be >= 0 meters, got {radius!r}")
        if not (0.0 <= g_ratio <= 1.0):
            raise ValueError(f"g_ratio must lie in [0, 1], got {g_ratio!r}")
        self.radius = float(radius)
        self.g_ratio = float(g_ratio)
        self.diagonal_corner_cut = bool(diagonal_corner_cut)

    def plan_cells(self, free, start_cell, goal_cell):
        """Grid-level A*: ``(cells (K, 2) int or None, expanded count, expanded mask (H, W))``.

        Returns None for the cells when the goal is unreachable or an endpoint is blocked.
        """
        free = _as_free(free)
        h_, w = free.shape
        sr, sc = _as_cell(start_cell, free.shape, "start_cell")
        gr, gc = _as_cell(goal_cell, free.shape, "goal_cell")
        closed = bytearray(h_ * w)
        if not (free[sr, sc] and free[gr, gc]):
            return None, 0, np.zeros(free.shape, dtype=bool)
        graph = grid_graph(free, self.diagonal_corner_cut)
        indptr, nbrs, costs = graph.indptr.tolist(), graph.indices.tolist(), graph.data.tolist()
        hval = octile(free.shape, (gr, gc)).ravel().tolist()
        wg, wh = self.g_ratio, 1.0 - self.g_ratio
        s, t = sr * w + sc, gr * w + gc
        inf = float("inf")
        g = [inf] * (h_ * w)
        parent = [-1] * (h_ * w)
        g[s] = 0.0
        by_index = self.tie_break == "index"
        heap = [(wh * hval[s], 0.0, 0, s)] if by_index else [(wh * hval[s], hval[s], 0, s)]
        push, pop = heapq.heappush, heapq.heappop
        count = expanded = 0
        found = False
        while heap:
            _, _, _, u = pop(heap)
            if closed[u]:
                continue  # stale entry
            closed[u] = 1
            expanded += 1
            if u == t:
                found = True
                break
            gu = g[u]
            for k in range(indptr[u], indptr[u + 1]):
                v = nbrs[k]
                if closed[v]:
                    continue
                ng = gu + costs[k]
                if ng < g[v]:
                    g[v] = ng
                    parent[v] = u
                    count += 1
                    if by_index:  # (f, 0, v): ties go to the lower flat index
                        push(heap, (wg * ng + wh * hval[v], 0.0, v, v))
                    else:
                        push(heap, (wg * ng + wh * hval[v], hval[v], count, v))
        mask = np.frombuffer(bytes(closed), dtype=np.uint8).astype(bool).reshape(h_, w)
        if not found:
            return None, expanded, mask
        return _backtrack(parent, s, t, w), expanded, mask

    name = "classical-astar"

    def plan(self, map2d: Map2D, start_xy, goal_xy) -> PlanResult:
        """Plan between world points (m). Path rows are the path cells' centers, the first
        and last replaced by the exact start and goal. A start/goal in an obstacle or an
        unreachable goal gives a failed result with ``info["reason"]``; a point outside the
        map or NaN raises ``MapError``."""
        start, goal, failed = check_problem(map2d, start_xy, goal_xy, self.radius)
        if failed is not None:
            return failed
        free = ~map2d.inflated(self.radius)
        (sr,), (sc,) = map2d.to_cell(start)
        (gr,), (gc,) = map2d.to_cell(goal)
        cells, expanded, mask = self.plan_cells(free, (sr, sc), (gr, gc))
        if cells is None:
            res = PlanResult.failure(
                explored=expanded,
                reason=f"goal {goal.tolist()} is unreachable from start {start.tolist()} "
                f"(robot radius {self.radius} m)",
            )
            res.explored_mask = mask
            return res
        path = cells_to_path(map2d, cells, start, goal, self.step)
        cost = cells_cost(cells)
        return PlanResult(
            path, True, expanded, mask,
            info={"cells": cells, "cost_cells": cost, "grid_length_m": cost * map2d.resolution},
        )

    def __repr__(self) -> str:
        return (f"ClassicalAStar(radius={self.radius}, g_ratio={self.g_ratio}, "
                f"diagonal_corner_cut={self.diagonal_corner_cut}, step={self.step}, "
                f"tie_break={self.tie_break!r})")
