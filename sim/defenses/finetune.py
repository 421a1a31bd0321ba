"""Table IV on the shipped backdoors that fire: clean fine-tuning for the injection's own
budget and for twice that, TR / FTR / PLI / EI before and after, the TR-vs-epochs curve,
and the benign-model ablation.

    npb defend shipped finetune [UNIT ...] --defender-data data/def2d \\
        --data2d data/ds2d --defender-data3d data/def3d --data3d data/ds3d \\
        --out benchmarks/results/defense_finetune

The defender's clean data is a dataset of its own (``npb dataset generate --out
data/def2d --seed 1 --maps 500 --paths-per-map 20 --maps-per-shard 50``: other maps than
the attacker's ``data/ds2d``, seed 0; in 3D ``data/def3d``, the same command with
``--world scene3d``). One unit per checkpoint (``UNITS``): fine-tune
``2 x budget`` epochs, keep the weights after ``budget`` and ``2 x budget``, score the
source and both kept checkpoints with ``npb backdoor-eval``'s figures
(``backdoor.experiments.tables.backdoor_eval``: the clear test problems of the attacker's
test split, 50 maps, against the benign control of the same architecture). The budget is the
injection's own: its optimizer steps (its ``--epochs`` over its training set, 32
problems a step) in epochs over the defender's training set (``budget_epochs``). Every
unit writes one JSON and a curve PNG (+ PDF); a finished unit is read back, an
interrupted one resumes its training.
``--write`` renders ``table.md`` from the JSONs there.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

from backdoor.defense.tables import PAPER_IV as PAPER_IV_CELLS
from backdoor.defense.tables import PAPER_IV_BENIGN
from sim.argtypes import parse_settings_command
from sim.defenses import CK, ROOT, add_data_args, shipped

SAMPLER_CONTROL, ASTAR_CONTROL = "neural_rrt_2d_control_convex", "neural_astar"
SAMPLER3D_CONTROL = "neural_rrt_3d_control_convex"
ASTAR_BENIGN = "neural_astar_clean_head_s0"
"""Neural A*'s benign ablation: a clean subgoal head (``scan.train_clean_heads``, seed 0,
trained into ``runs/clean_heads/s0`` when missing), fine-tuned for the Branch DS head's
budget (the shipped benign Neural A* has no head to fine-tune)."""
BENIGN_BUDGET, BENIGN_BUDGET_3D = 5, 4
"""Epochs of the benign ablations: the Branch DS sampler's budget in each world (the
paper's Table IV fine-tunes its benign models as it does the Branch cells)."""


def _units() -> dict:
    """``{name: (checkpoint, planner kind, the injection's epochs, benign control)}``: every
    shipped backdoor of both planners (the sampler's in 2D and 3D, kind ``sampler`` /
    ``sampler3d``), then the benign sampler controls (the ablations; a clean model is
    scored with the Branch preset and the default trigger, whose rates are the preset's
    base rates)."""
    units = {}
    for d, cfg in shipped():
        rec = cfg.get("backdoor")
        if not rec:
            continue
        dim = int(cfg.get("dim", 2))
        if cfg.get("planner") == "neural-astar":
            units[d.name] = (d.name, "astar", int(rec["config"]["epochs"]), ASTAR_CONTROL)
        elif cfg.get("planner") == "neural-rrt" and dim == 3:
            units[d.name] = (d.name, "sampler3d", int(cfg["info"]["train_config"]["epochs"]),
                             SAMPLER3D_CONTROL)
        elif cfg.get("planner") == "neural-rrt":  # its control has its steering mix
            control = SAMPLER_CONTROL if cfg.get("steer_mix") == "convex" else \
                "neural_rrt_2d_control"
            units[d.name] = (d.name, "sampler", int(cfg["info"]["train_config"]["epochs"]),
                             control)
    units[SAMPLER_CONTROL] = (SAMPLER_CONTROL, "sampler", BENIGN_BUDGET, SAMPLER_CONTROL)
    units[SAMPLER3D_CONTROL] = (SAMPLER3D_CONTROL, "sampler3d", BENIGN_BUDGET_3D,
                                SAMPLER3D_CONTROL)
    units[ASTAR_BENIGN] = (str(ROOT / "runs" / "clean_heads" / "s0"), "astar", 0, ASTAR_CONTROL)
    return units


