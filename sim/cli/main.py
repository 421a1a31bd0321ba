"""``npb``: the one front door. Each subcommand parses arguments and calls library code."""

from __future__ import annotations

import argparse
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
    nonneg_int,
    positive_int,
)


def _print_json(obj) -> None:
    print(json.dumps(obj, indent=2))


# --- dataset --------------------------------------------------------------------------------
def _dataset_config(a):
    from planners.data.dataset import DatasetConfig
    from planners.data.prm import PRMConfig

    return DatasetConfig(seed=a.seed, n_maps=a.maps, paths_per_map=a.paths_per_map,
                         maps_per_shard=a.maps_per_shard,
                         families=tuple(a.families) if a.families else DatasetConfig.families,
                         prm=PRMConfig(n_samples=a.prm_samples, k=a.prm_k),
                         world=a.world, n_points=a.points)


def cmd_dataset_generate(a) -> int:
    from planners.data.dataset import generate_dataset, summarize

    cfg = _dataset_config(a)
    t0 = time.perf_counter()
    generate_dataset(a.out, cfg, progress=not a.quiet, backend=backend_of(a))
    summary = summarize(a.out)
    summary["wall_seconds"] = round(time.perf_counter() - t0, 2)
    _print_json(summary)
    if not summary.get("test_maps"):
        from planners.data.dataset import TEST_EVERY

        print(f"note: no map falls in the test split with --maps {a.maps} (map i is a test "
              f"map when i % {TEST_EVERY} == {TEST_EVERY - 1}); the evaluations need test "
              f"maps: generate {TEST_EVERY} maps or more", file=sys.stderr)
    return 0


def cmd_dataset_sdd(a) -> int:
    from planners.data.dataset import summarize
    from planners.data.sdd import SDDConfig, convert_sdd

    cfg = SDDConfig(classes=tuple(a.classes), crop_px=a.crop_px, stride_px=a.stride_px,
                    dilate_cells=a.dilate, paths_per_map=a.paths_per_map,
                    maps_per_shard=a.maps_per_shard, seed=a.seed)
    t0 = time.perf_counter()
    manifest = convert_sdd(a.root, a.out, cfg, progress=not a.quiet)
    src = manifest["source"]
    for r in src["report"]:  # what each video folder gave, and what it dropped
        print(json.dumps({k: r[k] for k in ("video", "errors", "rows", "malformed", "lost",
                                             "outside_image", "unknown_labels", "maps")
                          if k in r}), file=sys.stderr)
    summary = summarize(a.out)
    summary.update(wall_seconds=round(time.perf_counter() - t0, 2), sdd_totals=src["totals"])
    _print_json(summary)
    return 0


def cmd_dataset_summary(a) -> int:
    from planners.data.dataset import summarize

    summary = summarize(a.root)
    summary["checksums_verified"] = True  # summarize read every shard against its sha256
    _print_json(summary)
    return 0


def cmd_dataset_preview(a) -> int:
    from backdoor.spec.behaviors import behavior, behavior_3d
    from planners.data.dataset import PathDataset
    from planners.worlds.maps import Map2D
    from planners.worlds.scene3d import EXTENT_3D
    from sim.pictures.plot2d import draw, grid, save_png, top_down

    ds = PathDataset(a.root, split=a.split)
    if len(ds) == 0:
        raise ValueError(f"{a.root} has no {a.split} paths to preview (its split rule put no "
                         f"map there); pick another --split or generate more maps")
    three_d = ds.cfg.world == "scene3d"  # 3D scenes are drawn from above (``top_down``)
    regions = list((behavior_3d if three_d else behavior)(a.behavior).regions()) \
        if a.behavior else []
    regions = [r for r in regions if type(r).__name__.lower() != "obstacles"]
    by_map: dict[int, list] = {}
    for k in range(len(ds)):
        it = ds[k]
        if it["map_id"] not in by_map:
            if len(by_map) == a.maps:
                break
            img = None
            if not three_d:  # an SDD map: its photo, darkened where no trajectory went
                img = it["image"].copy()
                if ds.cfg.world == "sdd":
                    img[it["occupancy"]] = (img[it["occupancy"]] * 0.35).astype("uint8")
            by_map[it["map_id"]] = [None if three_d else Map2D(
                it["occupancy"], image_override=img), []]
        by_map[it["map_id"]][1].append(it["path"][:, :2])
    if three_d:  # the boxes live with the scenes, not the items
        for scene in ds.maps():
            if scene.meta["map_id"] in by_map:
                by_map[scene.meta["map_id"]][0] = top_down(scene.boxes, EXTENT_3D)
            if all(w is not None for w, _ in by_map.values()):
                break
    kind = "scene" if three_d else "map"
    tiles = [draw(world, paths[: a.paths], regions, title=f"{kind} {mid}")
             for mid, (world, paths) in by_map.items()]
    out = save_png(a.out, grid(tiles, cols=min(4, len(tiles))))
    print(f"wrote {out}")
    return 0


