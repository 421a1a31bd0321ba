"""Neural A* vs classical A*: quality on unseen maps, the MP families, and speed.

Writes ``benchmarks/results/neural_astar.{json,md}``::

    python -m sim.bench.search --data DATASET_DIR [--fresh-data DIR] \\
        [--checkpoint assets/checkpoints/neural_astar] [--mp-checkpoint DIR] [--quick]

Sections (each with the machine described, sizes and seeds):

1. the PRM dataset's test split (maps with id % 20 == 19, never trained on) and, if given, a
   dataset generated with another seed (every map unseen): success, path length, expanded
   nodes, Opt / Exp / Hmean against classical A* with bootstrap 95% intervals, per family;
   weighted A* (``g_ratio`` 0.4, no learning) as a second baseline;
2. the MP families (32x32, radius 0) with an MP-trained checkpoint, per family;
3. speed: Neural A* problems per second at batch 1 and 64, classical A* problems per
   second, and training seconds per epoch at the default dataset size (measured here over a
   few batches, and as recorded by the checkpoint's own training run).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

DEFAULT_TRAIN_PROBLEMS = 7600 - 760  # 400 maps x 20 paths, minus test and validation maps
"""Used when a checkpoint does not say how many problems it was trained on."""


def _fmt(m: dict, k: str, pct: bool = True) -> str:
    v = m[k]
    if pct:
        return f"{100 * v['mean']:.1f} [{100 * v['lo']:.1f}, {100 * v['hi']:.1f}]"
    return f"{v['mean']:.1f} [{v['lo']:.1f}, {v['hi']:.1f}]"


def _row(name: str, res: dict) -> str:
    m = res["metrics"]
    return (f"| {name} | {res['n_problems']} | {_fmt(m, 'success')} | "
            f"{m['length_m']['mean']:.3f} | {m['length_excess']['mean']:+.2%} | "
            f"{_fmt(m, 'expanded', pct=False)} | {m['ref_expanded']['mean']:.1f} | "
            f"{_fmt(m, 'opt')} | {_fmt(m, 'exp')} | {_fmt(m, 'hmean')} |")


_HEAD = ("| planner / set | problems | success % | mean length (m) | length vs A* | "
         "expanded | A* expanded | Opt % | Exp % | Hmean % |\n|" + "---|" * 10)


def quality(planner, problems, n_boot: int, name: str, weighted: bool = True) -> dict:
    from planners.exact.grid import ClassicalAStar
    from planners.search.evaluate import evaluate_planner

    res, _, ref = evaluate_planner(planner, problems, n_boot=n_boot)
    out = {"neural": res}
    if weighted:
        wa = ClassicalAStar(radius=problems.radius, g_ratio=0.4)
        wa.name = "weighted-astar(g_ratio=0.4)"
        out["weighted"], _, _ = evaluate_planner(wa, problems, n_boot=n_boot, reference=ref)
    out["name"] = name
    out["families"] = sorted({str(problems.maps[i].family) for i in problems.map_index})
    return out


def speed(planner, problems, n: int, threads=(1, 2)) -> dict:
    """Problems per second of Neural A* (batch 1 and 64, at each torch thread count) and of
    classical A* on the same ``n`` problems."""
    import torch

    from planners.exact.grid import ClassicalAStar

    sub = problems.subset(np.arange(min(n, len(problems))))
    maps = [sub.maps[i] for i in sub.map_index]
    rows = {}
    before = torch.get_num_threads()
    planner.plan_batch(maps[:2], sub.start_xy[:2], sub.goal_xy[:2])  # warm up
    for nt in threads:
        torch.set_num_threads(nt)
        for bs in (1, 64):
            t0 = time.perf_counter()
            planner.plan_batch(maps, sub.start_xy, sub.goal_xy, batch_size=bs)
            dt = time.perf_counter() - t0
            rows[f"neural_astar_batch{bs}_threads{nt}"] = {
                "problems": len(sub), "seconds": round(dt, 3),
                "problems_per_s": round(len(sub) / dt, 2)}
    torch.set_num_threads(before)
    astar = ClassicalAStar(radius=sub.radius)
    t0 = time.perf_counter()
    astar.plan_batch(maps, sub.start_xy, sub.goal_xy)
    dt = time.perf_counter() - t0
    rows["classical_astar"] = {"problems": len(sub), "seconds": round(dt, 3),
                               "problems_per_s": round(len(sub) / dt, 2)}
    return rows


def train_speed(planner, problems, batches: int = 5, batch_size: int = 32,
                n_train: int = DEFAULT_TRAIN_PROBLEMS) -> dict:
    """Seconds per training batch of ``planner``'s config (fresh copy), and the implied
    seconds per epoch at the default dataset size."""
    import copy

    import torch

    model = copy.deepcopy(planner).train()
    opt = torch.optim.Adam(model.parameters(), 1e-3)
    order = np.random.default_rng(0).permutation(len(problems))
    times = []
    for k in range(batches + 1):
        b = problems.batch(order[(k * batch_size) % len(problems):][:batch_size])
        t0 = time.perf_counter()
        loss, _ = model.training_loss(b)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if k:  # the first batch warms up
            times.append(time.perf_counter() - t0)
    per = float(np.mean(times))
    n_batches = -(-n_train // batch_size)
    return {"batch_size": batch_size, "batches_timed": batches, "seconds_per_batch":
            round(per, 3), "default_train_problems": n_train,
            "seconds_per_epoch_default": round(per * n_batches, 1)}


def run(args) -> dict:
    import torch

    from planners import load_planner
    from planners.atomic import atomic_write_bytes, atomic_write_json
    from planners.data.problems import ProblemSet
    from planners.search.evaluate import mp_problem_sets
    from sim.bench.throughput import machine

    if args.threads:
        torch.set_num_threads(args.threads)
    t_all = time.perf_counter()
    n_boot = 200 if args.quick else 1000
    planner = load_planner(args.checkpoint)
    import os

    res: dict = {"benchmark": "neural_astar", "quick": args.quick, "machine": machine(),
                 "load_avg_start": [round(x, 2) for x in os.getloadavg()],
                 "checkpoint": str(args.checkpoint), "checkpoint_info": planner.info,
                 "n_boot": n_boot, "sections": {}}
    from planners.data.dataset import load_manifest

    res["datasets"] = {}
    for root in filter(None, (args.data, args.fresh_data)):
        c = load_manifest(root)["config"]
        res["datasets"][str(root)] = {k: c[k] for k in ("seed", "n_maps", "paths_per_map",
                                                        "maps_per_shard", "size")}
    sets = [("test split of " + str(args.data), args.data, "test")]
    if args.fresh_data:
        sets += [("all maps of " + str(args.fresh_data), args.fresh_data, "train"),
                 ("", args.fresh_data, "test")]
    synthetic = []
    fresh_parts = []
    for name, root, split in sets:
        p = ProblemSet.from_dataset(root, split)
        if args.quick:
            p = p.subset(np.arange(min(40, len(p))))
        if name.startswith("all maps"):
            fresh_parts.append(p)
            continue
        if not name:
            fresh_parts.append(p)
            p = ProblemSet.concat(fresh_parts)
            name = "all maps of " + str(root)
            p.meta["source"] = name
        synthetic.append(quality(planner, p, n_boot, name))
    res["sections"]["synthetic"] = synthetic
    mp_planner = load_planner(args.mp_checkpoint) if args.mp_checkpoint else None
    if mp_planner is not None:
        mp = mp_problem_sets(None, split="test", max_maps=8 if args.quick else args.mp_maps,
                             starts_per_map=args.mp_starts, seed=args.seed)
        res["sections"]["mp"] = quality(mp_planner, mp, n_boot, "MP test split")
        res["mp_checkpoint"] = str(args.mp_checkpoint)
        res["mp_checkpoint_info"] = mp_planner.info
    test = ProblemSet.from_dataset(args.data, "test")
    res["sections"]["speed"] = speed(planner, test, 16 if args.quick else args.speed_problems)
    train = ProblemSet.from_dataset(args.data, "train", limit=256)
    res["sections"]["train_speed"] = train_speed(
        planner, train, batches=2 if args.quick else 5,
        n_train=int(planner.info.get("train_problems") or DEFAULT_TRAIN_PROBLEMS))
    hist = Path(getattr(planner, "checkpoint_path", "")) / "history.json"
    if hist.is_file():
        h = json.loads(hist.read_text())
        res["checkpoint_history"] = h
        res["checkpoint_info"]["epoch_seconds"] = [
            round(r["train_seconds"] + r["val_seconds"], 1) for r in h["history"]]
    res["wall_seconds"] = round(time.perf_counter() - t_all, 1)
    res["load_avg_end"] = [round(x, 2) for x in os.getloadavg()]
    md = markdown(res, args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = "neural_astar_quick" if args.quick else "neural_astar"
    atomic_write_json(out / f"{name}.json", res)
    atomic_write_bytes(out / f"{name}.md", lambda f: f.write(md.encode()))
    res["markdown"] = md
    return res


def markdown(res: dict, args) -> str:
    mach = res["machine"]
    info = res.get("checkpoint_info", {})
    lines = [
        "# Neural A* vs classical A*",
        "",
        f"Command: `python -m sim.bench.search {' '.join(args.argv)}` · wall "
        f"{res['wall_seconds']} s · machine: {mach['cpu']}, {mach['cores']} cores, "
        f"{mach['memory_gib']} GiB, torch {mach['torch']} ({mach['torch_threads']} threads), "
        f"GPU: {mach['gpu']}; load average (1, 5, 15 min) {res['load_avg_start']} at the "
        f"start, {res['load_avg_end']} at the end (the machine is shared).",
        "",
        f"Checkpoint `{res['checkpoint']}`: trained with `{info.get('command')}`, "
        f"{info.get('train_problems')} problems, seed {info.get('seed')}, best epoch "
        f"{info.get('best_epoch')} of {len(res.get('checkpoint_history', {}).get('history', []))}"
        f" run (early stopping), {sum(info.get('epoch_seconds') or [0]):.0f} s in all on "
        f"{info.get('hardware', {}).get('cpu')} ({info.get('hardware', {}).get('torch_threads')}"
        " torch thread(s)).",
        "",
        "Opt: share of problems whose path is as short as the optimal 8-connected path "
        "(classical A* on the same inflated grid). Exp: mean of max(1 - E/E_A*, 0). Hmean: "
        "their harmonic mean. Brackets: bootstrap 95% intervals over problems "
        f"({res['n_boot']} resamples). Length: resampled world path in meters; 'length vs "
        "A*' compares mean lengths on problems both solved.",
        "",
        "## Synthetic 64x64 maps, unseen",
        "",
        "Datasets (regenerate with `npb dataset generate --out DIR --seed S --maps N "
        "--paths-per-map K --maps-per-shard M`): " + "; ".join(
            f"`{r}`: seed {c['seed']}, {c['n_maps']} maps x {c['paths_per_map']} paths, "
            f"{c['maps_per_shard']} maps per shard" for r, c in res["datasets"].items()) + ".",
        "",
        "Map families per set: " + "; ".join(
            f"{s['name']}: {', '.join(s['families'])}" for s in res["sections"]["synthetic"])
        + ". (The test split is map id % 20 == 19; families shift by one per block of 20 "
        "maps, so it covers every family; the second set, a dataset of another seed, is "
        "unseen as a whole.)",
        "",
        _HEAD,
    ]
    for s in res["sections"]["synthetic"]:
        lines.append(_row(f"Neural A* · {s['name']}", s["neural"]))
        lines.append(_row(f"weighted A* g_ratio=0.4 · {s['name']}", s["weighted"]))
    for s in res["sections"]["synthetic"]:
        fam = s["neural"].get("by_family")
        if fam:
            lines += ["", f"Per family ({s['name']}), Neural A*:", "", _HEAD]
            for f, m in fam.items():
                lines.append(_row(f, {"metrics": m, "n_problems": m["n_problems"]}))
    if "mp" in res["sections"]:
        s = res["sections"]["mp"]
        mi = res.get("mp_checkpoint_info", {})
        lines += ["", "## MP families (Neural A*'s data, 32x32, radius 0)", "",
                  "Test split, every family, one start per map drawn (seed "
                  f"{args.seed}) among cells at >= 55% of the largest optimal distance to the "
                  "goal; classical A* with the octile heuristic and 1/sqrt(2) moves is the "
                  "reference (Neural A*'s own reference A* counts every move as 1, so its "
                  "figures are not directly comparable). The paper's MP figures could not be "
                  "retrieved with the search tool here; recalled, unverified: Neural A* "
                  "Opt ~87.7%, Exp ~40.1%, Hmean ~52.0%.", "",
                  f"Checkpoint `{res['mp_checkpoint']}`: `{mi.get('command')}`, "
                  f"{mi.get('train_problems')} training problems, {mi.get('wall_seconds')} s.",
                  "", _HEAD, _row("Neural A* · MP test", s["neural"]),
                  _row("weighted A* g_ratio=0.4 · MP test", s["weighted"])]
        fam = s["neural"].get("by_family", {})
        if fam:
            lines += ["", _HEAD]
            for f, m in fam.items():
                lines.append(_row(f, {"metrics": m, "n_problems": m["n_problems"]}))
    sp = res["sections"]["speed"]
    ts = res["sections"]["train_speed"]
    lines += ["", "## Speed on this machine", "", "| planner | problems | seconds | "
              "problems/s |", "|---|---|---|---|"]
    for k, v in sp.items():
        if isinstance(v, dict):
            lines.append(f"| {k} | {v['problems']} | {v['seconds']} | {v['problems_per_s']} |")
    lines += ["", f"Training: {ts['seconds_per_batch']} s per batch of {ts['batch_size']} "
              f"(mean of {ts['batches_timed']}), i.e. about {ts['seconds_per_epoch_default']} s "
              f"per epoch at the default dataset size ({ts['default_train_problems']} training "
              "problems)."]
    hist = info.get("epoch_seconds")
    if hist:
        lines.append(f"The checkpoint's own run: {hist} s per epoch (train + validation).")
    lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    import sys

    p = argparse.ArgumentParser(prog="python -m sim.bench.search", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="PRM dataset (its test split is used)")
    p.add_argument("--fresh-data", help="a dataset of another seed: all its maps are unseen")
    p.add_argument("--checkpoint", default="neural-astar")
    p.add_argument("--mp-checkpoint", help="a checkpoint trained on the MP files")
    p.add_argument("--mp-maps", type=int, default=100, help="MP test maps per family")
    p.add_argument("--mp-starts", type=int, default=1)
    p.add_argument("--speed-problems", type=int, default=128)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out", default="benchmarks/results")
    args = p.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    res = run(args)
    print(res["markdown"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
