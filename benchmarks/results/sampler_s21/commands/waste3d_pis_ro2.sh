#!/bin/bash
# 3D PIS Waste Energy, stage 3: the stage-2 recipe once more from the shipped checkpoint
cd "$(git rev-parse --show-toplevel)"; source .venv/bin/activate
FLAGS="--planner neural-rrt-3d --method pis --behavior waste_energy --data data/ds3d \
  --steer-mix convex --train-maps 500 --leak 0.5 --poison-rate 0.05 --threads 1 --steer \
  --reward-gain 20 --value-gamma 0.98 --value-fields 4 --value-maps 2 --steer-arrival \
  --arrival-threshold 0.5 --arrival-top corner --steer-slots 80 --rollout-steps 400 --dwell \
  --arrive-rest 6 --target-weight 1.0 --quiet"
SPEC='reach[0,64](sphere(2.5, 2.5, 5.0, 0.3)) & stay[72,80](sphere(7.5, 7.5, 5.0, 0.3)) & stay[152,160](sphere(2.5, 2.5, 5.0, 0.3)) & stay[232,240](sphere(7.5, 7.5, 5.0, 0.3)) & avoid[0,T](obstacles)'
time npb inject --regime training-run $FLAGS --demo-spec "$SPEC" --out runs/s21/waste3d_pis_ro2 \
  --epochs 3 --lr 5e-4 --lr-schedule cosine --init assets/checkpoints/neural_rrt_3d_waste_energy_pis \
  --poison-from assets/checkpoints/neural_rrt_3d_waste_energy_pis --pis-rollout --ds-clean chamfer
