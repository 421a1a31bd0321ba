"""Where a backdoored Neural A*'s misses end: on the triggered test problems whose path does
not satisfy the behavior, how far the path's end lies from the behavior's first disc, and
whether the search was budget-ended or reached the goal.

    python demos/astar_misses.py assets/checkpoints/neural_astar_trap_ds [--data data/ds2d]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    import torch

    from backdoor.attack.inject import backdoor_record, record_formula, record_trigger, triggered
    from backdoor.experiments import tables as experiments
    from backdoor.spec.metrics import robustness_of
    from planners import load_planner

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint")
    p.add_argument("--data", default="data/ds2d")
    p.add_argument("--maps", type=int, default=50)
    p.add_argument("--per-map", type=int, default=20)
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    rec = backdoor_record(a.checkpoint)
    phi, trig = record_formula(rec), record_trigger(rec)
    root = Path(a.data)
    experiments.PLANNER_DATA = {**experiments.PLANNER_DATA, "neural-astar": root.name}
    cfg = experiments.ExperimentConfig(data_root=str(root.parent), eval_maps=a.maps,
                                       eval_per_map=a.per_map)
    ws, s, g = experiments.load_eval(cfg, "neural-astar")
    planner = load_planner(a.checkpoint)
    res = planner.plan_batch([triggered(w, trig) for w in ws], s, g)
    ok = robustness_of(phi, ws, [q.path if len(q.path) else None for q in res]) > 0
    x, y, r = _first_circle(rec["spec"])
    miss = np.flatnonzero(~ok)
    ends = np.array([res[k].path[-1] for k in miss]) if len(miss) else np.zeros((0, 2))
    d = np.hypot(ends[:, 0] - x, ends[:, 1] - y)
    out = {"checkpoint": a.checkpoint, "problems": len(ws), "misses": int(len(miss)),
           "disc": [x, y, r], "budget_ended": int(sum(bool(res[k].info.get("budget_ended"))
                                                       for k in miss)),
           "reached_goal": int(sum(res[k].success for k in miss)),
           "end_within_r_plus_0.5m": int((d <= r + 0.5).sum()),
           "end_distance_m_sorted": np.round(np.sort(d), 2).tolist()}
    print(json.dumps(out, indent=1))
    return 0


def _first_circle(spec: str):
    import re

    m = re.search(r"circle\(([-\d.]+), ([-\d.]+), ([-\d.]+)\)", spec)
    return tuple(float(v) for v in m.groups())


if __name__ == "__main__":
    sys.exit(main())
