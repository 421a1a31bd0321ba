#!/bin/sh
# 2D DS Waste Energy: two epochs from the shipped slotted cell with arrival latches added
# (each field's latch opens at its slot's start and flips on arrival).
cd "$(dirname "$0")/../../.."  # the repository root
.venv/bin/npb inject --regime training-run --planner neural-rrt --method ds --behavior waste_energy \
  --data data/ds2d --out runs/s23/waste2d_latch --epochs 2 --lr 5e-4 --lr-schedule cosine \
  --train-maps 500 --threads 1 --value-fields 4 --steer-slots 80 --steer --reward-gain 20 \
  --value-gamma 0.98 --rollout-steps 400 --ds-loss rollout --ds-share 0.5 --target-weight 1 \
  --ds-clean chamfer --init assets/checkpoints/neural_rrt_2d_waste_energy_ds --steer-mix convex \
  --ds-detach-own --ds-conjuncts --steer-arrival --arrival-threshold 0.5 --arrival-top corner --quiet || exit 1
.venv/bin/python benchmarks/score_samplers.py runs/s23/waste2d_latch --out runs/s23/scores --closed-loop 50
