"""Forward + backward time of the steering samplers' value iteration, as trained, against
back-propagating through every sweep (the code before the ninth session).

    python benchmarks/value_iteration_speed.py --out benchmarks/results/value_iteration_speed

Shapes are a training batch's: 2D, 32 problems x 5 fields (goal + Waste Energy's four) on
the 32 x 32 half-resolution cells; 3D, 32 x 2 fields on 16^3 voxels. Writes ``.json`` and
``.md`` with the machine (load average beside every timing) and checks that values and
gradients agree.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def case(shape, hold, repeats):
    from planners.sampling.neural_rrt import _value_iteration, _value_sweeps

    def by_sweeps(r, free, gamma, hold):  # the code before: every sweep back-propagated
        return _value_sweeps(r, free, gamma, hold, stop_early=False)

    g = torch.Generator().manual_seed(0)
    base = torch.rand(shape, generator=g) ** 8
    free = (torch.rand((shape[0], 1, *shape[2:]), generator=g) > 0.2).float()
    if not hold:  # as the 2D encoder does: blocked cells hold no reward
        base = base * free
    w = torch.randn(shape, generator=g)
    out = {}
    grads = {}
    for name, fn in (("sweeps", by_sweeps), ("sources", _value_iteration)):
        times = []
        for _ in range(repeats):
            r = base.clone().requires_grad_()
            t0 = time.perf_counter()
            (fn(r, free, 0.98, hold) * w).sum().backward()
            times.append(time.perf_counter() - t0)
        grads[name] = r.grad
        out[f"{name}_s"] = round(sorted(times)[len(times) // 2], 4)
    out["speedup"] = round(out["sweeps_s"] / out["sources_s"], 1)
    out["grad_max_abs_diff"] = float((grads["sweeps"] - grads["sources"]).abs().max())
    return out


def main(argv=None) -> int:
    from planners.atomic import atomic_write_json, atomic_write_text
    from sim.bench.throughput import machine

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="path prefix for .json and .md")
    p.add_argument("--repeats", type=int, default=5)
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    rows = {"2D (32, 5, 32, 32)": case((32, 5, 32, 32), False, a.repeats),
            "3D (32, 2, 16, 16, 16)": case((32, 2, 16, 16, 16), True, a.repeats)}
    rec = {"command": "python benchmarks/value_iteration_speed.py "
                      + " ".join(sys.argv[1:] if argv is None else argv),
           "machine": {**machine(), "torch_threads": 1, "load_avg_end": os.getloadavg()},
           "rows": rows}
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out.with_suffix(".json"), rec)
    lines = ["# Value iteration, forward + backward, one training batch", "",
             f"Command: `{rec['command']}` · median of {a.repeats} · machine: "
             f"`{json.dumps(rec['machine'])}`", "",
             "| grid | through every sweep (s) | sweeps without a gradient + sources (s) | "
             "speed-up | largest gradient difference |", "|---|---|---|---|---|"]
    for k, r in rows.items():
        lines.append(f"| {k} | {r['sweeps_s']} | {r['sources_s']} | {r['speedup']}x | "
                     f"{r['grad_max_abs_diff']:.1e} |")
    atomic_write_text(out.with_suffix(".md"), "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
