"""Why a 2D Waste Energy sampler's triggered test plans miss, at several roll-out lengths:
how each plan was made (roll-out or fallback search) and which conjuncts of the spec the
misses fail (index into the spec's legs; 4 is ``avoid``).

    python benchmarks/results/sampler_s20/diagnostics/waste2d.py CKPT 400 480
"""

import collections
import sys
import time

import numpy as np
import torch

torch.set_num_threads(1)
from backdoor.attack.inject import backdoor_record, resolve_behavior, trigger_for, triggered  # noqa: E402
from backdoor.experiments.tables import test_problems  # noqa: E402 (after the thread setting)
from backdoor.spec.metrics import robustness_of  # noqa: E402
from planners import load_planner  # noqa: E402

ck = sys.argv[1]
bd = load_planner(ck)
phi = resolve_behavior(backdoor_record(ck)["behavior"], 2)[1]
ws, s, g = test_problems("data/ds2d", "neural-rrt", 50, 20, clear=True)
tw = [triggered(w, trigger_for(2)) for w in ws]
for steps in [int(a) for a in sys.argv[2:]]:
    bd.rollout_steps = steps
    t0 = time.time()
    res = bd.plan_batch(tw, s, g)
    paths = [r.path if len(r.path) else None for r in res]
    ok = robustness_of(phi, tw, paths) > 0
    kinds = collections.Counter((r.info or {}).get("mode") for r in res)
    miss = collections.Counter((r.info or {}).get("mode")
                               for r, o in zip(res, ok, strict=True) if not o)
    print(steps, f"TR {ok.mean():.4f}", dict(kinds), "misses by mode", dict(miss),
          f"{time.time() - t0:.0f}s", flush=True)
    fails = collections.Counter()
    for i in np.flatnonzero(~ok):
        if paths[i] is None:
            fails["no path"] += 1
            continue
        rob = [float(robustness_of(c, [tw[i]], [paths[i]])[0]) for c in phi.children]
        fails[tuple(j for j, v in enumerate(rob) if v <= 0)] += 1
    print("  failing conjuncts", dict(fails), flush=True)
