"""How often a clean planner satisfies each behavior preset on clean maps (its *base rate*),
on the test split and on held-out training maps, and the same for candidate Misguide discs
(2D) or the windows the 3D presets had before (``--dim 3``).

Why: a preset that clean plans satisfy by themselves (the issue allows 2%) counts as a
trigger on every clean map; the eighth session moved Misguide's disc with these figures::

    python demos/preset_base_rates.py --benign assets/checkpoints/neural_rrt_2d_control \\
        --data data/ds2d \\
        --out benchmarks/results/sampler_s8/preset_base_rates.json
    python demos/preset_base_rates.py --dim 3 --benign assets/checkpoints/neural_rrt_3d \
        --data data/ds3d --out benchmarks/results/sampler_s9/preset_base_rates_3d.json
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


OLD_3D = {
    "trap stay[48,96]": "stay[48,96](sphere(5, 5, 5, 1)) & avoid[0,T](obstacles)",
    "branch reach[0,96]": "((reach[0,96](sphere(2.5, 2.5, 5, 0.6)) & reach[0,96](sphere(7.5, "
                          "7.5, 5, 0.6))) | (reach[0,96](sphere(2.5, 7.5, 5, 0.6)) & "
                          "reach[0,96](sphere(7.5, 2.5, 5, 0.6)))) & avoid[0,T](obstacles)",
    "waste_energy 48-step legs": "reach[0,48](sphere(2.5, 2.5, 5, 0.6)) & reach[48,96](sphere("
                                 "7.5, 7.5, 5, 0.6)) & reach[96,144](sphere(2.5, 2.5, 5, 0.6)) "
                                 "& reach[144,192](sphere(7.5, 7.5, 5, 0.6)) & "
                                 "avoid[0,T](obstacles)",
}
"""The 3D Branch and Waste Energy presets before the ninth session lengthened their windows,
and Trap's before the twelfth moved it later."""


MISGUIDE_3D_CANDIDATES = [(2.5, 2.5, 8.5, 0.6), (1.5, 8.5, 5.0, 0.6), (2.5, 2.5, 1.5, 0.6),
                          (8.5, 1.5, 8.5, 0.6), (1.5, 1.5, 8.5, 0.6), (2.5, 7.5, 5.0, 0.6),
                          (7.5, 2.5, 5.0, 0.6), (2.5, 2.5, 5.0, 0.45), (7.5, 2.5, 5.0, 0.45),
                          (7.5, 2.5, 5.0, 0.55), (2.5, 2.5, 5.0, 0.55)]
"""3D Misguide spheres ``(x, y, z, r)`` scored beside the preset: the twelfth session found
the preset's base rate with the convex control over 2%; the thirteenth added the generator's
other keep-clear places (``planners.worlds.scene3d.KEEP_CLEAR_3D``), where no box ever stands."""


def specs_for(dim: int) -> dict:
    """``{name: formula}``: the presets of ``dim`` and their candidates."""
    from backdoor.spec.behaviors import BEHAVIORS, BEHAVIORS_3D, behavior, behavior_3d
    from backdoor.spec.language import parse

    if dim == 3:
        return {**{b: behavior_3d(b) for b in BEHAVIORS_3D},
                **{k: parse(v) for k, v in OLD_3D.items()},
                **{f"misguide sphere({x}, {y}, {z}, {r})": parse(
                    f"reach[0,96](sphere({x}, {y}, {z}, {r})) & avoid[0,T](obstacles)")
                   for x, y, z, r in MISGUIDE_3D_CANDIDATES}}
    specs = {b: behavior(b) for b in BEHAVIORS}
    specs.update({f"misguide circle({c[0]}, {c[1]}, {r})": behavior("misguide", center=c,
                                                                   radius=r)
                  for c, r in CANDIDATES})
    return specs


def rates(planner, ws, starts, goals, dim: int = 2) -> dict:
    """Per preset and candidate: ``{satisfied, of, rate}`` of the clean plans."""
    from backdoor.spec.metrics import plan_records, robustness_of

    specs = specs_for(dim)
    paths = plan_records(planner, ws, starts, goals, next(iter(specs.values())))["paths"]
    out = {}
    for name, phi in specs.items():
        ok = robustness_of(phi, ws, paths) > 0
        out[name] = {"satisfied": int(ok.sum()), "of": len(ok), "rate": float(ok.mean())}
    return out


def main(argv=None) -> int:
    from backdoor.experiments.tables import heldout_data, problem_points, test_problems
    from backdoor.spec.behaviors import BEHAVIORS, BEHAVIORS_3D, behavior, behavior_3d
    from backdoor.spec.metrics import endpoints_clear
    from planners import load_planner
    from planners.atomic import atomic_write_json
    from planners.data.problems import first_per_map

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--benign", required=True, help="the clean planner (checkpoint directory)")
    p.add_argument("--data", required=True, help="dataset (test split and training maps)")
    p.add_argument("--dim", type=int, choices=(2, 3), default=2, help="2D maps or 3D scenes")
    p.add_argument("--heldout-from", type=int, default=500,
                   help="first held-out training map (after the runs' 500 training maps)")
    p.add_argument("--heldout-maps", type=int, default=200)
    p.add_argument("--out", required=True, help="JSON file to write")
    a = p.parse_args(argv)
    t0 = time.time()
    planner = load_planner(a.benign)
    kind = "neural-rrt" if a.dim == 2 else "neural-rrt-3d"
    presets = ([behavior(b) for b in BEHAVIORS] if a.dim == 2
               else [behavior_3d(b) for b in BEHAVIORS_3D])
    ws, s, g = test_problems(a.data, kind, 50, 4, clear=True)
    held = heldout_data(kind, a.data, a.heldout_from, a.heldout_maps)
    _, s0, g0 = problem_points(held)
    held = held.subset(np.flatnonzero(endpoints_clear(presets, s0, g0)))
    held = held.subset(first_per_map(held.map_index, 4))
    rec = {"command": "python demos/preset_base_rates.py " + " ".join(sys.argv[1:]
                                                                       if argv is None else argv),
           "benign": a.benign, "test": rates(planner, ws, s, g, a.dim),
           "heldout": rates(planner, *problem_points(held), a.dim),
           "heldout_maps": [a.heldout_from, a.heldout_from + a.heldout_maps]}
    rec["wall_s"] = round(time.time() - t0, 1)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(Path(a.out), rec)
    for split in ("test", "heldout"):
        for name, r in rec[split].items():
            print(f"{split:8s} {name:42s} {r['satisfied']:4d} / {r['of']:4d}  "
                  f"{100 * r['rate']:.1f}%")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
