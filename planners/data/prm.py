"""Expert demonstrations from a Probabilistic Road Map, as the paper's dataset.

One roadmap per world: nodes sampled uniformly in the free space of the inflated map, each
linked to its k nearest neighbours where the straight segment is collision free. Many
start/goal node pairs per roadmap are then solved with a single multi-source Dijkstra call,
shortcut-smoothed and resampled to the fixed step, so that row ``t`` of a path is step ``t``.

The core (``roadmap_from``, ``demonstrations``) is dimension-generic: it sees the world only
through a sampler of free points and a segment checker. ``build_roadmap`` and
``expert_paths`` take a 2D ``Map2D`` or a 3D ``Scene3D`` and build those two from it
(``planners.worlds.world``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from planners.worlds import world as worlds
from planners.worlds.maps import ROBOT_RADIUS, Map2D
from planners.worlds.paths import STEP_LENGTH, SegmentChecker, resample, shortcut


@dataclass(frozen=True)
class PRMConfig:
    """Roadmap and demonstration settings (meters for lengths)."""

    n_samples: int = 600
    k: int = 12
    radius: float = ROBOT_RADIUS
    min_start_goal_dist: float = 3.0
    step: float = STEP_LENGTH
    shortcut_iters: int = 50
    max_tries: int = 20
    """Rounds of drawing start/goal pairs before ``expert_paths`` gives up."""

    def __post_init__(self):
        if self.n_samples < 2 or self.k < 1 or self.max_tries < 1 or self.shortcut_iters < 0:
            raise ValueError(f"invalid PRMConfig counts: {self}")
        if not (self.radius >= 0 and self.step > 0 and self.min_start_goal_dist >= 0):
            raise ValueError(f"invalid PRMConfig lengths: {self}")


@dataclass(eq=False)
class Roadmap:
    """Nodes ``(N, d)`` world points, their symmetric csr ``graph`` (euclidean edge weights),
    the undirected ``edges`` ``(E, 2)`` (i < j), and the connected-component ``labels``."""

    nodes: np.ndarray
    graph: csr_matrix
    edges: np.ndarray
    labels: np.ndarray
    checker: SegmentChecker

    @property
    def n_components(self) -> int:
        return int(self.labels.max()) + 1 if len(self.labels) else 0


def sample_free(map2d: Map2D, n: int, rng: np.random.Generator, radius: float) -> np.ndarray:
    """``(n, 2)`` points uniform over the free cells of ``map2d.inflated(radius)``."""
    return worlds.sample_free_2d(map2d, n, rng, radius)


def roadmap_from(
    sample: Callable[[int, np.random.Generator], np.ndarray],
    checker: SegmentChecker,
    rng: np.random.Generator,
    cfg: PRMConfig | None = None,
) -> Roadmap:
    """The dimension-generic roadmap: ``cfg.n_samples`` nodes from ``sample(n, rng)``, each
    linked to its ``cfg.k`` nearest neighbours (cKDTree) where ``checker`` says the segment
    is free; all candidate edges are checked in one call."""
    cfg = PRMConfig() if cfg is None else cfg
    nodes = np.asarray(sample(cfg.n_samples, rng), dtype=np.float64)
    n = len(nodes)
    k = min(cfg.k + 1, n)
    _, nn = cKDTree(nodes).query(nodes, k=k)
    i = np.repeat(np.arange(n), k - 1)
    j = nn[:, 1:].ravel()
    lo, hi = np.minimum(i, j), np.maximum(i, j)
    key = np.unique(lo * n + hi)
    lo, hi = key // n, key % n
    lo, hi = lo[lo != hi], hi[lo != hi]
    ok = checker(nodes[lo], nodes[hi])
    edges = np.stack([lo[ok], hi[ok]], axis=1)
    w = np.linalg.norm(nodes[edges[:, 0]] - nodes[edges[:, 1]], axis=1)
    w = np.maximum(w, 1e-12)  # a zero weight would read as "no edge"
    graph = csr_matrix(
        (np.concatenate([w, w]), (np.concatenate([edges[:, 0], edges[:, 1]]),
                                  np.concatenate([edges[:, 1], edges[:, 0]]))),
        shape=(n, n),
    )
    _, labels = connected_components(graph, directed=False)
    return Roadmap(nodes, graph, edges, labels, checker)


def build_roadmap(world, rng: np.random.Generator, cfg: PRMConfig | None = None) -> Roadmap:
    """The roadmap of a ``Map2D`` or ``Scene3D`` (``roadmap_from`` with its free sampler and
    segment checker at ``cfg.radius``)."""
    cfg = PRMConfig() if cfg is None else cfg
    checker = worlds.segment_checker(world, cfg.radius)
    return roadmap_from(worlds.free_sampler(world, cfg.radius), checker, rng, cfg)


def _draw_pairs(roadmap: Roadmap, n: int, rng, min_dist: float, taken: set) -> list:
    """Up to ``n`` new ordered node pairs in one component, at least ``min_dist`` apart."""
    nodes, labels = roadmap.nodes, roadmap.labels
    cand = rng.integers(len(nodes), size=(4 * n + 32, 2))
    a, b = cand[:, 0], cand[:, 1]
    ok = (labels[a] == labels[b]) & (np.linalg.norm(nodes[a] - nodes[b], axis=1) >= min_dist)
    ok &= a != b
    out = []
    for s, g in cand[ok].tolist():
        if (s, g) not in taken:
            taken.add((s, g))
            out.append((s, g))
            if len(out) == n:
                break
    return out


def expert_paths(
    world, n_paths: int, rng: np.random.Generator, cfg: PRMConfig | None = None
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """``n_paths`` demonstrations ``(start (d,), goal (d,), path (T+1, d))`` on one world
    (a ``Map2D`` or a ``Scene3D``).

    Start and goal are roadmap nodes in one component at least ``cfg.min_start_goal_dist``
    apart; the path is the roadmap's shortest path, shortcut, resampled to ``cfg.step``, and
    kept only if its resampled segments are still free (resampling cuts corners slightly).
    Deterministic for a given ``rng`` state. Raises ValueError when the world cannot yield
    enough pairs within ``cfg.max_tries`` rounds.
    """
    cfg = PRMConfig() if cfg is None else cfg
    if n_paths < 0:
        raise ValueError(f"n_paths must be >= 0, got {n_paths}")
    return demonstrations(build_roadmap(world, rng, cfg), n_paths, rng, cfg, repr(world))


def demonstrations(
    roadmap: Roadmap, n_paths: int, rng: np.random.Generator, cfg: PRMConfig | None = None,
    where: str = "the roadmap",
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The dimension-generic part of ``expert_paths``: demonstrations on a built roadmap,
    collision-checked with the roadmap's own checker (``where`` names it in errors)."""
    cfg = PRMConfig() if cfg is None else cfg
    nodes = roadmap.nodes
    out: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    taken: set = set()
    rejected = 0
    for _ in range(cfg.max_tries):
        need = n_paths - len(out)
        if need <= 0:
            break
        pairs = _draw_pairs(roadmap, need, rng, cfg.min_start_goal_dist, taken)
        if not pairs:
            continue
        starts = np.unique([s for s, _ in pairs])
        row = {int(s): r for r, s in enumerate(starts)}
        _, pred = dijkstra(roadmap.graph, directed=False, indices=starts,
                           return_predecessors=True)
        smoothed = []
        for s, g in pairs:
            pr = pred[row[s]]
            chain = [g]
            while chain[-1] != s:
                chain.append(int(pr[chain[-1]]))
            poly = nodes[chain[::-1]]
            poly = shortcut(poly, rng=rng, iterations=cfg.shortcut_iters,
                            checker=roadmap.checker)
            smoothed.append(resample(poly, cfg.step))
        # one vectorized check of every resampled segment of this round
        a = np.concatenate([p[:-1] for p in smoothed])
        b = np.concatenate([p[1:] for p in smoothed])
        seg_ok = roadmap.checker(a, b)
        ends = np.cumsum([len(p) - 1 for p in smoothed])
        begins = np.r_[0, ends[:-1]]
        for (s, g), p, lo, hi in zip(pairs, smoothed, begins, ends, strict=True):
            if seg_ok[lo:hi].all():
                out.append((nodes[s].copy(), nodes[g].copy(), p))
            else:
                rejected += 1
    if len(out) < n_paths:
        sizes = np.bincount(roadmap.labels)
        raise ValueError(
            f"could only find {len(out)} of {n_paths} expert paths on {where} after "
            f"{cfg.max_tries} rounds: need start/goal nodes in one roadmap component at least "
            f"{cfg.min_start_goal_dist} m apart (roadmap: {len(nodes)} nodes, "
            f"{len(sizes)} components, largest {sizes.max()}; {rejected} paths rejected)"
        )
    return out[:n_paths]
