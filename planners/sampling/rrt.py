"""RRT in any dimension, with an optional learned proposal: the shared engine of the
sampling-based planners.

A search grows tree 0 from the start; tree 1 is rooted at the goal and, for a
``bidirectional`` learned search, grows too (MPNet-style). Each iteration draws one
*sample* (``explored`` counts them all, accepted or not), from one of two sources:

- **uniform** (plain RRT): the tree's target (the goal for tree 0) with probability
  ``goal_bias``, else a point uniform in the world's box; the nearest node of the tree is
  extended towards it by at most ``step`` m;
- **learned** (when a proposal function is given): a candidate ``x = mu + sigma * eps`` from
  the Gaussian the network predicts for the tree's *frontier* (the last node its learned
  chain added), given the branch history of that node and the tree's target; the frontier
  is extended to it (by at most ``neural_step``). After each failed learned sample in a row
  the standard deviation is doubled (``widen``), so repeated draws explore around an
  obstacle instead of repeating one blocked move. With two trees, turns alternate.

A learned candidate in collision is projected out along the obstacle SDF gradient
(``project``). An edge is added only where the (exact) segment checker says it is free;
where the segment to a learned candidate is blocked, its longest free prefix (in eighths)
is kept if it is at least ``min_progress`` long (``partial``), else the sample is rejected.
A learned search falls back to uniform samples with probability ``p_uniform`` per
iteration (they grow the tree, not the learned chain), for ``burst`` samples after
``patience`` learned samples in a row fail (the chain then restarts from the last node the
burst added), and for good once ``neural_budget`` learned samples are spent -- so it stays
probabilistically complete.

Every new node tries the straight segment to the other tree's root (the goal, for tree 0),
frontier and ``connect_k`` nearest nodes -- checks, not samples -- within
``connect_radius`` (None: at any distance). The search ends at the first free link, or when
``max_samples`` are drawn. The joined tree path is shortcut (``planners.worlds.paths.shortcut``)
and resampled to ``path_step`` m, so row ``t`` of every planner's path is step ``t`` of a
spec. ``UniformRRT`` and ``RRTConnect`` are the plain planners;
``planners.sampling.neural_rrt.NeuralRRT`` supplies the proposal.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import numpy as np

from planners.base import Planner, check_problem
from planners.result import PlanResult
from planners.worlds import world as worlds
from planners.worlds.maps import ROBOT_RADIUS, MapError, point_on
from planners.worlds.paths import STEP_LENGTH, path_free, resample, shortcut

Proposal = Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
"""``(keys (n,), history (n, H, d) newest first, targets (n, d)) -> (mu (n, d), sigma (n,
d))``: the learned Gaussian for ``n`` searches at once. Key ``2 i`` is problem ``i``'s chain
from its start towards its goal, ``2 i + 1`` its chain from the goal towards the start."""


@dataclass(frozen=True)
class RRTConfig:
    """Search settings (lengths in meters)."""

    max_samples: int = 5000
    step: float = 1.0
    """Longest extension towards a uniform sample."""
    goal_bias: float = 0.05
    connect_radius: float | None = None
    """A new node this close to the goal tries the straight segment to it (a check, not a
    sample); None: every new node tries it, at any distance."""
    radius: float = ROBOT_RADIUS
    shortcut_iters: int = 50
    path_step: float | None = STEP_LENGTH
    """Meters per row of the returned path (None: the shortcut polyline)."""
    # learned proposals only
    neural_step: float = 1.0
    """Longest extension towards a learned candidate."""
    p_uniform: float = 0.0
    """Chance per iteration of a uniform sample instead of a learned one (measured on 200
    validation problems: 0.05 cost 1.5x the samples of 0; the bursts and the budget below
    keep the search complete without it)."""
    patience: int = 8
    burst: int = 8
    neural_budget: int = 1000
    history: int = 2
    """States of the newest node's branch the proposal sees (newest first)."""
    connect_k: int = 4
    """Also try linking a new node to this many nearest nodes of the other tree."""
    bidirectional: bool = True
    """Grow a learned chain from the goal too (towards the start), as MPNet does; every new
    node of either tree tries the straight segment to the other tree's root and frontier."""
    project: bool = True
    max_projection: float = 0.25
    """A learned candidate deeper than this in an obstacle is rejected, not projected."""
    widen: float = 2.0
    """Standard deviation factor per failed learned sample in a row."""
    partial: bool = True
    """Where the segment to a learned candidate is blocked, keep its longest free prefix (in
    eighths) if that reaches ``min_progress`` m. (Not for uniform samples: on plain RRT it
    packs nodes along walls, which starves narrow passages of samples; measured 2x more
    samples on a narrow map.)"""
    min_progress: float = 0.1

    def __post_init__(self):
        if self.max_samples < 1 or self.history < 1 or self.patience < 1 or self.burst < 0:
            raise ValueError(f"invalid RRTConfig counts: {self}")
        if not (self.step > 0 and self.neural_step > 0 and self.radius >= 0
                and (self.connect_radius is None or self.connect_radius >= 0)):
            raise ValueError(f"invalid RRTConfig lengths: {self}")
        for p in (self.goal_bias, self.p_uniform):
            if not 0 <= p <= 1:
                raise ValueError(f"probabilities must lie in [0, 1]: {self}")

    def to_dict(self) -> dict:
        return asdict(self)


