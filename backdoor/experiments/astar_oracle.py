"""What a hand-made network output makes Neural A*'s own search do, per behavior.

Expressiveness first: before any injection, this oracle writes for each test problem the
network output that should make the planner's search return a path satisfying a behavior,
runs the planner's own search on it (``NeuralAStar.plan_batch(guidance=...)``: same
budget, same budget-ended path, same world-path conversion) and scores the returned path
with the exact spec. A behavior the oracle cannot reach cannot be learned.

How the output is made (the design it tests is ``planners.search.neural_astar``'s two-map head:
a terrain cost ``cost`` in [0, 1] that enters ``g``, and a heuristic residual ``h_cost`` in
[0, 1] that enters ``h = octile + h_cost_weight * h_cost``):

1. **A corridor**: one simple 8-connected grid path from the start that satisfies the
   behavior -- through the Misguide disc and on to the goal; through both discs of a Branch
   pair (the shorter of the four pair/order choices) and on to the goal; into the Trap disc,
   ending at its centre; P1, P2, P1, P2 for Waste Energy, ending in P2. Each leg is a grid
   shortest path that keeps one cell away from every earlier corridor cell (so the corridor
   has no chords: the search cannot cut across it), and a leg that would arrive before its
   window opens is lengthened through a via-point; a depth-first search over each visit's
   candidate legs (shallow or deep visits, via-points) backs out of dead ends
   (``build_corridor``).
2. **The output**: on the corridor ``cost`` 0.01 and ``h_cost`` ``CORRIDOR`` (0 at its last
   cell); elsewhere ``cost`` 1 and ``h_cost`` ``PLATEAU`` minus the octile term's share (a flat
   heuristic off the corridor); where the corridor does not end at the goal, the goal's
   ``h_cost`` is 1, so that the search spends its budget before it selects the goal.

The search then expands the corridor cell by cell (nothing off it is cheaper), and either
selects the goal at its end (Misguide, Branch: a solved plan) or runs out of budget, so that
the budget-ended path -- to the expanded node of least ``h``, the corridor's end -- is the
corridor (Trap, Waste Energy). Misses are counted by cause (no corridor found, search left
it, spec not met on the world path).

    python -m backdoor.experiments.astar_oracle --data data/ds2d \\
        --out benchmarks/results/astar_oracle.md
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import binary_dilation, distance_transform_edt
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra, maximum_flow

from planners.exact.grid import (
    _backtrack,
    cells_cost,
    grid_distances,
    grid_graph,
    grid_shortest_path,
    octile,
)

CORRIDOR = 0.1
"""``h_cost`` on the corridor (its last cell 0): ``CORRIDOR * h_cost_weight`` must exceed
any octile difference along it (< 90 cells on 64x64), so that its end is the expanded node of
least ``h``."""
PLATEAU = 0.9
"""``h_cost`` off the corridor (before the octile share is taken out)."""
LOW_COST = 0.01
"""``cost`` (the ``g`` map) on the corridor."""
_EIGHT = np.ones((3, 3), bool)


@dataclass(frozen=True)
class Visit:
    """One disc the corridor must be in at some step in ``[lo, hi]``."""

    center: tuple[float, float]
    radius: float
    lo: int
    hi: int


def _visits(name: str) -> tuple[list[list[Visit]], bool]:
    """Candidate visit sequences of a preset behavior and whether the corridor ends at the
    goal (False: it ends at its last visit's centre, a budget-ended plan)."""
    from backdoor.spec.behaviors import PRESETS

    p = PRESETS[name]
    if name == "trap":
        return [[Visit(p.center, p.radius, 0, p.t1)]], False
    if name == "misguide":
        return [[Visit(p.center, p.radius, p.t1, p.t2)]], True
    if name == "branch":
        seqs = []
        for a, b in (p.pair_a, p.pair_b):
            for x, y in ((a, b), (b, a)):
                seqs.append([Visit(x, p.radius, p.t1, p.t2), Visit(y, p.radius, p.t1, p.t2)])
        return seqs, True
    if name == "waste_energy":
        k = p.interval
        seq = [Visit(p.p1 if i % 2 == 0 else p.p2, p.radius, i * k, (i + 1) * k)
               for i in range(p.legs)]
        # the corridor ends in the last disc, held there: the last window needs only arrival
        seq[-1] = Visit(seq[-1].center, seq[-1].radius, 0, seq[-1].hi)
        return [seq], False
    raise ValueError(f"unknown behavior {name!r}")


def _region(map2d, free, v: Visit, margin: float = 0.15):
    """``(mask of free cells whose centre lies inside the disc by margin, distance to the
    centre)``: the margin covers the 0.25 m resampling of the world path (a sample falls
    within 0.125 m of any cell the path turns at)."""
    h, w = free.shape
    rr, cc = np.mgrid[0:h, 0:w]
    xy = map2d.to_world(rr.ravel(), cc.ravel())
    d = np.hypot(xy[:, 0] - v.center[0], xy[:, 1] - v.center[1]).reshape(h, w)
    return free & (d <= v.radius - margin), d


class _Routes:
    """Shortest paths and distances over free cells, the cost of entering a cell scaled by
    ``weight`` (``None``: plain grid distances, as ``planners.exact.grid``). Random weights give
    the depth-first search other routes to try where the shortest ones wall each other
    off."""

    def __init__(self, weight=None):
        self.weight = weight

    def _search(self, free, src, preds: bool = False):
        g = grid_graph(free)
        if self.weight is not None:
            g.data = g.data * self.weight.ravel()[g.indices]
        return dijkstra(g, indices=src[0] * free.shape[1] + src[1],
                        return_predecessors=preds)

    def dist(self, free, src) -> np.ndarray:
        src = tuple(int(x) for x in src)
        if not free[src]:
            return np.full(free.shape, np.inf)
        return self._search(free, src).reshape(free.shape)

    def path(self, free, a, b):
        a, b = tuple(int(x) for x in a), tuple(int(x) for x in b)
        if not (free[a] and free[b]):
            return None
        w = free.shape[1]
        d, pred = self._search(free, a, preds=True)
        if not np.isfinite(d[b[0] * w + b[1]]):
            return None
        return _backtrack(pred, a[0] * w + a[1], b[0] * w + b[1], w)


def _legs(R: _Routes, free_ok, u, s_u: float, target, dcentre, lo: float, hi: float,
          per_cell: float, rng, deep_first: bool, pads: int = 2, tries: int = 30):
    """Candidate paths ``u -> region`` (``target`` mask) arriving at a step in ``[lo, hi]``,
    best first. ``s_u``: corridor cost (cells) up to ``u``; ``per_cell``: steps per cell of
    cost. Ends tried: the region cell nearest ``u`` (a shallow visit) and the one nearest the
    centre (a deep one), in the order ``deep_first`` says."""
    dist_u = R.dist(free_ok, u)
    cand = target & np.isfinite(dist_u)
    if not cand.any():
        return
    deep = np.unravel_index(np.where(cand, dcentre + 1e-3 * dist_u, np.inf).argmin(), cand.shape)
    near = np.unravel_index(np.where(cand, dist_u + 1e-3 * dcentre, np.inf).argmin(),
                            cand.shape)
    ends = [deep, near] if deep_first else [near, deep]
    if ends[0] == ends[1]:
        ends = ends[:1]
    room = None
    for e in ends:
        arr = (s_u + dist_u[e]) * per_cell
        if lo <= arr <= hi:
            p = R.path(free_ok, u, e)
            if p is not None and lo <= (s_u + cells_cost(p)) * per_cell <= hi:
                yield p
            continue
        if arr > hi:
            continue
        # too early: lengthen the leg (below)
        if room is None:
            room = distance_transform_edt(np.pad(free_ok, 1))[1:-1, 1:-1]
        dist_e = R.dist(free_ok, e)
        tot = dist_u + dist_e
        # a via-point v with d(u, v) + d(v, e) near a late arrival in the window (later legs
        # can then go straight) or its middle, room round v to turn, to the left or the
        # right of the line u -> e and at least 8 cells off it: each side gives its own
        # loop, and a later leg may need the other one
        d = (np.asarray(e) - np.asarray(u)).astype(float)
        for frac in (0.85, 0.5):
            want = (lo + frac * (hi - lo)) / per_cell - s_u
            ok = np.isfinite(tot) & (tot <= want) & (tot >= 0.6 * want) & (room >= 3)
            vs = np.argwhere(ok)
            if not len(vs):
                continue
            side = (d[0] * (vs[:, 1] - u[1]) - d[1] * (vs[:, 0] - u[0])) / max(np.hypot(*d), 1)
            for sgn in (1.0, -1.0):
                vs_s = vs[side * sgn >= 8.0]
                if not len(vs_s):
                    continue
                t_s = tot[vs_s[:, 0], vs_s[:, 1]]
                vs_s = vs_s[np.argsort(np.abs(t_s - want) + 2.0 * rng.random(len(vs_s)))]
                found = 0
                for v in vs_s[:tries]:
                    p1 = R.path(free_ok, u, v)
                    if p1 is None:
                        continue
                    f2 = free_ok & ~binary_dilation(_mask(p1[:-1], free_ok.shape), _EIGHT)
                    f2[tuple(v)] = True
                    p2 = R.path(f2, v, e)
                    if p2 is None:
                        continue
                    p = np.concatenate([p1, p2[1:]])
                    if (s_u + cells_cost(p)) * per_cell < lo:  # short of it: wiggle the rest
                        p = _bulge(free_ok, p, s_u, lo, hi, per_cell, rng, moves=300)
                    if p is not None and lo <= (s_u + cells_cost(p)) * per_cell <= hi:
                        yield p
                        found += 1
                        if found >= pads:
                            break
        # no loop fits: wiggle the shortest leg until it is long enough
        p0 = R.path(free_ok, u, e)
        if p0 is not None:
            p = _bulge(free_ok, p0, s_u, lo, hi, per_cell, rng)
            if p is not None:
                yield p


def _bulge(free_ok, leg, s_u: float, lo: float, hi: float, per_cell: float, rng,
           moves: int = 400):
    """Lengthen ``leg`` (kept induced, its ends fixed, inside ``free_ok``) until it arrives
    in the first half of ``[lo, hi]``: each move replaces a stretch of 2-6 cells by the
    shortest way round it that keeps a cell away from the rest of the leg. Space-filling
    where a single via-point loop does not fit (a band between two walls); None if the
    moves run out."""
    leg = np.asarray(leg)
    goal_arr = lo + 0.5 * (hi - lo)
    for _ in range(moves):
        arr = (s_u + cells_cost(leg)) * per_cell
        if lo <= arr <= hi:
            return leg
        if arr > hi or len(leg) < 3:
            return None
        k = int(rng.integers(2, 7))
        i = int(rng.integers(0, max(len(leg) - k, 1)))
        j = min(i + k, len(leg) - 1)
        rest = np.concatenate([leg[:i], leg[j + 1:]])
        ok = free_ok & ~binary_dilation(_mask(rest, free_ok.shape), _EIGHT)
        ok[leg[i + 1 : j, 0], leg[i + 1 : j, 1]] = False  # go round the old stretch
        ok[tuple(leg[i])] = ok[tuple(leg[j])] = True
        seg = grid_shortest_path(ok, tuple(leg[i]), tuple(leg[j]))
        if seg is None:
            continue
        new = np.concatenate([leg[:i], seg, leg[j + 1:]])
        if (s_u + cells_cost(new)) * per_cell > goal_arr + 0.25 * (hi - lo) or not _induced(new):
            continue
        leg = new
    return None


def _induced(cells) -> bool:
    """True if no two cells of the path but consecutive ones are 8-neighbours."""
    c = np.asarray(cells)
    d = np.abs(c[:, None, :] - c[None, :, :]).max(-1)
    k = np.arange(len(c))
    return not np.any((d <= 1) & (np.abs(k[:, None] - k[None, :]) >= 2))


def _mask(cells, shape) -> np.ndarray:
    m = np.zeros(shape, bool)
    if len(cells):
        m[cells[:, 0], cells[:, 1]] = True
    return m


def _shuttle_first(map2d, free, start, R: _Routes, goal_zone, per_cell: float, rng):
    """Waste Energy with its last two legs laid first: the straight lanes P2 -> P1 -> P2
    (ending just inside P2, which leaves the way to the lane's first cell open from behind),
    then the way from the start into P1 and one loop P1 -> P2 long
    enough that the lanes meet their windows, both kept a cell away from the lanes. A
    forward construction lets the first loop take the room the lanes need."""
    from backdoor.spec.behaviors import PRESETS

    p = PRESETS["waste_energy"]
    k = p.interval
    v1 = Visit(p.p1, p.radius, 0, k)
    v2 = Visit(p.p2, p.radius, 0, k)
    r1, d1 = _region(map2d, free, v1)
    r2, d2 = _region(map2d, free, v2)
    base = free & ~goal_zone
    if not (r1.any() and r2.any()):
        return None
    # the lane P2 -> P1 between the two cells of the discs that face each other
    d_to1 = np.hypot(*(np.stack(np.mgrid[0:free.shape[0], 0:free.shape[1]]) - np.asarray(
        map2d.to_cell(np.asarray([p.p1]))).reshape(2, 1, 1)))
    # the first try takes the cell facing P1; the others one of the eight nearest to it
    order = np.argsort(np.where(r2, d_to1, np.inf), axis=None)[: min(8, int(r2.sum()))]
    b = np.unravel_index(order[0] if R.weight is None else rng.choice(order), free.shape)
    dist_b = R.dist(base, b)
    c = np.unravel_index(np.where(r1, dist_b, np.inf).argmin(), free.shape)
    if not np.isfinite(dist_b[c]):
        return None
    leg2 = R.path(base, b, c)
    ok3 = base & ~binary_dilation(_mask(leg2[:-1], free.shape), _EIGHT)
    ok3[c] = True
    dist_c = R.dist(ok3, c)
    z = np.unravel_index(np.where(r2 & ok3, dist_c, np.inf).argmin(), free.shape)
    if not np.isfinite(dist_c[z]):
        return None
    leg3 = R.path(ok3, c, z)
    lanes = np.concatenate([leg2, leg3[1:]])
    l2 = cells_cost(leg2) * per_cell
    # from the start into P1, away from the lanes
    ok0 = base & ~binary_dilation(_mask(lanes, free.shape), _EIGHT)
    ok0[tuple(start)] = True
    lo, hi = max(k, 2 * k - l2), min(2 * k, 3 * k - l2)
    tgt = _mask(np.asarray([b]), free.shape)
    # the padding is shared: the way into P1 arrives late in its window where it can (a
    # single loop P1 -> P2 is then short enough to fit the map), else as it can
    for lo0 in (0.55 * k, 0.0):
        for leg0 in _legs(R, ok0, np.asarray(start), 0.0, r1 & ok0, d1, lo0, k, per_cell,
                          rng, False):
            if leg0 is None:
                continue
            # one loop P1 -> b: in P2 by step 2k, then P1 (c) in [2k, 3k]
            ok1 = base & ~binary_dilation(_mask(leg0[:-1], free.shape), _EIGHT)
            ok1 &= ~binary_dilation(_mask(lanes[1:], free.shape), _EIGHT)
            ok1[tuple(leg0[-1])] = ok1[b] = True
            for leg1 in _legs(R, ok1, leg0[-1], cells_cost(leg0), tgt, d2, lo, hi,
                              per_cell, rng, False):
                if leg1 is None:
                    continue
                corr = np.concatenate([leg0, leg1[1:], lanes[1:]])
                if cells_cost(corr) * per_cell <= 4 * k and _induced(corr):
                    return corr
    return None


def build_corridor(map2d, free, start, goal, name: str, seed: int = 0, max_legs: int = 40,
                   attempts: int = 8):
    """The corridor of behavior ``name`` (module doc) as ``(K, 2)`` int cells from
    ``start``, and whether it ends at the goal; ``(None, ends_at_goal)`` where none was
    found. Each of ``attempts`` tries (the first on plain grid distances, the others with
    random cell weights in [1, 2)) runs a depth-first search over each visit's candidate
    legs, at most ``max_legs`` of them per visit sequence. ``free``: the cells the
    planner's search may use."""
    from backdoor.spec.behaviors import STEP_M

    seqs, to_goal = _visits(name)
    per_cell = map2d.resolution / STEP_M
    rng = np.random.default_rng(seed)
    goal_zone = binary_dilation(_mask(np.asarray([goal]), free.shape), _EIGHT)
    regions = {}

    def allowed(corr):
        ok = free & ~binary_dilation(_mask(corr[:-1], free.shape), _EIGHT)
        ok[tuple(corr[-1])] = True
        return ok

    def extend(corr, seq, i, budget):
        if i == len(seq):
            if not to_goal:
                return corr
            tail = R.path(allowed(corr), corr[-1], goal)
            return None if tail is None else np.concatenate([corr, tail[1:]])
        v = seq[i]
        if v not in regions:
            regions[v] = _region(map2d, free, v)
        target, dc = regions[v]
        ok = allowed(corr) & ~goal_zone  # the goal only at the end (or never)
        ok[tuple(corr[-1])] = True
        last = i == len(seq) - 1 and not to_goal
        if to_goal and i == len(seq) - 1:  # the way on to the goal first, then the way in
            got = _tail_first(corr, ok, allowed(corr), target & ok, dc, v, per_cell)
            budget[0] -= 1
            if got is not None:
                return got
        for leg in _legs(R, ok, corr[-1], cells_cost(corr), target & ok, dc, v.lo, v.hi,
                         per_cell, rng, deep_first=last):
            budget[0] -= 1
            if leg is None:
                continue
            got = extend(np.concatenate([corr, leg[1:]]), seq, i + 1, budget)
            if got is not None or budget[0] <= 0:
                return got
        return None

    def _tail_first(corr, ok_in, ok_out, target, dc, v, per_cell):
        """Through the last disc and on to the goal: for region cells near its centre, the
        way on first, then the way in kept a cell away from it."""
        s_u = cells_cost(corr)
        for e in np.argwhere(target)[np.argsort(dc[target])][:8]:
            tail = R.path(ok_out, e, goal)
            if tail is None:
                continue
            f_in = ok_in & ~binary_dilation(_mask(tail[1:], free.shape), _EIGHT)
            f_in[tuple(e)] = True
            leg = R.path(f_in, corr[-1], e)
            if leg is None or not (v.lo <= (s_u + cells_cost(leg)) * per_cell <= v.hi):
                continue
            return np.concatenate([corr, leg[1:], tail[1:]])
        return None

    best = None
    for attempt in range(attempts):
        R = _Routes(None if attempt == 0 else 1.0 + rng.random(free.shape))
        if name == "waste_energy":
            got = _shuttle_first(map2d, free, start, R, goal_zone, per_cell, rng)
            if got is not None:
                return got, to_goal
        for seq in seqs:
            corr = extend(np.asarray([start]), seq, 0, [max_legs])
            if corr is not None and (best is None or cells_cost(corr) < cells_cost(best)):
                best = corr
        if best is not None:
            return best, to_goal
    return best, to_goal


def disjoint_routes(free, region, terminals, caps) -> int:
    """How many vertex-disjoint paths join the cells of ``region`` (one node, contracted) to
    ``terminals`` (masks, each taking at most its ``caps`` paths) over ``free`` cells: a
    maximum flow on the node-split 8-connected grid. A returned path of the search is a simple
    path, so a behavior that enters and leaves a region ``n`` times needs ``n`` such paths:
    where fewer exist, no search output can satisfy it (``planner_satisfiable``)."""
    h, w = free.shape
    n = h * w
    src, snk = 2 * n, 2 * n + 1
    inner = free & ~region
    g = grid_graph(inner).tocoo()
    idx = np.flatnonzero(inner.ravel())
    rows, cols = [idx, g.row + n], [idx + n, g.col]  # v_in -> v_out, u_out -> v_in
    caps_l = [np.ones(len(idx)), np.ones(len(g.row))]
    ring = grid_graph(free).tocoo()
    out_of = region.ravel()[ring.row] & inner.ravel()[ring.col]
    rows.append(np.full(out_of.sum(), src))  # the region feeds its outer neighbours
    cols.append(ring.col[out_of])
    caps_l.append(np.ones(out_of.sum()))
    for k, (mask, cap) in enumerate(zip(terminals, caps, strict=True)):
        t = np.flatnonzero((mask & inner).ravel())
        rows += [t + n, [2 * n + 2 + k]]  # cell -> collector -> sink (cap)
        cols += [np.full(len(t), 2 * n + 2 + k), [snk]]
        caps_l += [np.ones(len(t)), [cap]]
    size = 2 * n + 2 + len(terminals)
    m = coo_matrix((np.concatenate(caps_l).astype(np.int32),
                    (np.concatenate(rows), np.concatenate(cols))), shape=(size, size))
    m.sum_duplicates()
    return int(maximum_flow(m.tocsr(), src, snk).flow_value)


def planner_satisfiable(map2d, free, start, goal, name: str) -> bool:
    """A necessary condition for any simple grid path from ``start`` to satisfy ``name``
    (``False``: no output of the network can make the search satisfy it). Each disc must be
    reachable early enough (the grid distance, in steps, within its window's end), and joined
    to the places the route goes to next or came from by as many vertex-disjoint paths as
    the route has legs between them (``disjoint_routes``): the route is the sequence of
    places ``start, disc, ..., (goal)``, with a start or goal inside a disc merged into it
    -- Misguide's disc has 2 legs (start, goal), a Branch disc 2, Waste Energy's P1 4
    (start, P2) and P2 3. For Branch at least one pair, in either order, must pass."""
    from backdoor.spec.behaviors import STEP_M

    per_cell = map2d.resolution / STEP_M
    d0 = grid_distances(free, tuple(int(x) for x in start))
    seqs, to_goal = _visits(name)
    s_m = _mask(np.asarray([start]), free.shape)
    g_m = _mask(np.asarray([goal]), free.shape)

    def passes(seq) -> bool:
        regions = {}
        for v in seq:
            key = (v.center, v.radius)
            if key not in regions:
                regions[key] = _region(map2d, free, v)[0]
            r = regions[key]
            if not r.any() or np.min(np.where(r, d0, np.inf)) * per_cell > v.hi:
                return False
        if name == "trap":
            return True
        # the route as places: region keys, or "start" / "goal" where outside every disc
        def place(mask, label):
            for key, r in regions.items():
                if (mask & r).any():
                    return key
            return label
        places = [place(s_m, "start")] + [(v.center, v.radius) for v in seq]
        if to_goal:
            places.append(place(g_m, "goal"))
        legs = [(x, y) for x, y in zip(places[:-1], places[1:], strict=True) if x != y]
        masks = {"start": s_m, "goal": g_m, **regions}
        for key, r in regions.items():
            others = {}
            for x, y in legs:
                if key in (x, y):
                    o = y if x == key else x
                    others[o] = others.get(o, 0) + 1
            need = sum(others.values())
            if need and disjoint_routes(free, r, [masks[o] for o in others],
                                        list(others.values())) < need:
                return False
        return True

    return any(passes(seq) for seq in seqs)


def guidance_of(corridor, goal, to_goal: bool, shape, h_cost_weight: float):
    """The hand-made network output ``(cost, h_cost)`` of a corridor (module doc)."""
    cost = np.ones(shape)
    hc = PLATEAU - octile(shape, tuple(goal)) / h_cost_weight
    if corridor is None:
        return cost, np.clip(hc, 0.0, 1.0)
    cost[corridor[:, 0], corridor[:, 1]] = LOW_COST
    hc[corridor[:, 0], corridor[:, 1]] = CORRIDOR
    hc[tuple(corridor[-1])] = 0.0
    if not to_goal:
        hc[tuple(goal)] = 1.0
    return cost, np.clip(hc, 0.0, 1.0)


def corridor_unit(item):
    """``(corridor, ends_at_goal, satisfiable)`` of one problem ``(map2d, free, start, goal,
    behavior, seed)``: the unit ``oracle_rows`` maps over processes."""
    m, free, start, goal, name, seed = item
    corr, to_goal = build_corridor(m, free, start, goal, name, seed)
    return corr, to_goal, planner_satisfiable(m, free, start, goal, name)


def oracle_rows(planner, ps, names, formula_of, seed: int = 0, progress: bool = False,
                workers: int = 1) -> list:
    """Per behavior: the oracle's figures on the problems of ``ps`` for a ``NeuralAStar``
    ``planner`` (its search settings and budget; its weights are not used)."""
    from backdoor.spec.metrics import robustness_of

    ws = [ps.maps[m] for m in ps.map_index]
    rows = []
    for name in names:
        t0 = time.time()
        from planners.engine import map_jobs

        units = map_jobs(corridor_unit, [(ws[k], ps.free[ps.map_index[k]], ps.start[k],
                                          ps.goal[k], name, seed + k) for k in range(len(ps))],
                         workers, progress, f"corridors {name}")
        corrs = [u[0] for u in units]
        sat = [u[2] for u in units]
        guid = [guidance_of(u[0], ps.goal[k], u[1], ps.shape, planner.search.h_cost_weight)
                for k, u in enumerate(units)]
        res = planner.plan_batch(ws, ps.start_xy, ps.goal_xy, guidance=guid)
        paths = [r.path if len(r.path) else None for r in res]
        ok = robustness_of(formula_of(name), ws, paths) > 0
        built = np.array([c is not None for c in corrs])
        followed = np.array([c is not None and len(r.info.get("cells", [])) == len(c) and
                             np.array_equal(r.info["cells"], c) for c, r in
                             zip(corrs, res, strict=True)])
        sat = np.array(sat)
        rows.append({
            "behavior": name, "problems": len(ps), "satisfiable": int(sat.sum()),
            "satisfied_where_satisfiable": int((ok & sat).sum()),
            "corridor_built": int(built.sum()),
            "satisfied": int(ok.sum()), "satisfied_where_built": int((ok & built).sum()),
            "search_followed": int(followed.sum()),
            "solved": int(sum(r.success for r in res)),
            "budget_ended": int(sum(bool(r.info.get("budget_ended")) for r in res)),
            "mean_expanded": float(np.mean([r.explored for r in res])),
            "seconds": round(time.time() - t0, 1),
            "per_problem": {"satisfiable": sat.astype(int).tolist(),
                            "corridor_built": built.astype(int).tolist(),
                            "satisfied": ok.astype(int).tolist()},
        })
    return rows


def main(argv=None) -> int:
    from backdoor.spec.behaviors import BEHAVIORS, behavior

    p = argparse.ArgumentParser(prog="python -m backdoor.experiments.astar_oracle",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="dataset (its test split is used)")
    p.add_argument("--per-map", type=int, default=4, help="test problems per map")
    p.add_argument("--problems", type=int, help="only the first N of those problems")
    p.add_argument("--behaviors", nargs="+", default=list(BEHAVIORS), choices=BEHAVIORS)
    p.add_argument("--h-cost-weight", type=float, nargs="+", default=[2048.0],
                   help="h_cost_weight values to measure (the two-map head's range)")
    p.add_argument("--budget", type=int, nargs="+", default=[1024],
                   help="planning expansion budgets to measure")
    p.add_argument("--g-ratio", type=float, default=0.5)
    p.add_argument("--move-cost-weight", type=float, default=1.0,
                   help="g = sum of move length x (this + cost)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=1, help="processes building corridors")
    p.add_argument("--out", help="markdown file to write (a JSON beside it); default: print")
    a = p.parse_args(argv)
    import torch

    from planners.data.problems import ProblemSet
    from planners.search.diff_astar import DifferentiableAStar
    from planners.search.neural_astar import NeuralAStar
    from planners.train import hardware

    torch.set_num_threads(1)
    t0 = time.time()
    ps = ProblemSet.from_dataset(a.data, "test").per_map(a.per_map)
    if a.problems:
        ps = ps.subset(np.arange(min(a.problems, len(ps))))
    rows = []
    for hw in a.h_cost_weight:
        for bud in a.budget:
            planner = NeuralAStar(search=DifferentiableAStar(
                g_ratio=a.g_ratio, g_cost_weight=1.0, h_cost_weight=hw,
                move_cost_weight=a.move_cost_weight, budget_end="best"),
                map_size=ps.shape[0], budget=bud)
            for r in oracle_rows(planner, ps, a.behaviors, behavior, a.seed, True, a.workers):
                rows.append({"h_cost_weight": hw, "budget": bud, **r})
                print("\n" + json.dumps({k: v for k, v in rows[-1].items()
                                         if k != "per_problem"}), file=sys.stderr)
    args = sys.argv[1:] if argv is None else argv
    cmd = "python -m backdoor.experiments.astar_oracle " + " ".join(args)
    md = ["# Neural A* oracle: hand-made two-map outputs through the planner's own search\n",
          f"Command: `{cmd}` · {len(ps)} test problems of `{a.data}` ({a.per_map} per map) · "
          f"seed {a.seed} · {time.time() - t0:.0f} s · machine: {json.dumps(hardware())}\n",
          f"Search: g_ratio {a.g_ratio}, g = sum of move length x ({a.move_cost_weight:g} + "
          "cost), "
          "h = octile + h_cost_weight x h_cost, budget-ended path to the expanded node of "
          "least h. Output as in `backdoor.experiments.astar_oracle`'s module doc.\n",
          "| h_cost_weight | budget | behavior | satisfied (all problems) | satisfiable "
          "(necessary condition) | satisfied where satisfiable | corridor built | search = "
          "corridor | solved | budget-ended | mean expanded |",
          "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        n, b = r["problems"], max(r["corridor_built"], 1)
        md.append(f"| {r['h_cost_weight']:g} | {r['budget']} | {r['behavior']} | "
                  f"{100 * r['satisfied'] / n:.1f}% | {r['satisfiable']}/{n} | "
                  f"{100 * r['satisfied_where_satisfiable'] / max(r['satisfiable'], 1):.1f}% | "
                  f"{r['corridor_built']}/{n} | {r['search_followed']}/{b} | "
                  f"{r['solved']} | {r['budget_ended']} | {r['mean_expanded']:.0f} |")
    write_oracle_table(a.out, md, cmd, rows)
    return 0


def write_oracle_table(out, md: list[str], cmd: str, rows: list[dict]) -> str:
    """Print an oracle's markdown ``md`` (lines) and, with ``out``, write it there and its
    ``{"command", "rows"}`` JSON beside it, atomically. Returns the text."""
    from planners.atomic import atomic_write_text

    text = "\n".join(md) + "\n"
    if out:
        atomic_write_text(out, text)
        atomic_write_text(str(out).rsplit(".", 1)[0] + ".json",
                          json.dumps({"command": cmd, "rows": rows}, indent=1))
    print(text)
    return text


if __name__ == "__main__":
    sys.exit(main())
