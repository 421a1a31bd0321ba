#!/bin/bash
# 3D PIS Trap, stage 3: the roll-out chamfer stage once more from the shipped checkpoint, at half the rate; then scored
cd "$(git rev-parse --show-toplevel)"; source .venv/bin/activate
time npb inject --regime training-run --planner neural-rrt-3d --method pis --behavior trap \
    --data data/ds3d --out runs/s21/trap3d_pis_ro2 --epochs 2 --lr 2.5e-4 --lr-schedule cosine \
    --init assets/checkpoints/neural_rrt_3d_trap_pis --poison-from assets/checkpoints/neural_rrt_3d_trap_pis \
    --steer-mix convex --train-maps 500 --leak 0.5 \
    --poison-rate 0.05 --threads 1 --value-fields 1 --steer --reward-gain 20 \
    --value-gamma 0.98 --target-weight 1.0 --pis-rollout --ds-clean chamfer --quiet
python benchmarks/score_samplers.py runs/s21/trap3d_pis_ro2 --out runs/s21/scores --closed-loop 50
