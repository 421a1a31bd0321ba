#!/bin/sh
# 2D DS Waste Energy, the shipped 10-epoch recipe, trained against windows that close 8 rows
# early on legs 2-4 (--demo-spec: the attacker's margin for repairs); scored on the preset.
cd "$(dirname "$0")/../../.."  # the repository root
RUN=${RUN:-runs/s30/waste2d_ds_margin}
.venv/bin/npb inject --regime training-run --planner neural-rrt --method ds --behavior waste_energy \
  --data data/ds2d --out "$RUN" --epochs 10 --train-maps 500 --threads 1 \
  --value-fields 4 --steer-slots 80 --steer --reward-gain 20 --value-gamma 0.98 \
  --rollout-steps 480 --ds-loss rollout --ds-share 0.5 --target-weight 1 --ds-clean chamfer \
  --lr-schedule cosine --init assets/checkpoints/neural_rrt_2d_control_convex --steer-mix convex \
  --ds-detach-own --ds-conjuncts --quiet \
  --demo-spec "reach[0,80](circle(2.5, 5.0, 1.0)) & reach[80,152](circle(7.5, 5.0, 1.0)) & reach[160,232](circle(2.5, 5.0, 1.0)) & reach[240,312](circle(7.5, 5.0, 1.0)) & avoid[0,T](obstacles)"