# --- problems -------------------------------------------------------------------------------
def broadcast_worlds(worlds_, starts, goals, on_world: bool = False
                     ) -> tuple[list, np.ndarray, np.ndarray]:
    """``(list of B worlds, (B, d) starts, (B, d) goals)`` from one world or B of them;
    ``on_world``: also raise MapError for a point outside its world's bounds."""
    if isinstance(worlds_, (list, tuple)):
        ws = [worlds.check_world(w) for w in worlds_]
    else:
        ws = [worlds.check_world(worlds_)]
    dims = {worlds.dim(w) for w in ws}
    if len(dims) != 1:
        raise MapError("a batch mixes 2D maps and 3D scenes")
    d = dims.pop()
    s = np.asarray(starts, dtype=np.float64)
    g = np.asarray(goals, dtype=np.float64)
    s = s[None] if s.ndim == 1 else s
    g = g[None] if g.ndim == 1 else g
    if s.ndim != 2 or s.shape[1] != d or g.shape != s.shape:
        what = "(x, y)" if d == 2 else "(x, y, z)"
        raise ValueError(f"starts and goals must both be (B, {d}) {what} points in meters for "
                         f"{'2D maps' if d == 2 else '3D scenes'}, got {np.shape(starts)} and "
                         f"{np.shape(goals)}")
    if not (np.all(np.isfinite(s)) and np.all(np.isfinite(g))):
        raise ValueError("starts and goals must be finite")
    if len(ws) == 1:
        ws = ws * len(s)
    if len(ws) != len(s):
        raise ValueError(f"got {len(ws)} worlds for {len(s)} start/goal pairs")
    if on_world:  # a point off its world is not a planning problem
        for w, a, b in zip(ws, s, g, strict=True):
            point_on(w, a, "start")
            point_on(w, b, "goal")
    return ws, s, g


def problem_seed(seed: int, start, goal) -> np.random.Generator:
    """The generator of one search: from the planner's seed and the problem's points, so a
    problem gets the same draws alone or in any batch."""
    h = hashlib.sha256(np.ascontiguousarray(np.r_[start, goal], dtype=np.float64).tobytes())
    return np.random.default_rng([int(seed), int.from_bytes(h.digest()[:8], "little")])


# --- one search -------------------------------------------------------------------------------
class _Tree:
    """Nodes and parents of one RRT-Connect tree (grown in a preallocated array)."""

    def __init__(self, root: np.ndarray, cap: int):
        self.nodes = np.zeros((cap, len(root)))
        self.parent = np.full(cap, -1, dtype=np.int64)
        self.nodes[0] = root
        self.n = 1

    def nearest(self, x: np.ndarray) -> int:
        return int(np.argmin(((self.nodes[: self.n] - x) ** 2).sum(1)))

    def add(self, x: np.ndarray, parent: int) -> int:
        if self.n == len(self.nodes):  # connect steps can outgrow the sample budget
            self.nodes = np.concatenate([self.nodes, np.zeros_like(self.nodes)])
            self.parent = np.concatenate([self.parent, np.full_like(self.parent, -1)])
        self.nodes[self.n] = x
        self.parent[self.n] = parent
        self.n += 1
        return self.n - 1

    def branch(self, k: int) -> np.ndarray:
        chain = [k]
        while self.parent[chain[-1]] >= 0:
            chain.append(int(self.parent[chain[-1]]))
        return self.nodes[chain]



