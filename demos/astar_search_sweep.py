"""Pick a trained Neural A*'s search settings on the validation split, never on test.

The network is trained at one ``g_ratio``; how greedy its search should be at planning time
is a separate choice (a heuristic learned close to the true distance tolerates a greedier
search). This scores the checkpoint at each ``--g-ratio`` on validation problems (MP
families or a PRM dataset's held-out training maps, the split ``npb train`` validated on),
prints Opt / Exp / Hmean (project definitions, against classical A*) and, with ``--write``,
copies the checkpoint with the best-Hmean setting whose path-cost gap stays within
``--max-gap`` (and whose Opt is at least ``--min-opt``).

    python demos/astar_search_sweep.py runs/s14/na_mp_h5 --mp --g-ratio 0.3 0.4 0.5 \
        --write runs/s14/na_mp_h5_tuned
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import torch


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint")
    p.add_argument("--mp", action="store_true", help="MP families' validation split")
    p.add_argument("--data", help="PRM dataset: every 10th training map, as npb train holds out")
    p.add_argument("--problems", type=int, default=400)
    p.add_argument("--g-ratio", type=float, nargs="+", default=[0.3, 0.4, 0.5])
    p.add_argument("--max-gap", type=float, default=0.03, help="largest mean path-cost excess")
    p.add_argument("--min-opt", type=float, default=0.0, help="smallest Opt a chosen setting "
                   "may have (to compare with weighted A* at equal Opt)")
    p.add_argument("--write", help="copy the checkpoint here with the chosen g_ratio")
    p.add_argument("--test", action="store_true", help="score on the test split instead, "
                   "to report a setting already chosen (refuses --write)")
    p.add_argument("--out", help="also write the JSON here")
    p.add_argument("--classical", type=float, nargs="*", default=[],
                   help="also score untrained weighted A* (ClassicalAStar) at these g_ratio")
    a = p.parse_args(argv)
    from planners import load_planner
    from planners.atomic import atomic_write_json
    from planners.checkpoint import read_config
    from planners.data.problems import ProblemSet
    from planners.search.evaluate import evaluate_planner, mp_problem_sets

    torch.set_num_threads(1)
    if a.test and a.write:
        p.error("--write chooses a setting: do it on validation, without --test")
    if a.mp:
        ps = mp_problem_sets(None, split="test" if a.test else "valid", seed=0)
    elif a.data:
        ps = (ProblemSet.from_dataset(a.data, "test") if a.test else
              ProblemSet.from_dataset(a.data, "train").split_maps(10, 5)[1].per_map(5))
    else:
        p.error("give --mp or --data")
    pick = np.sort(np.random.default_rng(2).permutation(len(ps))[: a.problems])
    ps = ps.subset(pick)
    rows, ref = [], None
    for gr in a.g_ratio:
        model = load_planner(a.checkpoint)
        model.search.g_ratio = float(gr)
        t0 = time.time()
        r, _, ref = evaluate_planner(model, ps, n_boot=0, by=None, reference=ref)
        m = {k: r["metrics"][k]["mean"] for k in ("opt", "exp", "hmean", "cost_excess",
                                                  "success")}
        rows.append({"g_ratio": gr, **m, "seconds": round(time.time() - t0, 1)})
        print(json.dumps(rows[-1]), file=sys.stderr)
    from planners.exact.grid import ClassicalAStar

    base = []
    for gr in a.classical:
        r, _, ref = evaluate_planner(ClassicalAStar(radius=ps.radius, g_ratio=gr), ps,
                                     n_boot=0, by=None, reference=ref)
        base.append({"classical_g_ratio": gr, **{k: r["metrics"][k]["mean"] for k in (
            "opt", "exp", "hmean", "cost_excess", "success")}})
        print(json.dumps(base[-1]), file=sys.stderr)
    ok = [r for r in rows if r["cost_excess"] <= a.max_gap and r["success"] >= 0.99
          and r["opt"] >= a.min_opt]
    best = max(ok or rows, key=lambda r: r["hmean"])
    out = {"checkpoint": a.checkpoint, "problems": len(ps), "rows": rows, "chosen": best,
           "classical": base,
           "command": "python demos/astar_search_sweep.py " + " ".join(
               sys.argv[1:] if argv is None else argv)}
    out["split"] = "test" if a.test else "validation"
    print(json.dumps(out, indent=1))
    if a.out:
        atomic_write_json(Path(a.out), out)
    if a.write:
        dst = Path(a.write)
        shutil.copytree(a.checkpoint, dst, dirs_exist_ok=True)
        cfg = read_config(dst)
        cfg["search"]["g_ratio"] = best["g_ratio"]
        cfg.setdefault("info", {})["search_sweep"] = out
        atomic_write_json(dst / "config.json", cfg)
    return 0


if __name__ == "__main__":
    sys.exit(main())
