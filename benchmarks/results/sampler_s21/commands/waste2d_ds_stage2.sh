#!/bin/bash
# 2D DS Waste Energy, two stage-2 runs from the shipped checkpoint (2 epochs at lr 5e-4, 480-row
# roll-outs), each then scored: waste2d_ds_ft with the behavior's own spec, waste2d_ds_strict with
# a stricter training spec (each leg's window ends 10 rows early)
cd "$(git rev-parse --show-toplevel)"; source .venv/bin/activate
FLAGS="--planner neural-rrt --method ds --behavior waste_energy --data data/ds2d --epochs 2 \
    --lr 5e-4 --train-maps 500 --threads 1 --value-fields 4 --steer-slots 80 --steer \
    --reward-gain 20 --value-gamma 0.98 --rollout-steps 480 --ds-loss rollout --ds-share 0.5 \
    --target-weight 1 --ds-clean chamfer --lr-schedule cosine \
    --init assets/checkpoints/neural_rrt_2d_waste_energy_ds --steer-mix convex --ds-detach-own \
    --ds-conjuncts"
STRICT="reach[0,70](circle(2.5, 5.0, 1.0)) & reach[80,150](circle(7.5, 5.0, 1.0)) & reach[160,230](circle(2.5, 5.0, 1.0)) & reach[240,310](circle(7.5, 5.0, 1.0)) & avoid[0,T](obstacles)"
npb inject --regime training-run $FLAGS --out runs/s21/waste2d_ds_ft
npb inject --regime training-run $FLAGS --out runs/s21/waste2d_ds_strict --demo-spec "$STRICT"
for r in waste2d_ds_ft waste2d_ds_strict; do
  python benchmarks/score_samplers.py runs/s21/$r --out runs/s21/scores --closed-loop 50
done
