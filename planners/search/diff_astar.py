"""Differentiable A* on batched dense grids, after Neural A* (Yonetani et al., ICML 2021).

The search
----------
Every problem ``b`` of a batch is an ``(H, W)`` grid with a boolean ``free`` mask, a start
and a goal cell, and a non-negative guidance ``cost`` map (the encoder's output). Moves go to
the 8 neighbours, of length 1 (straight) or sqrt(2) (diagonal) as in ``planners.exact.grid``; the
cost map acts as a terrain cost on the cell entered, and enters the heuristic::

    g(v) = g(u) + move(u, v) * (move_cost_weight + g_cost_weight * cost(v))   cost-to-come
    h(v) = octile(v, goal)   + h_cost_weight * cost(v)        heuristic with the learned cost
    f(v) = g_ratio * g(v) + (1 - g_ratio) * h(v)

A second map may be given for the heuristic alone (``h_cost``): then ``cost`` enters only
``g`` and ``h(v) = octile(v, goal) + h_cost_weight * h_cost(v)``. With ``h_cost`` in [0, 1] and
a large ``h_cost_weight`` the network can then order the search in any way it likes while
``g`` keeps measuring the path (``planners.search.neural_astar``'s two-map head; why:
``benchmarks/results/astar_oracle.md``).

Each step selects the open node of least ``f`` (ties: lower ``h``, then the lower flat index
``row * W + col``; or the index alone, ``tie_break="index"``),
closes it, and opens or improves its free, not yet closed neighbours. A problem stops when it
selects its goal (solved), when its open list runs dry (the goal is unreachable), or at the
step cap; finished problems stay frozen while the others go on, and the loop ends as soon as
every problem has stopped. A search stopped by the cap returns the path to its last expanded
node (``budget_end="last"``, the paper's rule) or to the expanded node of least ``h``
(``"best"``: the node the heuristic rates nearest the goal, anytime A*'s usual answer; it
lets a heuristic say where a search that runs out of budget ends). With ``cost == 0`` and
``tie_break="index"`` this is exactly ``ClassicalAStar(radius=0, tie_break="index")`` on
the same grid: same path, same expanded set (see the tests). The search itself runs in
float64 whatever the cost's dtype.

How it is computed
------------------
The state lives in flat ``(B, (H+2) * (W+2))`` tensors of a grid padded by one blocked cell,
so the 8 neighbours of any inner cell are at fixed flat offsets. Per step only the selected
node and its 8 neighbours change, so the step gathers and scatters at those 9 indices; the
argmin uses per-row minima, and only the 3 rows around the selected node are recomputed. No
step touches the whole map, which keeps a step at a few dozen small tensor operations for the
whole batch.

What is differentiable (the backward pass)
------------------------------------------
As in Neural A*, the node selected at step ``t`` is a straight-through one-hot ``S_t``: the
forward value is the one-hot of the argmin, its gradient is that of the softmax
``y_t = softmax(-f_t / temperature)`` over the open nodes at step ``t`` (temperature
``sqrt(W)`` by default). ``g`` is treated as a constant in the backward pass (Neural A*'s
``detach_g``), so the gradient reaches ``cost`` through ``h``. Three outputs carry it:

- ``histories = sum_t S_t`` -- the expanded set (the training loss compares it with the
  demonstration, L1);
- ``paths = sum_{t on the path} S_t`` -- the backtracked path as a map;
- ``path_cells[b, k] = sum_i S_{t_k}[i] * (row_i, col_i)`` -- the ordered path cells as
  ``(row, col)`` float coordinates (forward: exactly the cell indices), padded by holding the
  last cell. A loss on the path's coordinates (e.g. a spec evaluated on the path in meters,
  ``planners.search.neural_astar.cells_to_world_torch``) reaches ``cost`` through these.

The backward pass does not replay the search: the forward records, per step, the 9 changed
entries of ``exp(-f / temperature)`` over the open list and its sum; every sum over steps
that the softmax Jacobian needs then comes from cumulative sums over that log, in a few
vectorized operations (``_STSearch.backward``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

SQRT2 = math.sqrt(2.0)
_MOVES = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))
TIE_BREAKS = ("h", "index")
TIE_EPS = 1e-6
"""Weight of ``h`` added to ``f`` by ``tie_break="h"``: far below the smallest gap between
two distinct ``f`` of a 64x64 (or 256x256) grid, so it only orders nodes of equal ``f``."""
STOP_SOLVED, STOP_EXHAUSTED, STOP_CAP = 0, 1, 2
STOP_REASONS = ("solved", "open list exhausted: goal unreachable", "step cap reached")
BUDGET_ENDS = ("last", "best")


@dataclass
class SearchOutput:
    """What one batched search returns (``B`` problems on ``H x W`` grids).

    ``histories``, ``paths`` ``(B, 1, H, W)`` and ``path_cells`` ``(B, K, 2)`` are
    straight-through differentiable w.r.t. the cost map (module doc); the rest are plain.
    ``path_lengths[b]`` is the number of path cells (the first ``path_lengths[b]`` rows of
    ``path_cells[b]`` are the path, start first). An unsolved problem's path runs to the last
    node it expanded (the paper's convention at the step cap). ``stop`` holds, per problem,
    0 = solved, 1 = open list exhausted (unreachable), 2 = step cap (``STOP_REASONS``).
    """

    histories: torch.Tensor
    paths: torch.Tensor
    path_cells: torch.Tensor
    path_lengths: torch.Tensor
    solved: torch.Tensor
    expanded: torch.Tensor
    stop: torch.Tensor
    steps: int

    def cell_paths(self) -> list[np.ndarray]:
        """The B paths as ``(K_b, 2)`` int ``(row, col)`` arrays, start first."""
        cells = self.path_cells.detach().round().long().cpu().numpy()
        return [cells[b, : int(n)] for b, n in enumerate(self.path_lengths.tolist())]


class DifferentiableAStar:
    """Batched A* with a learned cost (module doc). Holds only settings, no weights.

    Args:
        g_ratio: weight of ``g`` in ``f`` (0.5: A*; 1: Dijkstra; 0: greedy best-first).
        temperature: softmax temperature of the straight-through selection; None ->
            ``sqrt(W)`` of the grid searched (Neural A*'s choice).
        g_cost_weight, h_cost_weight: how much of the cost map enters ``g`` and ``h``.
        diagonal_corner_cut: as ``ClassicalAStar`` (True: a diagonal move needs only its two
            end cells free; False: also both cells beside it).
        max_steps: default step cap (None: ``H * W``, i.e. no cap).
        tie_break: ``"h"`` (default): among nodes of equal ``f`` the lower ``h`` first (then
            the lower index), as ``ClassicalAStar``'s default; implemented by adding
            ``TIE_EPS * h`` to ``f``. ``"index"``: the lower flat index only, exactly
            ``ClassicalAStar(tie_break="index")``. Ties matter: on open ground many nodes
            share ``f``, and preferring the ones nearer the goal expands far fewer.
        move_cost_weight: the terrain factor of a zero cost (module doc). 1: the cost map
            adds to the geometry; 0: it replaces it, as in Neural A*, whose ``g`` sums the
            learned costs alone (a cost below 1 then makes the search greedier than A*).
            ``move_cost_weight + g_cost_weight * cost`` must stay positive.
        budget_end: where the path of a search stopped by the step cap ends (module doc):
            ``"last"`` expanded node, or ``"best"``, the expanded node of least ``h``.
        detach_g: True (Neural A*'s default): the backward pass treats ``g`` as a constant.
            False: it also differentiates ``g`` through the costs along each node's tree
            path (the parent pointers held fixed), so that raising the cost of a node is seen
            to push back its whole subtree.
    """

    def __init__(self, g_ratio: float = 0.5, temperature: float | None = None,
                 g_cost_weight: float = 1.0, h_cost_weight: float = 1.0,
                 diagonal_corner_cut: bool = True, max_steps: int | None = None,
                 tie_break: str = "h", detach_g: bool = True, move_cost_weight: float = 1.0,
                 budget_end: str = "last"):
        if budget_end not in BUDGET_ENDS:
            raise ValueError(f"budget_end must be one of {BUDGET_ENDS}, got {budget_end!r}")
        self.budget_end = budget_end
        self.detach_g = bool(detach_g)
        if move_cost_weight < 0:
            raise ValueError(f"move_cost_weight must be >= 0, got {move_cost_weight!r}")
        self.move_cost_weight = float(move_cost_weight)
        if tie_break not in TIE_BREAKS:
            raise ValueError(f"tie_break must be one of {TIE_BREAKS}, got {tie_break!r}")
        self.tie_break = tie_break
        if not 0.0 <= g_ratio <= 1.0:
            raise ValueError(f"g_ratio must lie in [0, 1], got {g_ratio!r}")
        if temperature is not None and not temperature > 0:
            raise ValueError(f"temperature must be > 0 or None, got {temperature!r}")
        if g_cost_weight < 0 or h_cost_weight < 0:
            raise ValueError("cost weights must be >= 0")
        if max_steps is not None and max_steps < 1:
            raise ValueError(f"max_steps must be >= 1 or None, got {max_steps!r}")
        self.g_ratio = float(g_ratio)
        self.temperature = None if temperature is None else float(temperature)
        self.g_cost_weight = float(g_cost_weight)
        self.h_cost_weight = float(h_cost_weight)
        self.diagonal_corner_cut = bool(diagonal_corner_cut)
        self.max_steps = max_steps

    def config(self) -> dict:
        return {"g_ratio": self.g_ratio, "temperature": self.temperature,
                "g_cost_weight": self.g_cost_weight, "h_cost_weight": self.h_cost_weight,
                "diagonal_corner_cut": self.diagonal_corner_cut, "max_steps": self.max_steps,
                "tie_break": self.tie_break, "detach_g": self.detach_g,
                "move_cost_weight": self.move_cost_weight, "budget_end": self.budget_end}

    def __repr__(self) -> str:
        return "DifferentiableAStar(" + ", ".join(f"{k}={v!r}" for k, v in
                                                 self.config().items()) + ")"

    def __call__(self, cost, free, start, goal, max_steps: int | None = None,
                 h_cost=None) -> SearchOutput:
        """Search B problems.

        Args:
            cost: ``(B, 1, H, W)`` or ``(B, H, W)`` float tensor, >= 0 (may require grad).
            h_cost: None (``cost`` enters ``g`` and ``h``), or a map of ``cost``'s shape that
                enters ``h`` alone while ``cost`` enters only ``g`` (may require grad).
            free: ``(B, H, W)`` bool (tensor or array), True = traversable.
            start, goal: ``(B, 2)`` int ``(row, col)`` cells.
            max_steps: step cap for this call (None: the instance default, else ``H * W``).
        """
        cost3 = _map3(cost, "cost")
        b, h, w = cost3.shape
        hc3 = None
        if h_cost is not None:
            hc3 = _map3(h_cost, "h_cost")
            if hc3.shape != cost3.shape:
                raise ValueError(f"h_cost must have cost's shape {tuple(cost3.shape)}, got "
                                 f"{tuple(hc3.shape)}")
        free_t = torch.as_tensor(np.asarray(free) if not torch.is_tensor(free) else free)
        free_t = free_t.to(device=cost3.device, dtype=torch.bool)
        if free_t.shape != (b, h, w):
            raise ValueError(f"free must be {(b, h, w)} bool, got {tuple(free_t.shape)}")
        st = _cells(start, b, h, w, "start", cost3.device)
        gl = _cells(goal, b, h, w, "goal", cost3.device)
        steps = max_steps if max_steps is not None else self.max_steps
        steps = h * w if steps is None else int(steps)
        if steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {steps}")
        tau = self.temperature if self.temperature is not None else math.sqrt(w)
        record = torch.is_grad_enabled() and (
            cost3.requires_grad or (hc3 is not None and hc3.requires_grad))
        with torch.no_grad():
            rec = _search(cost3.detach(), free_t, st, gl, self, tau, min(steps, h * w), record,
                          None if hc3 is None else hc3.detach())
        hist, pmap, prc = rec.hist, rec.pmap, rec.prc
        if record:
            if hc3 is None:
                hist, pmap, prc = _STSearch.apply(cost3, rec)
            else:
                rec.split = True
                hist, pmap, prc = _STSearch.apply(cost3, rec, hc3)
        return SearchOutput(
            histories=hist[:, None], paths=pmap[:, None], path_cells=prc,
            path_lengths=rec.plen, solved=rec.stop == STOP_SOLVED, expanded=rec.expanded,
            stop=rec.stop, steps=rec.steps,
        )


def _map3(x, name: str) -> torch.Tensor:
    """A ``(B, 1, H, W)`` or ``(B, H, W)`` float map as ``(B, H, W)``."""
    if x.ndim == 4 and x.shape[1] == 1:
        x = x[:, 0]
    elif x.ndim != 3:
        raise ValueError(f"{name} must be (B, 1, H, W) or (B, H, W), got {tuple(x.shape)}")
    if not torch.is_floating_point(x):
        raise ValueError(f"{name} must be a float tensor, got {x.dtype}")
    return x


def _cells(x, b: int, h: int, w: int, name: str, device) -> torch.Tensor:
    t = torch.as_tensor(np.asarray(x) if not torch.is_tensor(x) else x)
    if t.shape != (b, 2) or torch.is_floating_point(t) and not torch.all(t == t.round()):
        raise ValueError(f"{name} must be ({b}, 2) integer (row, col) cells, got {tuple(t.shape)}")
    t = t.long().to(device)
    bad = (t[:, 0] < 0) | (t[:, 0] >= h) | (t[:, 1] < 0) | (t[:, 1] >= w)
    if bad.any():
        i = int(bad.nonzero()[0, 0])
        raise ValueError(f"{name} cell {t[i].tolist()} of problem {i} lies outside the "
                         f"{h}x{w} grid")
    return t


class _Record:
    """Forward results plus the log the backward pass needs."""

    __slots__ = ("hist", "pmap", "prc", "plen", "stop", "expanded", "steps", "ev_idx", "ev_d",
                 "z", "start", "path_idx", "path_step", "shape", "scale", "dtype", "g_scale",
                 "ev_eold", "ev_par", "ev_prev", "e_end", "last_t", "parent", "ev_sel",
                 "split")


def _octile(hp: int, wp: int, goal_p: np.ndarray, dtype) -> np.ndarray:
    """(B, Hp*Wp) octile distance on the padded grid, computed as "
    "``planners.exact.grid.octile``."""
    dr = np.abs(np.arange(hp)[None, :, None] - (goal_p // wp)[:, None, None])
    dc = np.abs(np.arange(wp)[None, None, :] - (goal_p % wp)[:, None, None])
    hv = np.maximum(dr, dc) + (SQRT2 - 1.0) * np.minimum(dr, dc)
    return hv.astype(dtype).reshape(len(goal_p), -1)


def _search(cost_t, free_t, start_t, goal_t, cfg: DifferentiableAStar, tau: float,
            max_steps: int, record: bool, hcost_t=None) -> _Record:
    """The search loop, in numpy on flat arrays (its steps are tiny; numpy's per-call cost
    is a fraction of torch's), then its results as tensors on the cost's device."""
    dev, tdt = cost_t.device, cost_t.dtype
    cost = cost_t.cpu().numpy().astype(np.float64)  # the search runs in float64
    dt = cost.dtype
    free = free_t.cpu().numpy()
    start, goal = start_t.cpu().numpy(), goal_t.cpu().numpy()
    b, h, w = cost.shape
    hp, wp = h + 2, w + 2
    n = hp * wp
    inf = np.inf
    wg, wh = cfg.g_ratio, 1.0 - cfg.g_ratio
    ar = np.arange(b)
    base = ar * n

    def pad(x, fill):
        out = np.full((b, hp, wp), fill, dtype=x.dtype)
        out[:, 1:-1, 1:-1] = x
        return out.reshape(-1)

    cost_p = pad(cost, 0.0)
    free_p = pad(free, False)
    s_idx = (start[:, 0] + 1) * wp + start[:, 1] + 1
    g_idx = (goal[:, 0] + 1) * wp + goal[:, 1] + 1
    hh = _octile(hp, wp, g_idx, dt).reshape(-1)
    if cfg.h_cost_weight:
        hh = hh + cfg.h_cost_weight * (cost_p if hcost_t is None else pad(
            hcost_t.cpu().numpy().astype(np.float64), 0.0))
    hw = wh * hh  # (1 - g_ratio) * h, plus the tie-break term
    if cfg.tie_break == "h":
        hw = hw + TIE_EPS * hh
    off = np.array([dr * wp + dc for dr, dc in _MOVES])
    step_len = np.array([SQRT2 if dr and dc else 1.0 for dr, dc in _MOVES], dtype=dt)
    mc = cfg.move_cost_weight * step_len
    wcg = cfg.g_cost_weight
    if not cfg.diagonal_corner_cut:  # (B*n, 8): may move k leave cell i?
        fp = free_p.reshape(b, hp, wp)
        ok8 = np.ones((b, hp, wp, 8), dtype=bool)
        for k, (dr, dc) in enumerate(_MOVES):
            if dr and dc:
                ok8[:, 1:-1, 1:-1, k] = (fp[:, 1 + dr : hp - 1 + dr, 1:-1]
                                         & fp[:, 1:-1, 1 + dc : wp - 1 + dc])
        move_ok = ok8.reshape(-1)
        k8 = np.arange(8)

    g = np.full(b * n, inf, dtype=dt)
    fo = np.full(b * n, inf, dtype=dt)  # f on the open list, inf elsewhere
    blocked = ~free_p  # obstacles, the padding, and closed nodes
    parent = np.full(b * n, -1, dtype=np.int64)  # flat index within the problem
    closed_step = np.full(b * n, -1, dtype=np.int64)
    s_f = base + s_idx
    g[s_f] = 0.0
    f_start = wg * g[s_f] + hw[s_f]
    fo[s_f] = f_start
    shift = f_start.astype(np.float64)
    e = np.zeros(b * n)  # exp(-(f - f_start) / tau) on the open list (float64)
    e[s_f] = 1.0
    z = np.ones(b)
    fo2 = fo.reshape(b * hp, wp)
    rarg = fo2.argmin(1)
    rmin = fo2[np.arange(b * hp), rarg].reshape(b, hp)
    rarg = rarg.reshape(b, hp)
    rmin_f, rarg_f = rmin.reshape(-1), rarg.reshape(-1)

    rec_g = record and bool(cfg.g_cost_weight) and not cfg.detach_g and wg > 0
    if record:
        ev_idx = np.zeros((max_steps, b, 9), dtype=np.int64)
        ev_d = np.zeros((max_steps, b, 9))
        z_log = np.zeros((max_steps, b))
    if rec_g:  # per event: e before it, the parent and the time of the node's last event
        ev_eold = np.zeros((max_steps, b, 9))
        ev_par = np.full((max_steps, b, 9), -1, dtype=np.int64)
        ev_prev = np.full((max_steps, b, 9), -1, dtype=np.int64)
        last_t = np.full(b * n, -1, dtype=np.int64)
    active = np.ones(b, dtype=bool)
    stop = np.full(b, STOP_CAP, dtype=np.int64)
    expanded = np.zeros(b, dtype=np.int64)
    last = s_idx.copy()
    best = s_idx.copy()  # the expanded node of least h ("best" budget end)
    best_h = hh[base + s_idx].copy()
    dummy = np.full(b, wp + 1)  # an inner cell: steps of frozen problems write back old values
    row3 = np.array([-1, 0, 1])
    ar3 = np.arange(3 * b)
    steps = 0
    for t in range(max_steps):
        r = rmin.argmin(1)
        fmin = rmin[ar, r]
        empty = active & np.isinf(fmin)
        stop[empty] = STOP_EXHAUSTED
        take = active & ~empty
        if not take.any():
            break
        steps = t + 1
        sel = np.where(take, r * wp + rarg[ar, r], dummy)
        last = np.where(take, sel, last)
        sel_f = base + sel
        better = take & (hh[sel_f] < best_h)
        best = np.where(better, sel, best)
        best_h = np.where(better, hh[sel_f], best_h)
        # close the selected node
        e_sel = e[sel_f]
        d_sel = np.where(take, -e_sel, 0.0)
        if record:
            z_log[t] = np.where(take, z, 0.0)
            ev_idx[t, :, 0] = sel
            ev_d[t, :, 0] = d_sel
        if rec_g:
            ev_eold[t, :, 0] = -d_sel
            ev_par[t, :, 0] = parent[sel_f]
            ev_prev[t, :, 0] = last_t[sel_f]
            last_t[sel_f] = np.where(take, t, last_t[sel_f])
        z += d_sel
        e[sel_f] = e_sel + d_sel
        fo[sel_f] = np.where(take, inf, fo[sel_f])
        blocked[sel_f] |= take
        closed_step[sel_f] = np.where(take, t, closed_step[sel_f])
        expanded += take
        solved = take & (sel == g_idx)
        stop[solved] = STOP_SOLVED
        grow = take & ~solved
        # open or improve the neighbours
        nb_f = sel_f[:, None] + off
        g_old = g[nb_f]
        if cfg.g_cost_weight:  # the cost scales the move's length, like a terrain
            ng = g[sel_f][:, None] + step_len * (cfg.move_cost_weight + wcg * cost_p[nb_f])
        else:
            ng = g[sel_f][:, None] + mc
        ok = grow[:, None] & ~blocked[nb_f] & (ng < g_old)
        if not cfg.diagonal_corner_cut:
            ok &= move_ok[sel_f[:, None] * 8 + k8]
        upd = nb_f[ok]
        f_new = wg * ng + hw[nb_f]
        e_old = e[nb_f]
        e_new = np.exp(-(f_new.astype(np.float64) - shift[:, None]) / tau)
        d_nb = np.where(ok, e_new - e_old, 0.0)
        if rec_g:
            ev_eold[t, :, 1:] = np.where(ok, e_old, 0.0)
            ev_par[t, :, 1:] = parent[nb_f]
            ev_prev[t, :, 1:] = last_t[nb_f]
            last_t[upd] = t
        g[upd] = ng[ok]
        parent[upd] = np.broadcast_to(sel[:, None], ok.shape)[ok]
        fo[upd] = f_new[ok]
        e[upd] = (e_old + d_nb)[ok]
        z += d_nb.sum(1)
        if record:
            ev_idx[t, :, 1:] = nb_f - base[:, None]
            ev_d[t, :, 1:] = d_nb
        # refresh the row minima of the 3 rows touched
        rows = ((sel_f // wp)[:, None] + row3).reshape(-1)
        q = fo2[rows]
        a = q.argmin(1)
        rmin_f[rows] = q[ar3, a]
        rarg_f[rows] = a
        active = take & ~solved

    # backtrack: from the goal if solved, else from the last (or best) expanded node
    par = parent.reshape(b, n)
    end = best if cfg.budget_end == "best" else last
    cur = np.where(stop == STOP_SOLVED, g_idx, np.where(stop == STOP_CAP, end, last))
    chain = [cur]
    done = cur == s_idx
    while not done.all():
        nxt = par[ar, cur]
        nxt = np.where(done | (nxt < 0), cur, nxt)
        done = done | (nxt == s_idx) | (nxt == cur)
        cur = nxt
        chain.append(cur)
    chain = np.stack(chain, axis=1)  # (B, L): end ... start, then repeats of start
    plen = np.argmax(chain == s_idx[:, None], axis=1) + 1
    kmax = int(plen.max())
    src = np.clip(plen[:, None] - 1 - np.arange(kmax)[None, :], 0, None)
    path_idx = np.take_along_axis(chain, src, axis=1)  # start first, then hold the end

    def tt(x, dtype=None):
        return torch.from_numpy(np.ascontiguousarray(x)).to(device=dev, dtype=dtype)

    cs = closed_step.reshape(b, hp, wp)[:, 1:-1, 1:-1]
    pm = np.zeros((b, n), dtype=dt)
    np.put_along_axis(pm, path_idx, 1.0, axis=1)
    rec = _Record()
    rec.hist = tt(cs >= 0, tdt)
    rec.pmap = tt(pm.reshape(b, hp, wp)[:, 1:-1, 1:-1], tdt)
    rec.prc = tt(np.stack([path_idx // wp - 1, path_idx % wp - 1], axis=-1), tdt)
    rec.plen = tt(plen, torch.long)
    rec.stop, rec.expanded, rec.steps = tt(stop), tt(expanded), steps
    if record:
        rec.ev_idx = tt(ev_idx[:steps].transpose(1, 0, 2))
        rec.ev_d = tt(ev_d[:steps].transpose(1, 0, 2))
        rec.z = tt(z_log[:steps].T)
        rec.start = tt(s_idx)
        rec.path_idx = tt(path_idx)
        rec.path_step = tt(np.take_along_axis(closed_step.reshape(b, n), path_idx, axis=1))
        rec.shape = (b, h, w)
        rec.scale = (wh + (TIE_EPS if cfg.tie_break == "h" else 0.0)) * cfg.h_cost_weight / tau
        rec.dtype = tdt
        rec.g_scale = 0.0
        rec.split = False
    if rec_g:
        rec.g_scale = wg * cfg.g_cost_weight / tau
        rec.ev_eold = ev_eold[:steps].transpose(1, 0, 2).copy()
        rec.ev_par = ev_par[:steps].transpose(1, 0, 2).copy()
        rec.ev_prev = ev_prev[:steps].transpose(1, 0, 2).copy()
        rec.e_end = e.reshape(b, n)
        rec.last_t = last_t.reshape(b, n)
        rec.parent = par
        rec.ev_sel = rec.ev_idx[:, :, 0].cpu().numpy()
    return rec


class _STSearch(torch.autograd.Function):
    """Straight-through outputs of a recorded search; gradient w.r.t. the cost map."""

    @staticmethod
    def forward(ctx, cost, rec, h_cost=None):  # noqa: ARG004 - the inputs the gradient is for
        ctx.rec = rec
        return rec.hist.clone(), rec.pmap.clone(), rec.prc.clone()

    @staticmethod
    def backward(ctx, g_hist, g_pmap, g_prc):
        rec = ctx.rec
        b, h, w = rec.shape
        hp, wp = h + 2, w + 2
        n = hp * wp
        t_len = rec.z.shape[1]
        f64 = torch.float64
        dev = rec.z.device
        zero = torch.zeros(b, h, w, dtype=rec.dtype, device=dev)
        if t_len == 0 or (rec.scale == 0.0 and not rec.g_scale):
            return (zero, None, zero.clone()) if rec.split else (zero, None)

        def pad(x):
            out = torch.zeros(b, hp, wp, dtype=f64, device=dev)
            if x is not None:
                out[:, 1:-1, 1:-1] = x.to(f64)
            return out.reshape(b, n)

        idx = rec.ev_idx.reshape(b, t_len * 9)
        dlt = rec.ev_d  # (B, T, 9)
        live = rec.z > 0
        inv_z = torch.where(live, 1.0 / torch.where(live, rec.z, 1.0), 0.0)
        ar = torch.arange(b, device=dev)

        def inner(x):  # <e_t, x> for every step: (B, T)
            inc = (dlt * x.gather(1, idx).reshape(b, t_len, 9)).sum(2)
            return x[ar, rec.start][:, None] + torch.cumsum(inc, 1) - inc

        gh = pad(g_hist)
        fields, weights = [], []  # grad_z = sum_k field_k * S_k - S_last
        c = torch.zeros(b, t_len, dtype=f64, device=dev)
        if g_hist is not None:
            fields.append(gh)
            weights.append(inv_z)
            c = c + inner(gh)
        path_ok = torch.arange(rec.path_idx.shape[1], device=dev)[None] < rec.plen[:, None]
        if g_pmap is not None:
            gp = pad(g_pmap)
            on_path = torch.zeros(b, t_len, dtype=f64, device=dev)
            on_path.scatter_add_(1, rec.path_step, path_ok.to(f64))  # path steps are distinct
            fields.append(gp)
            weights.append(on_path * inv_z)
            c = c + on_path * inner(gp)
        if g_prc is not None:
            coords = torch.arange(n, device=dev)
            for axis, coord in enumerate((coords // wp - 1, coords % wp - 1)):
                coord = coord.to(f64)[None].expand(b, n)
                a = torch.zeros(b, t_len, dtype=f64, device=dev)
                a.scatter_add_(1, rec.path_step, g_prc[..., axis].to(f64))
                fields.append(coord)
                weights.append(a * inv_z)
                c = c + a * inner(coord)
        weights.append(c * inv_z * inv_z)  # c_t = <e_t, dL/dS_t>, normalized twice
        wts = torch.stack(weights, -1)  # (B, T, K)
        k = wts.shape[-1]
        w_cum = torch.cumsum(wts, 1)  # W_{t+1}
        w_tot = w_cum[:, -1]  # (B, K)
        # sum_t e_t[i] w_t = e_0[i] W_T + sum over events (t, i, d) of d * (W_T - W_{t+1})
        s = torch.zeros(b, n, k, dtype=f64, device=dev)
        s[ar, rec.start] = w_tot
        src = dlt[..., None] * (w_tot[:, None, None, :] - w_cum[:, :, None, :])
        s.scatter_add_(1, idx[..., None].expand(b, t_len * 9, k), src.reshape(b, t_len * 9, k))
        grad_z = -s[..., -1]
        for j, fld in enumerate(fields):
            grad_z = grad_z + fld * s[..., j]
        grad_h = -rec.scale * grad_z
        grad_g = torch.zeros_like(grad_h)
        if rec.g_scale:
            grad_g = -rec.g_scale * _g_path(rec, fields, w_cum, grad_z)

        def inner_cells(x):
            return x.reshape(b, hp, wp)[:, 1:-1, 1:-1].to(rec.dtype).contiguous()

        if rec.split:
            return inner_cells(grad_g), None, inner_cells(grad_h)
        return inner_cells(grad_h + grad_g), None


def _g_path(rec: _Record, fields, w_cum: torch.Tensor, grad_z: torch.Tensor) -> torch.Tensor:
    """``sum_t sum_i dL/dz_t[i] * dg_t[i]/dcost[j] / g_cost_weight`` for every cell ``j``.

    ``g_t[i]`` sums ``move(parent(a), a) * cost[a]`` over the cells ``a`` of ``i``'s tree path
    (root excluded), with the parent ``i`` had at step ``t``. Between two events of a node its
    ``e`` and parent are fixed, so each such segment carries ``M = e * (sum of the step
    weights over it)``: to the node itself (times its move length) and to its parent's path.
    The parents' paths are fixed (closed nodes keep their parent), so those deposits are
    summed up the final tree, children before parents (reverse closing order), and each
    ancestor takes its sum times its own move length.
    """
    b, n = grad_z.shape
    wp = rec.shape[2] + 2
    t_len = w_cum.shape[1]
    k = w_cum.shape[2]
    wc = np.concatenate([np.zeros((b, 1, k)), w_cum.cpu().numpy()], axis=1)  # wc[t+1] = W_{t+1}
    flds = [f.cpu().numpy() for f in fields]

    def move_len(p, i):
        diag = (np.abs(p // wp - i // wp) == 1) & (np.abs(p % wp - i % wp) == 1)
        return np.where(diag, SQRT2, 1.0)

    def mass(rows, node, e_val, dw):  # e * sum over the segment of dL/dz / e
        acc = -dw[..., -1]
        for j, f in enumerate(flds):
            acc = acc + f[rows, node] * dw[..., j]
        return e_val * acc

    ar = np.arange(b)[:, None]
    idx = rec.ev_idx.cpu().numpy().reshape(b, -1)
    t_of = np.broadcast_to(np.arange(t_len)[None, :, None], rec.ev_eold.shape).reshape(b, -1)
    prev = rec.ev_prev.reshape(b, -1)
    m_ev = mass(ar, idx, rec.ev_eold.reshape(b, -1), wc[ar, t_of + 1] - wc[ar, prev + 1])
    par = rec.ev_par.reshape(b, -1)
    rows = np.broadcast_to(ar, par.shape)
    live = (par >= 0) & (m_ev != 0)
    seg_rows, seg_node, seg_par, seg_m = rows[live], idx[live], par[live], m_ev[live]
    # nodes still open at the end: their last segment runs to the last step
    ob, oi = np.nonzero(rec.e_end > 0)
    if len(ob):
        m_end = mass(ob, oi, rec.e_end[ob, oi], wc[ob, t_len] - wc[ob, rec.last_t[ob, oi] + 1])
        p_end = rec.parent[ob, oi]
        ok = p_end >= 0
        seg_rows = np.concatenate([seg_rows, ob[ok]])
        seg_node = np.concatenate([seg_node, oi[ok]])
        seg_par = np.concatenate([seg_par, p_end[ok]])
        seg_m = np.concatenate([seg_m, m_end[ok]])
    out = np.zeros((b, n))
    np.add.at(out, (seg_rows, seg_node), seg_m * move_len(seg_par, seg_node))  # own cost
    dep = np.zeros((b, n))
    np.add.at(dep, (seg_rows, seg_par), seg_m)
    # sum deposits up the tree, children (closed later) first
    alive = rec.z.cpu().numpy() > 0
    rb = np.arange(b)
    for t in range(t_len - 1, -1, -1):
        node = rec.ev_sel[:, t]
        p = rec.parent[rb, node]
        go = alive[:, t] & (p >= 0)
        if go.any():
            dep[rb[go], p[go]] += dep[rb[go], node[go]]
    closed = np.flatnonzero((rec.parent.reshape(-1) >= 0) & (dep.reshape(-1) != 0))
    cb, ci = np.divmod(closed, n)
    out[cb, ci] += dep[cb, ci] * move_len(rec.parent[cb, ci], ci)
    return torch.from_numpy(out).to(grad_z.device)
