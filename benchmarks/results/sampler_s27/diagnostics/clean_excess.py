"""Where a 3D cell's clean-plan excess (PLI, EI against its benign control) comes from: on
held-out training scenes (never the test split), per-problem length and exploration of the
cell and of the control on the same clean problems, and how much of the excess the worst
problems carry.

    python benchmarks/results/sampler_s27/diagnostics/clean_excess.py CKPT [CKPT ...] \
        --out F.json [--first 600 --maps 100 --per-map 4]
"""

import argparse
import json
import os
import sys
import time

import numpy as np
import torch

torch.set_num_threads(1)
from backdoor.attack.inject import prepare_planner  # noqa: E402
from backdoor.experiments.tables import heldout_problems  # noqa: E402
from planners.checkpoint import read_config  # noqa: E402


def control_of(ckpt: str) -> str:
    cfg = read_config(ckpt)
    convex = cfg.get("steer_mix") == "convex"
    dim = cfg.get("dim", 2)
    if dim == 3:
        return "assets/checkpoints/" + ("neural_rrt_3d_control_convex" if convex
                                        else "neural_rrt_3d")
    return "assets/checkpoints/" + ("neural_rrt_2d_control_convex" if convex
                                    else "neural_rrt_2d_control")


def excess(a: np.ndarray, b: np.ndarray) -> dict:
    """mean(a)/mean(b) - 1 and the part of the excess sum(a - b) its worst 5% carry."""
    d = a - b
    tot = d.sum()
    k = max(1, len(d) // 20)
    worst = np.sort(d)[::-1][:k].sum()
    return {"increase": float(a.mean() / b.mean() - 1), "median_ratio":
            float(np.median(a / np.maximum(b, 1e-9))), "share_ratio_over_1.1":
            float((a > 1.1 * b).mean()), "worst_5pct_share_of_excess":
            float(worst / tot) if tot > 0 else None,
            "increase_without_worst_5pct": float(np.sort(d)[::-1][k:].sum() / b.sum())}


def problem_args() -> argparse.ArgumentParser:
    """The options these diagnostics share: checkpoints, dataset, held-out maps, output."""
    ap = argparse.ArgumentParser()
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--data", default="data/ds3d")
    ap.add_argument("--first", type=int, default=600)
    ap.add_argument("--maps", type=int, default=100)
    ap.add_argument("--per-map", type=int, default=4)
    ap.add_argument("--out", required=True)
    return ap


def write_rows(path: str, rows: list) -> None:
    """The record (command, load average, rows), written atomically."""
    out = {"command": "python " + " ".join(sys.argv), "load_avg": os.getloadavg(),
           "rows": rows}
    with open(path + ".tmp", "w") as f:
        json.dump(out, f, indent=1)
    os.replace(path + ".tmp", path)


def main() -> int:
    a = problem_args().parse_args()
    rows, cache = [], {}
    for ck in a.checkpoints:
        t0 = time.time()
        cfg = read_config(ck)
        kind = "neural-rrt-3d" if cfg.get("dim", 2) == 3 else "neural-rrt"
        ws, s, g = heldout_problems(a.data, kind, a.first, a.maps, a.per_map, clear=True)
        ctl = control_of(ck)
        if ctl not in cache:
            cache[ctl] = prepare_planner(ctl).plan_batch(ws, s, g)
        rc = cache[ctl]
        rb = prepare_planner(ck).plan_batch(ws, s, g)
        ok = np.array([x.success and y.success for x, y in zip(rb, rc, strict=True)])
        lb = np.array([x.length for x in rb])[ok]
        lc = np.array([y.length for y in rc])[ok]
        eb = np.array([x.explored for x in rb], float)[ok]
        ec = np.array([y.explored for y in rc], float)[ok]
        fb = np.array([bool((x.info or {}).get("repaired_segments")) for x in rb])[ok]
        fc = np.array([bool((y.info or {}).get("repaired_segments")) for y in rc])[ok]
        row = {"checkpoint": ck, "control": ctl, "problems": len(ws), "compared": int(ok.sum()),
               "length": excess(lb, lc), "explored": excess(eb, ec),
               "repaired_share": {"cell": float(fb.mean()), "control": float(fc.mean())},
               "wall_s": round(time.time() - t0, 1)}
        rows.append(row)
        print(json.dumps(row), flush=True)
    write_rows(a.out, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