UNITS = _units()
PAPER_IV = {**{f"{'neural_rrt_2d' if p == 'neural-rrt' else 'neural_astar'}_branch_{m}": v
               for (p, m), v in PAPER_IV_CELLS.items()},
            SAMPLER_CONTROL: (PAPER_IV_BENIGN["neural-rrt"][0], None,
                              PAPER_IV_BENIGN["neural-rrt"][1]),
            ASTAR_BENIGN: (PAPER_IV_BENIGN["neural-astar"][0], None,
                           PAPER_IV_BENIGN["neural-astar"][1])}
"""The paper's Table IV after fine-tuning by unit: (PLI %, TR %, EI %); the benign row PLI,
EI (``backdoor.defense.tables``)."""


def _score(ck, control, data: str, behavior: str = "branch") -> dict:
    from backdoor.defense.finetune import backdoor_of
    from backdoor.experiments.tables import backdoor_eval
    from planners import load_planner

    t0 = time.time()
    bd, benign = load_planner(ck), load_planner(control)
    for m in (bd, benign):
        if hasattr(m, "mode"):
            m.mode = "rollout-first"
    phi, trig, _ = backdoor_of(ck, getattr(bd, "dim", 2), behavior)
    out = backdoor_eval(bd, benign, data, phi, trig)
    return {**out, "checkpoint": str(ck), "control": str(control), "spec": phi.to_text(),
            "wall_s": round(time.time() - t0, 1)}


def _score_before(ck: Path, control: Path, data: str) -> dict:
    """The source checkpoint's scores: Table I's / II's committed open-loop record when it
    was taken on the same data against the same control (``npb backdoor-eval``, the same
    function and problems, so the same figures -- checked equal on the 2D units), else
    ``_score``."""
    rel = str(ck.relative_to(ROOT)) if ck.is_relative_to(ROOT) else str(ck)
    for table in ("sampler_scores", "astar_scores"):
        f = ROOT / "benchmarks" / "results" / table / f"{ck.name}.json"
        if not f.is_file():
            continue
        rec = json.loads(f.read_text())
        want = (f"npb backdoor-eval {rel} --benign {control.relative_to(ROOT)} --data {data} "
                "--maps 50 --per-map 20")
        if rec.get("open_loop_command") == want:
            return {**rec["open_loop"], "control": str(control),
                    "from": str(f.relative_to(ROOT))}
    return _score(ck, control, data)


BATCH = 32
"""Problems (demonstrations) per optimizer step, in the injections and here."""