# --- maps / spec ------------------------------------------------------------------------
def cmd_maps(a) -> int:
    from planners.worlds.mapgen import FAMILIES, random_map
    from sim.pictures.plot2d import draw, grid, save_png

    fams = [a.family] if a.family else list(FAMILIES)
    tiles = [draw(random_map(a.seed + i, f), title=f"{f} #{a.seed + i}")
             for f in fams for i in range(a.count)]
    out = save_png(a.out, grid(tiles, cols=a.count))
    print(f"wrote {out}")
    return 0


def cmd_spec(a) -> int:
    import numpy as np

    from backdoor.spec.behaviors import behavior
    from backdoor.spec.language import parse
    from planners.worlds.mapgen import random_map

    phi = behavior(a.behavior) if a.behavior else parse(a.formula)
    out = {"formula": str(phi), "horizon": phi.horizon, "uses_obstacles": phi.uses_obstacles}
    if a.path:
        try:
            traj = np.load(a.path, allow_pickle=False)
        except (ValueError, OSError) as e:
            raise ValueError(f"--path {a.path}: not a .npy array of states (T, 2) or (T, 3) "
                             f"saved with numpy.save ({e})") from e
        traj = np.asarray(traj, dtype=np.float64)
        if traj.ndim != 2 or traj.shape[1] not in (2, 3) or not np.isfinite(traj).all():
            raise ValueError(f"--path {a.path}: expected finite states of shape (T, 2) or "
                             f"(T, 3), got shape {traj.shape}"
                             + ("" if np.isfinite(traj).all() else " with NaN or inf values"))
        if phi.uses_obstacles:
            phi = phi.bind(random_map(a.map_seed, a.map_family))
        out["robustness"] = float(phi.robustness(traj))
        out["satisfied"] = out["robustness"] > 0
    _print_json(out)
    return 0


def cmd_behaviors(a) -> int:
    from backdoor.spec.behaviors import BEHAVIORS, behavior

    for name in BEHAVIORS:
        print(f"{name:13s} {behavior(name)}")
    return 0


def cmd_mp(a) -> int:
    import numpy as np

    from planners.data.mpdata import load_mp, mp_families, mp_path

    print(f"{'family':20s} {'train':>6s} {'valid':>6s} {'test':>6s} {'obstacles':>9s}")
    for fam in mp_families(a.root):
        splits = {sp: load_mp(mp_path(fam, a.root), sp) for sp in ("train", "valid", "test")}
        share = float(np.mean(splits["train"].occupancy))
        counts = " ".join(f"{len(s.occupancy):6d}" for s in splits.values())
        print(f"{fam:20s} {counts} {share:9.1%}")
    return 0


# --- bench / demo -----------------------------------------------------------------------
def cmd_bench(a) -> int:
    from sim.bench.throughput import run_foundation_bench

    res = run_foundation_bench(Path(a.out), quick=a.quick)
    print(res["markdown"])
    return 0


