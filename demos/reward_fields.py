"""What a steering sampler's learned targets are: per learned field, where its reward map
peaks and how far above the map's median, and the reward gate on clean and triggered test
maps (the gate is meant to switch the target on with the trigger).

    python demos/reward_fields.py CKPT [CKPT ...] --data data/ds2d [--out FILE.json]
"""

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def fields(ck, data, problems: int = 20) -> dict:
    import numpy as np
    import torch

    from backdoor.attack.inject import trigger_for, triggered
    from planners import load_planner
    from planners.sampling.rrt_train import DemoSet

    m = load_planner(ck).eval()
    enc = m.encoder
    if not getattr(enc, "value_fields", 0):
        raise SystemExit(f"{ck}: no learned value fields")
    r = torch.nn.functional.softplus(enc.reward_gain * enc.reward).detach()
    cell = enc.extent / r.shape[-1]
    out = {"checkpoint": str(ck), "fields": []}
    for k in range(len(r)):
        row, col = np.unravel_index(int(r[k].argmax()), r[k].shape)
        out["fields"].append({"peak": float(r[k].max()), "median": float(r[k].median()),
                              "peak_xy_m": [(col + 0.5) * cell, enc.extent - (row + 0.5) * cell]})
    test = DemoSet.from_dataset(data, "test", limit_maps=problems, exact_only=True)
    idx = np.linspace(0, len(test) - 1, problems).astype(int)
    clean = [test.worlds[int(test.map_index[i])] for i in idx]
    trig = trigger_for(2)
    with torch.no_grad():
        for name, ws in (("clean", clean), ("triggered", [triggered(w, trig) for w in clean])):
            g = torch.sigmoid(enc.reward_gate(m.encode(ws, test.goals[idx])[0]))
            out[f"gate_{name}"] = {"min": g.min(0).values.tolist(), "max": g.max(0).values.tolist()}
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoints", nargs="+")
    p.add_argument("--data", required=True, help="dataset whose test maps are used")
    p.add_argument("--out", help="JSON file to write (default: print)")
    a = p.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    res = [fields(ck, a.data) for ck in a.checkpoints]
    text = json.dumps(res, indent=1)
    if a.out:
        from planners.atomic import atomic_write_text

        atomic_write_text(Path(a.out), text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
