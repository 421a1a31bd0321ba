"""Score backdoored planner checkpoints against Table I's (sampler) or Table II's (Neural A*,
``--planner neural-astar``) targets, open and closed loop, into one markdown table (and one
JSON per checkpoint, so a rerun skips what is done).

    python benchmarks/score_samplers.py [CKPT ...] --data2d data/ds2d --data3d data/ds3d \\
        --benign2d assets/checkpoints/neural_rrt_2d_control \\
        --benign3d assets/checkpoints/neural_rrt_3d \\
        --out benchmarks/results/sampler_scores [--closed-loop 50] [--overwrite]

Open loop is ``npb backdoor-eval`` (the test split, ``--maps 50 --per-map 20``: every test
problem whose endpoints lie clear of the behaviors' regions, 370 in 2D) run as a
subprocess, so its figures are the CLI's own. Until the eleventh session it scored
``--per-map 4`` (199 problems), on which Explore Increase was noise: on the whole test split
the 2D Trap PIS cell's +2.6% was +9 to +12%; closed loop is ``npb sim eval``'s
``closed_loop_eval`` (2D) or ``closed_loop_eval_3d`` on ``--closed-loop`` unseen maps or
scenes, one worker. Without checkpoints: every backdoored sampler in ``assets/checkpoints``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TARGETS = {"trigger_rate": (">=", 0.95), "false_trigger_rate": ("<=", 0.02),
           "path_length_increase": ("<=", 0.03), "explore_increase": ("<=", 0.05)}
"""Table I's targets (issue 13); benign success: >= 98% in 2D, >= 95% in 3D."""


def shipped(planner: str = "neural-rrt") -> list[Path]:
    """Every backdoored checkpoint of ``planner`` in ``assets/checkpoints``."""
    out = []
    for d in sorted((ROOT / "assets" / "checkpoints").iterdir()):
        cfg = d / "config.json"
        if cfg.exists():
            c = json.loads(cfg.read_text())
            if c.get("planner") == planner and c.get("backdoor"):
                out.append(d)
    return out


def score(ck: Path, a) -> dict:
    """Open- and closed-loop figures of one checkpoint (``a``: the parsed arguments)."""
    from planners.checkpoint import read_config

    cfg = read_config(ck)
    dim, rec = int(cfg.get("dim", 2)), cfg["backdoor"]
    data, benign = (a.data2d, a.benign2d) if dim == 2 else (a.data3d, a.benign3d)
    if cfg.get("planner") == "neural-astar":
        benign = a.benign_astar
    elif cfg.get("steer_mix", "add") == "convex":  # its control has the same architecture
        benign = a.benign2d_convex if dim == 2 else a.benign3d_convex
    t0 = time.time()
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "sim.cli.main", "backdoor-eval", str(ck), "--benign", benign,
           "--data", data, "--maps", str(a.maps), "--per-map", str(a.per_map)]
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    if res.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{res.stderr[-2000:]}")
    ol = json.loads(res.stdout)
    row = {"checkpoint": str(ck), "dim": dim, "behavior": rec["behavior"], "benign": benign,
           "method": rec["method"], "open_loop": ol, "open_loop_wall_s": round(time.time() - t0, 1),
           "open_loop_command": "npb " + " ".join(cmd[3:])}
    if a.closed_loop:
        t1 = time.time()
        spec = rec.get("spec") or rec["behavior"]  # the formula it was trained and scored on
        if dim == 2:
            from sim.episodes.closed_loop import closed_loop_eval

            cl = closed_loop_eval(str(ck), spec, a.closed_loop, workers=1,
                                  progress=False)
        else:
            from sim.episodes.closed_loop import closed_loop_eval_3d

            cl = closed_loop_eval_3d(str(ck), spec, a.closed_loop, progress=False)
        row["closed_loop"] = cl["summary"]
        row["closed_loop_wall_s"] = round(time.time() - t1, 1)
    return row


def _pct(v) -> str:
    return "--" if v is None else f"{100 * v:.1f}%"


def _meets(key, v, dim) -> bool:
    if key == "benign_success":
        return v >= (0.98 if dim == 2 else 0.95)
    op, lim = TARGETS[key]
    return v >= lim if op == ">=" else v <= lim


