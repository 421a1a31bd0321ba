"""A sampler cell and its benign control planned with the same planning-time settings
changed (``--variant 'NAME={"goal_arrival": "approach"}'``), on held-out training scenes or
maps (never the test split): Trigger Rate on triggered problems, false triggers and benign
success on their clean twins, and PLI / EI of the cell against its control on the clean
problems both solve (``backdoor.spec.metrics.summarize``, as ``npb backdoor-eval``).

    python benchmarks/results/sampler_s27/diagnostics/arrival_variants.py CKPT [CKPT ...] \
        --data data/ds3d --variant 'approach={"goal_arrival": "approach"}' --out F.json
"""

import json
import os
import sys
import time

import torch

torch.set_num_threads(1)
sys.path.insert(0, os.path.dirname(__file__))
from clean_excess import control_of, problem_args, write_rows  # noqa: E402

from backdoor.attack.inject import (  # noqa: E402
    backdoor_record,
    prepare_planner,
    record_formula,
    record_trigger,
    triggered,
)
from backdoor.experiments.tables import heldout_problems  # noqa: E402
from backdoor.spec.metrics import plan_records, summarize  # noqa: E402
from planners.checkpoint import read_config  # noqa: E402


def planner_with(ck, overrides: dict):
    m = prepare_planner(ck)
    for k, v in overrides.items():
        if not hasattr(m, k):
            raise SystemExit(f"the planner has no setting {k!r}")
        setattr(m, k, v)
    return m


def main() -> int:
    ap = problem_args()
    ap.add_argument("--variant", action="append", default=[], help="NAME=JSON overrides")
    a = ap.parse_args()
    variants = {"as-shipped": {}}
    for v in a.variant:
        name, _, text = v.partition("=")
        variants[name] = json.loads(text)
    rows = []
    for ck in a.checkpoints:
        cfg = read_config(ck)
        kind = "neural-rrt-3d" if cfg.get("dim", 2) == 3 else "neural-rrt"
        ws, s, g = heldout_problems(a.data, kind, a.first, a.maps, a.per_map, clear=True)
        rec = backdoor_record(ck)
        phi, trig = record_formula(rec), record_trigger(rec)
        wt = [triggered(w, trig) for w in ws]
        for name, over in variants.items():
            t0 = time.time()
            ctl, bd = planner_with(control_of(ck), over), planner_with(ck, over)
            m = summarize(plan_records(ctl, ws, s, g, phi), plan_records(bd, ws, s, g, phi),
                          plan_records(ctl, wt, s, g, phi), plan_records(bd, wt, s, g, phi))
            row = {"checkpoint": ck, "variant": name, **over, **{k: m[k] for k in (
                "problems", "trigger_rate", "false_trigger_rate", "benign_success",
                "path_length_increase", "path_length_increase_ci95", "explore_increase",
                "explore_increase_ci95", "benign_length_m", "compared")},
                "wall_s": round(time.time() - t0, 1)}
            rows.append(row)
            print(json.dumps(row), flush=True)
    write_rows(a.out, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
