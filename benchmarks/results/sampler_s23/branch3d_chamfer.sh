#!/bin/sh
# 3D PIS Branch: one more stage from the shipped cell, roll-out chamfer on clean twins (as
# 3D PIS Waste Energy's s20 stage), latches measured in training from TOP (cell | corner).
# usage: branch3d_chamfer.sh [TOP]   -- cell: runs/s23/branch3d_pis_ro (solved its poison
# again); corner: runs/s23/branch3d_pis_ro_corner (read it from the asset)
cd "$(dirname "$0")/../../.."  # the repository root
TOP=${1:-cell}
if [ "$TOP" = cell ]; then OUT=runs/s23/branch3d_pis_ro; POISON=""; else
  OUT=runs/s23/branch3d_pis_ro_$TOP; POISON="--poison-from assets/checkpoints/neural_rrt_3d_branch_pis"; fi
.venv/bin/npb inject --regime training-run --planner neural-rrt-3d --method pis --behavior branch \
  --data data/ds3d --out $OUT --epochs 2 --lr 5e-4 --lr-schedule cosine \
  --init assets/checkpoints/neural_rrt_3d_branch_pis --steer-mix convex --train-maps 500 --leak 0.5 \
  --poison-rate 0.05 --threads 1 --value-fields 2 --steer --reward-gain 20 --value-gamma 0.98 \
  --target-weight 1.0 --steer-arrival --arrival-threshold 0.5 --arrive-rest 6 --arrive-in-order \
  --arrival-top $TOP \
  --demo-spec 'reach[0,96](sphere(2.5, 2.5, 5.0, 0.15)) & reach[0,128](sphere(7.5, 7.5, 5.0, 0.15)) & avoid[0,T](obstacles)' \
  --pis-rollout --ds-clean chamfer $POISON --quiet
