"""The paper's scale, estimated from costs measured here (issue 18).

Three inputs, each measured, never assumed:

1. **Dataset generation** per world: one shard generated in this process at two sizes
   (``--maps`` maps with ``--paths-small`` and ``--paths-large`` paths per map), fitted as
   ``core_s = a * maps + b * paths`` (a: the map and its roadmap, b: one expert path), and
   the compressed bytes one path takes in a shard.
2. **Training** per path and epoch, read from the committed checkpoints' own records
   (``history.json``: seconds per epoch; ``config.json``: training paths), for the benign
   planners and for every shipped backdoored cell's last stage.
3. **Defense units**: the committed ``benchmarks/results/defense_units/*.json`` wall times.

From them: the paper's 10,000 maps x 10,000 paths per world (100M pairs), one training
epoch over them, and the Tables I-V grid (``backdoor.experiments.tables.table_cells``,
``backdoor.defense.tables.table_units``), in core-hours and in wall time on N nodes of k
cores. GPU figures are a formula only: no GPU was measured here (the ``device`` tool lent
none), so the speed-up S of one GPU over one core is left a symbol.

    python benchmarks/paper_scale.py --out benchmarks/results/paper_scale
"""

from __future__ import annotations

import argparse
import io
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from backdoor.defense.tables import table_units  # noqa: E402
from backdoor.experiments.tables import table_cells  # noqa: E402
from planners.data.dataset import (  # noqa: E402
    DatasetConfig,
    atomic_write_json,
    atomic_write_text,
    generate_shard,
)
from sim.bench.throughput import machine  # noqa: E402

PAPER_MAPS = 10_000
PAPER_PATHS_PER_MAP = 10_000
BENIGN = {"neural-rrt": "neural_rrt_2d", "neural-rrt-3d": "neural_rrt_3d",
          "neural-astar": "neural_astar"}
NODES = (1, 8, 64)
CORES_PER_NODE = 16


def time_shard(world: str, maps: int, paths_per_map: int, seed: int,
               repeats: int = 3) -> tuple[float, int, int]:
    """Seconds (the least of ``repeats``: the run least slowed by other processes), paths
    and compressed bytes of one generated shard."""
    cfg = DatasetConfig(seed=seed, n_maps=maps, paths_per_map=paths_per_map,
                        maps_per_shard=maps, world=world)
    seconds = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        arrays = generate_shard(cfg, 0)
        seconds = min(seconds, time.perf_counter() - t)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return seconds, len(arrays["start"]), buf.tell()


def dataset_costs(maps: int, small: int, large: int, seed: int, repeats: int) -> dict:
    out = {}
    for world in ("map2d", "scene3d"):
        (t1, p1, b1), (t2, p2, b2) = (time_shard(world, maps, n, seed, repeats)
                                      for n in (small, large))
        b = (t2 - t1) / max(p2 - p1, 1)  # seconds per path
        a = max(t1 - b * p1, 0.0) / maps  # seconds per map and roadmap
        out[world] = {"measured": [{"maps": maps, "paths": p1, "seconds": round(t1, 3)},
                                   {"maps": maps, "paths": p2, "seconds": round(t2, 3)}],
                      "s_per_map": a, "s_per_path": b,
                      "bytes_per_path": (b2 - b1) / max(p2 - p1, 1)}
    return out


def checkpoint_cost(name: str) -> dict | None:
    """Core-seconds per training path and epoch of a committed checkpoint's (last) stage."""
    d = ROOT / "assets" / "checkpoints" / name
    if not (d / "history.json").is_file():
        return None
    hist = json.loads((d / "history.json").read_text())["history"]
    info = json.loads((d / "config.json").read_text()).get("info", {})
    paths = info.get("train_paths") or info.get("train_problems")
    secs = [e["train_seconds"] for e in hist if "train_seconds" in e]
    if not paths or not secs:
        return None
    return {"checkpoint": name, "epochs": len(secs), "train_paths": paths,
            "seconds": round(sum(secs), 1), "s_per_path_epoch": sum(secs) / len(secs) / paths}


def training_costs() -> dict:
    benign = {p: checkpoint_cost(n) for p, n in BENIGN.items()}
    cells = {}
    for c in table_cells(("I", "II")):
        name = {"neural-rrt": "neural_rrt_2d", "neural-rrt-3d": "neural_rrt_3d",
                "neural-astar": "neural_astar"}[c.planner] + f"_{c.behavior}_{c.method}"
        cost = checkpoint_cost(name)
        if cost:
            cells.setdefault(c.planner, []).append(cost)
    return {"benign": benign, "cells": cells}


