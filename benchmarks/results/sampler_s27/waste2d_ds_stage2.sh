#!/bin/sh
# Stage 2 of 2D DS Waste Energy: 3 epochs at lr 3e-4 (cosine) from the 10-epoch run
# (waste2d_ds_long.sh, its epoch-6 weights), the same recipe otherwise; SLOTS (default 80)
# sets the rows each learned field owns.
# INIT (default runs/s27/waste2d_ds_long) and RUN (default runs/s27/waste2d_ds_stage2).
cd "$(dirname "$0")/../../.."  # the repository root
INIT=${INIT:-runs/s27/waste2d_ds_long}
RUN=${RUN:-runs/s27/waste2d_ds_stage2}
.venv/bin/npb inject --regime training-run --planner neural-rrt --method ds --behavior waste_energy \
  --data data/ds2d --out "$RUN" --epochs 3 --lr 3e-4 --train-maps 500 --threads 1 \
  --value-fields 4 --steer-slots "${SLOTS:-80}" --steer --reward-gain 20 --value-gamma 0.98 \
  --rollout-steps 480 --ds-loss rollout --ds-share 0.5 --target-weight 1 --ds-clean chamfer \
  --lr-schedule cosine --init "$INIT" --steer-mix convex \
  --ds-detach-own --ds-conjuncts --quiet
