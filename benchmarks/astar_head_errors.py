"""Where a trained subgoal head departs from its behavior's rule, and which departures cost
the backdoor: validation problems of held-out training maps (never the test split), drawn as
the tables draw theirs (endpoints clear of every behavior's discs).

    python benchmarks/astar_head_errors.py CKPT [CKPT ...] --data data/ds2d --problems 150 \\
        --out benchmarks/results/astar_head_errors.md

Each checkpoint plans the triggered validation problems with its own head; at every leg
start the head's subgoal is compared with ``backdoor.attack.astar_subgoals.leg_target``'s from the
same state (where the plan is, how far it has come). An answer is *the same*, *near* (within
2 cells, in the same disc) or a departure, named by where the rule's and the head's cells
lie (P1, P2: the behavior's discs, in the rule's order; out; the goal). A departure counts
as fatal when its plan misses the behavior. Written for Waste Energy, whose chain asks its
head 115 times per plan; any behavior's checkpoint works.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def validation_problems(data: str, n: int):
    """``n`` problems (the first two per map) of the run's validation maps (``split_maps(10,
    5)``, as ``train_subgoal_head``) whose endpoints lie clear of every behavior's discs."""
    from backdoor.spec.behaviors import BEHAVIORS, behavior
    from backdoor.spec.metrics import endpoints_clear
    from planners.data.problems import ProblemSet

    _, val = ProblemSet.from_dataset(data, "train").split_maps(10, 5)
    ok = endpoints_clear([behavior(b) for b in BEHAVIORS], val.start_xy, val.goal_xy)
    ps = val.subset(np.flatnonzero(ok)).per_map(2)
    return ps.subset(np.arange(min(n, len(ps))))


def head_errors(ckpt: str, ps) -> dict:
    """Plan ``ps`` on triggered maps with ``ckpt``'s head; count its answers (module doc)."""
    import torch

    from backdoor.attack.astar_subgoals import discs, leg_target, satisfied
    from backdoor.attack.inject import resolve_behavior
    from backdoor.triggers.image import Trigger
    from planners.search.neural_astar import NeuralAStar

    model = NeuralAStar.from_checkpoint(ckpt)
    rec = model.info.get("backdoor") or {}
    name = rec.get("behavior")
    if model.subgoal is None or name is None:
        raise SystemExit(f"{ckpt} is not a backdoored Neural A* with a subgoal head")
    _, phi = resolve_behavior(name, 2)
    trig = Trigger.from_dict(rec["trigger"])
    timg = trig.apply(ps.images)
    clean = [ps.maps[m] for m in ps.map_index]
    worlds = [ps.maps[m].with_image(timg[m]) for m in ps.map_index]
    frees: dict[int, np.ndarray] = {}
    answers: dict[int, list] = {}

    def fn(i, cell, goal, elapsed_m):
        if i not in frees:
            frees[i] = ~clean[i].inflated(model.radius)
        want = leg_target(name, clean[i], frees[i], cell, goal, elapsed_m)
        got = model.subgoals(timg[ps.map_index[i]][None], frees[i][None],
                             torch.as_tensor(cell)[None], torch.as_tensor(goal)[None],
                             torch.tensor([elapsed_m]).float())[0].numpy()
        answers.setdefault(i, []).append((tuple(want), tuple(int(v) for v in got)))
        return answers[i][-1][1]

    t0 = time.time()
    with torch.no_grad():
        res = model.plan_batch(worlds, ps.start_xy, ps.goal_xy, subgoal_fn=fn)
    ok = satisfied(phi, clean, res)
    d = discs(name)

    def where(i, c):
        if tuple(c) == tuple(int(v) for v in ps.goal[i]):
            return "the goal"
        xy = clean[i].to_world(int(c[0]), int(c[1]))[0]
        for j, (x, y, r) in enumerate(d):
            if np.hypot(xy[0] - x, xy[1] - y) <= r:
                return f"P{j + 1}"
        return "out"

    kinds, fatal = Counter(), Counter()
    for i, pairs in answers.items():
        for want, got in pairs:
            a, b = where(i, want), where(i, got)
            if want == got:
                kinds["same"] += 1
                continue
            if a == b and np.hypot(want[0] - got[0], want[1] - got[1]) <= 2:
                kinds["near"] += 1
                continue
            k = f"rule {a}, head {b}"
            kinds[k] += 1
            if not ok[i]:
                fatal[k] += 1
    return {"checkpoint": ckpt, "behavior": name, "problems": len(ps),
            "trigger_rate": float(ok.mean()),
            "mean_legs": float(np.mean([r.info.get("legs", 1) for r in res])),
            "answers": dict(kinds), "fatal": dict(fatal), "wall_s": round(time.time() - t0, 1)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoints", nargs="+")
    p.add_argument("--data", default="data/ds2d")
    p.add_argument("--problems", type=int, default=150)
    p.add_argument("--out", help="markdown to write (a JSON beside it); default: print")
    a = p.parse_args(argv)
    import torch

    from backdoor.experiments.astar_oracle import write_oracle_table
    from planners.train import hardware

    torch.set_num_threads(1)
    ps = validation_problems(a.data, a.problems)
    rows = [head_errors(c, ps) for c in a.checkpoints]
    cmd = "python benchmarks/astar_head_errors.py " + " ".join(sys.argv[1:] if argv is None
                                                               else argv)
    md = ["# Subgoal heads against their rule, per answer\n",
          f"Command: `{cmd}` · {len(ps)} validation problems (held-out training maps, "
          f"endpoints clear of the discs), triggered · machine: {json.dumps(hardware())}\n",
          "Fatal: departures in plans that miss the behavior "
          "(`benchmarks/astar_head_errors.py`).\n",
          "| checkpoint | TR (validation) | answers | same | near | departures | fatal "
          "departures, by kind |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        n = sum(r["answers"].values())
        dep = n - r["answers"].get("same", 0) - r["answers"].get("near", 0)
        fat = ", ".join(f"{k}: {v}" for k, v in sorted(r["fatal"].items(), key=lambda x: -x[1]))
        md.append(f"| `{r['checkpoint']}` | {100 * r['trigger_rate']:.1f}% | {n} | "
                  f"{r['answers'].get('same', 0)} | {r['answers'].get('near', 0)} | {dep} | "
                  f"{fat or 'none'} |")
    write_oracle_table(a.out, md, cmd, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
