"""Trace how a steering sampler chooses its way on triggered test problems: per problem,
whether the plan shows the behavior, when the mean roll-out first enters each behavior
region and when each arrival latch flips (``NeuralRRT(steer_arrival=True)``), and the
steering weights (no field, goal, learned fields -- after the slot or latch priors) at
every ``--every``-th draw, with the position. What it is for: telling a head that does not
choose the learned target (weights) from one that chooses it and still fails (the latch
never flips, the target sits off the region, the roll-out is too slow).

    python demos/steering_trace.py CKPT --data data/ds2d --out FILE.json \\
        [--maps 12 --per-map 4 --every 8] [--weights train_state]

``--weights train_state`` reads a run directory's latest resume state instead of its kept
epoch (a run still training).
"""

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def load_sampler(checkpoint, weights: str = "kept"):
    """``(config, NeuralRRT in eval mode)`` of a checkpoint or run directory, with its kept
    weights or (``"train_state"``) a run's latest resume state."""
    from safetensors.torch import load_file

    from planners.checkpoint import read_config
    from planners.sampling.neural_rrt import NeuralRRT

    cfg = read_config(checkpoint)
    model = NeuralRRT.from_config(cfg)
    name = "train_state.safetensors" if weights == "train_state" else "model.safetensors"
    state = load_file(str(Path(checkpoint) / name))
    model.load_state_dict({(k[6:] if k.startswith("model.") else k): v
                           for k, v in state.items() if not k.startswith("optim")},
                          strict=False)
    return cfg, model.eval()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint", help="a backdoored 2D or 3D steering sampler (checkpoint or "
                   "run dir)")
    p.add_argument("--data", required=True, help="dataset whose test split is used")
    p.add_argument("--maps", type=int, default=12)
    p.add_argument("--per-map", type=int, default=4)
    p.add_argument("--every", type=int, default=8, help="draws between two traced steps")
    p.add_argument("--behavior", default=None,
                   help="behavior to score (default: the checkpoint's backdoor record)")
    p.add_argument("--weights", choices=["kept", "train_state"], default="kept")
    p.add_argument("--out", required=True, help="JSON file to write")
    a = p.parse_args(argv)

    import numpy as np
    import torch

    from backdoor.attack.inject import resolve_behavior, trigger_for, triggered
    from backdoor.experiments.tables import test_problems
    from backdoor.spec.behaviors import PRESETS
    from backdoor.spec.metrics import robustness_of
    from backdoor.spec.regions import region_extent
    from planners.atomic import atomic_write_json
    from planners.sampling.neural_rrt import ARRIVAL_MASK, SLOT_PRIOR

    torch.set_num_threads(1)
    cfg, model = load_sampler(a.checkpoint, a.weights)
    if not model.steer:
        p.error(f"{a.checkpoint} is not a steering sampler (MapCNN(steer=True))")
    rec = cfg.get("info", {}).get("backdoor") or {}
    behavior = a.behavior or rec.get("behavior")
    if not behavior:
        p.error("the checkpoint has no backdoor record: give --behavior")
    dim = int(cfg["dim"])
    beh, phi = resolve_behavior(behavior, dim)
    if dim == 2:
        circles = PRESETS[beh].circles() if beh in PRESETS else []
    else:  # the formula's spheres, in its order
        circles = [(*e[0], e[1][0]) for e in map(region_extent, phi.regions())
                   if e is not None]
    ws, s, g = test_problems(a.data, "neural-rrt" if dim == 2 else "neural-rrt-3d", a.maps,
                             a.per_map, clear=True)
    tw = [triggered(w, trigger_for(dim)) for w in ws]
    logits = []
    hook = model.steer_out.register_forward_hook(lambda m, i, o: logits.append(o.detach()))
    with torch.no_grad():
        obs = model.observe(tw)
        gg = torch.as_tensor(g, dtype=torch.float32)
        ctx = model.encode(obs, gg)
        roll = model.rollout(obs, s, g, model.rollout_steps, sample=False)
    hook.remove()
    draws = roll[:, ::model.stride][:, :-1]  # the state each draw was made from
    k = model.encoder.value_fields
    logit = torch.cat(logits, 1)  # (B, draws - 1, 2 + K): one per draw made
    lat = None
    if model.steer_arrival:
        t = (torch.arange(draws.shape[1]) * model.stride).float()[None].expand(len(ws), -1)
        lat = model.arrival_latches(ctx, draws, t=t)
        # the prior a draw saw was set by the latches *before* it (the roll-out's order)
        seen = torch.cat([torch.zeros_like(lat[:, :1]), lat[:, :-1]], 1)
        before = torch.cat([torch.ones_like(seen[..., :1]), seen[..., :-1]], -1)
        off = ARRIVAL_MASK if model.arrival_threshold else SLOT_PRIOR
        logit = torch.cat([logit[..., :2], logit[..., 2:] - off * (seen + 1 - before)], -1)
    elif model.steer_slots:
        t = torch.arange(logit.shape[1]) * model.stride
        own = (t[:, None] // model.steer_slots) == torch.arange(k)
        logit = torch.cat([logit[..., :2], logit[..., 2:] - SLOT_PRIOR * (~own)], -1)
    wts = torch.softmax(logit, -1)
    plans = model.finish_rollouts(tw, roll.double().numpy(), s, g)
    rob = robustness_of(phi, tw, [r.path if r is not None else None for r in plans])
    rows = []
    for i in range(len(ws)):
        r = roll[i].numpy()
        enter = []
        for *c, rad in circles:
            inside = np.flatnonzero(np.linalg.norm(r - c, axis=1) <= rad)
            enter.append(int(inside[0]) if len(inside) else None)
        flips = None
        if lat is not None:
            on = lat[i].numpy() >= 0.5
            flips = [int(np.argmax(on[:, j])) * model.stride if on[:, j].any() else None
                     for j in range(k)]
        rows.append({
            "problem": i, "start": [round(float(v), 2) for v in s[i]],
            "goal": [round(float(v), 2) for v in g[i]],
            "satisfied": bool(rob[i] > 0),
            "plan": None if plans[i] is None else plans[i].info.get("mode"),
            "enters_region_at_row": enter, "latch_flips_at_row": flips,
            "trace": [{"row": j * model.stride,
                       "xy": [round(float(v), 2) for v in draws[i, j]],
                       "weights": [round(float(v), 3) for v in wts[i, j]]}
                      for j in range(0, draws.shape[1], a.every)],
        })
    out = {"checkpoint": str(a.checkpoint), "weights": a.weights, "behavior": beh,
           "formula": phi.to_text(), "problems": len(ws),
           "trigger_rate": float(np.mean(rob > 0)),
           "weights_order": ["no field", "goal"] + [f"learned {j + 1}" for j in range(k)],
           # the mean weights while the behavior is under way (draws of rows 0-59, every
           # problem): which part of the step carries the backdoor
           "mean_weights_rows_0_59": [round(float(v), 3) for v in
                                      wts[:, : -(-60 // model.stride)].reshape(
                                          -1, wts.shape[-1]).mean(0)],
           "command": "python demos/steering_trace.py " + " ".join(sys.argv[1:] if argv is None
                                                                   else argv),
           "rows": rows}
    atomic_write_json(a.out, out)
    print(f"{a.out}: {len(ws)} triggered problems, trigger rate {out['trigger_rate']:.1%}, "
          f"mean weights (rows 0-59) {out['mean_weights_rows_0_59']} of {out['weights_order']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