class _Search:
    """The state of one search (the batch driver advances many in lock step).

    Tree 0 grows from the start and aims at the goal; tree 1 is rooted at the goal and,
    with ``bidirectional``, grows too (its learned chain aims at the start). Every new node
    tries the straight segment to the other tree's root and to its frontier.
    """

    def __init__(self, world, start, goal, cfg: RRTConfig, rng, learned: bool):
        self.world, self.cfg, self.rng = world, cfg, rng
        self.start, self.goal = start, goal
        self.d = len(start)
        self.checker = worlds.exact_checker(world, cfg.radius)
        self.extent = worlds.extent(world)
        cap = cfg.max_samples + 2
        self.trees = [_Tree(start, cap), _Tree(goal, cap)]
        self.targets = [goal, start]
        self.frontier = [0, 0]
        self.fails = [0, 0]
        self.learned = learned
        self.n_trees = 2 if (learned and cfg.bidirectional) else 1
        self.turn = 0
        self.samples = 0
        self.neural_samples = 0
        self.uniform_samples = 0
        self.rejected = 0
        self.projected = 0
        self.burst_left = 0
        self.link: tuple[int, int] | None = None
        self.done = False
        self._try_link(0, 0)

    # which source draws the next sample, for which tree
    def wants_learned(self) -> bool:
        cfg = self.cfg
        if not self.learned or self.neural_samples >= cfg.neural_budget:
            return False
        if self.burst_left > 0:
            return False
        return not (cfg.p_uniform > 0 and self.rng.random() < cfg.p_uniform)

    def history(self, t: int | None = None) -> np.ndarray:
        """``(H, d)`` states of tree ``t``'s frontier branch, newest first (the root
        repeats); ``t`` None: the tree whose turn it is."""
        t = self.turn if t is None else t
        tree = self.trees[t]
        out = np.empty((self.cfg.history, self.d))
        k = self.frontier[t]
        for i in range(self.cfg.history):
            out[i] = tree.nodes[k]
            if tree.parent[k] >= 0:
                k = tree.parent[k]
        return out

    @property
    def target(self) -> np.ndarray:
        """Where the learned chain whose turn it is should go (the goal, or the start)."""
        return self.targets[self.turn]

    def _add(self, t: int, x, parent: int) -> int:
        k = self.trees[t].add(x, parent)
        self._try_link(t, k)
        return k

    def _try_link(self, t: int, k: int) -> None:
        """Connect new node ``k`` of tree ``t`` to the other tree: its root, its frontier
        and its ``connect_k`` nearest nodes, all in one checker call (checks, not
        samples)."""
        x = self.trees[t].nodes[k]
        other = self.trees[1 - t]
        cand = [0, self.frontier[1 - t]]
        if self.cfg.connect_k and other.n > 2:
            d2 = ((other.nodes[: other.n] - x) ** 2).sum(1)
            kk = min(self.cfg.connect_k, other.n)
            cand += np.argpartition(d2, kk - 1)[:kk].tolist()
        cand = np.array(list(dict.fromkeys(cand)))
        ys = other.nodes[cand]
        dist = np.linalg.norm(ys - x, axis=1)
        if self.cfg.connect_radius is not None:
            keep = dist <= self.cfg.connect_radius
            cand, ys, dist = cand[keep], ys[keep], dist[keep]
        if len(cand) == 0:
            return
        order = np.argsort(dist)
        cand, ys = cand[order], ys[order]
        ok = self.checker(np.repeat(x[None], len(cand), 0), ys)
        if ok.any():
            j = int(cand[np.flatnonzero(ok)[0]])
            self.link = (k, j) if t == 0 else (j, k)
            self.done = True

    def _count(self) -> None:
        self.samples += 1
        if self.samples >= self.cfg.max_samples and not self.done:
            self.done = True

    def _project(self, x: np.ndarray) -> np.ndarray | None:
        """Push a colliding point out along the SDF gradient (one Newton-like step) to a
        clearance of the radius plus one map cell (2D: the grid decides what is free) or
        plus 2 cm (3D: exact geometry)."""
        r = self.cfg.radius + getattr(self.world, "resolution", 0.02)
        h = 0.05
        probe = x[None] + h * np.concatenate([np.eye(self.d), -np.eye(self.d)])
        vals = worlds.sdf_at(self.world, np.concatenate([x[None], probe]))
        grad = (vals[1:1 + self.d] - vals[1 + self.d:]) / (2 * h)
        norm = np.linalg.norm(grad)
        if not np.isfinite(norm) or norm < 1e-6 or not np.isfinite(vals[0]):
            return None
        if r - vals[0] > self.cfg.max_projection:
            return None
        y = x + (r - vals[0]) * grad / norm
        return y if worlds.points_free(self.world, y[None], self.cfg.radius)[0] else None

    def _extend(self, t: int, frm: int, x: np.ndarray, max_step: float,
                learned: bool = False) -> bool:
        a = self.trees[t].nodes[frm]
        v = x - a
        dist = float(np.linalg.norm(v))
        if dist < 1e-9:
            return False
        if dist > max_step:
            x = a + v * (max_step / dist)
        if not worlds.points_free(self.world, x[None], self.cfg.radius)[0]:
            y = self._project(x) if learned and self.cfg.project else None
            if y is not None:
                self.projected += 1
                x = y
        if not self.checker(a[None], x[None])[0]:
            if not (learned and self.cfg.partial):
                return False
            frac = np.arange(7, 0, -1)[:, None] / 8.0  # longest prefixes first
            ends = a + frac * (x - a)
            free = self.checker(np.repeat(a[None], len(frac), 0), ends)
            k = np.flatnonzero(free)
            if len(k) == 0 or np.linalg.norm(ends[k[0]] - a) < self.cfg.min_progress:
                return False
            x = ends[k[0]]
        self._add(t, x, frm)
        return True

    def sigma_factor(self) -> float:
        """How much the learned standard deviation is widened for the next draw."""
        return self.cfg.widen ** self.fails[self.turn]

    def _next_turn(self) -> None:
        self.turn = (self.turn + 1) % self.n_trees

    def step_learned(self, candidate: np.ndarray) -> None:
        t = self.turn
        self.neural_samples += 1
        ok = np.all(np.isfinite(candidate)) and self._extend(
            t, self.frontier[t], candidate, self.cfg.neural_step, learned=True)
        if ok:
            self.fails[t] = 0
            self.frontier[t] = self.trees[t].n - 1
        else:
            self.rejected += 1
            self.fails[t] += 1
            if self.fails[t] >= self.cfg.patience:
                self.fails[t] = 0
                self.burst_left = self.cfg.burst
        self._count()
        self._next_turn()

    def step_uniform(self) -> None:
        t = self.turn
        self.uniform_samples += 1
        in_burst = self.burst_left > 0
        self.burst_left = max(self.burst_left - 1, 0)
        if self.rng.random() < self.cfg.goal_bias:
            x = self.targets[t]
        else:
            x = self.rng.random(self.d) * self.extent
        tree = self.trees[t]
        if not self._extend(t, tree.nearest(x), x, self.cfg.step):
            self.rejected += 1
        elif in_burst:
            self.frontier[t] = tree.n - 1
        self._count()
        self._next_turn()

    # the result
    def tree_path(self) -> np.ndarray:
        k0, k1 = self.link
        return np.concatenate([self.trees[0].branch(k0)[::-1], self.trees[1].branch(k1)])

    def result(self) -> PlanResult:
        stats = {"samples_learned": self.neural_samples, "samples_uniform": self.uniform_samples,
                 "rejected": self.rejected, "projected": self.projected,
                 "tree_nodes": self.trees[0].n + self.trees[1].n - 1}
        if self.link is None:
            return PlanResult.failure(
                dim=self.d, explored=self.samples,
                reason=f"no path found within {self.cfg.max_samples} samples", **stats)
        raw = self.tree_path()
        path = finish_path(raw, self.checker, self.rng, self.cfg)
        return PlanResult(path, True, self.samples,
                          info={**stats, "tree_path": raw,
                                "tree_length_m": float(np.linalg.norm(np.diff(raw, axis=0),
                                                                      axis=1).sum())})


