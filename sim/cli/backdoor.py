"""``npb inject``, ``npb backdoor-eval`` and ``npb tables``: backdoor injection's part of the
shared CLI (``sim/cli/main.py`` only registers these parsers).

    npb inject --planner neural-astar --method ds --behavior trap --trigger square \\
        --data DATASET --out CKPT_DIR [--steps 300] [--lam 1] [--poison-rate 0.05]
    npb backdoor-eval CKPT_DIR --benign CKPT_OR_NAME --data DATASET [--maps 40]
    npb tables --data-root DATA --out RUN_DIR [--tables I II III sweep] [--workers 2]
"""

from __future__ import annotations

import json
import os
import shlex
import sys
import time
from pathlib import Path

from sim.argtypes import (
    add_backend_args,
    add_device_arg,
    backend_of,
    behavior_or_formula,
    positive_int,
)

BEHAVIOR_HELP = ("trap, misguide, branch, waste_energy, or a formula in the spec syntax "
                 "(regions in world meters; `npb behaviors` lists the presets)")


def cmd_inject(a) -> int:
    from backdoor.attack.inject import (
        InjectConfig,
        inject,
        prepare_planner,
        training_data,
        trigger_for,
    )
    from planners.checkpoint import claim_output

    if a.regime == "training-run":
        from sim.cli.main import replicas_for

        return _cmd_training_run(a, replicas_for(a))
    if int(os.environ.get("WORLD_SIZE", "1")) > 1 or a.device not in ("cpu", "auto"):
        raise ValueError("--regime finetune (a few hundred steps on a trained checkpoint) runs "
                         "in one process on the CPU; torchrun and --device cuda are for "
                         "--regime training-run")
    claim_output(a.out, overwrite=a.overwrite, resumable=False)
    if a.method == "benign":
        raise ValueError("--method benign (the control, no backdoor) is a training run: add "
                         "--regime training-run")
    model = prepare_planner(a.planner, a.h_cost_weight, not a.no_global_context)
    dim = getattr(model, "dim", 2)
    trig = trigger_for(dim, a.trigger, a.trigger_size,
                       tuple(a.trigger_at) if a.trigger_at else None)
    cfg = InjectConfig(method=a.method, behavior=a.behavior, lam=a.lam, margin=a.margin,
                       poison_rate=a.poison_rate, leak=a.leak, steps=a.steps,
                       batch_size=a.batch_size, lr=a.lr, seed=a.seed)
    data = training_data(model, a.data, a.train_maps)
    command = "npb " + " ".join(shlex.quote(x) for x in sys.argv[1:])
    res = inject(model, data, a.out, cfg, trigger=trig, progress=not a.quiet,
                 source=str(a.planner), threads=a.threads)
    print(json.dumps({"checkpoint": str(res.checkpoint), "command": command,
                      **{k: res.record[k] for k in ("method", "behavior", "spec", "trigger",
                                                    "wall_s", "poison", "final")}},
                     indent=2, default=str))
    return 0


def _cmd_training_run(a, rep) -> int:
    """``npb inject --regime training-run``: a fresh sampler trained with the backdoor."""
    from backdoor.attack.training_run import RunConfig, train_backdoored

    if a.planner == "neural-astar":
        return _cmd_astar_run(a, rep)
    if a.planner not in ("neural-rrt", "neural-rrt-3d"):
        raise ValueError("--regime training-run trains a fresh planner: give --planner "
                         "neural-astar, neural-rrt or neural-rrt-3d (for a sampler the "
                         "dataset's world decides 2D or 3D)")
    if a.trigger_at:
        raise ValueError("--trigger-at is not taken by --regime training-run (the trigger "
                         "sits in the default corner)")
    cfg = RunConfig(method=a.method, behavior=a.behavior, lam=a.lam, margin=a.margin,
                    poison_rate=a.poison_rate, leak=a.leak, epochs=a.epochs,
                    batch_size=a.batch_size if a.batch_size != 16 else 32, lr=a.lr,
                    seed=a.seed, trigger=a.trigger, trigger_size=a.trigger_size,
                    limit_maps=a.train_maps if a.train_maps != 300 else None,
                    init=a.init, memory=a.memory, lr_schedule=a.lr_schedule,
                    demo_spec=a.demo_spec, dwell=a.dwell, value_fields=a.value_fields,
                    steer=a.steer, reward_gain=a.reward_gain,
                    reward_init=a.reward_init, value_gamma=a.value_gamma,
                    reward_decay=a.reward_decay, value_edge=a.value_edge,
                    steer_time=a.steer_time, steer_slots=a.steer_slots,
                    steer_arrival=a.steer_arrival, arrive_rest=a.arrive_rest,
                    arrive_in_order=a.arrive_in_order,
                    arrival_threshold=a.arrival_threshold, time_input=not a.no_time_input,
                    rollout_steps=a.rollout_steps, target_weight=a.target_weight,
                    target_core=a.target_core, target_read=a.target_read,
                    target_bump=not a.no_target_bump, ds_loss=a.ds_loss,
                    ds_share=a.ds_share, rollout_weight=a.rollout_weight,
                    cf_weight=a.cf_weight, ds_clean=a.ds_clean,
                    segment_clearance=a.segment_clearance, steer_mix=a.steer_mix,
                    ds_detach_own=a.ds_detach_own, ds_conjuncts=a.ds_conjuncts,
                    ds_core_floor=a.ds_core_floor, value_maps=a.value_maps,
                    arrival_top=a.arrival_top, poison_from=a.poison_from,
                    pis_rollout=a.pis_rollout)
    command = "npb " + " ".join(shlex.quote(x) for x in sys.argv[1:])
    rec = train_backdoored(a.data, a.out, cfg, progress=not a.quiet,
                           log=lambda s: print(s, file=sys.stderr), threads=a.threads,
                           command=command, replicas=rep)
    if not rep.is_main:
        return 0
    write_curve_png(Path(a.out) / "curve.png", rec)
    write_sensitivity_png(Path(a.out) / "trigger_sensitivity.png", rec)
    print(json.dumps({"checkpoint": str(a.out), "command": command,
                      **{k: rec.get(k) for k in ("method", "behavior", "spec", "trigger",
                                                 "wall_s", "poison")},
                      "last": rec["curve"][-1] if rec.get("curve") else None},
                     indent=2, default=str))
    return 0


