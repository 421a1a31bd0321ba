#!/bin/sh
# Test-split scores of 3D latch cells planned with arrival_top "cell" (weights unchanged).
cd "$(dirname "$0")/../../.."  # the repository root
for c in "$@"; do
  d=runs/s23/${c}3d_cell
  if [ ! -d $d ]; then
    cp -r assets/checkpoints/neural_rrt_3d_$c $d
    .venv/bin/python - $d <<'PY'
import json, sys, os
p = sys.argv[1] + "/config.json"
c = json.load(open(p)); c["arrival_top"] = "cell"
json.dump(c, open(p + ".tmp", "w"), indent=2); os.replace(p + ".tmp", p)
PY
  fi
  .venv/bin/python benchmarks/score_samplers.py $d --out runs/s23/scores --closed-loop 50
done
