"""Why a 3D cell's clean (untriggered) plans fail to reach the goal (session 19)."""

import collections
import sys

import numpy as np
import torch

torch.set_num_threads(1)
from backdoor.experiments.tables import test_problems  # noqa: E402 (after the patch)
from planners import load_planner  # noqa: E402 (after the patch)

ck = sys.argv[1]
per = int(sys.argv[2])
bd = load_planner(ck)
ws, s, g = test_problems("data/ds3d", "neural-rrt-3d", 50, per, clear=True)
res = bd.plan_batch(ws, s, g)
kinds = collections.Counter()
for i, r in enumerate(res):
    if r.success:
        continue
    info = r.info or {}
    kinds[(info.get("mode"), (info.get("reason") or "")[:30])] += 1
    print(
        i,
        info.get("mode"),
        "rows",
        len(r.path),
        "end-goal %.2f" % (np.linalg.norm(r.path[-1] - g[i]) if len(r.path) else -1),
        (info.get("reason") or "")[:80],
    )
print("benign success", np.mean([r.success for r in res]), kinds)