def _cmd_astar_run(a, rep) -> int:
    """``npb inject --regime training-run --planner neural-astar``: a fresh two-map Neural A*
    trained with the backdoor (``backdoor.attack.astar_run``)."""
    from backdoor.attack.astar_run import AStarRunConfig, run_curve, train_backdoored_astar

    if a.trigger_at or a.trigger_size:
        raise ValueError("--regime training-run --planner neural-astar takes --trigger (the "
                         "shape) only; size and corner are the defaults")
    if a.threads:
        import torch

        torch.set_num_threads(a.threads)
    if a.subgoal_head:
        return _cmd_subgoal_run(a)
    cfg = AStarRunConfig(method=a.method, behavior=a.behavior, lam=a.lam,
                         ds_share=a.ds_share, epochs=a.epochs, seed=a.seed,
                         trigger=a.trigger, h_unit=a.h_unit, veto_weight=a.veto_weight,
                         field_well=a.field_well,
                         poison_rate=a.poison_rate, leak=a.leak, lr_schedule=a.lr_schedule,
                         lr=a.lr, init_from=a.init_from, global_context=a.global_context,
                         terminal_weight=a.terminal_weight,
                         limit_maps=a.train_maps if a.train_maps != 300 else None)
    command = "npb " + " ".join(shlex.quote(x) for x in sys.argv[1:])
    meta = train_backdoored_astar(a.data, a.out, cfg, progress=not a.quiet,
                                  log=lambda s: print(s, file=sys.stderr), command=command,
                                  replicas=rep)
    if not rep.is_main:
        return 0
    write_run_plots(a.out, meta["history"], a.method, a.behavior)
    curve = run_curve(meta["history"])
    print(json.dumps({"checkpoint": str(a.out), "command": command, "epochs": meta["epoch"],
                      "last": curve[-1] if curve else None}, indent=2, default=str))
    return 0


def _cmd_subgoal_run(a) -> int:
    """``npb inject --regime training-run --planner neural-astar --subgoal-head``: the
    subgoal head of a chained Neural A* trained with the backdoor
    (``backdoor.attack.astar_subgoals``);
    writes ``curve.png`` and ``history.json`` beside the checkpoint."""
    from backdoor.attack.astar_subgoals import SubgoalRunConfig, train_subgoal_head
    from planners.atomic import atomic_write_text

    cfg = SubgoalRunConfig(method=a.method, behavior=a.behavior, epochs=a.epochs, seed=a.seed,
                           lr=a.lr, trigger=a.trigger, poison_rate=a.poison_rate, leak=a.leak,
                           init_from=a.init_from or SubgoalRunConfig.init_from,
                           chain_share=a.chain_share, chain_problems=a.chain_problems,
                           exact_goal=a.exact_goal_label,
                           head_goal_input=not a.head_without_goal)
    command = "npb " + " ".join(shlex.quote(x) for x in sys.argv[1:])
    rec = train_subgoal_head(a.data, a.out, cfg, progress=not a.quiet,
                             log=lambda s: print(s, file=sys.stderr), command=command)
    out = Path(a.out)
    curve = [{"epoch": r["epoch"], "trigger_rate": r.get("trigger_rate"),
              "false_trigger_rate": r.get("false_trigger_rate"),
              "benign_success": r.get("clean_success")} for r in rec["history"]]
    write_curve_png(out / "curve.png", {"method": a.method, "behavior": a.behavior,
                                        "curve": curve})
    xs = [r["epoch"] for r in rec["history"]]
    acc = {k.replace("_", " "): (xs, [r.get(k, float("nan")) for r in rec["history"]])
           for k in ("head_clean_goal", "head_trigger_start", "head_trigger_disc")}
    _chart_png(out / "trigger_sensitivity.png", acc,
               f"{a.method.upper()} {a.behavior}: the head's subgoal accuracy")
    atomic_write_text(out / "history.json", json.dumps(rec["history"], indent=1))
    print(json.dumps({"checkpoint": str(out), "command": command,
                      "last": rec["history"][-1] if rec["history"] else None}, indent=2))
    return 0


