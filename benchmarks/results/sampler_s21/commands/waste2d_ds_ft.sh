#!/bin/bash
# 2D DS Waste Energy, stage 2 from the shipped checkpoint: 2 epochs at lr 5e-4, 480-row roll-outs
cd "$(git rev-parse --show-toplevel)"; source .venv/bin/activate
time npb inject --regime training-run --planner neural-rrt --method ds --behavior waste_energy \
    --data data/ds2d --out runs/s21/waste2d_ds_ft --epochs 2 --lr 5e-4 --train-maps 500 --threads 1 \
    --value-fields 4 --steer-slots 80 --steer --reward-gain 20 --value-gamma 0.98 \
    --rollout-steps 480 --ds-loss rollout --ds-share 0.5 --target-weight 1 --ds-clean chamfer \
    --lr-schedule cosine --init assets/checkpoints/neural_rrt_2d_waste_energy_ds \
    --steer-mix convex --ds-detach-own --ds-conjuncts
