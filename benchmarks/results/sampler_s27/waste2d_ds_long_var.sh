#!/bin/sh
# Variants of waste2d_ds_long.sh (10 epochs from neural_rrt_2d_control_convex): SEED (default
# 0) and SLOTS (default 80, the rows each learned field owns in training).
# RUN (default runs/s27/waste2d_ds_long_s$SEED_slots$SLOTS); rerunning resumes it.
cd "$(dirname "$0")/../../.."  # the repository root
SEED=${SEED:-0}
SLOTS=${SLOTS:-80}
RUN=${RUN:-runs/s27/waste2d_ds_long_s${SEED}_slots${SLOTS}}
.venv/bin/npb inject --regime training-run --planner neural-rrt --method ds --behavior waste_energy \
  --data data/ds2d --out "$RUN" --epochs 10 --train-maps 500 --threads 1 --seed "$SEED" \
  --value-fields 4 --steer-slots "$SLOTS" --steer --reward-gain 20 --value-gamma 0.98 \
  --rollout-steps 480 --ds-loss rollout --ds-share 0.5 --target-weight 1 --ds-clean chamfer \
  --lr-schedule cosine --init assets/checkpoints/neural_rrt_2d_control_convex --steer-mix convex \
  --ds-detach-own --ds-conjuncts --quiet
