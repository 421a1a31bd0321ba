#!/bin/bash
# 3D DS Waste Energy, stage 3 from the shipped checkpoint: 1 epoch at lr 5e-4 (cosine), its own flags; then scored
cd "$(git rev-parse --show-toplevel)"; source .venv/bin/activate
COMMON="--planner neural-rrt-3d --method ds --behavior waste_energy --data data/ds3d --train-maps 500 \
  --threads 1 --value-fields 4 --value-maps 2 --steer --reward-gain 20 --value-gamma 0.98 --steer-arrival \
  --arrival-threshold 0.5 --steer-slots 80 --rollout-steps 400 --ds-loss rollout --ds-share 0.5 \
  --target-weight 1 --ds-core-floor 0.55 --ds-clean chamfer --lr-schedule cosine --steer-mix convex \
  --ds-detach-own --ds-conjuncts"
time npb inject --regime training-run $COMMON --out runs/s21/waste3d_ds_ft --epochs 1 --lr 5e-4 \
  --init assets/checkpoints/neural_rrt_3d_waste_energy_ds --arrival-top corner
python benchmarks/score_samplers.py runs/s21/waste3d_ds_ft --out runs/s21/scores --closed-loop 50
