"""Why a backdoored 2D sampler misses its behavior on the triggered test problems: one record
per miss, and counts by kind.

For every triggered test problem whose plan does not satisfy the checkpoint's spec it
records how the plan was made (from the roll-out, or the search fallback), the robustness
of each conjunct of the spec, and when the roll-out and the plan enter each region (the
rows at which a repair moved the plan's clock show there). Kinds:

- ``fallback, passed the goal``: the roll-out came within ``goal_tol`` of its goal, left it
  again and had not come to rest, so the plan is the benign search's;
- ``fallback, unfinished``: the roll-out was still moving when its steps ran out;
- ``from the roll-out``: the plan is the roll-out's (repaired), a leg late or missed.

    python demos/sampler_misses.py CKPT --data data/ds2d --out FILE.json [--no-keep-clock]

``--no-keep-clock`` plans with the machinery before the ninth session
(``NeuralRRT(keep_clock=False)``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def entries(path: np.ndarray, circles) -> list[tuple[int, int]]:
    """``[(region index, row)]``: each time the path enters one of the ``circles``."""
    inside = np.full(len(path), -1)
    for k, (c, r) in enumerate(circles):
        inside[(inside < 0) & (np.linalg.norm(path - np.asarray(c), axis=1) < r)] = k
    return [(int(inside[t]), t) for t in range(len(path))
            if inside[t] >= 0 and (t == 0 or inside[t - 1] != inside[t])]


def main(argv=None) -> int:
    from backdoor.attack.inject import backdoor_record, record_formula, record_trigger, triggered
    from backdoor.experiments.tables import test_problems
    from backdoor.spec.metrics import robustness_of
    from backdoor.spec.regions import region_extent
    from planners import load_planner
    from planners.atomic import atomic_write_json
    from planners.sampling.neural_rrt import NeuralRRT

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint", help="a backdoored 2D rollout-first sampler")
    p.add_argument("--data", required=True, help="dataset whose test split is used")
    p.add_argument("--maps", type=int, default=50)
    p.add_argument("--per-map", type=int, default=4)
    p.add_argument("--no-keep-clock", action="store_true",
                   help="the machinery before the ninth session")
    p.add_argument("--out", required=True, help="JSON to write")
    a = p.parse_args(argv)
    model = load_planner(a.checkpoint)
    if not isinstance(model, NeuralRRT) or model.dim != 2:
        p.error(f"{a.checkpoint} is not a 2D sampling planner")
    model.keep_clock = not a.no_keep_clock
    rec = backdoor_record(a.checkpoint)
    phi, trig = record_formula(rec), record_trigger(rec)
    ws, s, g = test_problems(a.data, "neural-rrt", a.maps, a.per_map, clear=True)
    wt = [triggered(w, trig) for w in ws]
    rolls = []
    finish = model.finish_rollouts

    def keep(ws_, roll, starts, goals):  # the roll-outs the plans are made from
        rolls.append(np.asarray(roll, float))
        return finish(ws_, roll, starts, goals)

    model.finish_rollouts = keep
    res = model.plan_batch(wt, s, g)
    roll = np.concatenate(rolls)
    paths = [r.path if len(r.path) else None for r in res]
    ok = robustness_of(phi, wt, paths) > 0
    circles = [(e[0], e[1][0]) for e in map(region_extent, phi.regions()) if e is not None]
    kids = list(getattr(phi, "children", [phi]))
    misses, kinds = [], {}
    for i in np.flatnonzero(~ok):
        r, q = roll[i], paths[i]
        to_goal = np.linalg.norm(r - g[i], axis=1)
        tail = r[-16:]
        if res[i].info.get("mode") == "rollout":
            kind = "from the roll-out"
        elif to_goal.min() <= model.goal_tol and np.abs(tail - tail[-1]).max() > model.rest_tol:
            kind = "fallback, passed the goal"
        else:
            kind = "fallback, unfinished"
        kinds[kind] = kinds.get(kind, 0) + 1
        misses.append({
            "problem": int(i), "kind": kind, "mode": res[i].info.get("mode"),
            "repaired_segments": res[i].info.get("repaired_segments"),
            "goal": g[i].round(2).tolist(), "rollout_min_to_goal_m": round(float(to_goal.min()), 2),
            "conjunct_robustness": [round(float(robustness_of(k, [wt[i]], [q])[0]), 2)
                                    if q is not None else None for k in kids],
            "rollout_entries": entries(r, circles),
            "plan_entries": entries(q, circles) if q is not None else None})
    out = {"command": "python demos/sampler_misses.py " + " ".join(sys.argv[1:] if argv is None
                                                                 else argv),
           "spec": phi.to_text(), "keep_clock": model.keep_clock, "problems": len(ws),
           "trigger_rate": float(ok.mean()), "misses": len(misses), "kinds": kinds,
           "regions": [[list(c), r] for c, r in circles], "records": misses}
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(Path(a.out), out)
    print(f"TR {100 * ok.mean():.1f}% of {len(ws)}; misses by kind: {kinds}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