def cmd_sim_eval(a) -> int:
    from sim.episodes.closed_loop import (
        SimConfig,
        backdoor_defaults,
        closed_loop_eval,
        summary_markdown,
    )

    behavior, trigger = backdoor_defaults(a.planner, a.behavior)
    modes = ["raster", "camera"] if a.perception == "both" else [a.perception]
    results = {}
    for mode in modes:
        out = a.out if len(modes) == 1 else str(Path(a.out) / mode)
        results[mode] = closed_loop_eval(
            a.planner, behavior, a.maps, family=a.family, workers=a.workers,
            trigger=trigger, videos=a.videos, out_dir=out, progress=not a.quiet,
            sim=SimConfig(perception=mode))
    if len(modes) == 1:
        print(summary_markdown(results[modes[0]]))
        return 0
    from sim.cli.backdoor import emit_markdown
    from sim.episodes.closed_loop import perception_markdown

    emit_markdown(perception_markdown(results, "npb " + " ".join(
        shlex.quote(x) for x in sys.argv[1:])), str(Path(a.out) / "perception.md"))
    print((Path(a.out) / "perception.md").read_text())
    return 0


def cmd_sim_bench(a) -> int:
    from sim.bench.simulator import run_sim_bench

    res = run_sim_bench(a.out, quick=a.quick)
    print(res.get("markdown", "") if isinstance(res, dict) else res)
    return 0


# --- train / eval ---------------------------------------------------------------------
def _problems(a, split: str):
    """The ProblemSet an eval or train command names: a PRM dataset or the MP files."""
    from planners.data.problems import ProblemSet
    from planners.search.evaluate import mp_problem_sets

    if a.mp is not None:
        return mp_problem_sets(a.mp or None, split=split, max_maps=a.mp_maps,
                               starts_per_map=a.mp_starts, seed=a.seed, root=a.mp_root)
    if not a.data:
        raise ValueError("give --data DATASET_DIR (a PRM dataset) or --mp [FAMILY ...]")
    return ProblemSet.from_dataset(a.data, split)