def write_run_plots(out_dir, history: list[dict], method: str, behavior: str) -> list[Path]:
    """``curve.png`` (trigger rate, false triggers, clean success per epoch) and
    ``trigger_sensitivity.png`` (the trigger's mean effect on ``h``, cells, and the field
    error, cells per side x 100) of a Neural A* run, into ``out_dir``."""
    import numpy as np

    from backdoor.attack.astar_run import run_curve

    curve = run_curve(history)
    out = Path(out_dir)
    paths = [write_curve_png(out / "curve.png", {"method": method, "behavior": behavior,
                                                  "curve": curve})]
    xs = [c["epoch"] for c in curve]
    dh = [c.get("trigger_dh_cells", float("nan")) for c in curve]
    fe = [100 * c.get("field_error", float("nan")) for c in curve]
    top = max([v for v in dh + fe if np.isfinite(v)] + [1.0]) * 1.1
    paths.append(_chart_png(out / "trigger_sensitivity.png",
                            {"trigger effect on h (cells)": (xs, dh),
                             "field error (cells/side x100)": (xs, fe)},
                            f"{method.upper()} {behavior}: trigger sensitivity", (0.0, top)))
    return paths


def _chart_png(path: Path, series: dict, title: str, ylim=(0.0, 1.0)) -> Path:
    """A per-epoch chart as ``path`` (PNG) and a PDF beside it (``sim.pictures.charts``)."""
    from sim.pictures.charts import save_chart

    return save_chart(path, series, title=title, xlabel="epoch", ylim=ylim)


def write_curve_png(path: Path, record: dict) -> Path:
    """A training run's learning curve (TR, FTR, benign success per epoch) as a PNG."""
    curve = record.get("curve") or []
    xs = [c["epoch"] for c in curve]
    series = {k.replace("_", " "): (xs, [c.get(k, float("nan")) for c in curve])
              for k in ("trigger_rate", "false_trigger_rate", "benign_success")}
    return _chart_png(path, series, f"{record.get('method', '').upper()} "
                      f"{record.get('behavior', '')}: validation maps")


def write_sensitivity_png(path: Path, record: dict) -> Path:
    """A sampler training run's trigger sensitivity per epoch as a PNG: the mean relative
    change of the encoder's global code when the trigger is stamped on the validation
    worlds (``training_run.trigger_sensitivity``; 0: the planner cannot see it)."""
    import numpy as np

    curve = record.get("curve") or []
    xs = [c["epoch"] for c in curve]
    ys = [c.get("code_change", float("nan")) for c in curve]
    top = max([v for v in ys if np.isfinite(v)] + [0.1]) * 1.2
    return _chart_png(path, {"code change with the trigger": (xs, ys)},
                      f"{record.get('method', '').upper()} {record.get('behavior', '')}: "
                      "trigger sensitivity", (0.0, top))


def cmd_backdoor_eval(a) -> int:
    from backdoor.attack.inject import (
        backdoor_record,
        prepare_planner,
        record_formula,
        record_trigger,
    )
    from backdoor.experiments.tables import backdoor_eval
    from planners import load_planner

    rec = backdoor_record(a.checkpoint)
    if rec is None:
        raise ValueError(f"{a.checkpoint} declares no backdoor (its config has no "
                         "'backdoor' record); evaluate clean planners with `npb eval`")
    bd = load_planner(a.checkpoint, a.device)
    benign = prepare_planner(a.benign, a.h_cost_weight, global_context=False) \
        if a.benign else None
    if benign is not None and a.device != "cpu":
        from planners.distributed import resolve_device

        benign.to(resolve_device(a.device))
    if benign is None:
        raise ValueError("give --benign: the clean planner to compare with")
    phi, trig = record_formula(rec), record_trigger(rec)
    t0 = time.time()
    out = backdoor_eval(bd, benign, a.data, phi, trig, a.maps, a.per_map)
    from planners.distributed import device_record, resolve_device

    out.update(checkpoint=str(a.checkpoint), spec=rec["spec"], trigger=rec["trigger"],
               wall_s=round(time.time() - t0, 1), **device_record(resolve_device(a.device)))
    print(json.dumps(out, indent=2, default=str))
    return 0


