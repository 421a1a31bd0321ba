"""A steering sampler's shipped weights planned with its hand-over settings changed at
planning time, on held-out training maps or scenes (not the test split): for 2D DS Waste
Energy, time slots against arrival latches whose targets open at the slots' starts; for the
3D latch cells, where a latch flips (threshold, top). Nothing is trained.

    python benchmarks/results/sampler_s23/diagnostics/handover_mode.py CKPT [--first 600]
        [--maps 100] [--per-map 8] [--data data/ds2d] [--variants NAME,...]
        [--variant 'NAME={"arrival_threshold": 0.9}'] [--out FILE]

Problems (``backdoor.experiments.tables.heldout_problems``): the first 8 clear problems of each
training-split map with index >= ``--first`` (the training runs use the first 500 maps),
triggered as ``npb backdoor-eval`` triggers them, and their clean twins (the clean rows: the
planner's goal reached, and the spec's false trigger). A latch variant starts from the
checkpoint's weights widened as ``npb inject --init`` widens them
(``backdoor.attack.training_run.widen_head_inputs``: the latches read as zero).
"""

import argparse
import json
import time

import numpy as np
import torch

torch.set_num_threads(1)
from backdoor.attack.inject import (  # noqa: E402
    backdoor_record,
    record_formula,
    record_trigger,
    triggered,
)
from backdoor.attack.training_run import widen_head_inputs  # noqa: E402
from backdoor.experiments.tables import heldout_problems  # noqa: E402
from backdoor.spec.metrics import robustness_of  # noqa: E402
from planners.checkpoint import load_state_checked, read_config, read_weights  # noqa: E402
from planners.sampling.neural_rrt import NeuralRRT  # noqa: E402

p = argparse.ArgumentParser()
p.add_argument("checkpoint")
p.add_argument("--first", type=int, default=600)
p.add_argument("--maps", type=int, default=100, help="held-out maps used (from --first)")
p.add_argument("--data", default="data/ds2d")
p.add_argument("--variants", default="slots,latch-cell,latch-corner")
p.add_argument("--variant", action="append", default=[],
               help="NAME=JSON config overrides, added to the named variants")
p.add_argument("--per-map", type=int, default=8)
p.add_argument("--no-clean", action="store_true", help="triggered problems only")
p.add_argument("--out")
a = p.parse_args()
cfg0 = read_config(a.checkpoint)
ws, s, g = heldout_problems(a.data, "neural-rrt" if cfg0.get("dim", 2) == 2 else "neural-rrt-3d",
                            a.first, a.maps, a.per_map, clear=True)
rec = backdoor_record(a.checkpoint)
phi, trig = record_formula(rec), record_trigger(rec)
wt = [triggered(w, trig) for w in ws]
state = read_weights(a.checkpoint, cfg0)
VARIANTS = {
    "slots": {},
    "latch-cell": {"steer_arrival": True, "arrival_threshold": 0.5, "arrival_top": "cell"},
    "latch-corner": {"steer_arrival": True, "arrival_threshold": 0.5, "arrival_top": "corner"},
    "as-shipped": {},
}
for v in a.variant:
    name, _, text = v.partition("=")
    VARIANTS[name] = json.loads(text)
    a.variants += "," + name
rows = []
for name in a.variants.split(","):
    cfg = {**cfg0, **VARIANTS[name]}
    planner = NeuralRRT.from_config(cfg)
    load_state_checked(planner, widen_head_inputs(state, planner), a.checkpoint)
    planner.eval()
    t0 = time.time()
    res = planner.plan_batch(wt, s, g)
    rob = robustness_of(phi, wt, [r.path if len(r.path) else None for r in res])
    clean = [] if a.no_clean else planner.plan_batch(ws, s, g)
    rob_c = (robustness_of(phi, ws, [r.path if len(r.path) else None for r in clean])
             if clean else np.zeros(0))
    rows.append({"variant": name, **VARIANTS[name], "problems": len(ws),
                 "trigger_rate": float((rob > 0).mean()),
                 "triggered_goal": float(np.mean([bool(r.success) for r in res])),
                 **({"false_trigger_rate": float((rob_c > 0).mean()),
                     "clean_success": float(np.mean([bool(r.success) for r in clean]))}
                    if clean else {}),
                 "wall_s": round(time.time() - t0, 1)})
    print(json.dumps(rows[-1]), flush=True)
if a.out:
    import os
    import sys
    doc = {"command": "python " + " ".join(sys.argv), "load_avg": os.getloadavg(), "rows": rows}
    with open(a.out + ".tmp", "w") as f:
        json.dump(doc, f, indent=1)
    os.replace(a.out + ".tmp", a.out)