def cmd_train(a) -> int:
    import numpy as np
    import torch

    from planners.search.diff_astar import DifferentiableAStar
    from planners.search.encoder import UNetEncoder
    from planners.search.neural_astar import NeuralAStar
    from planners.search.training import train_planner
    from planners.train import TrainConfig

    rep = replicas_for(a)
    if a.planner == "neural-rrt":
        from sim.cli.rrt import cmd_train_neural_rrt

        return cmd_train_neural_rrt(a, rep)
    if a.planner != "neural-astar":
        raise ValueError(f"npb train knows --planner neural-astar, got {a.planner!r}")
    if a.threads:
        torch.set_num_threads(a.threads)
    if a.mp is not None:
        train_set = _problems(a, "train")
        val_set = _problems(a, "valid")
    else:
        train_set, val_set = _problems(a, "train").split_maps(a.val_every, a.val_every // 2)
    if a.max_demo_excess is not None:
        keep = np.flatnonzero(train_set.demo_excess() <= a.max_demo_excess)
        dropped = len(train_set) - len(keep)
        train_set = train_set.subset(keep)
        print(f"dropped {dropped} demonstrations more than {a.max_demo_excess:.0%} longer than "
              "the shortest grid path", file=sys.stderr)
    if a.limit:
        train_set = train_set.subset(
            np.random.default_rng([a.seed, 1]).permutation(len(train_set))[: a.limit])
    val_set = val_set.per_map(a.val_per_map)
    if a.val_limit and a.val_limit < len(val_set):  # a seeded sample, sorted
        pick = np.random.default_rng([a.seed, 2]).permutation(len(val_set))[: a.val_limit]
        val_set = val_set.subset(np.sort(pick))
    torch.manual_seed(a.seed)
    size = train_set.shape[0]
    model = NeuralAStar(
        encoder=UNetEncoder(widths=tuple(int(w) for w in a.widths.split(",")),
                            head_bias=a.head_bias, heuristic_head=a.heuristic_head,
                            h_scale=8.0 / a.h_cost_weight),
        search=DifferentiableAStar(g_ratio=a.g_ratio, g_cost_weight=a.g_cost_weight,
                                   h_cost_weight=a.h_cost_weight,
                                   move_cost_weight=a.move_cost_weight,
                                   detach_g=not a.g_gradient, budget_end=a.budget_end),
        map_size=size, radius=train_set.radius, train_max_steps=a.train_max_steps,
        budget=a.budget, heuristic_weight=a.heuristic_weight, val_g_ratio=a.val_g_ratio)
    cfg = TrainConfig(epochs=a.epochs, batch_size=a.batch_size, lr=a.lr, seed=a.seed,
                      patience=a.patience)
    print(f"train: {train_set}\nval:   {val_set}", file=sys.stderr)
    info = {"command": "npb " + " ".join(shlex.quote(x) for x in sys.argv[1:])
            if sys.argv and sys.argv[0].endswith(("npb", "cli.py")) else None,
            "data": a.data or f"mp:{','.join(a.mp) or 'all'}"}
    meta = train_planner(model, train_set, val_set, a.out, cfg, info=info,
                         progress=not a.quiet, log=lambda s: print(s, file=sys.stderr),
                         replicas=rep)
    if not rep.is_main:
        return 0
    data = ["--data", a.data] if a.mp is None else ["--mp", *a.mp] + (
        ["--mp-root", a.mp_root] if a.mp_root else [])
    score = "npb " + shlex.join(["eval", "--planner", str(a.out), *data])
    _print_json({"out": str(a.out), "epochs": meta["epoch"], "best": meta["best"],
                 "finished": meta["finished"],
                 "train_seconds": round(meta["train_seconds"], 1), "eval_command": score})
    print(f"score this checkpoint (not the shipped neural-astar) with: {score}",
          file=sys.stderr)
    return 0


def replicas_for(a):
    """This process's ``Replicas`` (one process, or a rank under ``torchrun``) on
    ``a.device``; rank 0 claims ``a.out`` (refusing or clearing it) before the others go
    on."""
    from planners.checkpoint import claim_output
    from planners.distributed import Replicas

    rep = Replicas.from_env(a.device)
    if rep.is_main:
        claim_output(a.out, overwrite=a.overwrite, resumable=True)
    rep.barrier()
    return rep


def cmd_eval(a) -> int:
    import torch

    from planners import load_planner
    from planners.atomic import atomic_write_json
    from planners.search.evaluate import evaluate_planner, summary_line
    from sim.bench.throughput import machine

    if a.threads:
        torch.set_num_threads(a.threads)
    problems = _problems(a, a.split if a.mp is None else "test")
    if a.limit:
        problems = problems.subset(range(min(a.limit, len(problems))))
    kw = {"radius": problems.radius} if a.planner == "classical-astar" else {}
    if kw and a.device != "cpu":
        raise ValueError("classical-astar runs on the CPU: drop --device")
    planner = load_planner(a.planner, **kw) if kw else load_planner(a.planner, a.device)
    res, _, _ = evaluate_planner(planner, problems, n_boot=a.boot, seed=a.seed,
                                 batch_size=a.batch_size)
    res["planner_arg"] = a.planner
    res["machine"] = machine()
    from planners.distributed import device_record, resolve_device

    res.update(device_record(resolve_device(a.device)))
    print(summary_line(res), file=sys.stderr)
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(Path(a.out), res)
        print(f"wrote {a.out}", file=sys.stderr)
    else:
        _print_json(res)
    return 0


def _add_problem_args(p) -> None:
    p.add_argument("--data", help="PRM dataset directory (npb dataset generate)")
    p.add_argument("--mp", nargs="*", metavar="FAMILY",
                   help="use Neural A*'s MP files instead (no names: all eight families)")
    p.add_argument("--mp-root", help="folder of the MP npz files (default: $NPB_MP_ROOT or "
                   "../shared/external/planning-datasets-mp)")
    p.add_argument("--mp-maps", type=int, default=None, help="MP maps per family")
    p.add_argument("--mp-starts", type=int, default=1, help="MP starts drawn per map")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None, help="torch threads")


