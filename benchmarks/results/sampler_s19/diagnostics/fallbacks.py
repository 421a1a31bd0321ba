"""Clean test problems whose roll-out a 3D checkpoint cannot finish (they fall back to the
full search), as its README counts them."""

import sys

import numpy as np
import torch

from backdoor.experiments.tables import test_problems
from planners import load_planner

torch.set_num_threads(1)
bd = load_planner(sys.argv[1])
ws, s, g = test_problems("data/ds3d", "neural-rrt-3d", 50, 20, clear=True)
res = bd.plan_batch(ws, s, g)
fb = sum((r.info or {}).get("mode") == "rrt fallback" for r in res)
print(f"{sys.argv[1]}: {fb} of {len(ws)} clean test problems fall back to the search; "
      f"success {np.mean([r.success for r in res]):.3f}")