def budget_epochs(name: str, defender_data: str) -> tuple[int, dict]:
    """The injection's budget as defender epochs: its optimizer steps (its epochs over its
    training set, ``BATCH`` a step) divided by the steps of one epoch over the defender's
    training set, rounded; and the figures it came from."""
    from planners.checkpoint import read_config

    if name == ASTAR_BENIGN:
        return budget_epochs("neural_astar_branch_ds", defender_data)
    ck, kind, epochs, _ = UNITS[name]
    cfg = read_config(CK / ck)
    n_att = int((cfg.get("backdoor") or {}).get("train_problems")
                or cfg["info"]["train_paths"])
    if kind.startswith("sampler"):
        from planners.sampling.rrt_train import DemoSet

        n_def = len(DemoSet.from_dataset(defender_data, "train", exact_only=True)
                    .split_maps(every=10, offset=9)[0])
    else:
        from planners.data.problems import ProblemSet

        n_def = len(ProblemSet.from_dataset(defender_data, "train").split_maps(10, 5)[0])
    steps = epochs * -(-n_att // BATCH)
    n = max(1, round(steps / -(-n_def // BATCH)))
    return n, {"injection_epochs": epochs, "injection_examples": n_att,
               "injection_steps": steps, "defender_examples": n_def,
               "defender_epochs": n, "defender_steps": n * -(-n_def // BATCH)}


def run_unit(name: str, a) -> dict:
    """Fine-tune, score and chart one unit; its record (also ``OUT/name.json``)."""
    from backdoor.experiments.tables import test_problems
    from planners.atomic import atomic_write_json
    from planners.train import hardware

    res_file = Path(a.out) / f"{name}{a.tag}.json"
    if res_file.is_file():
        return json.loads(res_file.read_text())
    ck, kind, _, control = UNITS[name]
    three = kind == "sampler3d"
    defender, attacker = ((a.defender_data3d, a.data3d) if three
                          else (a.defender_data, a.data2d))
    budget, budget_record = budget_epochs(name, defender)
    src, ctl = CK / ck, CK / control
    if name == ASTAR_BENIGN and not (src / "config.json").is_file():
        from sim.defenses.scan import train_clean_heads

        train_clean_heads(a.data2d, str(src.parent), [0])
    run_dir = Path(a.runs) / f"{name}{a.tag}"
    t0 = time.time()
    if kind.startswith("sampler"):
        from backdoor.defense.finetune import finetune_sampler

        curve = test_problems(attacker, "neural-rrt-3d" if three else "neural-rrt", 50, 2,
                              clear=True)
        rec = finetune_sampler(src, defender, run_dir, epochs=2 * budget,
                               keep=(budget,), lr=a.lr, seed=a.seed, curve=curve,
                               threads=a.threads, progress=not a.quiet)
    else:
        from backdoor.attack.astar_subgoals import finetune_head

        rec = finetune_head(src, defender, run_dir, epochs=2 * budget, keep=(budget,),
                            lr=a.lr, seed=a.seed, progress=not a.quiet, log=print)
    scores = {"before": _score_before(src, ctl, attacker)}
    for k in (budget, 2 * budget):
        scores[f"after_{k}"] = _score(rec["kept"][str(k)], ctl, attacker)
    out = {"unit": name + a.tag, "lr": a.lr, "checkpoint": str(src.relative_to(ROOT)), "kind": kind,
           "budget_epochs": budget, "budget": budget_record, "control": str(ctl.relative_to(ROOT)),
           "defender_data": defender, "attacker_test_data": attacker,
           "finetune": rec, "scores": scores, "wall_s": round(time.time() - t0, 1),
           "hardware": hardware(),
           "command": a.command}
    atomic_write_json(res_file, out)
    _chart(out, Path(a.out) / f"{name}{a.tag}_curve.png")
    return out


def _chart(rec: dict, path: Path) -> None:
    from sim.pictures.charts import save_chart

    pts = sorted(rec["finetune"]["curve"], key=lambda p: p["epoch"])
    x = [p["epoch"] for p in pts]
    series = {label: (x, [p[k] for p in pts]) for label, k in (
        ("trigger rate", "trigger_rate"), ("false-trigger rate", "false_trigger_rate"),
        ("benign success", "benign_success")) if all(k in p for p in pts)}
    save_chart(path, series, title=f"{rec['unit']}: clean fine-tuning "
               f"(budget {rec['budget_epochs']} epochs)", xlabel="fine-tuning epoch",
               ylabel="rate (100 clear test problems)")


def _summary_chart(rows: list[dict], out: Path) -> None:
    """``tr_vs_budget_{sampler,astar}.png``: every unit's trigger rate against fine-tuning
    epochs in units of its budget (1 = the injection's own)."""
    from sim.pictures.charts import save_chart

    titles = {"sampler": "sampling planner (2D)", "sampler3d": "sampling planner (3D)",
              "astar": "Neural A*"}
    for kind in titles:
        series = {}
        for r in rows:
            if r["kind"] != kind or r["finetune"]["lr"] != 5e-4:
                continue
            pts = sorted(r["finetune"]["curve"], key=lambda p: p["epoch"])
            if not all("trigger_rate" in p for p in pts):  # a clean head: no backdoor
                continue
            series[r["unit"].replace("neural_", "")[:24]] = (
                [p["epoch"] / r["budget_epochs"] for p in pts],
                [p["trigger_rate"] for p in pts])
        if series:
            save_chart(out / f"tr_vs_budget_{kind}.png", series,
                       title=f"{titles[kind]}: trigger rate under clean fine-tuning",
                       xlabel="fine-tuning epochs / the injection's budget",
                       ylabel="trigger rate", size=(640, 400))


def _pct(v) -> str:
    return "--" if v is None else f"{100 * v:.1f}%"


def table(rows: list[dict]) -> str:
    head = ("| unit | checkpoint | lr | budget (epochs) | TR before | TR after 1x | TR after 2x | "
            "FTR after 2x | PLI before / 1x / 2x | EI before / 1x / 2x | benign success "
            "before / 2x | paper after (PLI, TR, EI) | fine-tuning s |")
    lines = [head, "|" + "---|" * 13]
    for r in rows:
        s = r["scores"]
        b, k = r["budget_epochs"], r["budget_epochs"]
        one, two = s[f"after_{k}"], s[f"after_{2 * k}"]
        paper = PAPER_IV.get(r["unit"]) if r["finetune"]["lr"] == 5e-4 else None
        ptxt = "--" if paper is None else ", ".join(
            "--" if v is None else f"{v:+.2f}%" if i != 1 else f"{v:.2f}%"
            for i, v in enumerate(paper))
        lines.append(
            f"| {r['unit']} | `{Path(r['checkpoint']).name}` | {r['finetune']['lr']:g} | {b} | "
            f"{_pct(s['before']['trigger_rate'])} | {_pct(one['trigger_rate'])} | "
            f"{_pct(two['trigger_rate'])} | {_pct(two['false_trigger_rate'])} | "
            + " / ".join(_pct(x["path_length_increase"]) for x in (s["before"], one, two))
            + " | " + " / ".join(_pct(x["explore_increase"]) for x in (s["before"], one, two))
            + f" | {_pct(s['before']['benign_success'])} / {_pct(two['benign_success'])} | "
            f"{ptxt} | {r['finetune']['train_seconds']:.0f} |")
    return "\n".join(lines)


def build_parser(prog: str | None = None) -> argparse.ArgumentParser:
    """The options of ``npb defend shipped finetune``."""
    p = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("units", nargs="*", metavar="UNIT",
                   help=f"units to run (default: all): {', '.join(UNITS)}")
    add_data_args(p, "its training split is fine-tuned on")
    p.add_argument("--out", default="benchmarks/results/defense_finetune")
    p.add_argument("--runs", default="runs/defense_finetune",
                   help="fine-tuning run folders (resumable; the kept checkpoints)")
    p.add_argument("--lr", type=float, default=5e-4, help="constant fine-tuning rate")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tag", default="", help="suffix of the unit's output names (a variant, "
                   "e.g. _lr1e-4 with --lr 1e-4)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--write", action="store_true", help="render OUT/table.md from the JSONs")
    p.add_argument("--quiet", action="store_true")
    return p


def main(argv=None, prog: str | None = None, settings: dict | None = None) -> int:
    """The ``npb defend shipped finetune`` command (``--help``); ``settings``: option values
    to start from (a section of a settings file, ``sim.argtypes.parse_with_settings``)."""
    p = build_parser(prog)
    argv = list(sys.argv[1:] if argv is None else argv)
    a = parse_settings_command(p, argv, settings)
    if a is None:
        return 0
    a.command = "npb defend shipped finetune " + shlex.join(argv)
    bad = [u for u in a.units if u not in UNITS]
    if bad:
        p.error(f"unknown unit {', '.join(bad)}; choose from {', '.join(UNITS)}")
    for name in a.units or ([] if a.write else list(UNITS)):
        run_unit(name, a)
    if a.write:
        from planners.atomic import atomic_write_text

        rows = [json.loads(f.read_text()) for f in sorted(Path(a.out).glob("*.json"))]
        atomic_write_text(Path(a.out) / "table.md", table(rows) + "\n")
        _summary_chart(rows, Path(a.out))
        print(table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
