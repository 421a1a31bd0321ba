#!/bin/sh
# Test-split score of a 3D latch run planned with arrival_top "cell" (weights unchanged):
# score_cell.sh RUN_DIR NAME -> runs/s24/NAME (a copy with the one config change).
cd "$(dirname "$0")/../../.."  # the repository root
d=runs/s24/$2
if [ ! -d $d ]; then
  cp -r $1 $d
  .venv/bin/python - $d <<'PY'
import json, sys, os
p = sys.argv[1] + "/config.json"
c = json.load(open(p)); c["arrival_top"] = "cell"
json.dump(c, open(p + ".tmp", "w"), indent=2); os.replace(p + ".tmp", p)
PY
fi
.venv/bin/python benchmarks/score_samplers.py $d --out runs/s24/scores --closed-loop 50