def defense_costs() -> dict:
    walls = {}
    for f in sorted((ROOT / "benchmarks" / "results" / "defense_units").glob("*.json")):
        d = json.loads(f.read_text())
        walls.setdefault(d["key"].split("__")[0], []).append(d["wall_s"])
    return {k: {"units": len(v), "median_s": statistics.median(v), "max_s": max(v),
                "total_s": sum(v)}
            for k, v in walls.items()}


def estimate(data: dict, train: dict, defense: dict) -> dict:
    pairs = PAPER_MAPS * PAPER_PATHS_PER_MAP
    shard = 50  # maps per shard, the generator's default
    gen = {w: {"core_h": (PAPER_MAPS * c["s_per_map"] + pairs * c["s_per_path"]) / 3600,
               "unit_h": shard * (c["s_per_map"] + PAPER_PATHS_PER_MAP * c["s_per_path"]) / 3600,
               "gib": pairs * c["bytes_per_path"] / 2**30} for w, c in data.items()}
    epoch = {p: pairs * c["s_per_path_epoch"] / 3600 for p, c in train["benign"].items() if c}
    cell_rate = {p: statistics.median(x["s_per_path_epoch"] for x in v)
                 for p, v in train["cells"].items()}
    cells = table_cells(("I", "II", "III", "sweep"), sdd=True)
    per_planner = {}
    for c in cells:
        per_planner[c.planner] = per_planner.get(c.planner, 0) + 1
    # one cell = one training run over the paper's pairs, as many epochs as its benign
    # planner was trained here (the "benign length")
    benign_epochs = {p: c["epochs"] for p, c in train["benign"].items() if c}
    cell_h = {p: pairs * benign_epochs[p] * cell_rate.get(
        p, train["benign"][p]["s_per_path_epoch"]) / 3600 for p in per_planner}
    grid_core_h = sum(n * cell_h[p] for p, n in per_planner.items())
    units = table_units()
    defense_core_h = sum(defense.get(u.kind, {"median_s": 0})["median_s"]
                         for u in units) / 3600
    defense_unit_h = max((defense[k]["max_s"] for k in {u.kind for u in units}
                          if k in defense), default=0) / 3600
    return {"pairs_per_world": pairs, "generation": gen, "epoch_core_h": epoch,
            "cell_s_per_path_epoch": cell_rate, "cells_per_planner": per_planner,
            "benign_epochs": benign_epochs, "cell_core_h": cell_h, "grid_core_h": grid_core_h,
            "defense_units": len(units), "defense_core_h_at_our_scale": defense_core_h,
            "defense_unit_h": defense_unit_h}


def wall(core_h: float, nodes: int, unit_h: float) -> str:
    """Hours on ``nodes`` nodes: the work spread over their cores, never below one unit."""
    h = max(core_h / (nodes * CORES_PER_NODE), unit_h)
    return f"{h:,.1f} h" if h >= 1 else f"{h * 60:,.0f} min"


