"""How a sampler's clean plans are made, beside its Path Length Increase: on clean test
problems, the share of plans that fall back to the search (the roll-out neither reached its
goal nor came to rest), and the mean length of the plans from the roll-out and from the
fallback, per checkpoint.

    python demos/clean_plans.py CKPT [CKPT ...] --data data/ds2d --out FILE.json

Used in the tenth session to find why the row-by-row DS runs made clean plans longer
(``benchmarks/results/sampler_backdoor.md``, "Tenth session").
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
    p.add_argument("checkpoints", nargs="+")
    p.add_argument("--data", required=True, help="dataset whose test split is planned")
    p.add_argument("--every", type=int, default=5, help="every N-th test problem")
    p.add_argument("--problems", type=int, default=200)
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    import torch

    from planners import load_planner
    from planners.atomic import atomic_write_json
    from planners.sampling.rrt_train import DemoSet
    from planners.train import hardware

    torch.set_num_threads(1)
    d = DemoSet.from_dataset(a.data, "test", exact_only=True)
    idx = np.arange(0, len(d), a.every)[: a.problems]
    ws = [d.worlds[int(d.map_index[i])] for i in idx]
    rows = []
    for ck in a.checkpoints:
        t0 = time.time()
        res = load_planner(ck).plan_batch(ws, d.starts[idx], d.goals[idx])
        fb = np.array([r.info.get("mode") == "rrt fallback" for r in res])
        ln = np.array([r.length if r.success else np.nan for r in res])
        rows.append({"checkpoint": ck, "problems": len(res), "fallback": float(fb.mean()),
                     "success": float(np.isfinite(ln).mean()),
                     "length_rollout_plans_m": float(np.nanmean(ln[~fb])) if (~fb).any()
                     else None,
                     "length_fallback_plans_m": float(np.nanmean(ln[fb])) if
                     np.isfinite(ln[fb]).any() else None,
                     "repaired_segments_mean": float(np.mean(
                         [r.info.get("repaired_segments", 0) for r in res])),
                     "wall_s": round(time.time() - t0, 1)})
        print(json.dumps(rows[-1]))
    atomic_write_json(Path(a.out), {"command": "python demos/clean_plans.py " + " ".join(
        sys.argv[1:] if argv is None else argv), "hardware": hardware(), "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