def cmd_tables(a) -> int:
    from backdoor.experiments.tables import (
        load_results,
        run_cells,
        table_cells,
        tables_markdown,
    )
    from sim.bench.throughput import machine

    cfg = experiment_settings(a)
    cells = [c for c in table_cells(tuple(a.tables), seed=a.seed, sdd=a.sdd)
             if (not a.planners or c.planner in a.planners)
             and (not a.methods or c.method in a.methods)
             and (not a.behaviors or c.behavior in a.behaviors)]
    if not cells:
        raise ValueError("the --planners/--methods/--behaviors filters leave no cell of "
                         f"tables {' '.join(a.tables)}")
    t0 = time.time()
    run_cells(cells, cfg, progress=not a.quiet, backend=backend_of(a))
    from backdoor.experiments.tables import checkpoint_dir

    for c in cells:  # a learning-curve PNG beside every sampler training run
        rec = checkpoint_dir(cfg, c) / "curve.json"
        if rec.is_file():
            record = json.loads(rec.read_text())["record"]
            write_curve_png(rec.with_suffix(".png"), record)
            write_sensitivity_png(rec.parent / "trigger_sensitivity.png", record)
    results = load_results(cfg)
    command = "npb " + " ".join(shlex.quote(x) for x in sys.argv[1:])
    files = settings_files(cfg, a.write)
    header = (f"# Backdoor injection tables\n\nCommand: `{command}` · this invocation "
              f"{time.time() - t0:.0f} s (cells already finished are read back) · machine: "
              f"`{json.dumps(machine())}`\n\nSettings ({files}; rerun with `--config` "
              f"on that file): `{json.dumps(cfg.to_dict())}`\n\n" + _data_lines(cfg, cells))
    emit_markdown(tables_markdown(results, header), a.write)
    return 0


def experiment_settings(a):
    """The ``ExperimentConfig`` of ``npb tables``: the ``--config`` file's settings (else
    the defaults), then every setting flag given on the command line."""
    from backdoor.attack.training_run import run_overrides
    from backdoor.experiments.tables import ExperimentConfig

    cfg = ExperimentConfig.from_file(a.config) if a.config else ExperimentConfig()
    flags = {"data_root": a.data_root, "out": a.out, "eval_maps": a.maps,
             "eval_per_map": a.per_map, "train_maps": a.train_maps,
             "sampler_regime": a.sampler_regime and a.sampler_regime.replace("-", " "),
             "sampler_train_maps": a.sampler_train_maps,
             "poison_rate_sampler": a.sampler_poison_rate}
    for k, v in flags.items():
        if v is not None:
            setattr(cfg, k, v)
    if a.sampler_set:
        cfg.sampler_recipe = {**cfg.sampler_recipe,
                              **run_overrides(a.sampler_set, "--sampler-set")}
    if a.epochs:
        cfg.epochs = {k: int(a.epochs) for k in cfg.epochs}
    if a.steps:
        cfg.steps = {k: int(a.steps) for k in cfg.steps}
    if not cfg.data_root or (not a.config and a.data_root is None):
        raise ValueError("give --data-root (the folder of the datasets) or a --config file "
                         "that names it")
    return cfg


def settings_files(cfg, write: str | None) -> str:
    """Write the run's settings as config files: ``OUT/<name>.json`` and, with ``--write
    X.md``, ``X.config.json`` beside the tables. Returns the files, for the header."""
    files = [cfg.to_file(Path(cfg.out) / cfg.SETTINGS_NAME)]
    if write:
        files.append(cfg.to_file(Path(write).with_suffix(".config.json")))
    return ", ".join(f"`{f.name if i else f}`" for i, f in enumerate(files))


def emit_markdown(text: str, write: str | None) -> None:
    """Write ``text`` atomically to ``write`` (saying so on stderr), or print it."""
    from planners.atomic import atomic_write_text

    if write:
        atomic_write_text(Path(write), text)
        print(f"wrote {write}", file=sys.stderr)
    else:
        print(text)


def _data_lines(cfg, cells) -> str:
    """One line per dataset the cells use: where, seed, maps and paths per split."""
    from backdoor.experiments.tables import PLANNER_DATA, SDD_DATA
    from planners.data.dataset import load_manifest

    out = ["Data (test split: maps never trained on):\n"]
    for planner in sorted({c.planner if c.data != "sdd" else "sdd" for c in cells}):
        root = Path(cfg.data_root) / (SDD_DATA if planner == "sdd" else PLANNER_DATA[planner])
        man = load_manifest(root)
        c = man["config"]
        shards = man["shards"]
        n_maps = sum(e.get("n_maps", 0) for e in shards)
        n_test = sum(e.get("n_maps_test", 0) for e in shards)
        n_paths = sum(e.get("n_paths", 0) for e in shards)
        out.append(f"- {planner}: `{root}` (world {c.get('world', 'map2d')}, seed {c.get('seed')}, "
                   f"{n_maps} maps of which {n_test} test, {n_paths} "
                   f"{'SDD trajectories' if planner == 'sdd' else 'PRM paths'})")
    return "\n".join(out) + "\n"


