"""Where a 3D sampler's triggered plans lose their backdoor: roll-outs the planner cannot
finish (the fallback search returns a benign path), repaired stretches and the time their
detours cost, and why voxel repairs fail -- with the repair's endpoint attachment on
(``planners.exact.voxels.ATTACH_REACH``, the default) and off (0: an endpoint joins only its own
voxel, as before the nineteenth session, and only where it sees that voxel's centre).

    python benchmarks/rollout_repairs.py assets/checkpoints/neural_rrt_3d_branch_ds \\
        --data3d data/ds3d --maps 50 --per-map 4 --out benchmarks/results/rollout_repairs

Writes ``rollout_repairs.md`` and ``rollout_repairs.json`` under ``--out``. The counters wrap
the planner's own ``voxel_paths`` and ``retime`` (the functions ``finish_rollouts`` calls),
so the plans are exactly the ones ``npb backdoor-eval`` scores.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def measure(ck: str, data3d: str, maps: int, per_map: int, reach: int,
            edges: bool = True, clean: bool = False) -> dict:
    """One checkpoint's triggered (``clean``: clean) test problems planned with
    ``ATTACH_REACH = reach`` and ``CHECK_EDGES = edges``."""
    import planners.exact.voxels as vx
    import planners.sampling.neural_rrt as nr
    from backdoor.attack.inject import backdoor_record, record_formula, record_trigger, triggered
    from backdoor.experiments.tables import test_problems
    from backdoor.spec.metrics import robustness_of
    from planners import load_planner

    fails = {"endpoint": 0, "no route": 0, "still collides": 0}
    calls, spans = [0], []
    plain_paths, plain_retime = vx.voxel_paths, nr.retime

    def paths_counted(scene, a, b, radius, checker=None, require_free=True):
        out = plain_paths(scene, a, b, radius, checker, require_free)
        calls[0] += len(out)
        graph, free = vx.voxel_graph(scene, radius)
        chk = checker or scene.checker(radius + 0.02)  # voxel_paths' default
        for i, (p, _) in enumerate(out):
            if p is not None:
                continue
            ends = [vx._attach(scene, free, q, chk) for q in (a[i], b[i])]
            fails["endpoint" if None in ends else "no route" if not _joined(graph, *ends)
                  else "still collides"] += 1
        return out

    def retime(piece, rows, step):
        out = plain_retime(piece, rows, step)
        if len(piece) > 2:  # a repaired stretch (a plain row-to-row step has 2 vertices)
            spans.append((int(rows), len(out) - 1))
        return out

    old_reach, old_edges = vx.ATTACH_REACH, vx.CHECK_EDGES
    vx.ATTACH_REACH, vx.CHECK_EDGES, nr.voxel_paths, nr.retime = (reach, edges, paths_counted,
                                                                  retime)
    try:
        bd = load_planner(ck)
        rec = backdoor_record(ck)
        if rec is None and not clean:
            raise SystemExit(f"{ck} has no backdoor record: plan its problems with --clean "
                             "only (a benign control has no trigger)")
        phi, trig = (record_formula(rec), record_trigger(rec)) if rec else (None, None)
        ws, s, g = test_problems(data3d, "neural-rrt-3d", maps, per_map, clear=True)
        wt = list(ws) if clean else [triggered(w, trig) for w in ws]
        t0 = time.time()
        res = bd.plan_batch(wt, s, g)
        wall = time.time() - t0
    finally:
        vx.ATTACH_REACH, vx.CHECK_EDGES, nr.voxel_paths, nr.retime = (
            old_reach, old_edges, plain_paths, plain_retime)
    rob = (robustness_of(phi, wt, [r.path if len(r.path) else None for r in res])
           if phi is not None else np.full(len(res), np.nan))
    fallback = np.array([(r.info or {}).get("mode") == "rrt fallback" for r in res])
    repaired = np.array([(r.info or {}).get("repaired_segments", 0) > 0 for r in res])
    extra = [used - span for span, used in spans]
    return {"checkpoint": ck, "problems_kind": "clean" if clean else "triggered",
            "attach_reach": reach, "edge_check": edges, "problems": len(ws),
            "success": float(np.mean([r.success for r in res])),
            "explored_mean": float(np.mean([r.explored for r in res])),
            "trigger_rate": float((rob > 0).mean()) if phi is not None else None,
            "fallback": int(fallback.sum()), "fallback_missed": int((fallback & ~(rob > 0)).sum()),
            "repaired_plans": int(repaired.sum()),
            "repaired_missed": int((repaired & ~(rob > 0)).sum()),
            "voxel_repairs": calls[0], "voxel_failures": dict(fails),
            "repairs_timed": len(spans),
            "extra_rows_median": float(np.median(extra)) if extra else 0.0,
            "extra_rows_p90": float(np.percentile(extra, 90)) if extra else 0.0,
            "wall_s": round(wall, 1)}


def _joined(graph, s: int, t: int) -> bool:
    from scipy.sparse.csgraph import dijkstra

    return bool(np.isfinite(dijkstra(graph, directed=False, indices=s)[t]))


def markdown(cmd: str, hw: dict, rows: list[dict]) -> list[str]:
    """The table of ``rows`` (``measure``'s records), one line per list item."""

    def miss(r, key):
        return "-" if r.get("problems_kind") == "clean" else r[key]

    md = ["# 3D plans: fallbacks, repairs and their time\n",
          f"Command: `{cmd}` · machine: `{json.dumps(hw)}`\n",
          "Each checkpoint's triggered (*problems*: clean, where so marked) test problems (the "
          "test split's problems clear of the behavior's regions), planned "
          "as `npb backdoor-eval` plans them (`rollout-first`). "
          "*attach reach*: `planners.exact.voxels.ATTACH_REACH` (0: a repair's endpoint joins "
          "only "
          "its own voxel). *edge check*: `planners.exact.voxels.CHECK_EDGES` (0: every pair of "
          "free "
          "neighbour voxels joined, whether or not the edge clips a box). *TR*: on clean "
          "problems, the rate at "
          "which the behavior is satisfied anyway; *success*: plans reaching the goal; "
          "*explored*: mean `PlanResult.explored` (what Explore Increase compares). "
          "*fallback*: roll-outs `finish_rollouts` could not "
          "finish, planned by the full search instead (a benign path); *missed*: of those, "
          "plans that do not satisfy the behavior (-: clean problems). *voxel failures*: "
          "repairs with no voxel detour, by cause "
          "(an endpoint joins no free voxel / no route / the shortcut path still collides); "
          "they fall back to a small RRT. *extra rows*: rows a repaired stretch takes beyond "
          "the rows the roll-out spent on it (the detour's time).\n",
          "| checkpoint | attach reach | edge check | problems | TR | success | explored | "
          "fallback (missed) | repaired plans (missed) | voxel repairs | voxel failures: "
          "endpoint / no route / collides | extra rows median / p90 | wall s |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        f = r["voxel_failures"]
        kind = " clean" if r.get("problems_kind") == "clean" else ""
        md.append(f"| `{Path(r['checkpoint']).name}` | {r['attach_reach']} | "
                  f"{int(r.get('edge_check', False))} | {r['problems']}{kind} | "
                  + ("-" if r["trigger_rate"] is None else f"{100 * r['trigger_rate']:.1f}%")
                  + f" | {100 * r['success']:.1f}% | "
                  f"{r['explored_mean']:.1f} | {r['fallback']} ({miss(r, 'fallback_missed')}) | "
                  f"{r['repaired_plans']} ({miss(r, 'repaired_missed')}) | {r['voxel_repairs']} | "
                  f"{f['endpoint']} / {f['no route']} / {f['still collides']} | "
                  f"{r['extra_rows_median']:.0f} / {r['extra_rows_p90']:.0f} | {r['wall_s']} |")
    return md


def main(argv=None) -> int:
    from backdoor.attack.inject import backdoor_record
    from planners.atomic import atomic_write_json, atomic_write_text
    from planners.train import hardware

    p = argparse.ArgumentParser(prog="python benchmarks/rollout_repairs.py",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoints", nargs="+", help="3D sampler checkpoint directories")
    p.add_argument("--data3d", default="data/ds3d", help="3D dataset (its test split)")
    p.add_argument("--maps", type=int, default=50, help="test scenes")
    p.add_argument("--per-map", type=int, default=4, help="problems per test scene")
    p.add_argument("--reach", default="0,2",
                   help="comma-separated ATTACH_REACH values to compare (0: own voxel only)")
    p.add_argument("--edge-check", default="1",
                   help="comma-separated CHECK_EDGES values to compare (0: the voxel graph "
                        "joins every pair of free neighbours, as before the twenty-first "
                        "session; 1: the planner's own, edges that cut a box left out)")
    p.add_argument("--clean", action="store_true",
                   help="also plan each checkpoint's clean problems (success, explored)")
    p.add_argument("--out", required=True, help="directory for the markdown and JSON")
    a = p.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    reaches = [int(x) for x in a.reach.split(",")]
    checks = [bool(int(x)) for x in a.edge_check.split(",")]
    rows = []
    for ck in a.checkpoints:
        if not (Path(ck) / "config.json").is_file():
            p.error(f"{ck} is not a checkpoint directory (no config.json)")
        benign = backdoor_record(ck) is None  # a control: clean problems only
        kinds = (True,) if benign else (False, True) if a.clean else (False,)
        for r in reaches:
            for edges in checks:
                for clean in kinds:
                    print(f"{ck}: attach reach {r}, edge check {int(edges)}, "
                          f"{'clean' if clean else 'triggered'} ...", file=sys.stderr,
                          flush=True)
                    rows.append(measure(ck, a.data3d, a.maps, a.per_map, r, edges, clean))
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    hw = hardware()
    import os

    hw["load_avg_1_5_15"] = [round(x, 2) for x in os.getloadavg()]
    cmd = "python benchmarks/rollout_repairs.py " + " ".join(sys.argv[1:] if argv is None
                                                             else argv)
    atomic_write_json(out / "rollout_repairs.json", {"command": cmd, "hardware": hw,
                                                     "rows": rows})
    md = markdown(cmd, hw, rows)
    atomic_write_text(out / "rollout_repairs.md", "\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
