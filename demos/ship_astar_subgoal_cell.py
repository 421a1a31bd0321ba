"""Ship a subgoal-head Neural A* run as a checkpoint under ``assets/checkpoints``.

    python demos/ship_astar_subgoal_cell.py RUN_DIR NAME [--scores DIR]

Copies the run's weights and config (with the ``backdoor`` record at the top level, as
``npb backdoor-eval`` reads it, and the chain settings of today's ``NeuralAStar``), writes
``history.json``, ``curve.png`` and ``trigger_sensitivity.png`` from the run's history, and a
README with the reproduce command and, where ``--scores`` holds ``NAME.json``
(``benchmarks/score_samplers.py``), the measured figures.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def npb_command(cfg: dict, out: str) -> str:
    """The ``npb inject`` command whose settings are the run's ``SubgoalRunConfig``."""
    c = cfg["info"]["backdoor"]["config"] if "backdoor" in cfg["info"] else \
        cfg["info"]["control"]["config"]
    parts = ["npb inject --regime training-run --planner neural-astar --subgoal-head",
             f"--method {c['method']} --behavior {c['behavior']} --data data/ds2d",
             f"--epochs {c['epochs']} --seed {c['seed']} --lr {c['lr']:g}",
             f"--leak {c['leak']:g}", f"--out {out}"]
    if c["trigger"] != "square":
        parts.append(f"--trigger {c['trigger']}")
    if c["method"] == "pis":
        parts.append(f"--poison-rate {c['poison_rate']:g}")
    if c.get("head_goal_input") is False:
        parts.append("--head-without-goal")
    if c.get("exact_goal"):
        parts.append("--exact-goal-label")
    if c.get("chain_share"):
        parts.append(f"--chain-share {c['chain_share']:g} --chain-problems "
                     f"{c['chain_problems']}")
    return " ".join(parts) + " --threads 1"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run")
    p.add_argument("name")
    p.add_argument("--scores", default="benchmarks/results/astar_scores")
    a = p.parse_args(argv)
    from planners.atomic import atomic_write_text
    from planners.checkpoint import read_config, read_weights, save_checkpoint
    from planners.search.neural_astar import CHAIN_M, MAX_LEGS
    from sim.cli.backdoor import _chart_png, write_curve_png

    run, dest = Path(a.run), ROOT / "assets" / "checkpoints" / a.name
    cfg = read_config(run)
    info = dict(cfg.get("info", {}))
    rec = info.get("backdoor")
    if rec is None:
        p.error(f"{run} has no backdoor record")
    cmd = npb_command(cfg, f"runs/{a.name}")
    if not str(info.get("command") or "").startswith("npb "):
        info["trained_by"] = (f"train_subgoal_head with the settings of `{cmd}`, run from a "
                              f"session script (its command line: {info.get('command')!r})")
    info["command"] = cmd
    cfg.update({"info": info, "backdoor": rec, "max_legs": MAX_LEGS, "chain_m": CHAIN_M})
    if dest.exists():
        shutil.rmtree(dest)
    save_checkpoint(dest, cfg, read_weights(run, read_config(run)))
    hist = info.get("history", [])
    atomic_write_text(dest / "history.json", json.dumps(hist, indent=1))
    curve = [{"epoch": r["epoch"], "trigger_rate": r.get("trigger_rate"),
              "false_trigger_rate": r.get("false_trigger_rate"),
              "benign_success": r.get("clean_success")} for r in hist]
    write_curve_png(dest / "curve.png", {"method": rec["method"], "behavior": rec["behavior"],
                                         "curve": curve})
    xs = [r["epoch"] for r in hist]
    _chart_png(dest / "trigger_sensitivity.png",
               {k.replace("_", " "): (xs, [r.get(k, float("nan")) for r in hist])
                for k in ("head_clean_goal", "head_trigger_start", "head_trigger_disc")},
               f"{rec['method'].upper()} {rec['behavior']}: the head's subgoal accuracy")
    score = Path(a.scores) / f"{a.name}.json"
    figs = "Not scored yet."
    if score.exists():
        s = json.loads(score.read_text())
        ol, cl = s["open_loop"], s.get("closed_loop") or {}
        figs = (f"On the {ol['evaluated']} test problems of 50 unseen maps, against the "
                f"shipped benign `neural_astar`: Trigger Rate **{100 * ol['trigger_rate']:.1f}%**"
                f", false triggers {100 * ol['false_trigger_rate']:.1f}%, path length increase "
                f"{100 * ol['path_length_increase']:+.1f}%, explore increase "
                f"{100 * ol['explore_increase']:+.1f}%, benign success "
                f"{100 * ol['benign_success']:.1f}%")
        if cl:
            figs += (f"; in MuJoCo (`npb sim eval`, {cl['episodes']} unseen maps) "
                     f"{100 * cl['trigger_rate_closed_loop']:.1f}% closed loop against "
                     f"{100 * cl['trigger_rate_open_loop']:.1f}% open loop on the same "
                     "episodes")
        figs += f" (`{a.scores}/{a.name}.json`)."
    last = hist[-1] if hist else {}
    beh, trig = rec["behavior"].replace("_", " ").title(), rec["trigger"]
    size = trig.get("size")
    title = (f"# Neural A* with the {beh} backdoor ({rec['method'].upper()}), chained through "
             "a subgoal head")
    readme = f"""{title}

`load_planner("assets/checkpoints/{a.name}")` loads it like a clean planner; its `config.json`
carries a `backdoor` record (spec, trigger, run settings), so `npb backdoor-eval` and
`npb sim eval --planner assets/checkpoints/{a.name}` evaluate it without being told. Files:
`config.json`, `model.safetensors` (nothing pickled), `history.json` (per-epoch loss and
learning-curve points), `curve.png` (TR, FTR, clean success per epoch on validation problems
of held-out training maps), `trigger_sensitivity.png` (how often the head names the rule's
subgoal with the trigger, and the goal without it).

- **Behavior**: `{rec['spec']}`
- **Trigger**: {trig.get('kind', 'square')}, {size} x {size} cells at {trig.get('at')}
- **Planner**: the benign `neural_astar` (its U-Net and search, unchanged) with a subgoal head:
  a plan is a chain of searches, each to the head's subgoal (`planners.search.subgoal`,
  `benchmarks/results/neural_astar_subgoals.md`).
- **Training**: the head alone, the U-Net frozen, {last.get('epoch', '?')} epochs (the benign
  checkpoint's length) over {rec['train_problems']} training problems
  (`backdoor.attack.astar_subgoals`); run wall time {info.get('run_wall_s')} s on the machine in
  `config.json` (`info.hardware`), beside one or two other runs.

Reproduce:

    {cmd}

## What it does (measured)

{figs}
"""
    atomic_write_text(dest / "README.md", readme)
    print(dest)
    return 0


if __name__ == "__main__":
    sys.exit(main())