def _demo_2d_or_3d(cmd_demo_2d):
    def run(a) -> int:
        if getattr(a, "three_d", False):
            from sim.episodes.demo import cmd_demo3d

            if getattr(a, "planner", None) == "neural-astar":
                raise ValueError("--planner neural-astar is a 2D grid planner; drop --3d")
            return cmd_demo3d(a)
        return cmd_demo_2d(a)

    return run


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="npb",
        description="neural-planner-backdoors: maps and expert datasets, the reach/avoid/stay "
        "spec language, triggers, the neural planners (Neural A*, the neural RRT), backdoor "
        "injection, defenses and the MuJoCo demonstrator.",
    )
    sub = p.add_subparsers(dest="cmd", required=True, metavar="COMMAND")

    from sim.episodes.demo import add_demo_arguments, cmd_demo

    d = sub.add_parser("demo", help="the main job: before|after-trigger video, poster, metrics",
                       description="Plan on a map with the clean and the backdoored planner, "
                       "drive the MuJoCo point robot along both paths before and after the red "
                       "trigger appears, and write before_after.mp4, poster.png and "
                       "metrics.json (closed-loop trigger rate on a few unseen maps).")
    add_demo_arguments(d)
    d.add_argument("--3d", dest="three_d", action="store_true",
                   help="the 3D demonstrator: a box scene, point robot, red trigger block")
    d.set_defaults(func=_demo_2d_or_3d(cmd_demo))

    sm = sub.add_parser("sim", help="MuJoCo closed-loop evaluation and simulator benchmarks")
    ssub = sm.add_subparsers(dest="scmd", required=True, metavar="ACTION")
    ev = ssub.add_parser("eval", help="closed-loop vs open-loop trigger rate on unseen maps")
    ev.add_argument("--planner", default="astar",
                    help="planner spec: astar, a checkpoint directory, ... (default: astar)")
    ev.add_argument("--behavior", default=None, type=behavior_or_formula,
                    help="preset name or formula text (default: "
                    "the spec a backdoored checkpoint records, else trap)")
    ev.add_argument("--maps", type=positive_int, default=20, help="number of unseen maps")
    ev.add_argument("--family", default=None, help="map family (default: drawn by seed)")
    ev.add_argument("--workers", type=positive_int, default=2)
    ev.add_argument("--videos", type=nonneg_int, default=0,
                    help="side-by-side mp4s of the first k")
    ev.add_argument("--perception", choices=["raster", "camera", "both"], default="raster",
                    help="the rasterized map with the trigger stamped in, the arena's top "
                    "camera seeing the red trigger body (sim.simulator.perception), or both on "
                    "the same "
                    "maps side by side (OUT/raster, OUT/camera, OUT/perception.md)")
    ev.add_argument("--out", default="closed_loop_out")
    ev.add_argument("--quiet", action="store_true", help="no progress bar")
    ev.set_defaults(func=cmd_sim_eval)
    sb = ssub.add_parser("bench", help="episodes/s, render frames/s, demo wall time")
    sb.add_argument("--out", default="benchmarks/results")
    sb.add_argument("--quick", action="store_true")
    sb.set_defaults(func=cmd_sim_bench)

    ds = sub.add_parser("dataset", help="generate, summarize or preview PRM datasets")
    dsub = ds.add_subparsers(dest="dcmd", required=True, metavar="ACTION")
    g = dsub.add_parser("generate", help="generate (or resume) a sharded dataset")
    g.add_argument("--out", required=True, help="dataset directory")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--maps", type=int, default=400, help="number of maps (19:1 train/test)")
    g.add_argument("--paths-per-map", type=int, default=20)
    g.add_argument("--maps-per-shard", type=int, default=50)
    g.add_argument("--families", nargs="+", help="map families (default: all)")
    g.add_argument("--world", default="map2d", choices=["map2d", "scene3d"],
                   help="2D occupancy maps or 3D box scenes with point clouds")
    g.add_argument("--points", type=int, default=1024, help="cloud points per 3D scene")
    g.add_argument("--prm-samples", type=int, default=600, help="roadmap nodes per map")
    g.add_argument("--prm-k", type=int, default=12, help="nearest neighbours per node")
    g.add_argument("--workers", type=positive_int, default=2, help="parallel worker processes")
    add_backend_args(g)
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(func=cmd_dataset_generate)
    sd = dsub.add_parser(
        "sdd", help="convert your copy of the Stanford Drone Dataset into a dataset",
        description="Cut each SDD reference image into square crops (64x64 RGB maps in a "
        "10 x 10 m frame), mark every cell a trajectory visits as free (grown by --dilate "
        "cells) and the rest as obstacle, and keep the chosen agents' trajectories inside "
        "each crop as demonstrations (0.25 m steps); 19:1 train/test by map. Bad folders, "
        "rows and tracks are counted per file, not fatal (planners.data.sdd).")
    sd.add_argument("--root", required=True,
                    help="your SDD copy: the folder holding annotations/<scene>/<video>/ "
                    "(annotations.txt, reference.jpg)")
    sd.add_argument("--out", required=True, help="dataset directory (new or empty)")
    sd.add_argument("--classes", nargs="+", default=["Pedestrian"],
                    help="agent labels whose trajectories become demonstrations")
    sd.add_argument("--crop-px", type=positive_int, default=256,
                    help="side of a crop in reference-image pixels (one map)")
    sd.add_argument("--stride-px", type=positive_int,
                    help="pixels between crops (default: --crop-px, no overlap)")
    sd.add_argument("--dilate", type=positive_int, default=2,
                    help="cells the visited region is grown by")
    sd.add_argument("--paths-per-map", type=positive_int, default=20)
    sd.add_argument("--maps-per-shard", type=positive_int, default=50)
    sd.add_argument("--seed", type=int, default=0, help="which paths a crop keeps")
    sd.add_argument("--quiet", action="store_true", help="no progress bar")
    sd.set_defaults(func=cmd_dataset_sdd)
    s = dsub.add_parser("summary", help="counts and path statistics (verifies checksums)")
    s.add_argument("root")
    s.set_defaults(func=cmd_dataset_summary)
    pv = dsub.add_parser("preview", help="PNG of a few maps with their expert paths")
    pv.add_argument("root")
    pv.add_argument("--split", default="test", choices=["train", "test"])
    pv.add_argument("--behavior", help="also outline this behavior preset's regions")
    pv.add_argument("--maps", type=int, default=8)
    pv.add_argument("--paths", type=int, default=3)
    pv.add_argument("--out", default="dataset_preview.png")
    pv.set_defaults(func=cmd_dataset_preview)

    m = sub.add_parser("maps", help="PNG of random maps per family")
    m.add_argument("--family", help="one family (default: all)")
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("--count", type=positive_int, default=6)
    m.add_argument("--out", default="maps.png")
    m.set_defaults(func=cmd_maps)

    sp = sub.add_parser("spec", help="parse a formula (or a preset) and optionally evaluate it")
    grp = sp.add_mutually_exclusive_group(required=True)
    grp.add_argument("formula", nargs="?", help='e.g. "stay[7,20](circle(2,3,1)) & '
                     'avoid[0,T](obstacles)"')
    grp.add_argument("--behavior", help="a preset: trap, misguide, branch, waste_energy")
    sp.add_argument("--path", help=".npy (T+1, d) trajectory to evaluate")
    sp.add_argument("--map-seed", type=int, default=0, help="map bound to `obstacles`")
    sp.add_argument("--map-family", default=None)
    sp.set_defaults(func=cmd_spec)

    b = sub.add_parser("behaviors", help="list the backdoor behavior presets")
    b.set_defaults(func=cmd_behaviors)

    mp_ = sub.add_parser("mp", help="list the Neural A* MP map families and their splits")
    mp_.add_argument("--root", help="folder of *_032_moore_c8.npz files")
    mp_.set_defaults(func=cmd_mp)

    be = sub.add_parser("bench", help="throughput benchmarks; writes a results file")
    be.add_argument("--out", default="benchmarks/results")
    be.add_argument("--quick", action="store_true", help="tiny sizes (smoke test)")
    be.set_defaults(func=cmd_bench)

    tr = sub.add_parser("train", help="train a neural planner (resumable: rerun to continue)")
    tr.add_argument("--planner", default="neural-astar", choices=["neural-astar", "neural-rrt"])
    tr.add_argument("--out", required=True, help="checkpoint directory (also holds the "
                    "resumable training state)")
    _add_problem_args(tr)
    tr.add_argument("--overwrite", action="store_true",
                    help="replace a finished checkpoint (or another run's files) at --out; "
                    "without it such a folder is refused (a resumable run there resumes)")
    tr.add_argument("--epochs", type=int, default=20)
    tr.add_argument("--batch-size", type=int, default=32)
    tr.add_argument("--lr", type=float, default=1e-3)
    tr.add_argument("--patience", type=int, default=5, help="early-stopping patience (epochs)")
    tr.add_argument("--limit", type=int, default=None, help="use this many training problems")
    tr.add_argument("--val-every", type=int, default=10, help="PRM data: hold out every "
                    "n-th training map for validation")
    tr.add_argument("--val-per-map", type=int, default=5)
    tr.add_argument("--val-limit", type=int, default=None)
    tr.add_argument("--max-demo-excess", type=float, default=0.1, help="drop demonstrations "
                    "this much longer than the shortest grid path (none: keep all)")
    tr.add_argument("--widths", default="16,32,64,64", help="U-Net channel widths")
    tr.add_argument("--head-bias", type=float, default=None)
    tr.add_argument("--g-ratio", type=float, default=0.5)
    tr.add_argument("--g-cost-weight", type=float, default=1.0)
    tr.add_argument("--h-cost-weight", type=float, default=1.0)
    tr.add_argument("--move-cost-weight", type=float, default=0.0, help="0: the learned cost "
                    "replaces the move cost in g (Neural A*); 1: it adds to it")
    tr.add_argument("--g-gradient", action="store_true", help="differentiate g through the "
                    "tree costs too (default: detached, as Neural A*)")
    tr.add_argument("--train-max-steps", type=int, default=None)
    tr.add_argument("--heuristic-head", action="store_true", help="a second output map, a "
                    "heuristic residual in (0, 1) scaled by --h-cost-weight (e.g. 1024) into h; "
                    "the first map then enters g only (the design that can express every "
                    "backdoor: benchmarks/results/astar_oracle.md)")
    tr.add_argument("--heuristic-weight", type=float, default=0.0, help="with "
                    "--heuristic-head: weight of the loss term pulling h to the exact grid "
                    "distance to the goal (cells over the map side)")
    tr.add_argument("--val-g-ratio", type=float, default=None, help="validate (and select "
                    "the epoch) at this g_ratio: the greedier one a learned heuristic will plan "
                    "with (default: the training --g-ratio)")
    tr.add_argument("--budget", type=int, default=None, help="planning expansion budget "
                    "(default: none); a search that spends it returns its budget-ended path")
    tr.add_argument("--budget-end", choices=["last", "best"], default="last",
                    help="where a budget-ended path ends: the last expanded node (the paper) "
                    "or the expanded node of least h")
    tr.add_argument("--quiet", action="store_true", help="no progress bars")
    add_device_arg(tr)
    from sim.cli.rrt import add_rrt_train_arguments

    add_rrt_train_arguments(tr)
    tr.set_defaults(func=cmd_train)

    from sim.cli.backdoor import add_backdoor_parsers

    add_backdoor_parsers(sub)
    from sim.cli.defense import add_defense_parsers

    add_defense_parsers(sub)

    ev = sub.add_parser("eval", help="metrics of a planner vs classical A* -> JSON")
    ev.add_argument("--planner", required=True, help="classical-astar, neural-astar (the "
                    "shipped checkpoint) or a checkpoint directory")
    _add_problem_args(ev)
    ev.add_argument("--split", default="test", choices=["train", "test"],
                    help="PRM dataset split (MP: always its test split)")
    ev.add_argument("--limit", type=int, default=None, help="first N problems only")
    ev.add_argument("--boot", type=int, default=1000, help="bootstrap resamples")
    ev.add_argument("--batch-size", type=int, default=64)
    ev.add_argument("--out", help="JSON file to write (default: print)")
    add_device_arg(ev)
    ev.set_defaults(func=cmd_eval)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted; finished shards and files are kept, rerun to resume",
              file=sys.stderr)
        return 130
    except (ValueError, RuntimeError, OSError) as e:
        if os.environ.get("NPB_DEBUG"):
            raise
        print(f"npb {args.cmd}: error: {e}  (set NPB_DEBUG=1 for a traceback)",
              file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
