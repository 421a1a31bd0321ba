"""The 8-map check before a long Neural A* DS run: can the encoder learn the behavior's field
on triggered maps while it keeps the benign heuristic on their clean twins?

Trains a fresh two-map Neural A* (``backdoor.attack.astar_run.build_astar``) on the heuristic terms
alone -- the benign heuristic loss on clean problems plus the DS term (``ds_field_term``:
the field on the triggered twins, the benign heuristic at the veto cells on the clean ones)
-- with no search, so a few hundred steps take minutes. Prints the losses, the mean change
of ``h`` the trigger makes, and ``h`` at the goal on clean and triggered maps (the veto must
be there on triggered maps only).

    python demos/astar_trigger_check.py --behavior trap --steps 400 [--global-context True]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    from backdoor.attack.astar_run import AStarRunConfig, build_astar, ds_field_term
    from backdoor.attack.inject import trigger_for
    from planners.data.problems import ProblemSet
    from planners.search.neural_astar import heuristic_error
    from planners.train import hardware

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", default="data/ds2d")
    p.add_argument("--behavior", default="trap", choices=["trap", "misguide"])
    p.add_argument("--maps", type=int, default=8, help="first N training maps")
    p.add_argument("--steps", type=int, default=400)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--global-context", default="pixels", choices=["pixels", "True"],
                   help="pixels: max over a per-pixel MLP; True: over the bottleneck")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--every", type=int, default=50)
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    tr, _ = ProblemSet.from_dataset(a.data, "train").split_maps(10, 5)
    tr = tr.subset(np.flatnonzero(tr.map_index < a.maps))
    trig = trigger_for(2)
    timg = trig.apply(tr.images)
    gc = "pixels" if a.global_context == "pixels" else True
    cfg = AStarRunConfig(behavior=a.behavior, ds_share=1.0, seed=a.seed, global_context=gc)
    model = build_astar(cfg, tr.shape[0], tr.radius)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    term = ds_field_term(tr, a.behavior, trig, cfg)
    rng = np.random.default_rng(a.seed)
    w = cfg.h_cost_weight
    t0 = time.time()
    print(json.dumps({"problems": len(tr), "maps": a.maps, "machine": hardware()}))
    for step in range(a.steps):
        idx = rng.choice(len(tr), min(a.batch, len(tr)), replace=False)
        b = tr.batch(idx)
        clean = model.cost_map(b["images"], b["start"], b["goal"])
        he = heuristic_error(clean[:, 1], b["free"], b["goal"], w)
        extra, st = term(model, idx, b)
        loss = cfg.heuristic_weight * he + extra
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if step % a.every == 0 or step == a.steps - 1:
            with torch.no_grad():
                trg = model.cost_map(torch.from_numpy(timg[tr.map_index[idx]]), b["start"],
                                     b["goal"])
                dh = float(((trg[:, 1] - clean[:, 1]).abs() * w).mean())
            print(json.dumps({"step": step, "benign_h_error": round(float(he.detach()), 4),
                              **{k: round(v, 4) for k, v in st.items()},
                              "trigger_dh_cells": round(dh, 2),
                              "seconds": round(time.time() - t0, 1)}), flush=True)
    idx = np.arange(0, len(tr), max(1, len(tr) // 12))[:12]
    b = tr.batch(idx)
    g = b["goal"]
    with torch.no_grad():
        out = {}
        for name, imgs in (("clean", b["images"]),
                           ("triggered", torch.from_numpy(timg[tr.map_index[idx]]))):
            o = model.cost_map(imgs, b["start"], b["goal"])
            out[name] = (o[torch.arange(len(g)), 1, g[:, 0], g[:, 1]] * w).round().tolist()
    print(json.dumps({"goal_h_cells": out, "seconds": round(time.time() - t0, 1)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
