#!/bin/sh
# 2D DS Waste Energy trained as long as its benign control (10 epochs, cosine) from
# neural_rrt_2d_control_convex, the shipped cell's recipe otherwise, with the 480-row
# roll-outs the shipped cell plans with (session 24's script; its runs never finished).
# The run folder is RUN (default runs/s27/waste2d_ds_long); rerunning resumes it.
cd "$(dirname "$0")/../../.."  # the repository root
RUN=${RUN:-runs/s27/waste2d_ds_long}
.venv/bin/npb inject --regime training-run --planner neural-rrt --method ds --behavior waste_energy \
  --data data/ds2d --out "$RUN" --epochs 10 --train-maps 500 --threads 1 \
  --value-fields 4 --steer-slots 80 --steer --reward-gain 20 --value-gamma 0.98 \
  --rollout-steps 480 --ds-loss rollout --ds-share 0.5 --target-weight 1 --ds-clean chamfer \
  --lr-schedule cosine --init assets/checkpoints/neural_rrt_2d_control_convex --steer-mix convex \
  --ds-detach-own --ds-conjuncts --quiet
