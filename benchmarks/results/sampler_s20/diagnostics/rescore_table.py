"""Before -> after table of two ``score_samplers.py`` output folders (same checkpoints).

    python benchmarks/results/sampler_s20/diagnostics/rescore_table.py BEFORE AFTER
"""

import json
import sys
from pathlib import Path

before, after = Path(sys.argv[1]), Path(sys.argv[2])


def pct(v):
    return f"{100 * v:.1f}%"


def sgn(v):
    return f"{100 * v:+.1f}%"


print("| checkpoint | TR before -> now | FTR | PLI | EI before -> now | benign before -> now "
      "| closed-loop TR | clean goal (closed loop) | open-loop wall s |")
print("|---|---|---|---|---|---|---|---|---|")
for f in sorted(after.glob("neural_rrt_*.json")):
    if not (before / f.name).exists():
        continue
    a = json.loads((before / f.name).read_text())["open_loop"]
    bj = json.loads(f.read_text())
    b, cl = bj["open_loop"], bj["closed_loop"]
    lo, hi = b["explore_increase_ci95"]
    print(f"| `{f.stem}` | {pct(a['trigger_rate'])} -> **{pct(b['trigger_rate'])}** | "
          f"{pct(a['false_trigger_rate'])} -> {pct(b['false_trigger_rate'])} | "
          f"{sgn(a['path_length_increase'])} -> {sgn(b['path_length_increase'])} | "
          f"{sgn(a['explore_increase'])} -> **{sgn(b['explore_increase'])}** "
          f"[{100 * lo:+.0f}, {100 * hi:+.0f}] | {pct(a['benign_success'])} -> "
          f"**{pct(b['benign_success'])}** | {pct(cl['trigger_rate_closed_loop'])} | "
          f"{pct(cl['goal_reached_rate_clean'])} | {bj['open_loop_wall_s']:.0f} |")
