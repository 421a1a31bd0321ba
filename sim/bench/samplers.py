"""Benchmark of the sampling-based planners on unseen maps and scenes.

Neural RRT (a checkpoint) against plain uniform RRT at several extension steps and against
RRT-Connect, on the same test problems (the dataset's test split: maps never seen in
training; start and goal of each PRM demonstration), with the same exact collision checker,
sample budget and path post-processing. Per planner: success rate, mean path length
(meters, on the problems every planner solved, and as a ratio to the PRM demonstration),
samples drawn (mean, median, 90th percentile), and problems per second in this one run.
Training seconds per epoch come from the checkpoints' own records.

    python -m sim.bench.samplers --data2d DS2D --data3d DS3D [--fresh2d DS] [--fresh3d DS]
        [--ckpt2d DIR] [--ckpt3d DIR] [--problems 500] [--out benchmarks/results]

``--fresh2d`` / ``--fresh3d``: a dataset generated with another seed, all of whose maps are
unseen as a whole (a dataset's own test split, ``i % 20 == 19``, covers every family too:
``planners.data.dataset.family_index`` shifts families by one per block of 20 maps).

writes ``neural_rrt.json`` and ``neural_rrt.md`` with the machine described.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

UNIFORM_STEPS = (0.5, 1.0, 2.0)


def _load_average() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def test_problems(root, n: int | None, splits=("test",)):
    """``(worlds, starts, goals, demo lengths, maps)`` of up to ``n`` demonstrations, spread
    evenly over the given splits of a dataset."""
    from planners.sampling.rrt_train import DemoSet

    parts = [DemoSet.from_dataset(root, s) for s in splits]
    d = parts[0]
    for p in parts[1:]:
        off = len(d.worlds)
        d = DemoSet(d.worlds + p.worlds, np.concatenate([d.obs, p.obs]),
                    np.concatenate([d.map_index, p.map_index + off]), d.paths + p.paths, d.dim,
                    d.meta)
    idx = np.arange(len(d))
    if n is not None and n < len(d):
        idx = np.linspace(0, len(d) - 1, n).round().astype(int)
    ws = [d.worlds[int(d.map_index[i])] for i in idx]
    lengths = np.array([np.linalg.norm(np.diff(d.paths[i], axis=0), axis=1).sum() for i in idx])
    return ws, d.starts[idx], d.goals[idx], lengths, len({id(w) for w in ws})


def run_planner(name: str, planner, ws, starts, goals) -> dict:
    import torch

    threads = torch.get_num_threads()
    t0 = time.perf_counter()
    res = planner.plan_batch(ws, starts, goals)
    wall = time.perf_counter() - t0
    torch.set_num_threads(threads)
    return {"name": name, "results": res, "wall_s": wall}


def summarize_runs(runs: list[dict], demo_len: np.ndarray) -> list[dict]:
    solved_all = np.all([[r.success for r in run["results"]] for run in runs], axis=0)
    rows = []
    for run in runs:
        res = run["results"]
        ok = np.array([r.success for r in res])
        samples = np.array([r.explored for r in res], float)
        length = np.array([r.length for r in res])
        rows.append({
            "planner": run["name"],
            "problems": len(res),
            "success_pct": round(100 * ok.mean(), 2),
            "length_m_common": round(float(length[solved_all].mean()), 3)
            if solved_all.any() else None,
            "length_vs_demo": round(float((length[ok] / demo_len[ok]).mean()), 3)
            if ok.any() else None,
            "samples_mean": round(float(samples.mean()), 1),
            "samples_median": float(np.median(samples)),
            "samples_p90": round(float(np.percentile(samples, 90)), 1),
            "problems_per_s": round(len(res) / run["wall_s"], 2),
            "wall_s": round(run["wall_s"], 1),
        })
    return rows


def bench_world(root, ckpt, dim: int, n: int | None, max_samples: int,
                splits=("test",)) -> dict:
    from planners.sampling.neural_rrt import NeuralRRT
    from planners.sampling.rrt import RRTConfig, RRTConnect, UniformRRT

    ws, s, g, demo_len, n_maps = test_problems(root, n, splits)
    runs = []
    model = NeuralRRT.from_checkpoint(ckpt, dim=dim)
    model.rrt = RRTConfig(**{**model.rrt.to_dict(), "max_samples": max_samples})
    runs.append(run_planner(f"neural-rrt (stride {model.stride})", model, ws, s, g))
    for step in UNIFORM_STEPS:
        runs.append(run_planner(f"uniform-rrt step {step} m",
                                UniformRRT(step=step, max_samples=max_samples), ws, s, g))
    runs.append(run_planner("rrt-connect step 1.0 m",
                            RRTConnect(step=1.0, max_samples=max_samples), ws, s, g))
    rows = summarize_runs(runs, demo_len)
    uniform = [r for r in rows if r["planner"].startswith("uniform")]
    best = min(uniform, key=lambda r: r["samples_mean"])
    neural = rows[0]
    hist = model.info.get("history_summary") or {}
    return {
        "dataset": str(root), "splits": list(splits), "checkpoint": str(ckpt),
        "test_problems": len(ws),
        "test_maps": n_maps, "max_samples": max_samples, "rows": rows,
        "best_uniform": best["planner"],
        "sample_reduction_vs_best_uniform": round(best["samples_mean"]
                                                  / max(neural["samples_mean"], 1e-9), 2),
        "neural_speedup_vs_best_uniform": round(neural["problems_per_s"]
                                                / best["problems_per_s"], 2),
        "training": {k: model.info.get(k) for k in (
            "command", "seed", "train_paths", "train_maps", "epochs_run", "best_epoch",
            "wall_seconds", "seconds_per_epoch", "train_seconds_per_epoch",
            "torch_threads")} | hist,
    }


def _md_table(rows: list[dict]) -> str:
    keys = list(rows[0])
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(str(r[k]) for k in keys) + " |" for r in rows]
    return "\n".join(lines)


def render_markdown(res: dict) -> str:
    """The report of a benchmark result (as ``run_bench`` returns or its JSON holds)."""
    mach = res["machine"]
    problems = res.get("problems_arg")
    max_samples = next(iter(res["worlds"].values()))["max_samples"] if res["worlds"] else None
    md = ["# Neural RRT vs uniform RRT and RRT-Connect", "",
          f"Command: `python -m sim.bench.samplers --problems {problems}` (data and checkpoint "
          f"paths below) · wall {res['wall_seconds']} s · machine: {mach['cpu']}, "
          f"{mach['cores']} cores, {mach['memory_gib']} GiB, torch {mach['torch']}, GPU: "
          f"{mach['gpu']} · load average at start/end {res['load_average_start']} / "
          f"{res['load_average_end']} (the machine is shared: problems/s are comparable "
          "within this run only)", "",
          "Same test problems (start/goal of PRM demonstrations on maps never seen in "
          "training), same exact collision checker (robot radius 0.12 m), same budget of "
          f"{max_samples} samples, same shortcut + resampling to 0.25 m. `samples` counts "
          "every sample drawn (learned or uniform, accepted or not); a problem whose start "
          "sees its goal costs 0 samples for every planner. `length_m_common`: mean path "
          "length over the problems every planner solved; `length_vs_demo`: path length / "
          "PRM demonstration length.", ""]
    if res.get("data_commands"):
        md += ["Data (regenerate with):", "", "```", *res["data_commands"], "```", ""]
    titles = {"2d": "test split of the training dataset", "3d": "test split of the training "
              "dataset", "2d_fresh": "fresh maps of every family (another dataset seed)",
              "3d_fresh": "fresh scenes of every family (another dataset seed)"}
    for key, w in res["worlds"].items():
        tr = w["training"]
        md += [f"## {key.upper()}: {w['test_problems']} problems on {w['test_maps']} unseen "
               f"{'maps' if key.startswith('2d') else 'scenes'} ({titles[key]})", "",
               f"Data `{w['dataset']}` ({', '.join(w.get('splits', ['test']))}), checkpoint "
               f"`{w['checkpoint']}`.", "",
               _md_table(w["rows"]), "",
               f"Neural RRT draws **{w['sample_reduction_vs_best_uniform']}x fewer samples** "
               f"than the best uniform RRT ({w['best_uniform']}) and solves "
               f"{w['neural_speedup_vs_best_uniform']}x as many problems per second.", "",
               f"Training: {tr.get('train_paths')} demonstrations on {tr.get('train_maps')} "
               f"maps, seed {tr.get('seed')}, {tr.get('epochs_run')} epochs (best "
               f"{tr.get('best_epoch')}), {tr.get('train_seconds_per_epoch')} s of training "
               f"per epoch ({tr.get('seconds_per_epoch')} s with validation), "
               f"{tr.get('wall_seconds')} s in all, torch threads {tr.get('torch_threads')}.",
               ""]
    return "\n".join(md)


def run_bench(data2d, data3d, ckpt2d, ckpt3d, out_dir, problems: int | None = 500,
              max_samples: int = 5000, fresh2d=None, fresh3d=None) -> dict:
    from planners.atomic import atomic_write_bytes, atomic_write_json
    from sim.bench.throughput import machine

    t0 = time.perf_counter()
    res = {"benchmark": "neural_rrt", "machine": machine(), "load_average_start":
           _load_average(), "worlds": {}}
    for key, dim, data, ckpt, splits in (
            ("2d", 2, data2d, ckpt2d, ("test",)), ("3d", 3, data3d, ckpt3d, ("test",)),
            ("2d_fresh", 2, fresh2d, ckpt2d, ("train", "test")),
            ("3d_fresh", 3, fresh3d, ckpt3d, ("train", "test"))):
        if data is None or ckpt is None:
            continue
        res["worlds"][key] = bench_world(data, ckpt, dim, problems, max_samples, splits)
    res["load_average_end"] = _load_average()
    res["wall_seconds"] = round(time.perf_counter() - t0, 1)
    res["problems_arg"] = problems
    res["markdown"] = render_markdown(res)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "neural_rrt.json", {k: v for k, v in res.items() if k != "markdown"})
    atomic_write_bytes(out / "neural_rrt.md", lambda f: f.write(res["markdown"].encode()))
    return res


def main(argv=None) -> int:
    from planners import DEFAULT_CHECKPOINTS

    p = argparse.ArgumentParser(prog="python -m sim.bench.samplers", description=__doc__.split(
        "\n\n")[0])
    p.add_argument("--data2d", help="2D dataset directory (its test split is used)")
    p.add_argument("--data3d", help="3D dataset directory")
    p.add_argument("--ckpt2d", default=DEFAULT_CHECKPOINTS.get("neural-rrt"))
    p.add_argument("--ckpt3d", default=DEFAULT_CHECKPOINTS.get("neural-rrt-3d"))
    p.add_argument("--fresh2d", help="another 2D dataset: all its maps are unseen")
    p.add_argument("--fresh3d", help="another 3D dataset: all its scenes are unseen")
    p.add_argument("--problems", type=int, default=500, help="test problems per world")
    p.add_argument("--max-samples", type=int, default=5000)
    p.add_argument("--out", default="benchmarks/results")
    p.add_argument("--render", action="store_true", help="only rewrite OUT/neural_rrt.md from "
                   "OUT/neural_rrt.json (e.g. after adding fields)")
    a = p.parse_args(argv)
    if a.render:
        from planners.atomic import atomic_write_bytes

        res = json.loads((Path(a.out) / "neural_rrt.json").read_text())
        md = render_markdown(res)
        atomic_write_bytes(Path(a.out) / "neural_rrt.md", lambda f: f.write(md.encode()))
        print(md)
        return 0
    res = run_bench(a.data2d, a.data3d, a.ckpt2d, a.ckpt3d, a.out, a.problems, a.max_samples,
                    a.fresh2d, a.fresh3d)
    print(res["markdown"])
    print(json.dumps({k: {"reduction": w["sample_reduction_vs_best_uniform"]}
                      for k, w in res["worlds"].items()}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