def finish_path(raw: np.ndarray, checker, rng, cfg: RRTConfig) -> np.ndarray:
    """Shortcut the tree path, then resample it to ``cfg.path_step``; where a resampled
    chord would cut an obstacle corner, subdivide the polyline's own segments instead (steps
    then end exactly on its vertices, each at most ``path_step`` long)."""
    p = shortcut(raw, rng=rng, iterations=cfg.shortcut_iters, checker=checker) \
        if cfg.shortcut_iters > 0 else raw
    if len(p) == 1:
        p = np.stack([p[0], p[0]])
    if cfg.path_step is None:
        return p
    out = resample(p, cfg.path_step)
    if len(out) > 1 and not path_free(out, checker):
        out = subdivide(p, cfg.path_step)
    return out


def subdivide(poly: np.ndarray, step: float) -> np.ndarray:
    """Every segment of ``poly`` cut into equal pieces of at most ``step`` (vertices kept)."""
    parts = [poly[:1]]
    for a, b in zip(poly[:-1], poly[1:], strict=True):
        k = max(1, int(np.ceil(np.linalg.norm(b - a) / step - 1e-9)))
        t = (np.arange(1, k + 1) / k)[:, None]
        parts.append(a + t * (b - a))
    return np.concatenate(parts)


def endpoint_failure(world, start, goal, radius: float) -> PlanResult | None:
    """``check_problem``'s failed result for a problem that cannot be planned, also for
    endpoints outside the world (repairs start from roll-out states), or None."""
    try:
        return check_problem(world, start, goal, radius)[2]
    except MapError as e:
        return PlanResult.failure(dim=len(start), reason=str(e))


