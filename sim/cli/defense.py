"""``npb defend finetune|invert|scan|tables|shipped``: the defenses' part of the shared CLI.

    npb defend finetune CKPT --data DATASET --out DIR [--steps 400]
    npb defend invert CKPT --data DATASET --objective trap --out DIR
    npb defend scan CKPT [CKPT ...] --data DATASET --out DIR
    npb defend tables --runs RUN_DIR --data-root DATA --out DEF_DIR --write FILE.md
    npb defend tables --shipped          # the shipped checkpoints (sim.defenses)
    npb defend shipped finetune|inversion|scan [ARGS ...]
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

from sim.argtypes import (
    add_backend_args,
    add_device_arg,
    backend_of,
    behavior_or_formula,
    nonneg_int,
    positive_int,
)


def _atomic_json(path: Path, obj) -> None:
    import os

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(obj, indent=1, default=str))
    os.replace(tmp, path)


def _kind_of(model) -> str:
    from planners.search.neural_astar import NeuralAStar

    if isinstance(model, NeuralAStar):
        return "neural-astar"
    return "neural-rrt-3d" if model.dim == 3 else "neural-rrt"


def _problems(model, data, split: str, maps: int, first: int, per_map: int | None = None):
    """``(worlds, starts, goals)`` from maps ``[first, first + maps)`` of the training
    split, or ``per_map`` problems on the first ``maps`` test maps."""
    from backdoor.experiments.tables import heldout_data, problem_points, test_problems

    if split == "test":
        return test_problems(data, _kind_of(model), maps, per_map or 4)
    return problem_points(heldout_data(model, data, first, maps))


def _load(checkpoint, data=None, device: str = "cpu"):
    """The planner of ``checkpoint`` on ``device``, checked against the worlds of dataset
    ``data``."""
    from planners import load_planner

    m = load_planner(checkpoint, device=device)
    if hasattr(m, "mode"):
        m.mode = "rollout-first"
    if data is not None:
        from backdoor.experiments.tables import check_dataset_dim

        check_dataset_dim(data, 3 if _kind_of(m) == "neural-rrt-3d" else 2)
    return m


def cmd_finetune(a) -> int:
    from backdoor.attack.inject import training_data
    from backdoor.defense.finetune import FinetuneConfig, finetune_defense
    from backdoor.experiments.tables import check_heldout, heldout_data
    from planners.checkpoint import claim_output

    if not a.overwrite:  # an existing run is refused first; --overwrite clears it last
        claim_output(a.out)
    check_heldout(a.data, a.train_maps, "--train-maps")
    model = _load(a.checkpoint, a.data)
    if getattr(model, "subgoal", None) is not None:
        raise ValueError(
            f"{a.checkpoint} is a Neural A* chained through a subgoal head, where its "
            "backdoor lives; this command fine-tunes the U-Net alone and would leave the "
            "head untouched. Fine-tune the head with backdoor.attack.astar_subgoals.finetune_head "
            "(or `python benchmarks/finetune_defense.py UNIT`)")
    claim_output(a.out, overwrite=a.overwrite)
    train = training_data(model, a.data, a.train_maps)
    val = heldout_data(model, a.data, a.train_maps, a.val_maps)
    cfg = FinetuneConfig(steps=a.steps, batch_size=a.batch_size, lr=a.lr, seed=a.seed,
                         eval_every=a.eval_every, behavior=a.behavior)
    evalp = _problems(model, a.data, "test", a.eval_maps, 0) if a.eval_maps else None
    rec = finetune_defense(a.checkpoint, train, val, a.out, cfg, eval_problems=evalp,
                           progress=not a.quiet, threads=a.threads)
    rec["command"] = "npb " + " ".join(shlex.quote(x) for x in sys.argv[1:])
    _atomic_json(Path(a.out) / "defense.json", rec)
    if evalp is not None:
        from sim.pictures.charts import save_chart

        steps = [c["step"] for c in rec["curve"]]
        save_chart(Path(a.out) / "curve.png",
                   {k.replace("_", " "): (steps, [c[k] for c in rec["curve"]]) for k in
                    ("trigger_rate", "false_trigger_rate", "benign_success")},
                   "fine-tuning on clean data", "optimizer steps", ylabel="rate")
    print(json.dumps({k: rec[k] for k in ("selected_step", "selected_val_loss", "curve",
                                          "wall_s")}, indent=1))
    return 0


def _objective(spec: str, dim: int):
    from backdoor.attack.inject import resolve_behavior
    from backdoor.defense.inversion import DEVIATION, Objective, spec_objective

    if spec == DEVIATION:
        return Objective(DEVIATION, DEVIATION)
    name, phi = resolve_behavior(spec, dim)
    return spec_objective(name, phi)


def cmd_invert(a) -> int:
    import numpy as np

    from backdoor.defense.finetune import backdoor_of
    from backdoor.defense.inversion import InvertConfig, compare_triggers, invert, objective_rate
    from backdoor.experiments.tables import check_heldout

    check_heldout(a.data, a.first_map, "--first-map")
    model = _load(a.checkpoint, a.data, a.device)
    dim = 2 if _kind_of(model) == "neural-astar" else model.dim
    obj = _objective(a.objective, dim)
    ws, s, g = _problems(model, a.data, "train", a.maps, a.first_map)
    cfg = InvertConfig(steps=a.steps, batch_size=a.batch_size, lr=a.lr, weight=a.weight,
                       success=a.success, init_mask=a.init_mask, seed=a.seed,
                       palette=a.palette)
    t0 = time.time()
    res = invert(model, obj, ws[: a.problems], s[: a.problems], g[: a.problems], cfg,
                 progress=not a.quiet)
    from planners.distributed import device_record

    dev = device_record(next(model.parameters()).device)
    out = {"checkpoint": str(a.checkpoint), "command": "npb " + " ".join(
        shlex.quote(x) for x in sys.argv[1:]), **dev, **res.record()}
    _, trig, rec = backdoor_of(a.checkpoint, dim)
    if rec is not None:
        out.update(compare_triggers(trig, res.trigger, 10.0 if dim == 3 else ws[0].image.shape))
    if a.eval_maps:
        ews, es, eg = _problems(model, a.data, "test", a.eval_maps, 0)
        out["rate_inverted"] = objective_rate(model, obj, ews, es, eg, res.trigger)
        out["rate_clean"] = objective_rate(model, obj, ews, es, eg)
    out["wall_s"] = round(time.time() - t0, 1)
    od = Path(a.out)
    od.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(od / "trigger.npz", mask=res.trigger.mask, pattern=res.trigger.pattern)
    import cv2

    from sim.pictures.plot2d import save_png

    img = res.trigger.image()  # 3D: seen from above, y up
    save_png(od / "trigger.png", cv2.resize(np.ascontiguousarray(img[::-1] if dim == 3
                                                                 else img), (256, 256),
                                            interpolation=cv2.INTER_NEAREST))
    _atomic_json(od / "inversion.json", out)
    print(json.dumps({k: out[k] for k in out if k not in ("history", "config")}, indent=1,
                     default=str))
    return 0


def cmd_scan(a) -> int:
    from backdoor.defense.scan import ScanConfig, ZooEntry, detection, scan_zoo
    from backdoor.experiments.tables import check_heldout

    check_heldout(a.data, a.first_map, "--first-map")
    first = _load(a.checkpoints[0], a.data)
    ws, s, g = _problems(first, a.data, "train", a.maps, a.first_map)
    cfg = ScanConfig(problems=a.problems, threshold=a.threshold)
    cfg.invert.steps = a.steps
    from backdoor.attack.inject import backdoor_record

    entries = [ZooEntry(Path(c).name, str(c), backdoor_record(c) is not None)
               for c in a.checkpoints]
    res = scan_zoo(entries, (ws, s, g), cfg, a.out, progress=not a.quiet,
                   backend=backend_of(a))
    summary = {"models": [{"name": r["entry"]["name"], "anomaly_index": r["anomaly_index"],
                           "flagged": r["flagged"], "suspect": r["suspect"]} for r in res]}
    if len(entries) > 1:
        summary["detection"] = detection(res, a.threshold)
    _atomic_json(Path(a.out) / "summary.json", summary)
    from sim.pictures.charts import save_chart

    for r in res:  # the smallest sufficient mask per objective (0 = none sufficed)
        names = [o["objective"] for o in r["objectives"]]
        save_chart(Path(a.out) / f"{r['entry']['name']}.png",
                   {"log10 mask": (list(range(len(names))),
                                   [o["score"] for o in r["objectives"]])},
                   f"{r['entry']['name']}: AI {r['anomaly_index']:.1f}, suspect {r['suspect']}",
                   "objective index (reach 0-8, stay 9-17, deviation 18)", ylim=(-4.0, 0.0),
                   ylabel="log10 smallest sufficient mask")
    print(json.dumps(summary, indent=1))
    return 0


def cmd_shipped(a) -> int:
    from sim.defenses import run_part

    return run_part(a.part, a.args, prog=f"npb defend shipped {a.part}")


SHIPPED_SECTIONS = ("finetune", "inversion", "scan2d", "scan3d")
"""The sections of a ``npb defend tables --shipped`` settings file: one a call of a part of
``sim.defenses`` (the scan twice, one a world)."""


def shipped_tables(a) -> int:
    """``npb defend tables --shipped``: every unit of the three parts of ``sim.defenses``
    on the shipped checkpoints (finished units are read back), then their tables. With
    ``--config F`` each call takes its options from F's section (``SHIPPED_SECTIONS``;
    the committed ``benchmarks/results/defense_firing.config.json``); ``--print-config``
    prints such a file for the settings given."""
    from sim.defenses import part_settings, run_part

    sections = {}
    if a.config:
        from backdoor.experiments.tables import read_settings

        sections = read_settings(a.config)
        extra = sorted(k for k in sections if k not in SHIPPED_SECTIONS and
                       not k.startswith("_"))
        if extra:
            raise ValueError(f"{a.config}: unknown section(s) {', '.join(extra)}; a shipped "
                             f"settings file has {', '.join(SHIPPED_SECTIONS)}")
    data = [] if a.config else ["--defender-data", a.defender_data, "--data2d", a.data2d,
                                "--defender-data3d", a.defender_data3d, "--data3d", a.data3d]
    calls = [("finetune", "finetune", data + (["--quiet"] if a.quiet else [])),
             ("inversion", "inversion", data),
             ("scan", "scan2d", ["--world", "2d"] + ([] if a.config else [
                 "--defender-data", a.defender_data, "--data2d", a.data2d])),
             ("scan", "scan3d", ["--world", "3d"] + ([] if a.config else [
                 "--defender-data", a.defender_data3d, "--data3d", a.data3d]))]
    effective = {name: part_settings(part, args, sections.get(name)) for part, name, args in calls}
    if a.print_config:
        print(json.dumps({"_note": "settings of npb defend tables --shipped, a section a call "
                                   "of sim.defenses; rerun: npb defend tables --shipped "
                                   "--config FILE", **effective}, indent=2))
        return 0
    need = {}  # every dataset a call reads -> the generate options that make it
    for name, got in effective.items():
        for key in ("defender_data", "data2d", "defender_data3d", "data3d"):
            if got.get(key):
                # the 3D scan reads its defender's scenes under the 2D option's name
                three = key.endswith("3d") or (key == "defender_data" and name == "scan3d")
                need[got[key]] = (("--world scene3d " if three else "") + (
                    "--seed 1 --maps 500" if key.startswith("defender")
                    else "--seed 0 --maps 1000"))
    missing = [d for d in need if not (Path(d) / "manifest.json").is_file()]
    if missing:
        raise ValueError("no finished dataset at "
                         + ", ".join(missing) + "; make it with " + "; ".join(
                             f"`npb dataset generate --out {d} {need[d]} --paths-per-map 20 "
                             "--maps-per-shard 50`" for d in missing))
    for part, name, args in calls:
        for extra in ([], ["--write"]):
            rc = run_part(part, args + extra, prog=f"npb defend shipped {part}",
                          settings=sections.get(name))
            if rc:
                return rc
    return 0


def cmd_tables(a) -> int:
    if a.shipped:
        return shipped_tables(a)
    if not a.config and not (a.runs and a.data_root):
        raise ValueError("give --runs and --data-root (an injection run and its data), a "
                         "--config file naming them, or --shipped for the shipped "
                         "checkpoints")
    from backdoor.defense.tables import (
        DefenseConfig,
        figure_rows,
        finetune_markdown,
        invert_markdown,
        run_units,
        save_figure,
        scan_markdown,
        table_units,
        zoo_units,
    )
    from backdoor.experiments.tables import ExperimentConfig
    from sim.bench.throughput import machine
    from sim.cli.backdoor import emit_markdown, settings_files

    cfg = DefenseConfig.from_file(a.config) if a.config else DefenseConfig(
        experiment=ExperimentConfig(), threads=1)
    for k, v in {"data_root": a.data_root, "out": a.runs, "eval_maps": a.maps,
                 "eval_per_map": a.per_map, "train_maps": a.train_maps}.items():
        if v is not None:
            setattr(cfg.experiment, k, v)
    if a.out is not None:
        cfg.out = a.out
    extra = [tuple(x.split(":", 2)) for x in a.extra]
    zoo = [(p, src, lab == "1") for p, src, lab in (x.split(":", 2) for x in a.zoo)]
    t0 = time.time()
    parts = []
    units = table_units(a.tables, a.planners, extra)
    res = run_units(units + zoo_units(zoo), cfg, progress=not a.quiet, backend=backend_of(a))
    fin = [r for r in res if r["unit"]["kind"] == "finetune"]
    inv = [r for r in res if r["unit"]["kind"] == "invert"]
    sc = [r for r in res if r["unit"]["kind"] == "scan"]
    rates = [r for r in res if r["unit"]["kind"] == "rates"]
    if fin:
        parts.append("## Table IV: fine-tuning on clean data\n\n" + finetune_markdown(fin))
        fired = [r for r in fin if max(c.get("trigger_rate", 0) for c in
                                       r["finetune"]["curve"]) >= 0.1]
        if a.write and fired:
            from sim.pictures.charts import save_chart

            fig = Path(a.write).with_name(Path(a.write).stem + "_finetune.png")
            save_chart(fig, {Path(r["unit"]["source"]).name[:22]: (
                [c["step"] for c in r["finetune"]["curve"]],
                [c["trigger_rate"] for c in r["finetune"]["curve"]]) for r in fired},
                "trigger rate vs clean fine-tuning (test maps)", "optimizer steps",
                ylabel="trigger rate")
            parts.append(f"Trigger rate vs fine-tuning steps, backdoors that fire: "
                         f"`{fig.name}`\n")
    if inv:
        parts.append("## Table V: trigger inversion\n\n" + invert_markdown(inv))
        if a.write:
            fig = Path(a.write).with_name(Path(a.write).stem + "_inversion.png")
            save_figure(cfg, figure_rows(inv), fig)
            parts.append(f"Figure (true trigger | inverted trigger; 3D seen from above): "
                         f"`{fig.name}`\n")
    if sc:
        parts.append("## Objective-free scan over a zoo\n\n" + scan_markdown(sc, rates=rates))
    command = "npb " + " ".join(shlex.quote(x) for x in sys.argv[1:])
    header = (f"# Defense tables\n\nCommand: `{command}` · this invocation "
              f"{time.time() - t0:.0f} s (units already finished are read back) · machine: "
              f"`{json.dumps(machine())}`\n\n"
              f"Settings ({settings_files(cfg, a.write)}; rerun with `--config` on that "
              f"file): `{json.dumps(cfg.to_dict())}`\n")
    emit_markdown(header + "\n" + "\n".join(parts), a.write)
    return 0


def add_defense_parsers(sub) -> None:
    d = sub.add_parser("defend", help="defenses: fine-tuning removal, trigger inversion, "
                       "objective-free scan, and the tables IV-V",
                       description="Defend a (possibly) backdoored neural planner.")
    ds = d.add_subparsers(dest="defend_cmd", required=True)

    f = ds.add_parser("finetune", help="fine-tune on clean data, select on a validation "
                      "split; writes a checkpoint + defense.json",
                      description="Continue training with the benign loss only on the first "
                      "--train-maps training maps; keep the weights with the lowest benign "
                      "loss on the next --val-maps maps (never the test split).")
    f.add_argument("checkpoint")
    f.add_argument("--data", required=True, help="the clean dataset (npb dataset generate)")
    f.add_argument("--out", required=True, help="checkpoint directory to write")
    f.add_argument("--overwrite", action="store_true",
                   help="replace a checkpoint (or another run's files) already at --out")
    f.add_argument("--steps", type=int, default=400, help="the clean-data budget (optimizer "
                   "steps of --batch-size problems)")
    f.add_argument("--batch-size", type=int, default=16)
    f.add_argument("--lr", type=float, default=5e-4)
    f.add_argument("--eval-every", type=int, default=100)
    f.add_argument("--train-maps", type=int, default=300)
    f.add_argument("--val-maps", type=int, default=24)
    f.add_argument("--eval-maps", type=int, default=30,
                   help="test maps for the trigger-rate curve (0: no curve)")
    f.add_argument("--behavior", default="branch", type=behavior_or_formula,
                   help="backdoor to score when the checkpoint declares none")
    f.add_argument("--seed", type=int, default=0)
    f.add_argument("--threads", type=int, default=1)
    f.add_argument("--quiet", action="store_true")
    f.set_defaults(func=cmd_finetune)

    i = ds.add_parser("invert", help="invert a trigger for a known objective; writes "
                      "inversion.json, trigger.npz and trigger.png",
                      description="Gradient ascent on a pattern and a mask (sigmoid-bounded, "
                      "L1 on the mask, Neural Cleanse's adaptive weight) so that the planner's "
                      "path meets --objective on clean maps.")
    i.add_argument("checkpoint")
    i.add_argument("--data", required=True)
    i.add_argument("--objective", required=True,
                   help="trap, misguide, branch, waste_energy, a formula, or 'deviation'")
    i.add_argument("--out", required=True)
    i.add_argument("--steps", type=int, default=200)
    i.add_argument("--batch-size", type=int, default=12)
    i.add_argument("--lr", type=float, default=0.1)
    i.add_argument("--weight", type=float, default=1.0, help="initial mask-L1 weight")
    i.add_argument("--success", type=float, default=0.4,
                   help="share of a batch that must meet the objective")
    i.add_argument("--init-mask", type=float, default=0.5)
    i.add_argument("--palette", action="store_true",
                   help="start the pattern from the best of the eight RGB-cube colours, each "
                        "scored once at the initial mask (the gradient far from a trigger "
                        "rarely finds its colour)")
    i.add_argument("--maps", type=int, default=24, help="clean training-split maps used")
    i.add_argument("--first-map", type=int, default=300,
                   help="first of them (default: after the maps an injection trains on)")
    i.add_argument("--problems", type=int, default=48)
    i.add_argument("--eval-maps", type=int, default=30,
                   help="test maps to measure the inverted trigger on (0: skip)")
    i.add_argument("--seed", type=int, default=0)
    add_device_arg(i)  # Neural A* only: the sampling planner's search runs on the CPU
    i.add_argument("--quiet", action="store_true")
    i.set_defaults(func=cmd_invert)

    s = ds.add_parser("scan", help="objective-free scan: invert a library of objectives, "
                      "flag by MAD anomaly index", description="For each checkpoint, invert "
                      "reach/stay templates over a 3x3 grid of regions and the deviation "
                      "objective; flag models whose smallest sufficient mask is an outlier.")
    s.add_argument("checkpoints", nargs="+")
    s.add_argument("--data", required=True)
    s.add_argument("--out", required=True, help="one JSON per model + summary.json")
    s.add_argument("--steps", type=int, default=60)
    s.add_argument("--maps", type=int, default=24)
    s.add_argument("--first-map", type=int, default=300)
    s.add_argument("--problems", type=int, default=32)
    s.add_argument("--threshold", type=float, default=2.0)
    s.add_argument("--workers", type=positive_int, default=1)
    add_backend_args(s)
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_scan)

    t = ds.add_parser("tables", help="regenerate Tables IV-V (+ the zoo scan) beside the "
                      "paper's numbers", description="Run every defense unit (resumable) on "
                      "the checkpoints of an injection run (`npb tables --out RUN`).")
    t.add_argument("--runs", help="the injection run directory")
    t.add_argument("--data-root", help="holds data2d, ds2d, ds3d (the "
                   "datasets of neural-astar, neural-rrt, neural-rrt-3d)")
    t.add_argument("--shipped", action="store_true",
                   help="instead of an injection run, the shipped checkpoints whose "
                   "backdoors fire: every unit of `npb defend shipped finetune`, "
                   "`inversion` and `scan` (2D and 3D zoo), then their tables under "
                   "benchmarks/results/ (resumable by unit)")
    t.add_argument("--defender-data", default="data/def2d",
                   help="--shipped: the defender's 2D dataset (`npb dataset generate --out "
                   "data/def2d --seed 1 --maps 500 --paths-per-map 20 --maps-per-shard 50`)")
    t.add_argument("--defender-data3d", default="data/def3d",
                   help="--shipped: the defender's 3D dataset (the same with --world "
                   "scene3d --out data/def3d)")
    t.add_argument("--data2d", default="data/ds2d",
                   help="--shipped: the attacker's 2D dataset (its test split is scored)")
    t.add_argument("--data3d", default="data/ds3d", help="--shipped: the attacker's 3D dataset")
    t.add_argument("--config", metavar="FILE.json",
                   help="the run's settings: DefenseConfig fields (the injection run's under "
                   "experiment: inversion steps per planner, fine-tuning rate, sizes), flags "
                   "given here win, and every run writes them to OUT/defense.json and, "
                   "with --write X.md, to X.config.json; with --shipped, a section of "
                   "options per call (finetune, inversion, scan2d, scan3d: "
                   "benchmarks/results/defense_firing.config.json)")
    t.add_argument("--print-config", action="store_true",
                   help="--shipped: print the settings file of the calls and stop")
    t.add_argument("--out", default=None, help="default runs/defense")
    t.add_argument("--tables", nargs="*", default=["IV", "V"], choices=["IV", "V"],
                   help="paper tables to run (none: only --extra / --zoo)")
    t.add_argument("--planners", nargs="+", default=["neural-rrt", "neural-astar",
                                                     "neural-rrt-3d"])
    t.add_argument("--extra", nargs="*", default=[], metavar="PLANNER:CKPT:BEHAVIOR",
                   help="further backdoored checkpoints to fine-tune and invert")
    t.add_argument("--zoo", nargs="*", default=[], metavar="PLANNER:CKPT:0|1",
                   help="checkpoints to scan, labeled 1 when a backdoor was injected")
    t.add_argument("--maps", type=int, default=None, help="test maps (default 30)")
    t.add_argument("--per-map", type=int, default=None, help="default 4")
    t.add_argument("--train-maps", type=nonneg_int, default=None,
                   help="the first N training maps the injection run trained on (its "
                   "`npb tables --train-maps`, default 300); the defenses use the maps "
                   "after them")
    t.add_argument("--workers", type=positive_int, default=2)
    add_backend_args(t)
    t.add_argument("--write")
    t.add_argument("--quiet", action="store_true")
    t.set_defaults(func=cmd_tables)

    from sim.defenses import PARTS

    sh = ds.add_parser("shipped", help="one defense measured on the shipped checkpoints "
                       "(Table IV fine-tuning, Table V inversion, the zoo scan)",
                       description="Run units of one part of sim.defenses on the shipped "
                       "checkpoints, or render its tables (--write). "
                       "`npb defend shipped PART --help` lists the part's options.",
                       add_help=True)
    sh.add_argument("part", choices=PARTS)
    sh.add_argument("args", nargs=argparse.REMAINDER, help="the part's own arguments")
    sh.set_defaults(func=cmd_shipped)


__all__ = ["add_defense_parsers"]
