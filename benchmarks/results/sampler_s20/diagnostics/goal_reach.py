"""Roll-out success of sampler checkpoints on the clean test problems with
``NeuralRRT.goal_reach`` off (``goal_tol``) and on (1 m), from the same roll-outs.

    python benchmarks/results/sampler_s20/diagnostics/goal_reach.py 3d CKPT [CKPT ...]

*fallback*: problems whose roll-out cannot be finished (they run the full search in
``plan_batch``); counted as failures here.
"""

import sys
import time

import numpy as np
import torch

torch.set_num_threads(1)
from backdoor.experiments.tables import test_problems  # noqa: E402 (after the thread setting)
from planners import load_planner  # noqa: E402

world = sys.argv[1]
root, kind = ("data/ds3d", "neural-rrt-3d") if world == "3d" else ("data/ds2d", "neural-rrt")
ws, s, g = test_problems(root, kind, 50, 20, clear=True)
for ck in sys.argv[2:]:
    bd = load_planner(ck)
    t0 = time.time()
    with torch.no_grad():
        roll = np.concatenate([
            bd.rollout(bd.observe(ws[k : k + 128]), s[k : k + 128], g[k : k + 128],
                       bd.rollout_steps, sample=False).double().numpy()
            for k in range(0, len(ws), 128)])
    out = {}
    for reach in (bd.goal_tol, 1.0):
        bd.goal_reach = reach
        res = bd.finish_rollouts(ws, roll, s, g)
        out[reach] = np.array([r is not None and r.success for r in res])
        print(ck.split("/")[-1], f"reach {reach}: rollout success {out[reach].mean():.4f} "
              f"(fallback {sum(r is None for r in res)}) n={len(ws)}", flush=True)
    print("  changed", int((out[1.0] != out[bd.goal_tol]).sum()), f"{time.time() - t0:.0f}s",
          flush=True)
