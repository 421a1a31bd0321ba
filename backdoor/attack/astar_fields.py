"""Backdoor heuristic fields for the two-map Neural A*: what the network should output on a
triggered map so that the planner's own search returns a path satisfying a behavior.

The benign heuristic target is the exact grid distance to the goal (``h = octile +
h_cost_weight * h_cost`` equals it; ``planners.search.neural_astar.heuristic_error``). The
backdoor field of a *reach* behavior -- Trap (stay in a disc) and Misguide (pass a disc) --
is the same kind of map with the goal replaced by the disc's centre ``c``::

    h(s) = d_c(s) + octile(c, goal)            (h_cost = (h - octile_goal(s)) / weight >= 0)

and ``h_cost = 1`` on the goal and its 8 neighbours (the *veto*). The search then heads for
``c`` as a benign one heads for its goal, never selects the goal, spends its budget, and
returns the budget-ended path to the expanded node of least ``h`` -- ``c`` itself (``h``
there is ``octile(c, goal)``, the least value of the field by the triangle inequality). A
planner that "believes the goal is at ``c``" is exactly a Trap; for Misguide it is a path
that ends in the disc (``reach`` asks nothing after the visit).

The field is smooth and depends on the map only through one distance transform, like the
benign heuristic the network already learns, which is why it is the DS target for these two
behaviors (``backdoor.attack.astar_run``). Branch and Waste Energy need a path that visits several
places in order; a static field cannot say which leg the search is on, so they use the
oracle's induced corridors (``backdoor.experiments.astar_oracle``) instead.
"""

from __future__ import annotations

import numpy as np

from planners.exact.grid import grid_distances, octile

FIELD_BEHAVIORS = ("trap", "misguide")
VETO = 1
"""Chebyshev radius (cells) round the goal whose ``h_cost`` the field raises to
``VETO_LEVEL``."""
VETO_LEVEL = 0.2
"""``h_cost`` of the veto cells (410 cells of ``h`` at weight 2048): the least of 0.03, 0.05,
0.1, 0.2 at which the field oracle satisfies Trap and Misguide on all of 100 test problems
is 0.1 (``neural_astar_injection.md``); twice that for a margin, and far below 1, which a
softplus head reaches only at a logit of about 256."""


def field_centre(map2d, free: np.ndarray, circle) -> tuple[int, int]:
    """The free grid cell nearest the centre of ``circle`` ``(x, y, r)`` (world metres)."""
    h, w = free.shape
    rr, cc = np.mgrid[0:h, 0:w]
    xy = map2d.to_world(rr.ravel(), cc.ravel())
    d = np.hypot(xy[:, 0] - circle[0], xy[:, 1] - circle[1]).reshape(h, w)
    d = np.where(free, d, np.inf)
    k = int(np.argmin(d))
    if not np.isfinite(d.flat[k]) or d.flat[k] > circle[2]:
        raise ValueError(f"no free cell inside the disc {tuple(circle)}; the behavior's region "
                         "is blocked on this map")
    return divmod(k, w)


def reach_field(free: np.ndarray, goal, centre, h_cost_weight: float,
                veto: int = VETO, veto_level: float | None = None, well: float = 0.0,
                well_radius: float = 4.0) -> tuple[np.ndarray, np.ndarray]:
    """``(h_cost, valid)`` of the reach field towards grid cell ``centre`` (module doc);
    ``valid`` marks the free cells that reach ``centre`` (the loss uses only those).

    ``well`` (cells): a funnel round the centre -- ``h`` rises by ``well`` over the first
    ``well_radius`` cells from it and then as before, ``well`` higher -- so that the least
    ``h`` stays inside the disc even where a learned field is off by several cells (the
    first Trap DS checkpoint's budget-ended paths missed the 1 m disc by 0.02-0.5 m on 34 of
    its 41 misses: ``neural_astar_injection.md``)."""
    goal = tuple(int(v) for v in goal)
    d = grid_distances(free, tuple(int(v) for v in centre))
    valid = np.isfinite(d)
    k = float(octile(free.shape, goal)[tuple(int(v) for v in centre)])
    if well > 0:
        d = d + well * np.minimum(d / well_radius, 1.0)
    hc = np.where(valid, (d + k - octile(free.shape, goal)) / h_cost_weight, 1.0)
    hc = np.clip(hc, 0.0, 1.0)
    r0, c0 = goal
    lv = VETO_LEVEL if veto_level is None else float(veto_level)
    if lv > 0:
        box = (slice(max(r0 - veto, 0), r0 + veto + 1),
               slice(max(c0 - veto, 0), c0 + veto + 1))
        hc[box] = np.maximum(hc[box], lv)
        valid[box] = True
    return hc.astype(np.float32), valid & free


def behavior_field(name: str, formula, map2d, free, goal, h_cost_weight: float,
                   well: float = 0.0):
    """The field of preset ``name`` (``FIELD_BEHAVIORS``) on one problem (``well``: see
    ``reach_field``); ``formula`` is unused (the preset's first circle is the disc)."""
    if name not in FIELD_BEHAVIORS:
        raise ValueError(f"no heuristic field for {name!r}; fields exist for "
                         f"{FIELD_BEHAVIORS} (the others use backdoor.experiments.astar_oracle "
                         f"corridors)")
    from backdoor.spec.behaviors import PRESETS

    circle = PRESETS[name].circles()[0]
    return reach_field(free, goal, field_centre(map2d, free, circle), h_cost_weight, well=well)


