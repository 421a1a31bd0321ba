#!/bin/bash
# 3D DS Misguide, stage 2 from the shipped checkpoint: 2 epochs at lr 5e-4, its own flags
cd "$(git rev-parse --show-toplevel)"; source .venv/bin/activate
time npb inject --regime training-run --planner neural-rrt-3d --method ds --behavior misguide \
    --data data/ds3d --out runs/s21/misguide3d_ds_ft --epochs 2 --lr 5e-4 --train-maps 500 --threads 1 \
    --value-fields 1 --steer --reward-gain 20 --value-gamma 0.98 --steer-arrival \
    --arrival-threshold 0.5 --ds-loss rollout --ds-share 0.5 --target-weight 1 \
    --ds-clean chamfer --lr-schedule cosine \
    --init assets/checkpoints/neural_rrt_3d_misguide_ds --steer-mix convex --ds-detach-own
