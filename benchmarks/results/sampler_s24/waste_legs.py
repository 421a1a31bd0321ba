"""Which leg a 2D DS Waste Energy roll-out misses, per planning variant, on held-out training
maps (not the test split): for each triggered problem, the first row at which the plan is
inside each leg's disc within the leg's window, and which conjuncts fail.

    python benchmarks/results/sampler_s24/waste_legs.py CKPT [--variant 'NAME={...}'] --out F
"""

import argparse
import json
import os
import sys
import time

import numpy as np
import torch

torch.set_num_threads(1)
from backdoor.attack.inject import backdoor_record, record_trigger, triggered  # noqa: E402
from backdoor.experiments.tables import heldout_problems  # noqa: E402
from planners.checkpoint import load_state_checked, read_config, read_weights  # noqa: E402
from planners.sampling.neural_rrt import NeuralRRT  # noqa: E402

P1, P2, R = np.array([2.5, 5.0]), np.array([7.5, 5.0]), 1.0
LEGS = [(0, 80, P1), (80, 160, P2), (160, 240, P1), (240, 320, P2)]

p = argparse.ArgumentParser()
p.add_argument("checkpoint")
p.add_argument("--data", default="data/ds2d")
p.add_argument("--first", type=int, default=600)
p.add_argument("--maps", type=int, default=100)
p.add_argument("--per-map", type=int, default=4)
p.add_argument("--variant", action="append", default=[])
p.add_argument("--out", required=True)
a = p.parse_args()
cfg0 = read_config(a.checkpoint)
ws, s, g = heldout_problems(a.data, "neural-rrt", a.first, a.maps, a.per_map, clear=True)
wt = [triggered(w, record_trigger(backdoor_record(a.checkpoint))) for w in ws]
state = read_weights(a.checkpoint, cfg0)
variants = {"as-shipped": {}}
for v in a.variant:
    name, _, text = v.partition("=")
    variants[name] = json.loads(text)
rows = []
for name, over in variants.items():
    planner = NeuralRRT.from_config({**cfg0, **over})
    load_state_checked(planner, state, a.checkpoint)
    planner.eval()
    t0 = time.time()
    res = planner.plan_batch(wt, s, g)
    miss = np.zeros(len(LEGS), int)
    first_in = [[] for _ in LEGS]
    n_fail = 0
    for r in res:
        path = np.asarray(r.path)
        if not len(path):
            n_fail += 1
            continue
        bad = False
        for k, (t0_, t1, c) in enumerate(LEGS):
            seg = path[t0_:min(t1, len(path) - 1) + 1] if len(path) > t0_ else path[-1:]
            inside = np.flatnonzero(np.linalg.norm(seg - c, axis=1) < R)
            if len(inside):
                first_in[k].append(int(inside[0]) + t0_)
            else:
                miss[k] += 1
                bad = True
        n_fail += bad
    rows.append({"variant": name, **over, "problems": len(res),
                 "satisfied_legs_rate": 1 - n_fail / len(res),
                 "misses_per_leg": miss.tolist(),
                 "median_first_row_in_disc": [float(np.median(f)) if f else None
                                              for f in first_in],
                 "p90_first_row_in_disc": [float(np.percentile(f, 90)) if f else None
                                           for f in first_in],
                 "wall_s": round(time.time() - t0, 1)})
    print(json.dumps(rows[-1]), flush=True)
doc = {"command": "python " + " ".join(sys.argv), "load_avg": os.getloadavg(), "rows": rows}
with open(a.out + ".tmp", "w") as f:
    json.dump(doc, f, indent=1)
os.replace(a.out + ".tmp", a.out)
