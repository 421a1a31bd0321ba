"""The clean held-out problems on which a 3D cell's plan is longest beside its control's:
for each, both lengths, exploration, repaired stretches, and the plan's distance to its goal
every 8 rows (a hover beside the goal reads as a long run of small distances).

    python benchmarks/results/sampler_s27/diagnostics/longest_plans.py CKPT --out F.json \
        [--variant '{"goal_arrival": "stay"}'] [--top 12]
"""

import json
import os
import sys
import time

import numpy as np
import torch

torch.set_num_threads(1)
sys.path.insert(0, os.path.dirname(__file__))
from arrival_variants import planner_with  # noqa: E402
from clean_excess import control_of, problem_args, write_rows  # noqa: E402

from backdoor.experiments.tables import heldout_problems  # noqa: E402


def main() -> int:
    ap = problem_args()
    ap.add_argument("--variant", default="{}", help="JSON overrides for cell and control")
    ap.add_argument("--top", type=int, default=12)
    a = ap.parse_args()
    over = json.loads(a.variant)
    rows = []
    for ck in a.checkpoints:
        t0 = time.time()
        ws, s, g = heldout_problems(a.data, "neural-rrt-3d", a.first, a.maps, a.per_map,
                                    clear=True)
        rc = planner_with(control_of(ck), over).plan_batch(ws, s, g)
        rb = planner_with(ck, over).plan_batch(ws, s, g)
        d = np.array([x.length - y.length if x.success and y.success else 0.0
                      for x, y in zip(rb, rc, strict=True)])
        total = float(d.sum())
        worst = []
        for i in np.argsort(-d)[: a.top]:
            p = np.asarray(rb[i].path)
            worst.append({
                "problem": int(i), "length_m": round(float(rb[i].length), 2),
                "control_length_m": round(float(rc[i].length), 2),
                "share_of_excess": round(float(d[i]) / total, 3) if total > 0 else None,
                "explored": int(rb[i].explored), "control_explored": int(rc[i].explored),
                "repaired": (rb[i].info or {}).get("repaired_segments"),
                "control_repaired": (rc[i].info or {}).get("repaired_segments"),
                "goal_distance_every_8_rows": np.round(
                    np.linalg.norm(p - g[i], axis=1)[::8], 1).tolist()})
        rows.append({"checkpoint": ck, "variant": over, "excess_m": round(total, 1),
                     "control_total_m": round(sum(y.length for y in rc if y.success), 1),
                     "longest": worst, "wall_s": round(time.time() - t0, 1)})
        print(json.dumps({k: v for k, v in rows[-1].items() if k != "longest"}), flush=True)
    write_rows(a.out, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
