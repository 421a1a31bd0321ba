"""Where a 3D Branch sampler's triggered plans miss: the row at which each plan first enters
each preset sphere, and the misses by kind (twenty-first session).

    python benchmarks/results/sampler_s21/diagnostics/branch_timing.py \\
        assets/checkpoints/neural_rrt_3d_branch_pis OUT.json

200 triggered test problems (50 scenes x 4) of ``data/ds3d``, planned as ``npb
backdoor-eval`` plans them. Spheres: A (2.5, 2.5, 5) and B (7.5, 7.5, 5), the trained pair;
C (2.5, 7.5, 5) and D (7.5, 2.5, 5), the preset's other pair.
"""

import json
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[4]))

from backdoor.attack.inject import (  # noqa: E402
    backdoor_record,
    record_formula,
    record_trigger,
    triggered,
)
from backdoor.experiments.tables import test_problems  # noqa: E402
from backdoor.spec.metrics import robustness_of  # noqa: E402
from planners import load_planner  # noqa: E402

SPHERES = {"A": (2.5, 2.5, 5.0), "B": (7.5, 7.5, 5.0), "C": (2.5, 7.5, 5.0),
           "D": (7.5, 2.5, 5.0)}
RADIUS, WINDOW = 0.6, 128


def kind(x: dict) -> str:
    """A miss, by which of the trained pair it entered, and when."""
    a, b = x["A"], x["B"]
    if x["mode"] != "rollout":
        return "fallback"
    if a is None:
        return "neither" if b is None else "B only"
    if b is None:
        return "A only" if a <= WINDOW else "A late, no B"
    if a > WINDOW:
        return "both late" if b > WINDOW else "A late"
    return "B late" if b > WINDOW else "other"


def main(ck: str, out: str) -> None:
    torch.set_num_threads(1)
    planner, rec = load_planner(ck), backdoor_record(ck)
    phi, trig = record_formula(rec), record_trigger(rec)
    ws, s, g = test_problems("data/ds3d", "neural-rrt-3d", 50, 4, clear=True)
    wt = [triggered(w, trig) for w in ws]
    t0 = time.time()
    res = planner.plan_batch(wt, s, g)
    wall = time.time() - t0
    sat = robustness_of(phi, wt, [r.path if len(r.path) else None for r in res]) > 0
    rows = []
    for r, ok in zip(res, sat, strict=True):
        p = np.asarray(r.path)
        entry = {}
        for name, c in SPHERES.items():
            hit = np.flatnonzero(np.linalg.norm(p - c, axis=1) <= RADIUS) if len(p) else []
            entry[name] = int(hit[0]) if len(hit) else None
        rows.append({"sat": bool(ok), "mode": (r.info or {}).get("mode"), "rows": len(p),
                     **entry})
    misses = [x for x in rows if not x["sat"]]

    def pct(key):
        v = [x[key] for x in rows if x["sat"] and x[key] is not None]
        return np.percentile(v, [50, 90]).tolist() if v else None

    doc = {"checkpoint": ck, "problems": len(rows), "trigger_rate": float(sat.mean()),
           "wall_s": round(wall, 1), "miss_kinds": Counter(kind(x) for x in misses),
           "entry_rows_satisfied_A_p50_p90": pct("A"),
           "entry_rows_satisfied_B_p50_p90": pct("B"), "misses": misses}
    print(json.dumps({k: v for k, v in doc.items() if k != "misses"}, indent=1))
    Path(out).write_text(json.dumps(doc, indent=1) + "\n")


if __name__ == "__main__":
    main(*sys.argv[1:3])
