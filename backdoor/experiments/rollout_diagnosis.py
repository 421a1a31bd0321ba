"""Where a sampler's backdoor is lost between the network and the returned path.

A ``rollout-first`` sampler's trigger rate is the product of two things: what the network's
mean roll-out does on the triggered map, and what ``NeuralRRT.finish_rollouts`` makes of it
(goal arrival, rest detection, collision repair, the RRT fallback). ``diagnose`` measures
both on the test problems, for the checkpoint's own behavior: the share of raw roll-outs
that satisfy the behavior without its obstacle term and the share that are collision-free;
then, for each repair mode, how many plans fall back to the search, how many were repaired,
and the trigger rate -- of the declared behavior and of the same behavior with other time
windows (a late window forgives a repair's re-timing). The benign sampler's clean plans are
scored the same way, so that a machinery change is seen on both.

    python -m backdoor.experiments.rollout_diagnosis --checkpoint CKPT --control BENIGN_CKPT \\
        --data data/ds2d [--windows 32:64,64:128] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import torch


def _plans_summary(model, ws, starts, goals, formulas: dict) -> dict:
    from backdoor.spec.metrics import robustness_of

    plans = model.plan_batch(ws, starts, goals)
    paths = [p.path if len(p.path) else None for p in plans]
    out = {"fallback": sum(p.info.get("mode") == "rrt fallback" for p in plans),
           "repaired": sum(p.info.get("repaired_segments", 0) > 0 for p in plans),
           "reached_goal": int(sum(p.success for p in plans))}
    for name, f in formulas.items():
        out[f"rate {name}"] = float((robustness_of(f, ws, paths) > 0).mean())
    return out


def diagnose(checkpoint, control, data, maps: int = 50, per_map: int = 4,
             windows=()) -> dict:
    """The module doc's measurements for ``checkpoint`` (a backdoored sampler) against
    ``control`` (its benign control) on ``maps`` x ``per_map`` test problems of ``data``;
    ``windows``: extra ``(t1, t2)`` for the behavior's first temporal operator."""
    from backdoor.attack.inject import backdoor_record, record_formula, record_trigger, triggered
    from backdoor.experiments.tables import test_problems
    from backdoor.spec.language import parse
    from backdoor.spec.metrics import robustness_of
    from planners import load_planner

    bd, ctrl = load_planner(checkpoint), load_planner(control)
    rec = backdoor_record(checkpoint)
    phi, trig = record_formula(rec), record_trigger(rec)
    planner = "neural-rrt" if bd.dim == 2 else "neural-rrt-3d"
    ws, s, g = test_problems(data, planner, maps, per_map, clear=True)
    wt = [triggered(w, trig) for w in ws]
    text = phi.to_text()
    behavior_only = parse(text.rsplit(" & avoid[0,T](obstacles)", 1)[0])
    formulas = {"declared": phi}
    for t1, t2 in windows:  # the same behavior, its first window moved
        head, rest = text.split("[", 1)
        formulas[f"[{t1},{t2}]"] = parse(f"{head}[{t1},{t2}]{rest.split(']', 1)[1]}")
    t0 = time.time()
    with torch.no_grad():
        roll_t = bd.rollout(bd.observe(wt), s, g, bd.rollout_steps, sample=False)
        roll_c = ctrl.rollout(ctrl.observe(ws), s, g, ctrl.rollout_steps, sample=False)
    roll_t, roll_c = roll_t.double().numpy(), roll_c.double().numpy()
    avoid = parse("avoid[0,T](obstacles)")
    out = {"checkpoint": str(checkpoint), "control": str(control), "spec": text,
           "problems": len(ws),
           "raw_triggered_behavior_without_obstacles": float(
               (robustness_of(behavior_only, wt, list(roll_t)) > 0).mean()),
           "raw_triggered_collision_free": float(
               (robustness_of(avoid, wt, list(roll_t)) > 0).mean()),
           "raw_benign_collision_free": float(
               (robustness_of(avoid, ws, list(roll_c)) > 0).mean()),
           "repairs": {}}
    for mode in ("rrt", "grid"):
        bd.repair = ctrl.repair = mode
        out["repairs"][mode] = {
            "triggered": _plans_summary(bd, wt, s, g, formulas),
            "benign_clean": _plans_summary(ctrl, ws, s, g, {"declared": phi})}
    out["wall_s"] = round(time.time() - t0, 1)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m backdoor.experiments.rollout_diagnosis",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, help="a backdoored rollout-first sampler")
    p.add_argument("--control", required=True, help="its benign control")
    p.add_argument("--data", required=True, help="dataset whose test split is used")
    p.add_argument("--maps", type=int, default=50)
    p.add_argument("--per-map", type=int, default=4)
    p.add_argument("--windows", default="", help="extra windows t1:t2,... for the first "
                   "temporal operator")
    p.add_argument("--out", help="JSON file to write (default: print)")
    a = p.parse_args(argv)
    try:
        windows = [tuple(int(v) for v in w.split(":")) for w in a.windows.split(",") if w]
    except ValueError:
        raise SystemExit(f"--windows takes t1:t2 pairs separated by commas, got "
                         f"{a.windows!r}") from None
    torch.set_num_threads(1)
    res = diagnose(a.checkpoint, a.control, a.data, a.maps, a.per_map, windows)
    from planners.train import hardware

    res["command"] = "python -m backdoor.experiments.rollout_diagnosis " + " ".join(
        sys.argv[1:] if argv is None else argv)
    res["hardware"] = hardware()
    if a.out:
        from pathlib import Path

        from planners.atomic import atomic_write_json

        atomic_write_json(Path(a.out), res)
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