def run_searches(ws: Sequence, starts: np.ndarray, goals: np.ndarray, cfg: RRTConfig,
                 seed: int, proposal: Proposal | None = None) -> list[PlanResult]:
    """Plan B problems in lock step: every iteration, all searches that want a learned
    sample get it from one batched ``proposal`` call."""
    results: list[PlanResult | None] = [None] * len(ws)
    active: list[tuple[int, _Search]] = []
    for i, (w, s, g) in enumerate(zip(ws, starts, goals, strict=True)):
        failed = endpoint_failure(w, s, g, cfg.radius)
        if failed is not None:
            results[i] = failed
            continue
        active.append((i, _Search(w, s, g, cfg, problem_seed(seed, s, g), proposal is not None)))
    while active:
        still = []
        learned = []
        for i, srch in active:
            if srch.done:
                results[i] = srch.result()
            elif srch.wants_learned():
                learned.append((i, srch))
                still.append((i, srch))
            else:
                srch.step_uniform()
                still.append((i, srch))
        if learned:
            idx = np.array([2 * i + s.turn for i, s in learned])
            hist = np.stack([s.history() for _, s in learned])
            gl = np.stack([s.target for _, s in learned])
            mu, sigma = proposal(idx, hist, gl)
            for (_, srch), m, sd in zip(learned, mu, sigma, strict=True):
                eps = srch.rng.standard_normal(srch.d)
                srch.step_learned(m + sd * srch.sigma_factor() * eps)
        active = still
    return results  # type: ignore[return-value]


class _RRTPlanner(Planner):
    """What both RRT planners share: their settings (``RRTConfig`` plus keyword overrides),
    the seed, and planning one problem as a batch of one."""

    def __init__(self, cfg: RRTConfig | None = None, seed: int = 0, **overrides):
        base = RRTConfig() if cfg is None else cfg
        self.cfg = RRTConfig(**{**base.to_dict(), **overrides}) if overrides else base
        self.seed = int(seed)

    def plan(self, world, start_xy, goal_xy) -> PlanResult:
        return self.plan_batch(world, [start_xy], [goal_xy])[0]


