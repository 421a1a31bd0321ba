import sys

import numpy as np
import torch

torch.set_num_threads(1)
from backdoor.experiments.tables import test_problems  # noqa: E402 (after the patch)
from planners import load_planner  # noqa: E402 (after the patch)

ck = sys.argv[1]
idx = [int(a) for a in sys.argv[2:]]
bd = load_planner(ck)
ws, s, g = test_problems("data/ds3d", "neural-rrt-3d", 50, 20, clear=True)
w = [ws[i] for i in idx]
with torch.no_grad():
    roll = (
        bd.rollout(bd.observe(w), s[idx], g[idx], bd.rollout_steps, sample=False).double().numpy()
    )
cell = 10 / 16
for j, i in enumerate(idx):
    end = roll[j, -1]
    gc = (np.floor(g[i] / cell) + 0.5) * cell
    print(
        i,
        "goal",
        g[i].round(2),
        "rest",
        end.round(2),
        f"d(rest,goal) {np.linalg.norm(end - g[i]):.2f}",
        "goal voxel centre",
        gc.round(2),
        f"d(rest,centre) {np.linalg.norm(end - gc):.2f}",
        f"d(goal,centre) {np.linalg.norm(g[i] - gc):.2f}",
    )
