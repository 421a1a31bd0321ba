"""Naive dense reference of the straight-through differentiable A* (autograd, loops)."""
import math

import numpy as np
import torch

MOVES = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


def reference_search(cost, free, start, goal, g_ratio=0.5, tau=None, wg_cost=1.0, wh_cost=1.0,
                     detach_g=True, move_weight=1.0):
    """One problem: cost (H, W) tensor (requires grad), free (H, W) bool array."""
    h, w = cost.shape
    tau = math.sqrt(w) if tau is None else tau
    n = h * w
    c = cost.reshape(-1)
    rr, cc = np.divmod(np.arange(n), w)
    gr, gc = goal
    dr, dc = np.abs(rr - gr), np.abs(cc - gc)
    octile = torch.tensor(np.maximum(dr, dc) + (math.sqrt(2) - 1) * np.minimum(dr, dc),
                          dtype=cost.dtype)
    hv = octile + wh_cost * c
    g = torch.full((n,), math.inf, dtype=cost.dtype)
    s = start[0] * w + start[1]
    t = goal[0] * w + goal[1]
    g[s] = 0.0
    open_ = torch.zeros(n, dtype=torch.bool)
    open_[s] = True
    closed = torch.zeros(n, dtype=torch.bool)
    parent = [-1] * n
    sel_maps = {}
    hist = torch.zeros(n, dtype=cost.dtype)
    last = s
    while open_.any():
        f = g_ratio * g + (1 - g_ratio) * hv
        mask = open_.clone()
        fm = torch.where(mask, f.detach(), torch.tensor(math.inf, dtype=cost.dtype))
        u = int(torch.argmin(fm))
        logits = torch.where(mask, -f / tau, torch.tensor(-math.inf, dtype=cost.dtype))
        y = torch.softmax(logits, 0)
        onehot = torch.zeros(n, dtype=cost.dtype)
        onehot[u] = 1
        S = onehot + y - y.detach()
        sel_maps[u] = S
        hist = hist + S
        open_[u] = False
        closed[u] = True
        last = u
        if u == t:
            break
        ur, uc = divmod(u, w)
        g = g.detach().clone() if detach_g else g.clone()
        for ddr, ddc in MOVES:
            vr, vc = ur + ddr, uc + ddc
            if not (0 <= vr < h and 0 <= vc < w) or not free[vr, vc]:
                continue
            v = vr * w + vc
            if closed[v]:
                continue
            cv = c[v].detach() if detach_g else c[v]
            ng = g[u] + (math.sqrt(2) if ddr and ddc else 1.0) * (move_weight + wg_cost * cv)
            if ng < g[v]:
                g[v] = ng
                parent[v] = u
                open_[v] = True
    end = t if closed[t] else last
    path = [end]
    while path[-1] != s:
        path.append(parent[path[-1]])
    path = path[::-1]
    pmap = sum(sel_maps[p] for p in path)
    coords = torch.tensor(np.stack([rr, cc], 1), dtype=cost.dtype)
    prc = torch.stack([sel_maps[p] @ coords for p in path])
    return hist.reshape(h, w), pmap.reshape(h, w), prc, bool(closed[t])
