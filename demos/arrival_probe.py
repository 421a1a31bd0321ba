"""Why an arrival latch does or does not flip: per learned reward map of a steering sampler
(2D or 3D), its highest cells and how far under the top each lies in log reward (one route
step is ``-log(value_gamma)``, 0.02 at 0.98); per learned field, the arrival proximity at
given points measured from the highest cell and from the highest corner mean
(``NeuralRRT(arrival_top=...)``), on the first triggered test problem. With ``--oracle``,
the hand-set latch oracle's plans for a 3D preset (``latch_oracle_rows``) are scored again
with longer windows and its misses listed by where they fail.

    python demos/arrival_probe.py CKPT --data data/ds3d --points "2.5,2.5,5;7.5,7.5,5" \\
        [--weights train_state] [--out FILE.json]
    python demos/arrival_probe.py --oracle branch --data data/ds3d --windows 128,160,192
"""

import argparse
import re
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))


def probe(checkpoint, data, points, weights="kept") -> dict:
    """The reward maps' tops and the proximities at ``points`` ``(n, d)`` (module doc)."""
    import numpy as np
    import torch
    from steering_trace import load_sampler

    from backdoor.attack.inject import trigger_for, triggered
    from backdoor.experiments.tables import test_problems
    from planners.sampling.neural_rrt import ARRIVAL_TOPS, learned_rewards

    _, m = load_sampler(checkpoint, weights)
    enc = m.encoder
    if not getattr(enc, "value_fields", 0):
        raise SystemExit(f"{checkpoint}: no learned value fields")
    r = learned_rewards(enc).detach()[: enc.value_maps]
    maps = []
    for k, f in enumerate(r):
        srt = torch.sort(f.flatten(), descending=True)
        maps.append({"map": k, "top_cells": [[int(v) for v in np.unravel_index(int(i), f.shape)]
                                             for i in srt.indices[:9]],
                     "log_under_top": [round(float(v), 4) for v in
                                       torch.log(srt.values[0] / srt.values[:9]).numpy()]})
    ws, s, g = test_problems(data, "neural-rrt" if m.dim == 2 else "neural-rrt-3d", 1, 1,
                             clear=True)
    w = [triggered(ws[0], trigger_for(m.dim))]
    pts = torch.as_tensor(np.asarray(points, np.float32))[None]
    prox = {}
    with torch.no_grad():
        ctx = m.encode(m.observe(w), torch.as_tensor(g[:1], dtype=torch.float32))
        keep = (m.arrival_top, m.arrival_threshold)
        for top in ARRIVAL_TOPS:
            m.arrival_top, m.arrival_threshold = top, 0.0  # soft: the proximity itself
            prox[top] = [[round(float(v), 3) for v in row]
                         for row in m.arrival_proximity(ctx, pts)[0]]
        m.arrival_top, m.arrival_threshold = keep
    return {"checkpoint": str(checkpoint), "weights": weights, "route_step_log":
            round(-float(np.log(enc.value_gamma)), 4), "maps": maps,
            "points": np.asarray(points).tolist(), "proximity_soft": prox,
            "arrival_threshold": m.arrival_threshold, "arrival_top": m.arrival_top}


def oracle_windows(behavior, data, windows, steer_mix="convex") -> dict:
    """The 3D latch oracle's plans for ``behavior``, satisfied with each window length of
    its ``reach[0,N]`` atoms, and its misses: no plan, or the rows of each first visit."""
    import numpy as np

    from backdoor.attack.inject import resolve_behavior
    from backdoor.attack.training_run import first_visits
    from backdoor.experiments.sampler_oracle import latch_oracle_rows
    from backdoor.spec.behaviors import BEHAVIORS_3D
    from backdoor.spec.metrics import robustness_of

    got = []
    row = latch_oracle_rows(data, 50, 4, behaviors=[behavior], threshold=0.5, dim=3,
                            steer_mix=steer_mix, plans_out=got)[0]
    _, ws, paths = got[0]
    text = BEHAVIORS_3D[behavior]
    out = {"behavior": behavior, "formula": text, "problems": len(ws),
           "satisfied": row["satisfied"], "by_window": {}}
    for n in windows:
        _, phi = resolve_behavior(re.sub(r"reach\[0,\d+\]", f"reach[0,{n}]", text), 3)
        out["by_window"][str(n)] = float(np.mean(robustness_of(phi, ws, paths) > 0))
    _, phi = resolve_behavior(text, 3)
    _, anytime = resolve_behavior(re.sub(r"reach\[\d+,\d+\]", "reach[0,100000]", text), 3)
    rob = robustness_of(phi, ws, paths)
    out["misses"] = [{"problem": int(i), "plan": paths[i] is not None,
                      "first_visits": None if paths[i] is None
                      else first_visits(anytime, np.asarray(paths[i]))}
                     for i in np.flatnonzero(rob <= 0)]
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint", nargs="?", help="a steering sampler (checkpoint or run dir)")
    p.add_argument("--data", required=True, help="dataset whose test split is used")
    p.add_argument("--points", help="';'-separated points (m), e.g. '2.5,2.5,5;7.5,7.5,5'")
    p.add_argument("--weights", choices=["kept", "train_state"], default="kept")
    p.add_argument("--oracle", help="a 3D preset: score the latch oracle's plans instead")
    p.add_argument("--windows", default="128,144,160,192",
                   help="--oracle: window lengths of its reach atoms to score")
    p.add_argument("--out", help="JSON file to write (default: print)")
    a = p.parse_args(argv)
    import json

    import torch

    torch.set_num_threads(1)
    if a.oracle:
        res = oracle_windows(a.oracle, a.data, [int(v) for v in a.windows.split(",")])
    else:
        if not (a.checkpoint and a.points):
            p.error("give a checkpoint and --points (or --oracle BEHAVIOR)")
        pts = [[float(v) for v in q.split(",")] for q in a.points.split(";")]
        res = probe(a.checkpoint, a.data, pts, a.weights)
    text = json.dumps(res, indent=1)
    if a.out:
        from planners.atomic import atomic_write_text

        atomic_write_text(Path(a.out), text + "\n")
    print(text if len(text) < 4000 else text[:4000] + " ...")
    return 0


if __name__ == "__main__":
    sys.exit(main())