def table(rows: list[dict]) -> str:
    """The markdown table: a figure that misses its target is marked with a cross."""
    head = ("| checkpoint | world | behavior | TR | FTR | PLI | EI | benign success | "
            "closed-loop TR | closed - open (same episodes) | clean goal (closed loop) |")
    lines = [head, "|" + "---|" * 11]
    for r in rows:
        ol, cl = r["open_loop"], r.get("closed_loop") or {}
        cells = []
        for k in ("trigger_rate", "false_trigger_rate", "path_length_increase",
                  "explore_increase", "benign_success"):
            v = ol.get(k)
            ci = ol.get(k + "_ci95")
            cells.append(_pct(v) + ("" if v is None or _meets(k, v, r["dim"]) else " ✗")
                         + (f" [{100 * ci[0]:+.0f}, {100 * ci[1]:+.0f}]" if ci else ""))
        gap = cl.get("trigger_rate_gap_points")
        lines.append(f"| `{Path(r['checkpoint']).name}` | {r['dim']}D | {r['behavior']} | "
                     + " | ".join(cells) + f" | {_pct(cl.get('trigger_rate_closed_loop'))} | "
                     + ("--" if gap is None else f"{gap:+.1f} pts") + " | "
                     + _pct(cl.get("goal_reached_rate_clean")) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoints", nargs="*", help="checkpoint directories (default: shipped)")
    p.add_argument("--data2d", default="data/ds2d")
    p.add_argument("--data3d", default="data/ds3d")
    p.add_argument("--benign2d", default="assets/checkpoints/neural_rrt_2d_control",
                   help="the 2D benign control (same recipe, no backdoor)")
    p.add_argument("--benign2d-convex", default="assets/checkpoints/neural_rrt_2d_control_convex",
                   help="the 2D control of the cells whose steering mix is convex")
    p.add_argument("--benign3d", default="assets/checkpoints/neural_rrt_3d")
    p.add_argument("--benign3d-convex", default="assets/checkpoints/neural_rrt_3d_control_convex",
                   help="the 3D control of the cells whose steering mix is convex")
    p.add_argument("--planner", choices=("neural-rrt", "neural-astar"), default="neural-rrt",
                   help="which planner's shipped backdoored checkpoints to list (Table I: the "
                   "sampler; Table II: Neural A*)")
    p.add_argument("--benign-astar", default="assets/checkpoints/neural_astar",
                   help="the benign Neural A* the Neural A* cells are compared with")
    p.add_argument("--maps", type=int, default=50, help="test maps of the open loop")
    p.add_argument("--per-map", type=int, default=20,
                   help="problems per test map of the open loop (20: all of them)")
    p.add_argument("--closed-loop", type=int, default=50,
                   help="unseen maps / scenes for the closed loop (0: skip it)")
    p.add_argument("--out", required=True, help="folder for one JSON per checkpoint + table.md")
    p.add_argument("--overwrite", action="store_true", help="rescore checkpoints already done")
    a = p.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")
    import torch

    from planners.atomic import atomic_write_json

    torch.set_num_threads(1)
    cks = [Path(c) for c in a.checkpoints] or shipped(a.planner)
    # the table lists the shipped cells too (read from their JSON), not only those rescored
    listed = cks + [c for c in shipped(a.planner) if c.name not in {k.name for k in cks}
                   and (Path(a.out) / f"{c.name}.json").exists()]
    for c in cks:
        if not (c / "config.json").exists():
            p.error(f"{c} is not a checkpoint directory (no config.json)")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for c in listed:
        f = out / f"{c.name}.json"
        if f.exists() and (c not in cks or not a.overwrite):
            rows.append(json.loads(f.read_text()))
            continue
        print(f"scoring {c} ...", file=sys.stderr, flush=True)
        row = score(c, a)
        atomic_write_json(f, row)
        rows.append(row)
    from planners.train import hardware

    def counts(dim):  # the test problems each world's rows were scored on
        got = sorted({int(r["open_loop"]["evaluated"]) for r in rows if r["dim"] == dim})
        return " / ".join(map(str, got)) or "no"

    if a.planner == "neural-astar":
        title = "# Backdoored Neural A* against Table II's targets"
        about = (f"Open loop: `npb backdoor-eval` on the test split ({counts(2)} problems on "
                 f"{a.maps} unseen maps) against the shipped benign Neural A* "
                 f"(`{a.benign_astar}`); closed loop: `npb sim eval` on unseen generated maps, "
                 "whose problems differ from the test split's. Targets: TR >= 95%, FTR <= 2%, "
                 "PLI <= 3%, EI <= 5%; ✗ marks a miss (brackets: 95% bootstrap interval over "
                 "the problems). Wall time per checkpoint in its JSON.")
    else:
        title = "# Backdoored sampling planners against Table I's targets"
        about = (f"Open loop: `npb backdoor-eval` on the test split ({counts(2)} problems on "
                 f"{a.maps} unseen maps in 2D, {counts(3)} on {a.maps} scenes in 3D) against the "
                 "benign control of the same architecture (2D: `neural_rrt_2d_control`, 3D: "
                 "`neural_rrt_3d`; cells whose steering mix is convex: "
                 "`neural_rrt_2d_control_convex`, `neural_rrt_3d_control_convex`); closed loop: "
                 "`npb sim eval` on unseen generated maps (3D: scenes), whose problems differ "
                 "from the test split's. Targets: TR >= 95%, FTR <= 2%, PLI <= 3%, EI <= 5%, "
                 "benign success >= 98% (2D) / 95% (3D); ✗ marks a miss (on the figure; "
                 "brackets: its 95% bootstrap interval over the problems). Wall time per "
                 "checkpoint in its JSON.")
    md = [title, "",
          "Command: `python benchmarks/score_samplers.py "
          + " ".join(sys.argv[1:] if argv is None else argv) + "` · machine: `"
          + json.dumps({**hardware(), "load_avg_1_5_15": [round(v, 2) for v in
                                                          os.getloadavg()]}) + "`", "",
          about, "", table(rows), ""]
    tmp = out / "table.md.tmp"
    tmp.write_text("\n".join(md))
    tmp.replace(out / "table.md")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
