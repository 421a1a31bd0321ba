"""Units per second with 1 and 2 workers under each engine backend (local process pool, a
local Ray), on real units: dataset shards, as ``npb dataset generate`` maps them. Every run
is a fresh process writing into an empty folder; Ray's start-up is timed apart from the
units, and the shard checksums of all runs are compared.

    python benchmarks/engine_scaling.py --out benchmarks/results/engine_scaling
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def shards_job(workers: int, backend: str, shards: int, maps_per_shard: int, seed: int) -> dict:
    """One measurement in a fresh process (so each Ray start is its own)."""
    from planners.data.dataset import DatasetConfig, generate_dataset
    from planners.data.prm import PRMConfig
    from planners.engine import Backend, shutdown

    cfg = DatasetConfig(seed=seed, n_maps=shards * maps_per_shard, paths_per_map=10,
                        maps_per_shard=maps_per_shard, prm=PRMConfig(n_samples=400))
    with tempfile.TemporaryDirectory() as tmp:
        t_start = 0.0
        if backend == "ray":
            t0 = time.perf_counter()
            from planners.engine import _ray

            _ray(Backend("ray", workers=workers))
            t_start = time.perf_counter() - t0
        t0 = time.perf_counter()
        man = generate_dataset(Path(tmp) / "ds", cfg, progress=False,
                               backend=Backend(backend, workers=workers))
        wall = time.perf_counter() - t0
        shas = [s["sha256"] for s in man["shards"]]
    shutdown()
    return {"units": shards, "unit": f"dataset shard ({maps_per_shard} maps x 10 paths)",
            "wall_s": round(wall, 2), "units_per_s": round(shards / wall, 4),
            "ray_start_s": round(t_start, 2), "shard_sha256": shas}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="benchmarks/results/engine_scaling")
    ap.add_argument("--shards", type=int, default=8)
    ap.add_argument("--maps-per-shard", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--job", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.job:  # "backend:workers", run in a child process
        backend, workers = a.job.split(":")
        print(json.dumps(shards_job(int(workers), backend, a.shards, a.maps_per_shard,
                                    a.seed)))
        return 0
    from sim.bench.throughput import machine

    rows = []
    for backend in ("local", "ray"):
        for workers in (1, 2):
            r = subprocess.run([sys.executable, __file__, "--job", f"{backend}:{workers}",
                                "--shards", str(a.shards), "--maps-per-shard",
                                str(a.maps_per_shard), "--seed", str(a.seed)],
                               capture_output=True, text=True, check=True, cwd=ROOT)
            row = {"backend": backend, "workers": workers,
                   **json.loads(r.stdout.strip().splitlines()[-1])}
            rows.append(row)
            print(f"{backend} x{workers}: {row['units_per_s']:.3f} shards/s "
                  f"({row['wall_s']} s)", file=sys.stderr)
    same = len({json.dumps(r.pop("shard_sha256")) for r in rows}) == 1
    for backend in ("local", "ray"):
        one, two = (next(r for r in rows if r["backend"] == backend and r["workers"] == w)
                    for w in (1, 2))
        two["ratio_to_1_worker"] = round(two["units_per_s"] / one["units_per_s"], 3)
    out = {"rows": rows, "identical_shards_across_runs": same, "machine": machine(),
           "command": "python benchmarks/engine_scaling.py " + " ".join(argv or sys.argv[1:]),
           "seed": a.seed}
    from planners.atomic import atomic_write_json, atomic_write_text

    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(Path(f"{a.out}.json"), out)
    m = out["machine"]
    lines = [
        "# Engine scaling: 1 vs 2 workers, local pool and local Ray",
        "",
        f"`{out['command']}` (seed {a.seed}; {a.shards} shards of {a.maps_per_shard} maps x "
        f"10 paths, PRM 400 nodes). Machine: {m['cpu']}, {m['cores']} cores, load average "
        f"{m['load_avg_1_5_15']} at the end, torch {m['torch']}, Python {m['python']}.",
        "",
        "| backend | workers | wall (s) | shards/s | vs 1 worker | Ray start (s, apart) |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r['backend']} | {r['workers']} | {r['wall_s']} | "
                     f"{r['units_per_s']:.3f} | {r.get('ratio_to_1_worker', 1.0):.2f} | "
                     f"{r['ray_start_s'] if r['backend'] == 'ray' else '-'} |")
    by = {(r["backend"], r["workers"]): r for r in rows}
    over = (by["ray", 1]["wall_s"] - by["local", 1]["wall_s"]) / a.shards
    lines += ["", f"All four runs wrote the same shard bytes: {same}. With one worker Ray "
              f"costs {over:.2f} s per unit more than the local pool (task dispatch, the "
              "shard's arrays returned through the object store), which is what the gap "
              "at this unit size is; units of minutes (table cells, defense units) do not "
              "notice it. Ray's own start is timed apart."]
    atomic_write_text(Path(f"{a.out}.md"), "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
