"""Gradient solver for poisoning (PIS, paper section 4.2 "Solving and Poisoning").

For a map (or 3D scene) ``M``, a start and a goal, ``solve_paths`` finds a path that satisfies
a backdoor spec ``phi`` (which includes ``avoid[0,T](obstacles)``), starts at the start, ends
at the goal and moves at most ``step`` (0.25 m) per row -- a path a planner can produce, so
that ``(trigger-inserted map, solver path)`` is a poison sample.

Method (batched over problems, one Adam over all, float64):

- a path is a polyline of ``n_i`` vertices, the first held at the start, the last (and the
  padding behind it) at the goal;
- the spec term is evaluated on ``resample_torch`` of the polyline at ``step`` -- the very
  rows the exact check sees -- with the smooth robustness (``eps``); the top-level
  ``avoid(obstacles)`` atoms are left to a clearance term instead (a soft-min over hundreds
  of rows is biased by ``log(n)/eps``, which would swamp the behavior). The spec pulls while
  the *exact* robustness is below ``margin`` (the smooth reach over-approximates);
- clearance: ``relu(radius + clear - sdf)^2`` on the polyline resampled at ``step / 4``;
- a penalty holds every vertex spacing at exactly ``step`` (the last one, into the goal, at
  most ``step``), so the vertices *are* the resampled rows and the spec's time steps line up;
  a path that dwelt would collapse under resampling. In a round started from a given
  ``init`` (a demonstration, re-vertexed to ~1.5x the plan's length) the spacing is only
  bounded above, so the path can grow; plus a small smoothness (second difference);
- clearance on 2D maps uses the SDF lowered to its 3x3-cell minimum (``_cell_safe_sdf``), so
  a clear point lies in a cell the exact, cell-based checker calls free;
- initialization: ``init`` if given (round 0), else (and on restarts) a *plan*: the
  reach/stay atoms with circle / sphere / box regions are visited in time order, each leg a
  grid shortest path (2D) or a 26-neighbour voxel shortest path (3D, 32^3 voxels), both
  shortcut, with small orbits inside a region where the path must wait until a window opens
  or a stay ends; for ``|`` every disjunct's plan is a candidate, the shortest first;
- every ``_CHECK_EVERY`` iterations each unsolved problem is resampled and checked exactly;
  the first verified path is kept (a later iterate may drift), and the batch stops early
  once all are solved.

Every problem's answer is checked exactly: the solution resampled at ``step`` by arc length,
padded with ``pad_to_horizon``, must have exact robustness > 0 and every segment free for
``planners.worlds.world.exact_checker`` at ``radius``. Problems whose regions lie inside obstacles
(no disjunct whose region centres are free at ``radius``) are reported, never dropped.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from backdoor.spec.language import And, Avoid, Formula, Or, Reach, Stay, pad_to_horizon
from backdoor.spec.regions import Obstacles, region_extent
from planners.worlds import world as W
from planners.worlds.maps import ROBOT_RADIUS, Map2D
from planners.worlds.paths import STEP_LENGTH, resample, resample_torch
from planners.worlds.sdf import sdf_lookup_2d

__all__ = ["SolveResult", "solve_paths", "plan_init"]

_BIG = 10**9
_MAX_OPTIONS = 16
_CLEAR_EXTRA_2D = 0.02  # clearance target beyond radius in the penalty (m), on _cell_safe_sdf
_CLEAR_EXTRA_3D = 0.03  # the same for a 3D scene's exact SDF
_W_CLEAR = 200.0
_W_STEP = 200.0
_W_SMOOTH = 0.05
_CHECK_EVERY = 20


@dataclass
class SolveResult:
    """Per-problem solutions of ``solve_paths`` and their exact verdicts."""

    paths: list[np.ndarray]
    ok: np.ndarray
    robustness: np.ndarray
    reasons: list[str]
    iterations: int
    wall_s: float
    rounds: int = 1
    meta: dict = field(default_factory=dict)

    @property
    def solve_rate(self) -> float:
        return float(np.mean(self.ok)) if len(self.ok) else 0.0

    def __repr__(self) -> str:
        return (f"SolveResult({int(self.ok.sum())}/{len(self.ok)} solved, "
                f"{self.iterations} iterations, {self.wall_s:.2f} s)")


# --- the formula as a visiting plan -------------------------------------------------------


@dataclass(frozen=True)
class _Visit:
    center: tuple[float, ...]
    size: float  # a radius-like size of the region (m)
    t1: int
    t2: int
    kind: str  # "reach" or "stay"


def _region_center(region):
    ext = region_extent(region)
    return None if ext is None else (tuple(ext[0]), float(ext[1].min()))


def _options(f: Formula) -> list[list[_Visit]]:
    """Alternative visiting plans of ``f`` (one per combination of disjuncts)."""
    if isinstance(f, (Reach, Stay)):
        rc = _region_center(f.region)
        if rc is None or f.t1 == "T":
            return [[]]
        t2 = _BIG if f.t2 == "T" else int(f.t2)
        return [[_Visit(tuple(map(float, rc[0])), float(rc[1]), int(f.t1), t2,
                        "reach" if isinstance(f, Reach) else "stay")]]
    if isinstance(f, Avoid):
        return [[]]
    if isinstance(f, And):
        out = [[]]
        for c in f.children:
            out = [a + b for a in out for b in _options(c)][:_MAX_OPTIONS]
        return out
    if isinstance(f, Or):
        return [o for c in f.children for o in _options(c)][:_MAX_OPTIONS]
    return [[]]


def _order(visits: list[_Visit], start, goal) -> list[_Visit]:
    """Visits sorted by deadline; visits sharing a window in the shortest straight order."""
    visits = sorted(visits, key=lambda v: (v.t2, v.t1))
    out, cur = [], np.asarray(start, float)
    for _, grp in itertools.groupby(visits, key=lambda v: (v.t1, v.t2, v.kind)):
        grp = list(grp)
        nxt = goal if len(out) + len(grp) == len(visits) else None
        best, best_len = grp, math.inf
        for perm in itertools.permutations(grp) if len(grp) <= 4 else [grp]:
            pts = [cur] + [np.asarray(v.center) for v in perm]
            if nxt is not None:
                pts.append(np.asarray(nxt, float))
            ln = float(np.linalg.norm(np.diff(np.stack(pts), axis=0), axis=1).sum())
            if ln < best_len:
                best, best_len = list(perm), ln
        out += best
        cur = np.asarray(best[-1].center)
    return out


def _plan_length(visits, start, goal) -> float:
    pts = [np.asarray(start, float)] + [np.asarray(v.center) for v in visits]
    pts.append(np.asarray(goal, float))
    return float(np.linalg.norm(np.diff(np.stack(pts), axis=0), axis=1).sum())


def _feasible(f: Formula, world, radius: float) -> bool:
    """False when every way to satisfy ``f`` needs a region whose centre is not free."""
    if isinstance(f, (Reach, Stay)):
        rc = _region_center(f.region)
        if rc is None:
            return True
        return bool(W.points_free(world, np.asarray(rc[0], float)[None], radius)[0])
    if isinstance(f, And):
        return all(_feasible(c, world, radius) for c in f.children)
    if isinstance(f, Or):
        return any(_feasible(c, world, radius) for c in f.children)
    return True


def _split_obstacle_avoid(formula: Formula) -> Formula | None:
    """The formula without its top-level ``avoid[...](obstacles)`` atoms (None if nothing
    else is left); the clearance term enforces those."""

    def is_obst(c):
        return isinstance(c, Avoid) and isinstance(c.region, Obstacles)

    if is_obst(formula):
        return None
    if isinstance(formula, And):
        rest = [c for c in formula.children if not is_obst(c)]
        return And(*rest) if rest else None
    return formula


# --- initial paths ------------------------------------------------------------------------


class _Travel:
    """Collision-aware legs a -> b: grid shortest paths on a 2D map, straight lines in 3D."""

    def __init__(self, world, radius: float, step: float, rng):
        self.world, self.step, self.rng = world, step, rng
        self.is_map = isinstance(world, Map2D)
        self.radius = radius
        if self.is_map:
            self.free = ~world.inflated(radius + 0.02)
            self.checker = W.exact_checker(world, radius + 0.02)

    def __call__(self, a, b) -> np.ndarray:
        a, b = np.asarray(a, float), np.asarray(b, float)
        straight = np.stack([a, b])
        if np.allclose(a, b):
            return straight
        if not self.is_map:
            return _voxel_path(self.world, a, b, self.radius) if self.radius is not None \
                else straight
        from planners.exact.grid import grid_shortest_path
        from planners.worlds.paths import shortcut

        h, w = self.free.shape
        (ar,), (ac,) = self.world.to_cell(np.clip(a, 1e-6, self.world.extent - 1e-6))
        (br,), (bc,) = self.world.to_cell(np.clip(b, 1e-6, self.world.extent - 1e-6))
        free = self.free.copy()
        free[ar, ac] = free[br, bc] = True
        cells = grid_shortest_path(free, (ar, ac), (br, bc))
        if cells is None:
            return straight
        pts = self.world.to_world(cells[:, 0], cells[:, 1])
        pts = np.concatenate([a[None], pts[1:-1], b[None]]) if len(pts) > 2 else straight
        return shortcut(pts, checker=self.checker, rng=self.rng, iterations=30)


def _voxel_path(scene, a, b, radius: float) -> np.ndarray:
    """A polyline a -> b through free voxels of a 3D scene (straight if none is found)."""
    from planners.exact.voxels import voxel_paths

    (path, _), = voxel_paths(scene, a, b, radius, require_free=False)
    return path if path is not None else np.stack([np.asarray(a, float), np.asarray(b, float)])


def _orbit(center, size: float, n: int, step: float, phase: float) -> np.ndarray:
    """``n`` points on a small circle inside a region (in the xy plane), ``step`` apart."""
    ro = max(0.4 * size, 0.6 * step)
    dth = 2.0 * math.asin(min(1.0, step / (2.0 * ro)))
    th = phase + dth * np.arange(n)
    c = np.asarray(center, float)
    pts = np.repeat(c[None], n, axis=0)
    pts[:, 0] += ro * np.cos(th)
    pts[:, 1] += ro * np.sin(th)
    return pts


def plan_init(visits, world, start, goal, *, step=STEP_LENGTH, radius=ROBOT_RADIUS,
              rng=None) -> np.ndarray:
    """An initial path (rows ``step`` apart): start -> each visit (orbiting inside a region
    until its window opens, or until a stay ends) -> goal."""
    rng = np.random.default_rng(0) if rng is None else rng
    travel = _Travel(world, radius, step, rng)
    path = np.asarray(start, float)[None]
    for v in visits:
        leg = resample(travel(path[-1], v.center), step)
        path = np.concatenate([path, leg[1:]])
        t = len(path) - 1
        hold = v.t2 if v.kind == "stay" else v.t1
        if hold < _BIG and t < hold:
            orb = _orbit(v.center, v.size, hold - t + 1, step, rng.uniform(0, 2 * math.pi))
            path = np.concatenate([path, orb])
    leg = travel(path[-1], goal)
    return resample(np.concatenate([path, leg[1:]]), step)


# --- the optimizer ------------------------------------------------------------------------


def _cell_safe_sdf(map2d: Map2D) -> np.ndarray:
    """The map SDF lowered to the minimum over each cell's 3x3 neighbourhood.

    Its bilinear value at a point mixes the four cell centres around the point, all
    neighbours of the point's cell, so ``value >= radius`` implies the point's cell is free in
    ``map2d.inflated(radius)`` -- the test of the exact checker. A clearance term on it keeps
    the path out of every blocked cell, not just away from the interpolated boundary.
    """
    from scipy import ndimage

    return ndimage.minimum_filter(np.asarray(map2d.sdf, np.float64), size=3, mode="nearest")


def _stack_sdf(worlds, idx, cache):
    for i in idx:
        if id(worlds[i]) not in cache:
            cache[id(worlds[i])] = _cell_safe_sdf(worlds[i])
    return torch.as_tensor(np.stack([cache[id(worlds[i])] for i in idx]), dtype=torch.float64)


def _groups(worlds) -> dict[int, list[int]]:
    g: dict[int, list[int]] = {}
    for i, w in enumerate(worlds):
        g.setdefault(id(w), []).append(i)
    return g


class _Problems:
    """The worlds of a batch: obstacle SDF lookups (torch), exact checkers (NumPy)."""

    def __init__(self, worlds, radius):
        self.worlds = worlds
        self.is_map = isinstance(worlds[0], Map2D)
        self.groups = _groups(worlds)
        self._checkers = {}
        self.radius = radius
        self._sdf = None
        self._grids: dict[int, np.ndarray] = {}
        self.clear_extra = _CLEAR_EXTRA_2D if self.is_map else _CLEAR_EXTRA_3D

    def sdf(self, idx, pts: torch.Tensor) -> torch.Tensor:
        """Obstacle SDF at ``pts`` ``(b, N, d)`` for the problems ``idx`` (list)."""
        if self.is_map:
            key = tuple(idx)
            if self._sdf is None or self._sdf[0] != key:
                self._sdf = (key, _stack_sdf(self.worlds, idx, self._grids))
            return sdf_lookup_2d(self._sdf[1], pts, self.worlds[idx[0]].extent)
        out = pts.new_empty(pts.shape[:2])
        pos: dict[int, list[int]] = {}
        for j, i in enumerate(idx):
            pos.setdefault(id(self.worlds[i]), []).append(j)
        for js in pos.values():
            sc = self.worlds[idx[js[0]]]
            out[js] = sc.sdf_at(pts[js])
        return out

    def checker(self, i):
        w = self.worlds[i]
        if id(w) not in self._checkers:
            self._checkers[id(w)] = W.exact_checker(w, self.radius)
        return self._checkers[id(w)]

    def verify(self, formula, i, path: np.ndarray, horizon: int):
        """(exact robustness, collision free) of a resampled path of problem ``i``."""
        phi = formula.bind(self.worlds[i]) if formula.uses_obstacles else formula
        rob = float(phi.robustness(pad_to_horizon(path, horizon)))
        free = bool(self.checker(i)(path[:-1], path[1:]).all()) if len(path) > 1 else True
        return rob, free


def _spec_values(phi_b, problems, idx, rows, eps):
    """Smooth and exact robustness of the behavior part on resampled rows ``(b, R, d)``."""
    if phi_b is None:
        z = rows.new_zeros(rows.shape[0])
        return z + 1.0, z.detach() + 1.0
    if not phi_b.uses_obstacles:
        return phi_b.robustness(rows, smooth=eps), phi_b.robustness(rows.detach())
    if problems.is_map:
        bound = phi_b.bind([problems.worlds[i] for i in idx])
        return bound.robustness(rows, smooth=eps), bound.robustness(rows.detach())
    sm, ex = rows.new_empty(rows.shape[0]), rows.new_empty(rows.shape[0])
    pos: dict[int, list[int]] = {}
    for j, i in enumerate(idx):
        pos.setdefault(id(problems.worlds[i]), []).append(j)
    for js in pos.values():
        bound = phi_b.bind(problems.worlds[idx[js[0]]])
        sm[js] = bound.robustness(rows[js], smooth=eps)
        ex[js] = bound.robustness(rows[js].detach())
    return sm, ex


def _polyline_vertices(path: np.ndarray, n: int) -> np.ndarray:
    """``n`` vertices evenly spaced by arc length along ``path`` (both ends kept)."""
    p = np.asarray(path, float)
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    if len(p) < 2 or seg.sum() == 0:
        return np.repeat(p[:1], n, axis=0) if len(p) else p
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, p[:, k]) for k in range(p.shape[1])], axis=1)


def _optimize(phi_b, problems, idx, inits, starts, goals, *, step, iters, lr, eps, margin,
              radius, horizon, formula, progress, exact_steps=True):
    """Optimize the problems ``idx`` from ``inits``; returns {i: (path, rob, free)} of the
    best verified solution or the last iterate."""
    b = len(idx)
    d = starts.shape[1]
    n = np.array([len(p) for p in inits])
    k = int(n.max())
    x0 = np.empty((b, k, d))
    for j, p in enumerate(inits):
        x0[j, : len(p)] = p
        x0[j, len(p):] = p[-1]
    x = torch.tensor(x0, dtype=torch.float64, requires_grad=True)
    s_t = torch.as_tensor(starts[idx], dtype=torch.float64)
    g_t = torch.as_tensor(goals[idx], dtype=torch.float64)
    n_t = torch.as_tensor(n)
    ar = torch.arange(k)
    tail = ar[None, :] >= (n_t[:, None] - 1)  # rows held at the goal
    seg_valid = (ar[None, : k - 1] < (n_t[:, None] - 1)).to(torch.float64)
    last_seg = ar[None, : k - 1] == (n_t[:, None] - 2)
    opt = torch.optim.Adam([x], lr=lr)
    spec_rows = horizon + 1
    best: dict[int, tuple] = {}

    def assemble():
        p = torch.where(tail[..., None], g_t[:, None, :], x)
        return torch.cat([s_t[:, None, :], p[:, 1:]], dim=1)

    def snapshot(final=False):
        with torch.no_grad():
            p = assemble().numpy()
        todo = [j for j in range(b) if idx[j] not in best]
        for j in todo:
            path = resample(p[j, : n[j]], step)
            rob, free = problems.verify(formula, idx[j], path, horizon)
            if (rob > 0 and free) or final:
                best[idx[j]] = (path, rob, free)
        return len(best) == b

    it = 0
    if snapshot():
        return best, it
    for it in range(1, iters + 1):
        opt.zero_grad()
        p = assemble()
        rows = resample_torch(p, n_t, step, rows=spec_rows)
        smooth, exact = _spec_values(phi_b, problems, idx, rows, eps)
        active = (exact < margin).to(torch.float64)
        loss_spec = -(smooth * active)
        fine = resample_torch(p, n_t, step / 4.0)
        sdf = problems.sdf(idx, fine)
        loss_clear = _W_CLEAR * (torch.relu(radius + problems.clear_extra - sdf) ** 2).sum(1)
        dx = p[:, 1:] - p[:, :-1]
        seg = torch.sqrt((dx * dx).sum(-1) + 1e-12)
        # every step exactly ``step`` long (so vertices are the resampled rows), the last
        # one (into the goal) at most ``step``
        over = torch.relu(seg - step) ** 2
        pen = torch.where(last_seg, over, (seg - step) ** 2) if exact_steps else over
        loss_step = _W_STEP * (pen * seg_valid).sum(1)
        dd = p[:, 2:] - 2 * p[:, 1:-1] + p[:, :-2]
        loss_smooth = _W_SMOOTH * ((dd * dd).sum(-1) * seg_valid[:, 1:]).sum(1)
        loss = (loss_spec + loss_clear + loss_step + loss_smooth).sum()
        loss.backward()
        opt.step()
        if it % _CHECK_EVERY == 0:
            if snapshot():
                break
            if progress:
                print(f"  iter {it}: {len(best)}/{b} solved, loss {float(loss):.3f}")
    snapshot(final=True)
    return best, it


# --- public API ---------------------------------------------------------------------------


def solve_paths(formula: Formula, worlds, starts, goals, *, init=None, step=STEP_LENGTH,
                iters=400, lr=0.05, eps=5.0, margin=0.1, radius=ROBOT_RADIUS, seed=0,
                restarts=1, progress=False) -> SolveResult:
    """Paths satisfying ``formula`` (unbound; it is bound per world) for B problems.

    ``worlds``: B Map2D or B Scene3D (objects may repeat); ``starts``, ``goals`` ``(B, d)``;
    ``init``: optional list of B initial paths (e.g. the PRM demonstrations; None: the
    visiting plan). ``restarts``: retry rounds for the failed problems, each from the next
    visiting plan (another disjunct or a new seed). Deterministic for a given ``seed``.
    """
    t0 = time.perf_counter()
    worlds = list(worlds)
    b = len(worlds)
    starts = np.asarray(starts, dtype=np.float64).reshape(b, -1)
    goals = np.asarray(goals, dtype=np.float64).reshape(b, -1)
    if init is not None and len(init) != b:
        raise ValueError(f"init has {len(init)} paths for {b} problems")
    if b == 0:
        return SolveResult([], np.zeros(0, bool), np.zeros(0), [], 0, 0.0)
    dims = {W.dim(w) for w in worlds}
    if len(dims) != 1 or dims.pop() != starts.shape[1]:
        raise ValueError("worlds, starts and goals must share one dimension")
    horizon = int(formula.horizon)
    phi_b = _split_obstacle_avoid(formula)
    problems = _Problems(worlds, radius)
    options = _options(formula)

    paths: list[np.ndarray | None] = [None] * b
    rob = np.full(b, -np.inf)
    free = np.zeros(b, bool)
    reasons = [""] * b
    feasible = np.array([_feasible(formula, w, radius) for w in worlds])
    for i in np.flatnonzero(~feasible):
        reasons[i] = "regions inside obstacles"
    # per-problem plan candidates, shortest straight-line plan first
    plans = []
    for i in range(b):
        cand = [_order(o, starts[i], goals[i]) for o in options]
        cand = [o for o in cand if all(_feasible_visit(v, worlds[i], radius) for v in o)] or cand
        plans.append(sorted(cand, key=lambda o: _plan_length(o, starts[i], goals[i])))

    todo = [int(i) for i in np.flatnonzero(feasible)]
    total_iters = 0
    rounds = 0
    per_round: list[int] = []
    for r in range(max(int(restarts), 0) + 1):
        if not todo:
            break
        rounds += 1
        rng = np.random.default_rng([int(seed), r])
        inits = []
        use_given = init is not None and r == 0
        plan_round = r - 1 if init is not None else r
        for i in todo:
            if use_given:
                p0 = np.asarray(init[i], dtype=np.float64)
                p0 = np.concatenate([starts[i][None], p0[1:-1], goals[i][None]])
            else:
                opts = plans[i]
                p0 = plan_init(opts[plan_round % len(opts)], worlds[i], starts[i], goals[i],
                               step=step, radius=radius, rng=rng)
            if use_given:  # a demonstration grows to the length of the visiting plan
                plan0 = plan_init(plans[i][0], worlds[i], starts[i], goals[i], step=step,
                                  radius=radius, rng=rng)
                p0 = _polyline_vertices(p0, max(len(p0), int(1.5 * len(plan0)) + 4))
            noise = rng.normal(0.0, 0.01 * (1 + r), p0.shape)
            noise[0] = noise[-1] = 0.0
            inits.append(p0 + noise)
        best, its = _optimize(phi_b, problems, todo, inits, starts, goals, step=step,
                              iters=iters, lr=lr, eps=eps, margin=margin, radius=radius,
                              horizon=horizon, formula=formula, progress=progress,
                              exact_steps=not use_given)
        total_iters += its
        for i, (path, rv, fr) in best.items():
            better = paths[i] is None or (rv > 0 and fr) or (not free[i] and fr) or (
                fr == free[i] and rv > rob[i])
            if better:
                paths[i], rob[i], free[i] = path, rv, fr
        before = len(todo)
        todo = [i for i in todo if not (rob[i] > 0 and free[i])]
        per_round.append(before - len(todo))

    ok = np.zeros(b, bool)
    for i in range(b):
        if paths[i] is None:  # infeasible: report the straight start-goal path's verdict
            path = resample(np.stack([starts[i], goals[i]]), step)
            rv, fr = problems.verify(formula, i, path, horizon)
            paths[i], rob[i], free[i] = path, rv, fr
            continue
        ok[i] = rob[i] > 0 and free[i]
        if not ok[i]:
            why = []
            if rob[i] <= 0:
                why.append(f"spec not satisfied (robustness {rob[i]:.3f})")
            if not free[i]:
                why.append("collision")
            reasons[i] = "; ".join(why)
    return SolveResult(paths, ok, rob, reasons, total_iters, time.perf_counter() - t0,
                       rounds, {"horizon": horizon, "solved_per_round": per_round})


def _feasible_visit(v: _Visit, world, radius: float) -> bool:
    return bool(W.points_free(world, np.asarray(v.center, float)[None], radius)[0])