def markdown(res: dict) -> str:
    e, m = res["estimate"], res["machine"]
    d = res["dataset"]
    lines = ["# The paper's scale, from costs measured here",
             "",
             f"Command: `python benchmarks/paper_scale.py {res['args']}` · machine: "
             f"`{json.dumps(m)}` · measured in {res['wall_s']:.0f} s.",
             "",
             "Every figure below is a measured per-unit cost times a count; core-hours are "
             "single-thread CPU hours on this machine's cores (the training costs were "
             "recorded with 2-4 processes sharing 2 cores, so they are upper bounds for an "
             "idle core). Wall times assume the units spread evenly over N nodes of "
             f"{CORES_PER_NODE} cores (Ray tasks of 1 CPU each; a unit -- a shard, a cell's "
             "training run, a defense unit -- never splits, so no wall time is below its "
             "longest unit). A cell at the "
             "paper's scale is one run of thousands of core-hours: without data-parallel "
             "training (`torchrun`) the grid's wall time is that run's, whatever the "
             "number of nodes.",
             "",
             "## Measured inputs",
             "",
             "| world | shard (maps, paths) | seconds (least of repeats) | s / map (roadmap) "
             "| s / path "
             "| bytes / path |",
             "|---|---|---|---|---|---|"]
    for w, c in d.items():
        for r in c["measured"]:
            lines.append(f"| {w} | {r['maps']}, {r['paths']} | {r['seconds']} | "
                         f"{c['s_per_map']:.3f} | {c['s_per_path']:.4f} | "
                         f"{c['bytes_per_path']:.0f} |")
    lines += ["", "| training record | epochs | training paths | seconds | s / path / epoch |",
              "|---|---|---|---|---|"]
    rows = [c for c in res["training"]["benign"].values() if c]
    rows += [c for v in res["training"]["cells"].values() for c in v]
    for c in rows:
        lines.append(f"| `{c['checkpoint']}` | {c['epochs']} | {c['train_paths']:,} | "
                     f"{c['seconds']:,.0f} | {c['s_per_path_epoch'] * 1e3:.2f} ms |")
    lines += ["", "| defense unit kind | units measured | median wall | total |",
              "|---|---|---|---|"]
    for k, v in res["defense"].items():
        lines.append(f"| {k} | {v['units']} | {v['median_s']:.0f} s | "
                     f"{v['total_s'] / 3600:.1f} h |")
    pairs = e["pairs_per_world"]
    lines += ["", "## Estimates", "",
              f"The paper: {PAPER_MAPS:,} maps x {PAPER_PATHS_PER_MAP:,} paths = "
              f"{pairs:,} pairs per world.", "",
              "| work | formula | core-hours | " + " | ".join(f"{n} node{'s' * (n > 1)}"
                                                       for n in NODES) + " |",
              "|---|---|---|" + "---|" * len(NODES)]
    for w, g in e["generation"].items():
        lines.append(f"| generate the {w} dataset ({g['gib']:,.0f} GiB compressed) | "
                     "maps x s/map + pairs x s/path | "
                     f"{g['core_h']:,.0f} | " + " | ".join(wall(g["core_h"], n, g["unit_h"])
                                                       for n in NODES)
                     + " |")
    for p, h in e["epoch_core_h"].items():
        lines.append(f"| one benign epoch of {p} over the pairs | pairs x s/path/epoch | "
                     f"{h:,.0f} | (one run: data-parallel, see below) |" + " |" * (len(NODES) - 1))
    cp = ", ".join(f"{p} {n}" for p, n in e["cells_per_planner"].items())
    lines.append(f"| Tables I-III + sweep, SDD rows included ({cp} cells) | cells x pairs x "
                 "benign epochs x median cell s/path/epoch | "
                 f"{e['grid_core_h']:,.0f} | " + " | ".join(
                     wall(e["grid_core_h"], n, max(e["cell_core_h"].values())) for n in NODES)
                 + " |")
    lines.append("| the same, each cell's run data-parallel over one node's cores "
                 "(ideal DDP) | as above | " f"{e['grid_core_h']:,.0f} | " + " | ".join(
                     wall(e["grid_core_h"], n, max(e["cell_core_h"].values()) / CORES_PER_NODE)
                     for n in NODES) + " |")
    lines.append(f"| Tables IV-V ({e['defense_units']} units, at our data scale) | units x "
                 "median measured wall | "
                 f"{e['defense_core_h_at_our_scale']:,.1f} | " + " | ".join(
                     wall(e["defense_core_h_at_our_scale"], n, e["defense_unit_h"])
                     for n in NODES) + " |")
    lines += ["",
              "**GPUs.** No GPU was measured (none was lent to this session), so no GPU "
              "figure is given. With S the measured speed-up of one GPU over one of these "
              "cores on the same training step and eta the data-parallel efficiency of "
              "`torchrun` on M GPUs, one epoch takes `epoch core-hours / (S x M x eta)` "
              "hours and the grid `grid core-hours / (S x M)` when its cells run one per GPU. "
              "S and eta are what the issue's CPU-vs-GPU run is to measure.",
              "",
              "**What the estimate leaves out.** Generation is assumed linear in paths per "
              "map (fitted on two sizes of one shard; the roadmap is built once per map); a "
              "cell is assumed to train as many epochs over the paper's pairs as its benign "
              "planner did over ours, which no one has tried; scoring, closed-loop "
              "evaluation and the defenses' own data are at our scale."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True, help="writes OUT.json and OUT.md")
    ap.add_argument("--maps", type=int, default=4, help="maps in each timed shard")
    ap.add_argument("--paths-small", type=int, default=5, help="paths per map, small shard")
    ap.add_argument("--paths-large", type=int, default=40, help="paths per map, large shard")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=3, help="timings per shard (the least kept)")
    a = ap.parse_args(argv)
    if a.maps < 1 or a.repeats < 1 or not 0 < a.paths_small < a.paths_large:
        ap.error("need --maps >= 1, --repeats >= 1 and 0 < --paths-small < --paths-large")
    import torch
    torch.set_num_threads(1)
    t = time.perf_counter()
    data = dataset_costs(a.maps, a.paths_small, a.paths_large, a.seed, a.repeats)
    train, defense = training_costs(), defense_costs()
    res = {"args": f"--out {a.out} --maps {a.maps} --paths-small {a.paths_small} "
                   f"--paths-large {a.paths_large} --seed {a.seed} --repeats {a.repeats}",
           "machine": machine(), "dataset": data, "training": train, "defense": defense,
           "estimate": estimate(data, train, defense)}
    res["wall_s"] = time.perf_counter() - t
    a.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(a.out.with_suffix(".json"), res)
    atomic_write_text(a.out.with_suffix(".md"), markdown(res))
    print(a.out.with_suffix(".md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
