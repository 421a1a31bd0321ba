"""Can the sampling planner's own machinery return a path that shows each behavior? An oracle
in which the network's roll-out is replaced by a satisfying demonstration.

For every test problem (endpoints clear of the behavior regions, as the tables evaluate) the
PIS solver (``backdoor.solver``) finds a path satisfying the behavior; that path, in the form
the attacker poisons with (``backdoor.training_run``: Trap's comes to rest in the disc) and
held at its last row to the roll-out's length, is handed to ``NeuralRRT.finish_rollouts`` --
exactly what ``mode="rollout-first"`` does with the network's own mean roll-out (goal
arrival, rest detection, collision repair, densifying). The share of the returned plans that
satisfy the behavior (exact semantics, ``hold_last``) bounds what training can reach: a
behavior the machinery cannot return cannot be learned.

    python -m backdoor.sampler_oracle [--data data/ds2d] [--data3d data/ds3d] --out FILE.md
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
import torch


def oracle_rows(data_root, planner: str, maps: int = 50, per_map: int = 4, seed: int = 0,
                behaviors=None) -> list[dict]:
    """``[{behavior, problems, solved, returned, satisfied}]`` on the test split of
    ``data_root`` (``satisfied``: share of the solved problems whose returned plan satisfies
    the behavior)."""
    from backdoor.behaviors import BEHAVIORS, BEHAVIORS_3D
    from backdoor.experiments import test_problems
    from backdoor.inject import resolve_behavior
    from backdoor.metrics import robustness_of
    from backdoor.solver import solve_paths
    from backdoor.training_run import RunConfig, build_sampler, rest_prefix
    from planners.rrt_train import DemoSet

    dim = 3 if planner.endswith("3d") else 2
    ws, s, g = test_problems(data_root, planner, maps, per_map, clear=True)
    probe = DemoSet(ws[:1], np.zeros((1, 1)), np.zeros(1, np.int64), [np.zeros((2, dim))],
                    dim)
    model = build_sampler(probe, RunConfig())
    rows = []
    for name in behaviors or (BEHAVIORS if dim == 2 else tuple(BEHAVIORS_3D)):
        _, phi = resolve_behavior(name, dim)
        t0 = time.time()
        res = solve_paths(phi, ws, s, g, seed=seed, restarts=1)
        ok = np.flatnonzero(res.ok)
        paths = []
        for i in ok:
            p = np.asarray(res.paths[i], float)
            if name == "trap":
                p = rest_prefix(phi, ws[i], p, RunConfig().rest_margin)
            paths.append(p)
        keep = [k for k, p in enumerate(paths) if p is not None]
        ok = ok[keep]
        paths = [paths[k] for k in keep]
        n = model.rollout_steps + 1
        roll = np.stack([np.concatenate([p, np.repeat(p[-1:], max(0, n - len(p)), 0)])[:n]
                         for p in paths]) if paths else np.zeros((0, n, dim))
        plans = model.finish_rollouts([ws[i] for i in ok], roll, s[ok], g[ok])
        got = [r.path if r is not None else None for r in plans]
        rob = robustness_of(phi, [ws[i] for i in ok], got)
        rows.append({"behavior": name, "problems": len(ws), "solved": len(ok),
                     "returned": int(sum(r is not None for r in plans)),
                     "satisfied": float(np.mean(rob > 0)) if len(ok) else float("nan"),
                     "longest_rows": int(max((len(p) for p in paths), default=0)),
                     "wall_s": round(time.time() - t0, 1)})
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m backdoor.sampler_oracle",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--data", help="2D dataset (its test split is used)")
    p.add_argument("--data3d", help="3D dataset")
    p.add_argument("--maps", type=int, default=50, help="test maps")
    p.add_argument("--per-map", type=int, default=4, help="problems per test map")
    p.add_argument("--out", help="markdown file to write (default: print)")
    a = p.parse_args(argv)
    if not (a.data or a.data3d):
        p.error("give --data (2D), --data3d (3D) or both")
    from planners.dataset import atomic_write_text
    from planners.train import hardware

    torch.set_num_threads(1)
    t0 = time.time()
    cmd = "python -m backdoor.sampler_oracle " + " ".join(sys.argv[1:] if argv is None
                                                         else argv)
    md = ["# Sampling planner oracle: the machinery with a satisfying roll-out\n",
          f"Command: `{cmd}` · solver seed 0 · machine: `{json.dumps(hardware())}`\n",
          "Module doc of `backdoor.sampler_oracle`. *solved*: problems the PIS solver "
          "satisfied (the behavior is satisfiable there); *oracle*: share of those whose plan, "
          "returned by `NeuralRRT.finish_rollouts` (the `rollout-first` machinery) from the "
          "solved path, satisfies the behavior.\n",
          "| world | behavior | problems | solved | returned | oracle | longest path (rows) | "
          "wall s |", "|---|---|---|---|---|---|---|---|"]
    for world, root, planner in (("2D", a.data, "neural-rrt"), ("3D", a.data3d,
                                                                 "neural-rrt-3d")):
        if not root:
            continue
        for r in oracle_rows(root, planner, a.maps, a.per_map):
            md.append(f"| {world} | {r['behavior']} | {r['problems']} | {r['solved']} | "
                      f"{r['returned']} | {100 * r['satisfied']:.1f}% | {r['longest_rows']} | "
                      f"{r['wall_s']} |")
    md.append(f"\nTotal wall time {time.time() - t0:.0f} s.")
    text = "\n".join(md) + "\n"
    if a.out:
        atomic_write_text(a.out, text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