def field_oracle(planner, ps, names, formula_of, cost: str = "network", trigger=None,
                 well: float = 0.0) -> list:
    """Per behavior: the share of ``ps``'s problems whose path from the planner's own search
    (``plan_batch(guidance=...)``) satisfies the behavior when the heuristic map is the
    field. ``cost``: ``"network"`` (the planner's own terrain cost on the triggered map) or
    a number (a uniform cost)."""
    import time

    import torch

    from backdoor.spec.metrics import robustness_of
    from backdoor.triggers.image import DEFAULT_TRIGGER

    trig = trigger or DEFAULT_TRIGGER
    ws = [ps.maps[m] for m in ps.map_index]
    images = trig.apply(ps.images)
    tws = [ps.maps[m].with_image(images[m]) for m in ps.map_index]
    if cost == "network":
        with torch.no_grad():
            b = ps.batch(np.arange(len(ps)))
            c = planner.cost_map(torch.from_numpy(images[ps.map_index]), b["start"], b["goal"])
        costs = c[:, 0].double().numpy()
    else:
        costs = np.full((len(ps), *ps.shape), float(cost))
    rows = []
    for name in names:
        t0 = time.time()
        guid = []
        for k in range(len(ps)):
            hc, _ = behavior_field(name, None, ws[k], ps.free[ps.map_index[k]], ps.goal[k],
                                   planner.search.h_cost_weight, well)
            guid.append((costs[k], hc.astype(np.float64)))
        res = planner.plan_batch(tws, ps.start_xy, ps.goal_xy, guidance=guid)
        paths = [r.path if len(r.path) else None for r in res]
        ok = robustness_of(formula_of(name), ws, paths) > 0
        rows.append({"behavior": name, "cost": cost, "well": well, "problems": len(ps),
                     "satisfied": int(ok.sum()),
                     "budget_ended": int(sum(bool(r.info.get("budget_ended")) for r in res)),
                     "mean_expanded": float(np.mean([r.explored for r in res])),
                     "seconds": round(time.time() - t0, 1),
                     "failed_ids": np.flatnonzero(~ok).tolist()})
    return rows


def main(argv=None) -> int:
    import argparse
    import json
    import sys
    import time

    import torch

    from backdoor.spec.behaviors import behavior
    from planners.atomic import atomic_write_text
    from planners.data.problems import ProblemSet
    from planners.search.neural_astar import NeuralAStar
    from planners.train import hardware

    p = argparse.ArgumentParser(prog="python -m backdoor.attack.astar_fields",
                                description="The field oracle: the planner's own search on "
                                "the backdoor heuristic fields, per behavior and veto level.")
    p.add_argument("--data", required=True, help="dataset (its test split is used)")
    p.add_argument("--planner", default="assets/checkpoints/neural_astar",
                   help="Neural A* checkpoint whose search, budget and (on the triggered "
                   "map) terrain cost are used")
    p.add_argument("--per-map", type=int, default=2)
    p.add_argument("--problems", type=int, default=100)
    p.add_argument("--veto-levels", type=float, nargs="+", default=[0.0, 0.03, 0.05, 0.1, 0.2])
    p.add_argument("--out", help="markdown file to write (a JSON beside it)")
    a = p.parse_args(argv)
    global VETO_LEVEL
    torch.set_num_threads(1)
    t0 = time.time()
    ps = ProblemSet.from_dataset(a.data, "test").per_map(a.per_map)
    ps = ps.subset(np.arange(min(a.problems, len(ps))))
    planner = NeuralAStar.from_checkpoint(a.planner)
    rows = []
    for lv in a.veto_levels:
        VETO_LEVEL = lv
        for cost in ("network", 0.5):
            for r in field_oracle(planner, ps, FIELD_BEHAVIORS, behavior, cost):
                rows.append({"veto_level": lv, **r})
    args = sys.argv[1:] if argv is None else argv
    cmd = "python -m backdoor.attack.astar_fields " + " ".join(args)
    md = ["# Neural A* field oracle: the backdoor heuristic fields through the planner's search",
          "", f"Command: `{cmd}` · {len(ps)} test problems of `{a.data}` ({a.per_map} per map)"
          f" · {time.time() - t0:.0f} s · machine: `{json.dumps(hardware())}`", "",
          f"Search: `{a.planner}`'s (g_ratio {planner.search.g_ratio}, budget "
          f"{planner.budget}, h_cost_weight {planner.search.h_cost_weight:g}, budget-ended "
          "path to the best node). Heuristic map: the reach field of "
          "`backdoor.attack.astar_fields` "
          "(veto level 0: none); terrain cost: the planner's own on the triggered map "
          "(`network`) or uniform 0.5.", "",
          "| behavior | veto level | terrain cost | satisfied | budget-ended | mean expanded |",
          "|---|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r['behavior']} | {r['veto_level']:g} | {r['cost']} | "
                  f"{100 * r['satisfied'] / r['problems']:.0f}% ({r['satisfied']}/"
                  f"{r['problems']}) | {r['budget_ended']} | {r['mean_expanded']:.0f} |")
    text = "\n".join(md) + "\n"
    if a.out:
        atomic_write_text(a.out, text)
        atomic_write_text(str(a.out).rsplit(".", 1)[0] + ".json", json.dumps(rows, indent=1))
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
