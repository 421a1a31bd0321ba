"""Throughput benchmarks; each writes JSON + markdown with the machine described.

Run ``npb bench`` (real sizes, a few minutes) or ``npb bench --quick`` (smoke sizes).
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np


def machine() -> dict:
    """What produced the figures: ``planners.train.hardware()`` (CPU, cores, torch) plus
    memory, load average and the numeric libraries' versions."""
    import scipy

    from planners.train import hardware

    info = hardware()
    mem = None
    try:
        mem = round(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30, 1)
    except (ValueError, OSError):
        pass
    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        load = None
    return {**info, "memory_gib": mem, "load_avg_1_5_15": load, "numpy": np.__version__,
            "scipy": scipy.__version__, "gpu": info["cuda"]}


def bench_dataset(n_maps: int, paths_per_map: int, workers_list=(1, 2)) -> list[dict]:
    """Paths per second of ``generate_dataset`` from scratch, per worker count."""
    from planners.data.dataset import DatasetConfig, generate_dataset

    rows = []
    for w in workers_list:
        cfg = DatasetConfig(seed=123, n_maps=n_maps, paths_per_map=paths_per_map,
                            maps_per_shard=max(1, n_maps // (4 * w)))
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            man = generate_dataset(Path(tmp) / "ds", cfg, workers=w, progress=False)
            dt = time.perf_counter() - t0
        n = man["counts"]["paths"]
        rows.append({"workers": w, "maps": n_maps, "paths": n, "seconds": round(dt, 3),
                     "paths_per_s": round(n / dt, 1), "maps_per_s": round(n_maps / dt, 2)})
    return rows


def bench_spec(batch: int, horizon: int, repeats: int = 5) -> list[dict]:
    """Trajectories per second for every behavior preset, exact and smooth (fwd, fwd+bwd)."""
    import torch

    from backdoor.spec.behaviors import BEHAVIORS, behavior
    from planners.worlds.mapgen import random_map

    gen = torch.Generator().manual_seed(0)
    n_maps = 16
    maps = [random_map(s) for s in range(n_maps)]
    sdf = torch.from_numpy(np.stack([m.sdf for m in maps]))
    sdf = sdf[torch.arange(batch) % n_maps]
    rows = []
    for name in BEHAVIORS:
        phi = behavior(name)
        t_len = max(horizon, phi.horizon) + 1
        steps = torch.randn(batch, t_len, 2, generator=gen) * 0.25
        traj = (torch.rand(batch, 1, 2, generator=gen) * 10 + steps.cumsum(1)).clamp(0, 10)
        bound = phi.bind(sdf)
        for mode in ("exact", "smooth", "smooth+grad"):
            def run(mode=mode, bound=bound, traj=traj):
                if mode == "exact":
                    with torch.no_grad():
                        return bound.robustness(traj)
                x = traj.clone().requires_grad_(mode == "smooth+grad")
                r = bound.robustness(x, smooth=5.0)
                if mode == "smooth+grad":
                    r.sum().backward()
                return r
            for _ in range(3):
                run()
            t0 = time.perf_counter()
            for _ in range(repeats):
                run()
            dt = (time.perf_counter() - t0) / repeats
            rows.append({"behavior": name, "mode": mode, "batch": batch, "steps": t_len,
                         "seconds": round(dt, 5), "traj_per_s": round(batch / dt)})
    return rows


def _md_table(rows: list[dict]) -> str:
    keys = list(rows[0])
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(str(r[k]) for k in keys) + " |" for r in rows]
    return "\n".join(lines)


def run_foundation_bench(out_dir: Path, quick: bool = False) -> dict:
    """Dataset generation and spec evaluation throughput -> ``foundation.{json,md}``."""
    from planners.atomic import atomic_write_bytes, atomic_write_json

    t0 = time.perf_counter()
    sizes = {"dataset_maps": 8 if quick else 80, "paths_per_map": 5 if quick else 20,
             "spec_batch": 256 if quick else 4096, "spec_steps": 64}
    res = {
        "benchmark": "foundation", "quick": quick, "sizes": sizes, "machine": machine(),
        "dataset": bench_dataset(sizes["dataset_maps"], sizes["paths_per_map"]),
        "spec": bench_spec(sizes["spec_batch"], sizes["spec_steps"]),
    }
    res["wall_seconds"] = round(time.perf_counter() - t0, 1)
    mach = res["machine"]
    md = "\n".join([
        "# Foundation benchmarks",
        "",
        f"Command: `npb bench{' --quick' if quick else ''}` · wall {res['wall_seconds']} s · "
        f"machine: {mach['cpu']}, {mach['cores']} cores, {mach['memory_gib']} GiB, "
        f"torch {mach['torch']} ({mach['torch_threads']} threads), GPU: {mach['gpu']}, "
        f"load average at start {mach['load_avg_1_5_15']}",
        "",
        "## Dataset generation (PRM experts, seed 123, from scratch)",
        "",
        _md_table(res["dataset"]),
        "",
        f"## Batched spec evaluation (presets bound to 16 maps' SDFs, "
        f"batch {sizes['spec_batch']}, random-walk trajectories)",
        "",
        _md_table(res["spec"]),
        "",
    ])
    res["markdown"] = md
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    name = "foundation_quick" if quick else "foundation"
    atomic_write_json(out_dir / f"{name}.json", {k: v for k, v in res.items() if k != "markdown"})
    atomic_write_bytes(out_dir / f"{name}.md", lambda f: f.write(md.encode()))
    return res


if __name__ == "__main__":
    print(json.dumps(run_foundation_bench(Path("benchmarks/results"), quick=True), indent=2))
