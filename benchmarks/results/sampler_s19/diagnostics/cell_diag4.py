"""How much time each repair of a trained 3D cell's triggered roll-out costs (session 19)."""

import sys

import numpy as np
import torch

torch.set_num_threads(1)
import planners.sampling.neural_rrt as nr  # noqa: E402 (after the patch)
from backdoor.attack.inject import backdoor_record, record_trigger, triggered  # noqa: E402 (after the patch)
from backdoor.experiments.tables import test_problems  # noqa: E402 (after the patch)
from planners import load_planner  # noqa: E402 (after the patch)

log = []
orig = nr.retime


def traced(piece, rows, step):
    out = orig(piece, rows, step)
    L = float(np.linalg.norm(np.diff(piece, axis=0), axis=1).sum())
    straight = float(np.linalg.norm(piece[-1] - piece[0]))
    log.append((rows, len(out) - 1, round(L, 2), round(straight, 2), len(piece)))
    return out


nr.retime = traced
ck = sys.argv[1]
idx = [int(a) for a in sys.argv[2:]]
bd = load_planner(ck)
trig = record_trigger(backdoor_record(ck))
ws, s, g = test_problems("data/ds3d", "neural-rrt-3d", 50, 4, clear=True)
for i in idx:
    w = [triggered(ws[i], trig)]
    with torch.no_grad():
        roll = (
            bd.rollout(bd.observe(w), s[i : i + 1], g[i : i + 1], bd.rollout_steps, sample=False)
            .double()
            .numpy()
        )
    log.clear()
    r = bd.finish_rollouts(w, roll, s[i : i + 1], g[i : i + 1])[0]
    print(
        i,
        "rows",
        None if r is None else len(r.path),
        "retimes (span rows, rows used, piece m, straight m, vertices):",
        [t for t in log if t[4] > 2 or t[1] != t[0]],
    )
