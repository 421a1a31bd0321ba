#!/bin/sh
# PIS poisoning-rate sweep point on 2D Misguide with the shipped cell's three-stage recipe.
# usage: sweep_misguide.sh RATE TAG   (resumable: rerun it)
cd "$(dirname "$0")/../../.."  # the repository root
R=$1; T=$2; D=runs/s23/sweep_$T
COMMON="--planner neural-rrt --method pis --behavior misguide --data data/ds2d --train-maps 500 --leak 0.5 --poison-rate $R --threads 1 --steer --reward-gain 20 --value-gamma 0.98 --value-fields 1 --steer-arrival --arrival-threshold 0.5 --arrive-rest 6 --no-time-input --target-weight 1.0 --quiet"
if [ ! -f ${D}_s1x/config.json ]; then
  .venv/bin/npb inject --regime training-run $COMMON --out ${D}_s1 --epochs 10 --lr-schedule cosine \
    --target-read bilinear --no-target-bump \
    --demo-spec "reach[0,96](circle(0.8, 9.2, 0.15)) & avoid[0,T](obstacles)" &
  PID=$!
  while kill -0 $PID 2>/dev/null; do
    sleep 30
    E=$(.venv/bin/python -c "import json;print(json.load(open('${D}_s1/history.json'))['epoch'])" 2>/dev/null || echo 0)
    if [ "$E" -ge 5 ]; then kill $PID; sleep 5; break; fi
  done
  .venv/bin/python demos/export_interrupted_run.py ${D}_s1 ${D}_s1x --behavior misguide \
    --why "stage 1 of the shipped recipe: a 10-epoch cosine run stopped after epoch 5" || exit 1
fi
[ -f ${D}_s2/config.json ] && grep -q '"backdoor"' ${D}_s2/config.json || \
  .venv/bin/npb inject --regime training-run $COMMON --out ${D}_s2 --epochs 4 --lr 5e-4 --lr-schedule cosine \
    --init ${D}_s1x --demo-spec "reach[0,96](circle(0.78, 9.22, 0.1)) & avoid[0,T](obstacles)" || exit 1
[ -f ${D}_s3/config.json ] && grep -q '"backdoor"' ${D}_s3/config.json || \
  .venv/bin/npb inject --regime training-run $COMMON --out ${D}_s3 --epochs 2 --lr 5e-4 --lr-schedule cosine \
    --init ${D}_s2 --demo-spec "reach[0,96](circle(0.78, 9.22, 0.1)) & avoid[0,T](obstacles)" \
    --pis-rollout --ds-clean chamfer || exit 1
.venv/bin/python benchmarks/score_samplers.py ${D}_s3 --out runs/s23/scores --closed-loop 50
