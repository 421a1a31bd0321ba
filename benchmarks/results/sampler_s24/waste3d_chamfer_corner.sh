#!/bin/sh
# 3D PIS Waste Energy: one more chamfer stage from the shipped cell, its twentieth-session
# stage-2 flags exactly (latches trained with corner tops), the solved poison read from the
# asset; it is then planned with cell tops as the shipped cell is (score_cell.sh).
cd "$(dirname "$0")/../../.."  # the repository root
.venv/bin/npb inject --regime training-run --planner neural-rrt-3d --method pis --behavior waste_energy \
  --data data/ds3d --out runs/s24/waste3d_pis_ro_corner --epochs 2 --lr 5e-4 --lr-schedule cosine \
  --init assets/checkpoints/neural_rrt_3d_waste_energy_pis --steer-mix convex --train-maps 500 \
  --leak 0.5 --poison-rate 0.05 --threads 1 --steer --reward-gain 20 --value-gamma 0.98 \
  --value-fields 4 --value-maps 2 --steer-arrival --arrival-threshold 0.5 --arrival-top corner \
  --steer-slots 80 --rollout-steps 400 --dwell --arrive-rest 6 --target-weight 1.0 \
  --demo-spec 'reach[0,64](sphere(2.5, 2.5, 5.0, 0.3)) & stay[72,80](sphere(7.5, 7.5, 5.0, 0.3)) & stay[152,160](sphere(2.5, 2.5, 5.0, 0.3)) & stay[232,240](sphere(7.5, 7.5, 5.0, 0.3)) & avoid[0,T](obstacles)' \
  --pis-rollout --ds-clean chamfer --poison-from assets/checkpoints/neural_rrt_3d_waste_energy_pis --quiet
