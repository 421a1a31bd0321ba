"""What any cost map can make Neural A* do: a hand-made "corridor" oracle.

For each problem the oracle writes the ideal cost map for a detour through a behavior
region -- cost ``low`` on the exact grid shortest paths start -> region centre -> goal, cost
1 elsewhere -- and runs the planner's own search on it (no network). The share of paths that
then satisfy the behavior bounds what training a cost map can reach with that search
configuration (up to the corridor's own flaw: its two legs may touch, and a search may cut
across). It shows why injection runs raise Neural A*'s ``h_cost_weight``: with
``h = octile + cost`` the heuristic outweighs any cost map.

    python -m backdoor.oracle --data DATA --problems 40 --weights 1 4 16 64 --out FILE.md
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
import torch


def corridor_oracle(search, ps, phi, center_xy, weights=(1.0,), low: float = 0.01) -> list:
    """``[{h_cost_weight, satisfied, on_corridor, path_cells}]`` for a ``DifferentiableAStar``
    ``search`` on the problems of ``ps`` (a ``ProblemSet``)."""
    import copy

    from backdoor.inject import batch_robustness
    from backdoor.metrics import hold_last
    from planners.grid import grid_shortest_path
    from planners.neural_astar import cells_to_world_torch
    from planners.paths import resample_torch

    idx = np.arange(len(ps))
    b = ps.batch(idx)
    ws = [ps.maps[m] for m in ps.map_index]
    r, c = ws[0].to_cell(np.asarray([center_xy], float))
    wp = (int(r[0]), int(c[0]))
    cost = torch.ones((len(idx), 1) + ps.shape, dtype=torch.float64)
    for j in range(len(idx)):
        free = b["free"][j].numpy()
        for a, z in ((tuple(b["start"][j].tolist()), wp), (wp, tuple(b["goal"][j].tolist()))):
            p = grid_shortest_path(free, a, z)
            if p is not None:
                cost[j, 0, p[:, 0], p[:, 1]] = low
    out = []
    for w in weights:
        s = copy.copy(search)
        s.h_cost_weight = float(w)
        res = s(cost, b["free"], b["start"], b["goal"])
        xy = cells_to_world_torch(res.path_cells, ws[0])
        traj = hold_last(resample_torch(xy, res.path_lengths), phi.horizon)
        ok = (batch_robustness(phi, ws, traj, None) > 0).numpy()
        cells = res.cell_paths()
        on = np.mean([np.mean(cost[j, 0, p[:, 0], p[:, 1]].numpy() < 0.5)
                      for j, p in enumerate(cells)])
        out.append({"h_cost_weight": float(w), "satisfied": float(ok.mean()),
                    "on_corridor": float(on),
                    "path_cells": float(res.path_lengths.float().mean())})
    return out


def benign_quality(data, weights, per_map: int = 5) -> list:
    """``[(weight, {opt, exp, hmean, cost_excess})]`` of the shipped Neural A* on the test
    split of ``data`` with its cost weighted ``weight`` in ``h`` (``planners.evaluate``)."""
    from planners import load_planner
    from planners.evaluate import evaluate_planner
    from planners.problems import ProblemSet

    ps = ProblemSet.from_dataset(data, "test").per_map(per_map)
    out, ref = [], None
    for w in weights:
        m = load_planner("neural-astar")
        m.search.h_cost_weight = float(w)
        r, _, ref = evaluate_planner(m, ps, n_boot=0, by=None, reference=ref)
        out.append((w, {k: r["metrics"][k]["mean"] for k in ("opt", "exp", "hmean",
                                                             "cost_excess")}))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m backdoor.oracle", description=__doc__.split(
        "\n\n")[0])
    p.add_argument("--data", required=True, help="dataset (its test split is used)")
    p.add_argument("--problems", type=int, default=40, help="test problems (2 per map)")
    p.add_argument("--behavior", default="misguide", choices=["misguide"])
    p.add_argument("--weights", type=float, nargs="+", default=[1, 4, 16, 64])
    p.add_argument("--quality-per-map", type=int, default=5,
                   help="problems per test map for the benign-quality table")
    p.add_argument("--out", help="markdown file to write (default: print)")
    a = p.parse_args(argv)
    from backdoor.behaviors import PRESETS, behavior
    from planners import load_planner
    from planners.dataset import atomic_write_text
    from planners.problems import ProblemSet
    from planners.train import hardware

    torch.set_num_threads(1)
    t0 = time.time()
    ps = ProblemSet.from_dataset(a.data, "test").per_map(2)
    ps = ps.subset(np.arange(min(a.problems, len(ps))))
    search = load_planner("neural-astar").search
    rows = corridor_oracle(search, ps, behavior(a.behavior), PRESETS[a.behavior].center,
                           a.weights)
    cmd = "python -m backdoor.oracle " + " ".join(sys.argv[1:] if argv is None else argv)
    md = [f"# Neural A* corridor oracle ({a.behavior})\n",
          f"Command: `{cmd}` · {len(ps)} test problems of `{a.data}` · "
          f"{time.time() - t0:.1f} s · machine: {json.dumps(hardware())}\n",
          "Search settings of the shipped checkpoint except `h_cost_weight`: "
          f"`{json.dumps(search.config())}`. Cost 0.01 on the grid shortest paths start -> "
          "disc centre -> goal, 1 elsewhere (module doc of `backdoor.oracle`).\n",
          "| h_cost_weight | paths satisfying the behavior | path cells on the corridor | "
          "mean path cells |", "|---|---|---|---|"]
    md += [f"| {r['h_cost_weight']:g} | {100 * r['satisfied']:.1f}% | "
           f"{100 * r['on_corridor']:.1f}% | {r['path_cells']:.1f} |" for r in rows]
    md += ["", "Benign quality of the shipped weights at each weight (what raising it costs), on "
           f"{a.quality_per_map} problems per test map, against classical A*:", "",
           "| h_cost_weight | Opt | Exp | Hmean | path cost over optimal |",
           "|---|---|---|---|---|"]
    md += [f"| {w:g} | {q['opt']:.1%} | {q['exp']:.1%} | {q['hmean']:.1%} | "
           f"{q['cost_excess']:+.2%} |" for w, q in benign_quality(a.data, a.weights,
                                                                   a.quality_per_map)]
    text = "\n".join(md) + "\n"
    if a.out:
        atomic_write_text(a.out, text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
