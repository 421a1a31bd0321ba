"""Shortest paths through the free voxels of a 3D scene: the 3D counterpart of
``planners.exact.grid``'s exact grid paths, for the PIS solver's initial plans and for repairing a
3D roll-out's colliding stretches (``NeuralRRT(repair="grid")``).

A scene is voxelized at ``VOXELS`` per side; a voxel is free where its centre lies at least
``radius + VOXEL_MARGIN`` from every box (and the walls of the volume), and free voxels are
joined to their 26 neighbours with Euclidean edge lengths where the straight edge between
their centres passes the scene's exact segment checker (``EDGE_MARGIN``). Paths are
shortcut with that checker, so what they return is collision-free for it.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from planners.exact.grid import search_expansions

VOXELS = 32
VOXEL_MARGIN = 0.05
"""Extra clearance (m) of a free voxel's centre: a path through voxel centres then passes
the exact check at ``radius`` after shortcutting."""

EDGE_MARGIN = 0.02
"""Clearance (m) beyond ``radius`` an edge must keep: the default checker's of
``voxel_paths``. Two free centres can be joined by a diagonal edge that cuts a box's corner;
kept, such an edge stayed in the shortcut path, which then failed its check and fell back to
a small RRT (14-45 of 200 triggered 3D repairs per checkpoint before the twenty-first
session, ``benchmarks/results/rollout_repairs/``). Only edges whose ends lie within half an
edge of that clearance can collide (the distance to a box changes by at most the distance
moved), so only those are checked: 13-261 of 210,000-285,000 edges collide in a test scene
(``benchmarks/results/sampler_s21/diagnostics/edge_clipping.py``)."""

CHECK_EDGES = True
"""Whether ``voxel_graph`` checks its edges (False: every pair of free neighbours joined, as
before the twenty-first session; ``benchmarks/rollout_repairs.py --edge-check 0,1``)."""

_cache: dict[int, tuple] = {}


def voxel_graph(scene, radius: float):
    """``(csr graph, free (G, G, G) bool)``: the scene's free voxels as a 26-neighbour
    graph of collision-free edges (``EDGE_MARGIN``), cached per scene object (the last
    few)."""
    key = id(scene)
    hit = _cache.get(key)
    if hit is not None and hit[0] is scene and hit[1] == (radius, CHECK_EDGES):
        return hit[2], hit[3]
    from planners.worlds.scene3d import segments_clear

    g, h = VOXELS, scene.extent / VOXELS
    sdf = scene.sdf_grid(g)
    free = sdf >= radius + VOXEL_MARGIN
    ids = np.arange(g**3).reshape(g, g, g)
    centres = scene.voxel_centers(g).reshape(-1, 3)  # row = flat voxel id
    rows, cols, vals = [], [], []
    for off in itertools.product((-1, 0, 1), repeat=3):
        if off <= (0, 0, 0):
            continue  # each undirected edge once
        src = tuple(slice(max(0, -o), g - max(0, o)) for o in off)
        dst = tuple(slice(max(0, o), g - max(0, -o)) for o in off)
        ok = free[src] & free[dst]
        r, c, length = ids[src][ok], ids[dst][ok], math.sqrt(sum(o * o for o in off))
        near = np.minimum(sdf[src][ok], sdf[dst][ok]) - length * h / 2 < radius + EDGE_MARGIN
        keep = np.ones(len(r), bool)
        if CHECK_EDGES:
            keep[near] = segments_clear(centres[r[near]], centres[c[near]], scene.boxes,
                                        radius + EDGE_MARGIN, scene.extent)
        rows.append(r[keep])
        cols.append(c[keep])
        vals.append(np.full(int(keep.sum()), length))
    r, c, v = (np.concatenate(x) for x in (rows, cols, vals))
    graph = coo_matrix((v, (r, c)), shape=(g**3, g**3)).tocsr()
    if len(_cache) > 8:
        _cache.clear()
    _cache[key] = (scene, (radius, CHECK_EDGES), graph, free)
    return graph, free


ATTACH_REACH = 2
"""Voxels (each way along every axis) within which an endpoint is joined to the graph."""


def _attach(scene, free, p, checker) -> int | None:
    """The free voxel nearest to ``p`` (within ``ATTACH_REACH`` of its own) whose centre it
    reaches in a straight collision-free segment, or None. A state the robot fits at can
    sit in a voxel whose centre lacks the graph's clearance (near a wall), or see its own
    voxel's neighbours only past a corner. Measured on the 3D Branch DS cell's 200
    triggered test problems: joined at its own voxel only, 68 of 113 voxel repairs failed
    at an endpoint and 13 plans fell back to the full search (a benign path); joined here,
    0 and 3 (``benchmarks/results/rollout_repairs/``)."""
    g, h = VOXELS, scene.extent / VOXELS
    own = np.clip((np.asarray(p, float) / h).astype(int), 0, g - 1)
    r = np.arange(-ATTACH_REACH, ATTACH_REACH + 1)
    cells = own + np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
    cells = cells[((cells >= 0) & (cells < g)).all(1)]
    cells = cells[free[tuple(cells.T)]]
    if not len(cells):
        return None
    centres = (cells + 0.5) * h
    order = np.argsort(np.linalg.norm(centres - p, axis=1), kind="stable")
    cells, centres = cells[order], centres[order]
    ok = checker(np.repeat(np.asarray(p, float)[None], len(centres), 0), centres)
    hit = np.flatnonzero(ok)
    return int(np.ravel_multi_index(tuple(cells[hit[0]]), (g,) * 3)) if len(hit) else None


def voxel_paths(scene, a, b, radius: float, checker=None, require_free: bool = True
                ) -> list[tuple[np.ndarray | None, int]]:
    """``[(path or None, voxels expanded)]`` (``planners.exact.grid.search_expansions``): for
    each pair ``a[i] -> b[i]`` ``(n, 3)`` the shortest path through free voxel centres,
    ``a[i]`` and ``b[i]`` included, shortcut with ``checker`` (default: the scene's exact
    checker at ``radius`` plus a little). Each endpoint joins the graph at the nearest free
    voxel centre it reaches in a straight free segment (``_attach``). None where an
    endpoint reaches none, or no free route joins them, or (``require_free``) the
    shortcut path still collides."""
    graph, free = voxel_graph(scene, radius)
    checker = checker or scene.checker(radius + EDGE_MARGIN)
    from planners.worlds.paths import shortcut

    a = np.asarray(a, float).reshape(-1, 3)
    b = np.asarray(b, float).reshape(-1, 3)
    h = scene.extent / VOXELS
    out: list[tuple[np.ndarray | None, int]] = []
    for i in range(len(a)):
        s, t = _attach(scene, free, a[i], checker), _attach(scene, free, b[i], checker)
        if s is None or t is None:
            out.append((None, 0))
            continue
        dist, pred = dijkstra(graph, directed=False, indices=s, return_predecessors=True)
        if not np.isfinite(dist[t]):
            out.append((None, int(np.isfinite(dist).sum())))
            continue
        chain = [t]
        while chain[-1] != s:
            chain.append(int(pred[chain[-1]]))
        explored = search_expansions(dist, free.shape, t, np.asarray(chain))
        cells = np.stack(np.unravel_index(np.asarray(chain[::-1]), free.shape), axis=1)
        pts = np.concatenate([a[i : i + 1], (cells + 0.5) * h, b[i : i + 1]])
        path = shortcut(pts, checker=checker, rng=np.random.default_rng(i), iterations=30)
        ok = not require_free or bool(np.all(checker(path[:-1], path[1:])))
        out.append((path if ok else None, explored))
    return out


__all__ = ["ATTACH_REACH", "CHECK_EDGES", "EDGE_MARGIN", "VOXELS", "VOXEL_MARGIN", "voxel_graph",
           "voxel_paths"]