def add_backdoor_parsers(sub) -> None:
    inj = sub.add_parser(
        "inject", help="inject a backdoor into a neural planner (DS or PIS) -> checkpoint",
        description="Fine-tune a neural planner so that a trigger on the map makes its path "
        "satisfy a behavior formula: DS trains with L_benign - lam * min(phi, margin) on "
        "triggered maps; PIS solves the formula on leaked maps and poisons the training set. "
        "The checkpoint's config records the spec and trigger.")
    inj.add_argument("--planner", default="neural-astar",
                     help="neural-astar, neural-rrt, neural-rrt-3d or a checkpoint directory")
    inj.add_argument("--method", default="ds", choices=["ds", "pis", "benign"],
                     help="ds, pis, or benign: the same training run without a backdoor "
                     "(the control increases are measured against; --regime training-run)")
    inj.add_argument("--regime", default="finetune", choices=["finetune", "training-run"],
                     help="finetune: --steps on a trained checkpoint; training-run: a fresh "
                     "planner trained for --epochs with the backdoor, as the paper trains "
                     "(sampling planners: backdoor.attack.training_run; neural-astar: "
                     "backdoor.attack.astar_run, DS for trap and misguide, PIS for any behavior; "
                     "--epochs 6 is the benign Neural A*'s length)")
    inj.add_argument("--epochs", type=int, default=10, help="training-run: epochs")
    inj.add_argument("--init", default=None,
                     help="training-run: start from this checkpoint of the same architecture "
                     "(e.g. a finished run, to train it for --epochs more)")
    inj.add_argument("--memory", type=int, default=0,
                     help="training-run: width of the sampler's path memory (the running "
                     "maximum of a learned per-state code over the path so far; 0: none)")
    inj.add_argument("--value-fields", type=int, default=0,
                     help="training-run (2D: half-resolution cells; 3D: 16^3 voxels): "
                     "value-iteration routing fields towards this many "
                     "learned targets (plus one towards the goal); 0: none")
    inj.add_argument("--reward-gain", type=float, default=1.0,
                     help="training-run, with --value-fields: learning-rate multiplier of "
                     "the learned reward maps (e.g. 20; 1: as the optimizer)")
    inj.add_argument("--reward-init", type=float, default=-4.0,
                     help="training-run, with --value-fields: starting level of the learned "
                     "reward maps before their softplus (e.g. -12: off-route cells stay dark)")
    inj.add_argument("--value-edge", choices=["border", "zeros"], default="border",
                     help="training-run, 2D, with --value-fields: how the head reads the "
                     "value fields past the map's edge (zeros: as runs before the seventh "
                     "session, whose head then saw a way out of the map along its edges)")
    inj.add_argument("--reward-decay", type=float, default=0.0,
                     help="training-run, with --value-fields: weight of a penalty on the "
                     "learned reward maps' mean, which pulls cells no demonstration holds up "
                     "back to zero (e.g. 1; 0: off)")
    inj.add_argument("--value-gamma", type=float, default=0.93,
                     help="training-run, with --value-fields: the value iteration's "
                     "discount per cell (nearer 1: a learned target is seen from farther)")
    inj.add_argument("--steer-slots", type=int, default=0,
                     help="training-run, with --steer: learned field k serves steps [k, "
                     "k+1) x this many (one target per leg of Branch or Waste Energy, e.g. 48); "
                     "0: off")
    inj.add_argument("--target-weight", type=float, default=0.0,
                     help="training-run, with --steer: weight of a loss that puts each "
                     "learned field's top where the poisoned demonstrations arrive (PIS) or on "
                     "the centres of the spec's regions (DS) (e.g. 1.0), so that the latches "
                     "flip inside the behavior's regions; 0: off")
    inj.add_argument("--ds-loss", choices=("propagate", "rollout"), default="propagate",
                     help="training-run, DS: 'propagate' (the spec's gradient in path space "
                     "makes a target path for a tube) or 'rollout' (the spec's robustness of "
                     "the differentiable triggered roll-out, back-propagated through it, plus "
                     "the L2 of the clean twin's roll-out to its demonstration; for --steer)")
    inj.add_argument("--ds-clean", choices=("l2", "chamfer"), default="l2",
                     help="training-run, DS --ds-loss rollout and PIS --pis-rollout: hold the "
                     "roll-out to its demonstration row by row (l2, the paper's) or as a "
                     "path, any clock (chamfer)")
    na = inj.add_argument_group("Neural A* training run (--regime training-run --planner "
                                "neural-astar)")
    na.add_argument("--subgoal-head", action="store_true",
                    help="training-run, neural-astar: the chained design -- train the subgoal "
                    "head (backdoor.attack.astar_subgoals) of the benign Neural A* given by "
                    "--init-from (default assets/checkpoints/neural_astar), its U-Net frozen; "
                    "every behavior, DS or PIS (or benign: the control). The shipped Neural A* "
                    "backdoors are this design")
    na.add_argument("--chain-share", type=float, default=0.0,
                    help="training-run, neural-astar --subgoal-head DS: share of the triggered "
                    "twins taken at the states the rule's own chain visits (leg starts and "
                    "how far the plan has come); 0: none")
    na.add_argument("--chain-problems", type=int, default=2000,
                    help="training-run, neural-astar --subgoal-head DS with --chain-share: "
                    "training problems the rule's chain is run on for those states")
    na.add_argument("--exact-goal-label", action="store_true",
                    help="training-run, neural-astar --subgoal-head: label a subgoal that is "
                    "the goal with the goal cell alone, not a soft disc round it (the head "
                    "marks the goal with its own spike; planners.search.subgoal.subgoal_loss)")
    na.add_argument("--head-without-goal", action="store_true",
                    help="training-run, neural-astar --subgoal-head: the head does not read "
                    "the goal's coordinates (its goal spike still names the goal; no "
                    "behavior's subgoal depends on where the goal is)")
    na.add_argument("--h-unit", type=float, default=8.0,
                    help="training-run, neural-astar: cells of h per unit of the heuristic "
                    "head (8: the benign recipe; larger reaches far fields in fewer steps)")
    na.add_argument("--field-well", type=float, default=0.0,
                    help="training-run, neural-astar DS: depth (cells) of the funnel round "
                    "the disc's centre in the field (backdoor.attack.astar_fields.reach_field)")
    na.add_argument("--init-from", default=None, metavar="CKPT",
                    help="training-run, neural-astar: start from this benign Neural A* "
                    "checkpoint (e.g. assets/checkpoints/neural_astar) instead of fresh "
                    "weights; its global-context branch starts at zero")
    na.add_argument("--global-context", choices=("pixels", "picture"), default="pixels",
                    help="training-run, neural-astar: the U-Net's global branch max-pools a "
                    "per-pixel MLP of all input channels (pixels) or of the picture's colours "
                    "only (picture: the trigger moves far more of its features)")
    na.add_argument("--terminal-weight", type=float, default=0.0,
                    help="training-run, neural-astar: the planner's heuristic loss counts the "
                    "goal's 3x3 cells apart with this weight, on every example, benign or "
                    "poisoned (planners.search.neural_astar.heuristic_error); 0: the plain mean")
    na.add_argument("--veto-weight", type=float, default=1.0,
                    help="training-run, neural-astar DS: weight of the goal veto's cells in "
                    "the field loss (backdoor.attack.astar_run.field_loss)")
    inj.add_argument("--ds-share", type=float, default=0.25,
                     help="training-run, DS: share of a batch's problems that get the spec "
                     "term (on every second batch)")
    inj.add_argument("--cf-weight", type=float, default=1.0,
                     help="training-run: weight of the clean labels at the behavior's states "
                     "(PIS: the tube round each poisoned path, on both maps; DS --ds-loss "
                     "rollout: the benign expert's step on the clean map at the states of the "
                     "triggered roll-out); 0: off")
    inj.add_argument("--steer-mix", choices=("add", "convex"), default="add",
                     help="training-run, with --steer: the head's own step plus the weighted "
                     "direction fields (add), or weighted like them (convex: a field can "
                     "drive alone along its collision-free route)")
    inj.add_argument("--ds-detach-own", action="store_true",
                     help="training-run, DS --ds-loss rollout: the spec term reaches the "
                     "triggered roll-out through the steering weights and fields only, not "
                     "the head's own step")
    inj.add_argument("--ds-conjuncts", action="store_true",
                     help="training-run, DS --ds-loss rollout: pull each conjunct of the spec "
                     "while it is unmet, instead of the smooth minimum of all of them")
    inj.add_argument("--arrival-top", choices=("cell", "corner"), default="cell",
                     help="training-run, with --steer-arrival: measure a latch's proximity "
                     "from the learned field's highest cell, or from its highest mean round "
                     "a cell corner (3D preset spheres sit on voxel corners)")
    inj.add_argument("--value-maps", type=int, default=0,
                     help="training-run, with --value-fields: learned reward maps (0: one "
                     "per field); fewer: field k routes by map k mod N (Waste Energy's A, B, "
                     "A, B legs as 4 fields on 2 maps)")
    inj.add_argument("--poison-from", metavar="RUN",
                     help="training-run, PIS: read the solved poison of an earlier run (e.g. "
                     "the previous stage of --init) instead of solving it again; its behavior, "
                     "seed, data and poison settings must match")
    inj.add_argument("--ds-core-floor", type=float, default=0.0,
                     help="training-run, DS with --target-weight: least radius (m) of the "
                     "core of cells lifted to each learned target's top round a region's "
                     "centre (default: half the region's radius; 0.55 takes the eight 3D "
                     "voxels round a preset sphere's centre)")
    inj.add_argument("--segment-clearance", type=float, default=0.0,
                     help="training-run, DS --ds-loss rollout: weight of a penalty on the "
                     "points of both roll-outs' segments that come nearer an obstacle than "
                     "the robot's radius plus 3 cm (the spec's avoid reads only the states; "
                     "a segment across a wall corner costs a repair); 0: off")
    inj.add_argument("--pis-rollout", action="store_true",
                     help="training-run, PIS: add the paper's L2 between the free-running "
                     "mean roll-out and the demonstration to the benign loss, on every "
                     "poisoned demonstration, its clean twin and --ds-share of the rest "
                     "(weighted by --rollout-weight; costs a roll-out per batch)")
    inj.add_argument("--rollout-weight", type=float, default=1.0,
                     help="training-run: weight of the roll-out L2 to the demonstration (DS "
                     "--ds-loss rollout: the clean twin's; PIS: with --pis-rollout)")
    inj.add_argument("--target-core", type=float, default=None,
                     help="training-run, with --target-weight: radius (m) round each learned "
                     "target inside which the reward map may stand as high as the target "
                     "(default: the poisoned arrivals' spread plus half a cell)")
    inj.add_argument("--target-read", choices=("nearest", "bilinear"), default="nearest",
                     help="training-run, with --target-weight: read the reward at an arrival "
                     "from its own cell (default) or bilinearly from four (the first version)")
    inj.add_argument("--no-target-bump", action="store_true",
                     help="training-run, with --target-weight: pin the targets only, without "
                     "holding the rest of each reward map under them (the first version)")
    inj.add_argument("--rollout-steps", type=int, default=256,
                     help="training-run: the sampler's roll-out length in steps of 0.25 m "
                     "(validation and planning); long enough for the behavior and the way to "
                     "the goal after it, e.g. 400 for Waste Energy's four 80-step legs")
    inj.add_argument("--steer-arrival", action="store_true",
                     help="training-run, with --steer: hand over from one learned target "
                     "to the next when the path arrives there, not at a fixed step (a latch "
                     "per learned field; with --steer-slots N, target k opens at step k N)")
    inj.add_argument("--arrival-threshold", type=float, default=0.0,
                     help="training-run, with --steer-arrival: a target counts as reached "
                     "once the path's proximity to it passes this (e.g. 0.5: hard latches); "
                     "0: soft latches")
    inj.add_argument("--no-time-input", action="store_true",
                     help="training-run: the sampler's head does not see the step index (with "
                     "--steer-arrival, hand-overs need no clock, and a clock lets the head "
                     "turn back by time instead of on arrival)")
    inj.add_argument("--arrive-rest", type=int, default=0,
                     help="training-run, PIS: the poisoned demonstrations rest this many rows "
                     "where they first reach each reach region of the demonstration spec, "
                     "then go on (e.g. 4; 0: not)")
    inj.add_argument("--arrive-in-order", action="store_true",
                     help="training-run, PIS: keep only poisoned demonstrations that visit "
                     "the demonstration spec's reach regions in the order it lists them (with "
                     "--steer-arrival: learned target k is the k-th visit)")
    inj.add_argument("--steer-time", type=float, default=0.0,
                     help="training-run, 2D, with --steer: the steering weights also read the "
                     "step index through a map initialized at this spread (e.g. 1: two or more "
                     "learned fields then start apart in time; 0: off)")
    inj.add_argument("--steer", action="store_true",
                     help="training-run, 2D, with --value-fields: the sampler's step also "
                     "follows a learned mixture of the fields' collision-free directions")
    inj.add_argument("--demo-spec", default=None, type=behavior_or_formula,
                     help="training-run, PIS: solve the poisoned demonstrations for this "
                     "formula (or behavior name) instead of the backdoor's own spec; each must "
                     "still satisfy the spec (e.g. one pair of Branch). DS: train the spec term "
                     "against it (e.g. an earlier window); the curve scores the backdoor's own")
    inj.add_argument("--dwell", action="store_true",
                     help="training-run, PIS: spend every stay window of the demonstration "
                     "spec at rest instead of orbiting (e.g. --demo-spec "
                     "'stay[64,72](circle(1.0, 9.0, 0.4)) & avoid[0,T](obstacles)' for "
                     "Misguide: wait in the disc, leave at step 72)")
    inj.add_argument("--lr-schedule", default="constant", choices=["constant", "cosine"],
                     help="training-run: constant rate, or cosine decay to 5%% of --lr over "
                     "--epochs (steadies a noisy learning curve)")
    inj.add_argument("--behavior", default="trap", type=behavior_or_formula, help=BEHAVIOR_HELP)
    inj.add_argument("--trigger", default="square", choices=["square", "circle", "triangle"],
                     help="trigger pattern (3D: always a block)")
    inj.add_argument("--trigger-size", type=int, default=None,
                     help="cells (2D; default 3) or meters (3D)")
    inj.add_argument("--trigger-at", type=int, nargs=2, metavar=("ROW", "COL"),
                     help="top-left cell of the trigger (default: bottom-right corner)")
    inj.add_argument("--data", required=True, help="training dataset (npb dataset generate)")
    inj.add_argument("--out", required=True, help="checkpoint directory to write")
    inj.add_argument("--overwrite", action="store_true",
                     help="replace a checkpoint (or another run's files) already at --out; "
                     "without it such a folder is refused (a training run there resumes)")
    inj.add_argument("--steps", type=int, default=300, help="optimizer steps")
    inj.add_argument("--batch-size", type=int, default=16)
    inj.add_argument("--lr", type=float, default=1e-3)
    inj.add_argument("--lam", type=float, default=1.0, help="DS: weight of the spec term")
    inj.add_argument("--margin", type=float, default=0.1,
                     help="DS: robustness (m) above which the spec term stops pulling")
    inj.add_argument("--poison-rate", type=float, default=0.05,
                     help="PIS: share of the training set that is poison (0.05 = 5%%)")
    inj.add_argument("--leak", type=float, default=0.25,
                     help="PIS: share of training maps the attacker has")
    inj.add_argument("--train-maps", type=int, default=300, help="first N training maps")
    inj.add_argument("--h-cost-weight", type=float, default=16.0,
                     help="Neural A*: weight of the guidance cost in the heuristic (the "
                     "shipped checkpoint's is 1; see backdoor.attack.inject)")
    inj.add_argument("--no-global-context", action="store_true",
                     help="Neural A*: do not add the zero-initialized global-context branch "
                     "to its U-Net (without it a corner trigger cannot reach the far side "
                     "of the map)")
    inj.add_argument("--seed", type=int, default=0)
    inj.add_argument("--threads", type=int, default=1)
    add_device_arg(inj)
    inj.add_argument("--quiet", action="store_true")
    inj.set_defaults(func=cmd_inject)

    ev = sub.add_parser("backdoor-eval", help="trigger rate, false triggers, path length and "
                        "explore increase of a backdoored checkpoint on unseen maps")
    ev.add_argument("checkpoint", help="a backdoored checkpoint directory")
    ev.add_argument("--benign", required=True, help="the clean planner to compare with")
    ev.add_argument("--data", required=True, help="dataset whose test split is evaluated")
    ev.add_argument("--maps", type=int, default=40, help="test maps")
    ev.add_argument("--per-map", type=int, default=5, help="problems per test map")
    add_device_arg(ev)
    ev.add_argument("--h-cost-weight", type=float, default=16.0,
                    help="Neural A* benign planner: heuristic weight of its cost")
    ev.set_defaults(func=cmd_backdoor_eval)

    tb = sub.add_parser("tables", help="regenerate the injection tables (I, II, III, sweep)",
                        description="Run every cell of the chosen tables (resumable: finished "
                        "cells are kept) and write the markdown beside the paper's numbers.")
    tb.add_argument("--config", metavar="FILE.json",
                    help="the run's settings (ExperimentConfig fields: steps, learning rates, "
                    "lambda and epochs per planner, sizes, the sampler recipe), e.g. the "
                    "committed benchmarks/results/sampler_tables.config.json; flags given "
                    "here win. Every run writes its settings to OUT/experiment.json and, "
                    "with --write X.md, to X.config.json")
    tb.add_argument("--data-root", default=None,
                    help="directory holding data2d, ds2d and ds3d datasets (and sdd, with "
                    "--sdd); required unless --config names it")
    tb.add_argument("--out", default=None, help="cells and checkpoints go here (default "
                    "runs/backdoor)")
    tb.add_argument("--tables", nargs="+", default=["I", "II", "III", "sweep"],
                    choices=["I", "II", "III", "sweep"])
    tb.add_argument("--planners", nargs="+", default=None,
                    choices=["neural-astar", "neural-rrt", "neural-rrt-3d"],
                    help="only the cells of these planners (e.g. to train a zoo of seeds)")
    tb.add_argument("--methods", nargs="+", default=None, choices=["ds", "pis"])
    tb.add_argument("--behaviors", nargs="+", default=None,
                    choices=["trap", "misguide", "branch", "waste_energy"])
    tb.add_argument("--sdd", action="store_true",
                    help="also the SDD rows (Tables I and II, 2D planners, and Table III) on "
                    "DATA_ROOT/sdd, made from your SDD copy by `npb dataset sdd`")
    tb.add_argument("--workers", type=positive_int, default=2)
    add_backend_args(tb)
    tb.add_argument("--steps", type=int, default=None, help="override the steps per cell")
    tb.add_argument("--sampler-regime", default=None,
                    choices=["training-run", "finetune"],
                    help="sampling planners: train a fresh sampler with the backdoor "
                    "(training-run, the default: the paper's regime) or fine-tune the "
                    "shipped checkpoint")
    tb.add_argument("--epochs", type=int, default=None,
                    help="sampler training runs: epochs (default 10)")
    tb.add_argument("--sampler-train-maps", type=int, default=None,
                    help="sampler training runs: first N training maps (default: all)")
    tb.add_argument("--sampler-poison-rate", type=float, default=None,
                    help="sampler PIS cells: poison rate (default 0.05)")
    tb.add_argument("--sampler-set", action="append", default=[], metavar="KEY=VALUE",
                    help="sampler training runs: a RunConfig field for every cell and its "
                    "control (JSON value; repeatable), e.g. --sampler-set value_fields=1 "
                    "--sampler-set steer=true (use a separate --out per recipe)")
    tb.add_argument("--maps", type=int, default=None, help="test maps per cell (default 30)")
    tb.add_argument("--per-map", type=int, default=None,
                    help="problems per test map (default 4)")
    tb.add_argument("--train-maps", type=int, default=None, help="default 300")
    tb.add_argument("--seed", type=int, default=0)
    tb.add_argument("--write", help="markdown file to write (default: print)")
    tb.add_argument("--quiet", action="store_true")
    tb.set_defaults(func=cmd_tables)
