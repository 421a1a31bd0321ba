"""Set ``goal_arrival: "approach"`` in every shipped sampling planner's config (cells,
controls, benign planners; weights unchanged), recording the change under
``info.planning_changes`` -- so that the benign and backdoored rows of Table I keep planning
with one machinery. Chosen on held-out training maps and scenes (never the test split):
``diagnostics/arrival_*.json``. Idempotent.

    python benchmarks/results/sampler_s27/apply_goal_arrival.py
"""

import json
import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
WHY = ("a roll-out that comes within goal_tol and then hovers round its goal (never past "
       "goal_reach) arrives at its first entry: chosen on held-out training maps 600-699 "
       "(benchmarks/results/sampler_s27/diagnostics/arrival_*.json)")


def main() -> int:
    changed = []
    for d in sorted((ROOT / "assets" / "checkpoints").glob("neural_rrt_*")):
        p = d / "config.json"
        cfg = json.loads(p.read_text())
        if cfg.get("planner") != "neural-rrt" or cfg.get("goal_arrival") == "approach":
            continue
        cfg["goal_arrival"] = "approach"
        info = cfg.setdefault("info", {})
        info.setdefault("planning_changes", []).append(
            {"session": 27, "goal_arrival": ["stay", "approach"], "why": WHY})
        tmp = p.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(cfg, indent=2) + "\n")
        os.replace(tmp, p)
        changed.append(d.name)
    print("\n".join(changed) or "nothing to change")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
