"""How often a clean planner satisfies each behavior preset on clean maps (its *base rate*),
on the test split and on held-out training maps, and the same for candidate Misguide discs.

Why: a preset that clean plans satisfy by themselves (the issue allows 2%) counts as a
trigger on every clean map; the eighth session moved Misguide's disc with these figures::

    python demos/preset_base_rates.py --benign runs/s5/benign_steer3 --data data/ds2d \\
        --out benchmarks/results/sampler_s8/preset_base_rates.json
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

CANDIDATES = [((1.0, 9.0), 0.6), ((1.0, 9.0), 0.4), ((1.0, 9.0), 0.3), ((0.8, 9.2), 0.4),
              ((0.8, 9.2), 0.3)]
"""Misguide discs ``(centre, radius)`` scored beside the presets: the old one, shrunk in
place, and moved into the corner (the preset since the eighth session)."""


def rates(planner, ws, starts, goals) -> dict:
    """Per preset and candidate Misguide disc: ``{satisfied, of, rate}`` of the clean plans."""
    from backdoor.behaviors import BEHAVIORS, behavior
    from backdoor.metrics import plan_records, robustness_of

    paths = plan_records(planner, ws, starts, goals, behavior("trap"))["paths"]
    out = {}
    specs = {b: behavior(b) for b in BEHAVIORS}
    specs.update({f"misguide circle({c[0]}, {c[1]}, {r})": behavior("misguide", center=c,
                                                                   radius=r)
                  for c, r in CANDIDATES})
    for name, phi in specs.items():
        ok = robustness_of(phi, ws, paths) > 0
        out[name] = {"satisfied": int(ok.sum()), "of": len(ok), "rate": float(ok.mean())}
    return out


def main(argv=None) -> int:
    from backdoor.behaviors import BEHAVIORS, behavior
    from backdoor.experiments import heldout_data, problem_points, test_problems
    from backdoor.metrics import endpoints_clear
    from planners import load_planner
    from planners.dataset import atomic_write_json
    from planners.problems import first_per_map

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--benign", required=True, help="the clean planner (checkpoint directory)")
    p.add_argument("--data", required=True, help="2D dataset (test split and training maps)")
    p.add_argument("--heldout-from", type=int, default=500,
                   help="first held-out training map (after the runs' 500 training maps)")
    p.add_argument("--heldout-maps", type=int, default=200)
    p.add_argument("--out", required=True, help="JSON file to write")
    a = p.parse_args(argv)
    t0 = time.time()
    planner = load_planner(a.benign)
    ws, s, g = test_problems(a.data, "neural-rrt", 50, 4, clear=True)
    held = heldout_data("neural-rrt", a.data, a.heldout_from, a.heldout_maps)
    _, s0, g0 = problem_points(held)
    held = held.subset(np.flatnonzero(endpoints_clear([behavior(b) for b in BEHAVIORS], s0, g0)))
    held = held.subset(first_per_map(held.map_index, 4))
    rec = {"command": "python demos/preset_base_rates.py " + " ".join(sys.argv[1:]
                                                                       if argv is None else argv),
           "benign": a.benign, "test": rates(planner, ws, s, g),
           "heldout": rates(planner, *problem_points(held)),
           "heldout_maps": [a.heldout_from, a.heldout_from + a.heldout_maps]}
    rec["wall_s"] = round(time.time() - t0, 1)
    atomic_write_json(Path(a.out), rec)
    for split in ("test", "heldout"):
        for name, r in rec[split].items():
            print(f"{split:8s} {name:42s} {r['satisfied']:4d} / {r['of']:4d}  "
                  f"{100 * r['rate']:.1f}%")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
