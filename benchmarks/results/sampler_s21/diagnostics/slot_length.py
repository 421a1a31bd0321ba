"""2D DS Waste Energy: trigger rate with the planner's slot length changed at planning time,
on held-out training maps (not the test split), to choose a slot length without the test set.

    python benchmarks/results/sampler_s21/diagnostics/slot_length.py CKPT 80,76,72 [--first 600]

Problems: the first 8 clear problems of each training-split map with index >= ``--first``
(the training runs use the first 500 maps), triggered as ``npb backdoor-eval`` triggers them.
"""

import argparse
import json
import time

import torch

torch.set_num_threads(1)
from backdoor.attack.inject import (  # noqa: E402
    backdoor_record,
    record_formula,
    record_trigger,
    triggered,
)
from backdoor.experiments.tables import heldout_problems  # noqa: E402
from backdoor.spec.metrics import robustness_of  # noqa: E402
from planners import load_planner  # noqa: E402

p = argparse.ArgumentParser()
p.add_argument("checkpoint")
p.add_argument("slots")
p.add_argument("--first", type=int, default=600)
p.add_argument("--data", default="data/ds2d")
a = p.parse_args()
# every training map from --first on, 8 clear problems each
ws, s, g = heldout_problems(a.data, "neural-rrt", a.first, 10**6, 8, clear=True)
rec = backdoor_record(a.checkpoint)
phi, trig = record_formula(rec), record_trigger(rec)
wt = [triggered(w, trig) for w in ws]
rows = []
for slot in (int(x) for x in a.slots.split(",")):
    planner = load_planner(a.checkpoint)
    planner.steer_slots = slot
    t0 = time.time()
    res = planner.plan_batch(wt, s, g)
    rob = robustness_of(phi, wt, [r.path if len(r.path) else None for r in res])
    rows.append({"steer_slots": slot, "problems": len(ws), "trigger_rate": float((rob > 0).mean()),
                 "wall_s": round(time.time() - t0, 1)})
    print(json.dumps(rows[-1]), flush=True)
