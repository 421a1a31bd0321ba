#!/bin/sh
# 2D DS Waste Energy, shipped weights: the time slot each learned field owns, shortened at
# planning time, on held-out training maps 600-699 (never the test split).
cd "$(dirname "$0")/../../.."  # the repository root
.venv/bin/python benchmarks/results/sampler_s23/diagnostics/handover_mode.py \
  assets/checkpoints/neural_rrt_2d_waste_energy_ds --data data/ds2d --first 600 --maps 100 \
  --per-map 4 --variants as-shipped --variant 'slots78={"steer_slots": 78}' \
  --variant 'slots76={"steer_slots": 76}' --variant 'slots72={"steer_slots": 72}' \
  --out benchmarks/results/sampler_s24/slots_waste_energy_ds_2d.json
