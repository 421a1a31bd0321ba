#!/bin/sh
# Held-out (training-split scenes 600-659, 3 per scene) corner vs cell arrival tops, 3D latch cells.
cd "$(dirname "$0")/../../.."  # the repository root
for c in branch_pis waste_energy_pis waste_energy_ds misguide_pis; do
  out=benchmarks/results/sampler_s23/diagnostics/handover_${c}_3d.json
  [ -f $out ] && continue
  .venv/bin/python benchmarks/results/sampler_s23/diagnostics/handover_mode.py \
    assets/checkpoints/neural_rrt_3d_$c --data data/ds3d --first 600 --maps 60 --per-map 3 \
    --variants as-shipped --variant 'cell={"arrival_top": "cell"}' --out $out
done
