#!/bin/bash
# core B: after 3D DS Misguide stage 2, score it and rescore every shipped 3D sampler with the voxel edge check
cd "$(git rev-parse --show-toplevel)"; source .venv/bin/activate
while pgrep -f "misguide3d_ds_ft --epochs" > /dev/null; do sleep 20; done
python benchmarks/score_samplers.py runs/s21/misguide3d_ds_ft --out runs/s21/scores --closed-loop 50
for c in trap_ds misguide_ds waste_energy_ds branch_ds trap_pis misguide_pis branch_pis waste_energy_pis; do
  python benchmarks/score_samplers.py assets/checkpoints/neural_rrt_3d_$c --out runs/s21/rescore3d --closed-loop 50
done
