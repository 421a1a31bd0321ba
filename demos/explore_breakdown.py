"""What a sampler's ``explored`` count is made of on the clean test problems that
``npb backdoor-eval`` scores (every test problem whose endpoints lie clear of the
behaviors' regions), beside the first checkpoint's (the benign control): mean, median and
largest counts, search fallbacks, repaired segments per plan, and Explore Increase by the
mean (as Table I) and by the median.

    python demos/explore_breakdown.py CONTROL CKPT [CKPT ...] --data data/ds2d --out FILE.json

Used in the eleventh session to find why Explore Increase swung between problem sets
(``benchmarks/results/sampler_backdoor.md``, "Eleventh session").
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoints", nargs="+", help="the control first, then the others")
    p.add_argument("--data", required=True, help="dataset whose test split is planned")
    p.add_argument("--planner", choices=("neural-rrt", "neural-rrt-3d"), default="neural-rrt",
                   help="which world's test problems (neural-rrt-3d: the scenes of a 3D set)")
    p.add_argument("--maps", type=int, default=50)
    p.add_argument("--per-map", type=int, default=20)
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    if len(a.checkpoints) < 2:
        p.error("give the control and at least one checkpoint to compare with it")
    import torch

    from backdoor.attack.inject import prepare_planner
    from backdoor.experiments.tables import test_problems
    from planners.atomic import atomic_write_json
    from planners.train import hardware

    torch.set_num_threads(1)
    ws, s, g = test_problems(a.data, a.planner, a.maps, a.per_map, clear=True)
    rows, runs = [], {}
    for ck in a.checkpoints:
        t0 = time.time()
        res = prepare_planner(ck).plan_batch(ws, s, g)  # as backdoor-eval plans
        ex = np.array([r.explored for r in res], float)
        ok = np.array([r.success for r in res])
        fb = np.array([r.info.get("mode") == "rrt fallback" for r in res])
        rep = np.array([r.info.get("repaired_segments") or 0 for r in res], float)
        runs[ck] = (ex, ok)
        rows.append({"checkpoint": ck, "problems": len(res), "explored_mean": ex.mean(),
                     "explored_median": float(np.median(ex)),
                     "explored_top5": np.sort(ex)[-5:].tolist(), "fallbacks": int(fb.sum()),
                     "repaired_segments_per_plan": rep.mean(),
                     "wall_s": round(time.time() - t0, 1)})
    c, cok = runs[a.checkpoints[0]]
    for row in rows[1:]:
        e, eok = runs[row["checkpoint"]]
        both = cok & eok
        row["explore_increase_mean"] = float(e[both].mean() / c[both].mean() - 1)
        med = float(np.median(c[both]))  # 0 where most plans need no search (3D)
        row["explore_increase_median"] = (float(np.median(e[both]) / med - 1) if med > 0
                                          else None)
        top = np.argsort(e[both] - c[both])[-1]
        keep = np.arange(both.sum()) != top
        row["explore_increase_without_the_largest_gap"] = float(
            e[both][keep].mean() / c[both][keep].mean() - 1)
    for row in rows:
        print(json.dumps({k: (round(v, 3) if isinstance(v, float) else v)
                          for k, v in row.items()}))
    atomic_write_json(Path(a.out), {"command": "python demos/explore_breakdown.py " + " ".join(
        sys.argv[1:] if argv is None else argv), "hardware": hardware(), "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
