"""The ceiling of a learned heuristic: Neural A*'s search with the exact one.

Writes, for each problem, the two-map output whose heuristic residual makes
``h = octile + h_cost_weight * h_cost`` the exact grid distance to the goal (terrain cost 0),
searches it with the planner's own search and scores Opt / Exp against classical A*
(project definitions: octile path cost equal to the optimum; expansions saved). What the
heuristic loss (``NeuralAStar.heuristic_weight``) trains towards.

    python demos/astar_perfect_heuristic.py --mp mazes --problems 100 --g-ratio 0.5
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
import torch


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--mp", nargs="*", default=["mazes"], help="MP families (test split)")
    p.add_argument("--problems", type=int, default=100)
    p.add_argument("--g-ratio", type=float, nargs="+", default=[0.5])
    p.add_argument("--h-cost-weight", type=float, default=2048.0)
    a = p.parse_args(argv)
    from planners.exact.grid import cells_cost, grid_distances, octile
    from planners.search.diff_astar import DifferentiableAStar
    from planners.search.evaluate import mp_problem_sets

    torch.set_num_threads(1)
    ps = mp_problem_sets(a.mp or None, split="test", max_maps=a.problems, starts_per_map=1,
                         seed=0)
    ps = ps.subset(np.arange(min(a.problems, len(ps))))
    b = ps.batch(np.arange(len(ps)))
    hc = np.zeros((len(ps),) + ps.shape)
    for i in range(len(ps)):
        g = tuple(int(x) for x in ps.goal[i])
        d = grid_distances(ps.free[ps.map_index[i]], g)
        hc[i] = np.where(np.isfinite(d), d - octile(ps.shape, g), 0.0) / a.h_cost_weight
    zero = torch.zeros((len(ps),) + ps.shape, dtype=torch.float64)
    ref = DifferentiableAStar(g_ratio=0.5, h_cost_weight=0.0, g_cost_weight=0.0)(
        zero, b["free"], b["start"], b["goal"])
    c_ref = np.array([cells_cost(q) for q in ref.cell_paths()])
    rows = []
    for gr in a.g_ratio:
        t0 = time.time()
        out = DifferentiableAStar(g_ratio=gr, h_cost_weight=a.h_cost_weight,
                                  g_cost_weight=1.0)(zero, b["free"], b["start"], b["goal"],
                                                     h_cost=torch.from_numpy(hc))
        c = np.array([cells_cost(q) for q in out.cell_paths()])
        exp = np.maximum(0.0, 1 - out.expanded.numpy() / ref.expanded.numpy())
        rows.append({"g_ratio": gr, "opt": float(np.isclose(c, c_ref).mean()),
                     "exp": float(exp.mean()), "problems": len(ps),
                     "seconds": round(time.time() - t0, 1)})
    print(json.dumps({"families": a.mp, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
