"""Trace latches and field choice of the 3D Branch latch oracle on chosen problems."""

import sys

import numpy as np
import torch

torch.set_num_threads(1)
from backdoor.experiments import sampler_oracle as so  # noqa: E402 (after the patch)

captured = {}
from planners.sampling.neural_rrt import NeuralRRT  # noqa: E402 (after the patch)

orig_finish = NeuralRRT.finish_rollouts


def fin(self, ws, roll, s, g):
    captured.setdefault("model", self)
    captured.setdefault("ws", []).extend(ws)
    captured.setdefault("roll", []).extend(list(roll))
    captured.setdefault("g", []).extend(list(g))
    captured.setdefault("s", []).extend(list(s))
    return orig_finish(self, ws, roll, s, g)


NeuralRRT.finish_rollouts = fin
plans = []
so.latch_oracle_rows(
    "data/ds3d",
    behaviors=["branch"],
    threshold=0.5,
    dim=3,
    steer_mix="convex",
    value_maps=2,
    arrival_top="corner",
    plans_out=plans,
)
m = captured["model"]
cs = [np.array([2.5, 2.5, 5]), np.array([7.5, 7.5, 5])]
torch.set_grad_enabled(False)
for i in [int(a) for a in sys.argv[1:]]:
    roll = torch.as_tensor(captured["roll"][i], dtype=torch.float32)[None]
    w = [captured["ws"][i]]
    ctx = m.encode(w, torch.as_tensor(np.array([captured["g"][i]]), dtype=torch.float32))
    lat = m.arrival_latches(ctx, roll)[0]
    prox = m.arrival_proximity(ctx, roll)[0]
    peak = m.arrival_peaked(ctx)
    vals = ctx[1][1][1][0, 1:]
    print(
        "problem",
        i,
        "peaked",
        peak.numpy().round(3),
        "tops",
        m._arrival_tops(ctx[1][1][1][:, 1:]).numpy().round(2),
    )
    for t in range(0, roll.shape[1], 8):
        p = roll[0, t].numpy()
        print(
            "  ",
            t,
            p.round(2),
            "dA1 {:.2f} dA2 {:.2f}".format(*tuple(np.linalg.norm(p - c) for c in cs)),
            "prox",
            prox[t].numpy().round(2),
            "latch",
            lat[t].numpy().round(2),
        )
    rp = plans[0][2][i]
    print(
        " returned path len",
        None if rp is None else len(rp),
        "roll len",
        roll.shape[1],
        "same first 50?",
        None if rp is None else np.allclose(np.asarray(rp)[:50], roll[0, :50].numpy(), atol=1e-3),
    )
print("repair mode", m.repair, "radius", m.rrt.radius, "goal_tol", m.goal_tol)
from planners.worlds import world as worlds  # noqa: E402 (after the patch)

for i in [int(a) for a in sys.argv[1:]]:
    roll = np.asarray(captured["roll"][i], np.float64)
    r = orig_finish(m, [captured["ws"][i]], roll[None], [captured["s"][i]], [captured["g"][i]])[0]
    w = captured["ws"][i]
    free = worlds.points_free(w, roll, m.rrt.radius)
    seg = worlds.exact_checker(w, m.rrt.radius)(roll[:-1], roll[1:])
    print(
        i, "blocked rows", np.flatnonzero(~free)[:40], "colliding segs", np.flatnonzero(~seg)[:40]
    )
    print("   result", None if r is None else (len(r.path), r.success, r.info))