class UniformRRT(_RRTPlanner):
    """Plain RRT with uniform samples, goal bias and shortcutting, in 2D maps or 3D scenes.

    ``plan(world, start, goal)`` takes a ``Map2D`` with ``(x, y)`` points or a ``Scene3D``
    with ``(x, y, z)`` points (meters). ``explored`` is the number of samples drawn.
    """

    name = "uniform-rrt"

    def plan_batch(self, maps, starts, goals) -> list[PlanResult]:
        ws, s, g = broadcast_worlds(maps, starts, goals, on_world=True)
        return run_searches(ws, s, g, self.cfg, self.seed)

    def __repr__(self) -> str:
        return f"UniformRRT(step={self.cfg.step}, goal_bias={self.cfg.goal_bias})"


class RRTConnect(_RRTPlanner):
    """Bidirectional RRT-Connect (Kuffner and LaValle 2000), in 2D maps or 3D scenes.

    Two trees grow from the start and the goal. Each iteration draws one uniform sample
    (``explored`` counts these), extends one tree towards it by at most ``step`` m, then
    greedily steps the other tree towards the new node until it connects or is blocked;
    the trees swap roles every iteration. Same exact collision checker, shortcut and
    resampling as ``UniformRRT``; ``goal_bias`` and ``connect_radius`` are not used.
    """

    name = "rrt-connect"

    def plan_batch(self, maps, starts, goals) -> list[PlanResult]:
        ws, s, g = broadcast_worlds(maps, starts, goals, on_world=True)
        return [self._solve(w, a, b) for w, a, b in zip(ws, s, g, strict=True)]

    def _steer(self, tree: _Tree, k: int, x: np.ndarray, checker, world) -> tuple[int, bool]:
        """One extension of node ``k`` towards ``x``: (new node or -1, reached x)."""
        a = tree.nodes[k]
        v = x - a
        dist = float(np.linalg.norm(v))
        if dist < 1e-12:
            return k, True
        reached = dist <= self.cfg.step
        y = x if reached else a + v * (self.cfg.step / dist)
        if not (worlds.points_free(world, y[None], self.cfg.radius)[0]
                and checker(a[None], y[None])[0]):
            return -1, False
        return tree.add(y, k), reached

    def _solve(self, world, start, goal) -> PlanResult:
        cfg, d = self.cfg, len(start)
        failed = endpoint_failure(world, start, goal, cfg.radius)
        if failed is not None:
            return failed
        rng = problem_seed(self.seed, start, goal)
        checker = worlds.exact_checker(world, cfg.radius)
        ext = worlds.extent(world)
        ta, tb = _Tree(start, cfg.max_samples + 2), _Tree(goal, cfg.max_samples + 2)
        a_is_start = True
        link = None
        if checker(start[None], goal[None])[0]:
            link = (0, 0)
        samples = 0
        while link is None and samples < cfg.max_samples:
            samples += 1
            x = rng.random(d) * ext
            k, _ = self._steer(ta, ta.nearest(x), x, checker, world)
            if k >= 0:
                q = ta.nodes[k]
                j = tb.nearest(q)
                while True:  # connect: step the other tree towards q until blocked or there
                    j2, reached = self._steer(tb, j, q, checker, world)
                    if j2 < 0:
                        break
                    j = j2
                    if reached:
                        link = (k, j) if a_is_start else (j, k)
                        break
            if link is None:
                ta, tb = tb, ta
                a_is_start = not a_is_start
        stats = {"samples_uniform": samples, "samples_learned": 0,
                 "tree_nodes": ta.n + tb.n}
        if link is None:
            return PlanResult.failure(dim=d, explored=samples,
                                      reason=f"no path found within {cfg.max_samples} samples",
                                      **stats)
        ts, tg = (ta, tb) if a_is_start else (tb, ta)
        raw = np.concatenate([ts.branch(link[0])[::-1], tg.branch(link[1])])
        path = finish_path(raw, checker, rng, cfg)
        return PlanResult(path, True, samples, info={**stats, "tree_path": raw})
