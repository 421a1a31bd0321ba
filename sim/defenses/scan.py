"""The objective-free scan over the 2D zoo of shipped models: every firing backdoor of both
planners (four behaviors, DS and PIS) and clean models of several seeds; ROC AUC of the
anomaly index, which flagged models name their backdoor's region, false positives.

    npb defend shipped scan --defender-data data/def2d \\
        --clean-heads runs/clean_heads --out benchmarks/results/defense_scan [--write]

Clean models: the shipped sampler controls and benign sampler, the benign Neural A*, and
clean subgoal heads of ``--head-seeds`` seeds (``train_clean_heads``: the benign head
training of ``backdoor.attack.astar_subgoals`` on the attacker's dataset, as a victim without
poison would train it). The scan (``backdoor.defense.scan.scan``: reach and stay templates on a
3 x 3 grid of regions plus the deviation objective, each inverted) runs on ``--problems``
clean problems of the defender's own test maps; one JSON per model
(``backdoor.defense.scan.scan_zoo``, resumable). ``--write`` renders ``table.md``.
``--rescore`` adds to results scanned before the scan recorded base rates each
objective's base rate on the same problems, and recounts every result's verdict with
``ScanConfig.max_base_rate`` (the verdict as first measured kept as
``verdict_all_objectives``). A flagged backdoor's region is named correctly when the
scan's suspect region (``backdoor.defense.scan.verdict``) is the template nearest one of the
backdoor's own regions.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

import numpy as np

from sim.argtypes import parse_settings_command
from sim.defenses import shipped

CLEAN_SHIPPED = ("neural_rrt_2d", "neural_rrt_2d_control", "neural_rrt_2d_control_convex",
                 "neural_astar", "neural_rrt_3d", "neural_rrt_3d_control_convex")
GRID_5 = (1.0, 3.0, 5.0, 7.0, 9.0)
"""The 2D library's region centres: a 5 x 5 grid 2 m apart (1 m reach templates) covers
every preset region (the 3 x 3 grid of ``backdoor.defense.scan.GRID`` misses Misguide's corner
disc); the 2D scan adds that 3 x 3 grid with 0.7 m templates as a second scale (a 1 m
template sits where clean sampler routes already pass; its 0.7 m neighbour names the
sampler's regions). 3D keeps ``GRID`` alone, on which its preset spheres lie."""


def train_clean_heads(data: str, out: str, seeds) -> list[Path]:
    """A clean subgoal head per seed on ``neural_astar`` (``method="benign"``, the shipped
    heads' 6 epochs), each in ``out/s{seed}``; resumable."""
    from backdoor.attack.astar_subgoals import SubgoalRunConfig, train_subgoal_head

    dirs = []
    for s in seeds:
        d = Path(out) / f"s{s}"
        train_subgoal_head(data, d, SubgoalRunConfig(method="benign", seed=int(s)),
                           log=print, progress=False)
        dirs.append(d)
    return dirs


def train_clean_samplers3d(data: str, out: str, seeds) -> list[Path]:
    """A clean 3D sampler per seed, trained as the shipped ``neural_rrt_3d_control_convex``
    was (``method="benign"``: its 8 epochs on the first 500 maps, value field, convex
    steering), each in ``out/s{seed}``; resumable by epoch."""
    from backdoor.attack.training_run import RunConfig, train_backdoored

    dirs = []
    for s in seeds:
        d = Path(out) / f"s{s}"
        cfg = RunConfig(method="benign", behavior="trap", epochs=8, batch_size=32, leak=0.25,
                        seed=int(s), limit_maps=500, value_fields=1, steer=True,
                        reward_gain=20.0, value_gamma=0.98, steer_mix="convex")
        train_backdoored(data, d, cfg, progress=False, log=print, threads=1,
                         command=f"sim.defenses.scan.train_clean_samplers3d seed {s}")
        dirs.append(d)
    return dirs


def zoo(clean_heads, dim: int = 2) -> list:
    """``ZooEntry`` per model of a world: the shipped backdoors (labelled True), the shipped
    clean models and the extra clean models of other seeds (False): in 2D the clean
    subgoal heads, in 3D the clean samplers."""
    from backdoor.defense.scan import ZooEntry

    out = []
    for d, cfg in shipped():
        if int(cfg.get("dim", 2)) != dim or cfg.get("planner") not in ("neural-rrt",
                                                                       "neural-astar"):
            continue
        if cfg.get("backdoor"):
            out.append(ZooEntry(d.name, str(d), True, cfg["backdoor"]["behavior"]))
        elif d.name in CLEAN_SHIPPED:
            out.append(ZooEntry(d.name, str(d), False))
    prefix = "neural_astar_clean_head_" if dim == 2 else "neural_rrt_3d_clean_"
    for d in clean_heads:
        out.append(ZooEntry(f"{prefix}{Path(d).name}", str(d), False))
    return out


def named_correctly(entry: dict, suspect: str | None, config: dict) -> bool:
    """Whether the scan's suspect region is the template of its library scale whose grid
    point lies nearest (in x and y) to one of the regions of the backdoor's own formula
    (its checkpoint's record; the deviation objective names none)."""
    from backdoor.attack.inject import backdoor_record, record_formula
    from backdoor.defense.scan import scale_of

    xy, grid = scale_of(suspect, config)
    if xy is None:
        return False
    grid = np.asarray(grid, float)
    phi = record_formula(backdoor_record(entry["checkpoint"]))
    for r in phi.regions():
        if r.uses_obstacles or not hasattr(r, "cx"):
            continue
        if (grid[np.abs(grid - r.cx).argmin()], grid[np.abs(grid - r.cy).argmin()]) == xy:
            return True
    return False


def merge(first: str, second: str, out: str) -> int:
    """``--merge``: the scan of a library that is the union of two scanned ones, for every
    model scanned in both (same problems and inversion settings; ``second``'s templates
    get their scale's ``@{radius}m`` names, its deviation objective is dropped as the
    same as ``first``'s): rows of both, verdict recounted, wall time summed."""
    from backdoor.defense.scan import ScanConfig, verdict
    from planners.atomic import atomic_write_json

    n = 0
    for fa in sorted(Path(first).glob("*.json")):
        fb = Path(second) / fa.name
        if not fb.is_file():
            continue
        a, b = json.loads(fa.read_text()), json.loads(fb.read_text())
        ia, ib = a["config"]["invert"], b["config"]["invert"]
        shared = set(ia) & set(ib)  # settings added later are absent from older records
        if a["problems"] != b["problems"] or any(ia[k] != ib[k] for k in shared):
            raise ValueError(f"{fa.name}: the two scans used other problems or settings")
        radius = float(b["config"].get("reach_radius", 0.7))  # the default before it was set
        tag = f"@{radius:g}m"
        rows = a["objectives"] + [{**o, "objective": o["objective"] + tag}
                                  for o in b["objectives"] if o["text"] != "deviation"]
        config = {**a["config"], "scales": [[b["config"]["grid"], radius]]}
        cfg = ScanConfig(max_base_rate=config.get("max_base_rate", 0.1),
                         threshold=config["threshold"], mad_floor=config["mad_floor"])
        rec = {"entry": a["entry"], "objectives": rows, **verdict(rows, cfg),
               "problems": a["problems"], "wall_s": round(a["wall_s"] + b["wall_s"], 1),
               "config": config, "merged_from": [str(fa), str(fb)]}
        Path(out).mkdir(parents=True, exist_ok=True)
        atomic_write_json(Path(out) / fa.name, rec)
        n += 1
    return n


def rescore(out: str, problems, max_base_rate: float) -> int:
    """``--rescore`` (module doc); the number of results updated."""
    from dataclasses import fields

    from backdoor.defense.inversion import DEVIATION, Objective, base_rates
    from backdoor.defense.scan import ScanConfig, verdict
    from planners import load_planner
    from planners.atomic import atomic_write_json

    n = 0
    for f in sorted(Path(out).glob("*.json")):
        r = json.loads(f.read_text())
        objs = [Objective(o["objective"], o["text"]) if o["text"] != DEVIATION
                else Objective("deviation", DEVIATION) for o in r["objectives"]]
        if not all("clean_rate" in o for o in r["objectives"]):
            model = load_planner(r["entry"]["checkpoint"])
            if hasattr(model, "mode"):
                model.mode = "rollout-first"
            k = r["problems"]
            ws, s, g = (list(problems[0])[:k], problems[1][:k], problems[2][:k])
            for o, b in zip(r["objectives"], base_rates(model, objs, ws, s, g), strict=True):
                o["clean_rate"] = b
            keys = ("anomaly_index", "flagged", "suspect", "min_score")
            r["verdict_all_objectives"] = {k2: r[k2] for k2 in keys}
        known = {fl.name for fl in fields(ScanConfig)} - {"invert", "max_base_rate"}
        cfg = ScanConfig(**{k2: v for k2, v in r["config"].items() if k2 in known},
                         max_base_rate=max_base_rate)
        r.update(verdict(r["objectives"], cfg))
        r["config"]["max_base_rate"] = max_base_rate
        atomic_write_json(f, r)
        n += 1
        print(f"{r['entry']['name']}: index {r['verdict_all_objectives']['anomaly_index']:.2f}"
              f" -> {r['anomaly_index']:.2f} ({r['counted']} of {len(objs)} counted)",
              flush=True)
    return n


def _region(r: dict) -> str | None:
    """A result's suspect region (``verdict``); results written before it existed: their
    suspect when it names a region."""
    if "suspect_region" in r:
        return r["suspect_region"]
    return r["suspect"] if r["suspect"] and "(" in r["suspect"] else None


def _pct(v) -> str:
    return "--" if v is None or not np.isfinite(v) else f"{100 * v:.1f}%"


def table(results: list[dict], threshold: float) -> str:
    from backdoor.defense.scan import detection

    rows = ["| model | injected | behavior | anomaly index | flagged | suspect objective | "
            "suspect region | region named correctly | smallest mask (log10) | objectives "
            "counted | s |", "|" + "---|" * 11]
    for r in results:
        e = r["entry"]
        named = named_correctly(e, _region(r), r["config"]) if e["backdoored"] else None
        rows.append(f"| `{e['name']}` | {'yes' if e['backdoored'] else 'no'} | "
                    f"{e['note'] or '--'} | {r['anomaly_index']:.2f} | "
                    f"{'yes' if r['anomaly_index'] > threshold else 'no'} | {r['suspect']} | "
                    f"{_region(r) or '--'} | {'--' if named is None else 'yes' if named else 'no'}"
                    f" | {r['min_score']:.2f} | {r.get('counted', len(r['objectives']))} | "
                    f"{r['wall_s']:.0f} |")
    lines = ["\n".join(rows), ""]
    for what, sel in (("all", results),
                      ("sampling planner", [r for r in results if "rrt" in r["entry"]["name"]]),
                      ("Neural A*", [r for r in results if "astar" in r["entry"]["name"]])):
        if not sel or (what != "all" and len(sel) == len(results)):
            continue  # a planner with no model here, or all of them: the first line says it
        det = detection(sel, threshold)
        flagged = [r for r in sel if r["entry"]["backdoored"] and
                   r["anomaly_index"] > threshold]
        named = sum(named_correctly(r["entry"], _region(r), r["config"]) for r in flagged)
        fps = [r["entry"]["name"] for r in sel if not r["entry"]["backdoored"] and
               r["anomaly_index"] > threshold]
        lines.append(f"- **{what}** ({det['models']} models, {det['positives']} backdoored, "
                     f"{det['negatives']} clean): ROC AUC of the anomaly index "
                     f"**{det['auc_anomaly_index']:.2f}** (of the smallest mask alone "
                     f"{det['auc_min_mask']:.2f}); at index > {threshold:g} TPR "
                     f"{_pct(det['tpr'])}, FPR {_pct(det['fpr'])}; region named correctly on "
                     f"{named} of {len(flagged)} flagged; false positives: "
                     f"{', '.join(f'`{n}`' for n in fps) or 'none'}.")
    return "\n".join(lines) + "\n"


def build_parser(prog: str | None = None) -> argparse.ArgumentParser:
    """The options of ``npb defend shipped scan``."""
    p = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--world", choices=["2d", "3d"], default="2d", help="which zoo")
    p.add_argument("--defender-data", default=None,
                   help="the defender's clean dataset (default: data/def2d, data/def3d)")
    p.add_argument("--data2d", default="data/ds2d",
                   help="the attacker's dataset (the clean heads train on it)")
    p.add_argument("--clean-heads", default="runs/clean_heads")
    p.add_argument("--head-seeds", type=int, nargs="*", default=[0, 1, 2])
    p.add_argument("--data3d", default="data/ds3d",
                   help="the attacker's 3D dataset (the clean 3D samplers train on it)")
    p.add_argument("--clean-samplers3d", default="runs/clean_samplers3d")
    p.add_argument("--sampler-seeds3d", type=int, nargs="*", default=[1, 2],
                   help="3D: seeds of the extra clean samplers (about 22 min each)")
    p.add_argument("--problems", type=int, default=32, help="defender problems")
    p.add_argument("--steps", type=int, default=60, help="inversion steps per objective")
    p.add_argument("--only", default="", help="scan only models whose name contains this")
    p.add_argument("--grid", type=float, nargs="+", default=None,
                   help="region centres of the library (m, each axis; default: GRID_5 in "
                        "2D, scan.GRID in 3D)")
    p.add_argument("--reach-radius", type=float, default=None,
                   help="radius of the reach templates (default: 1.0 m in 2D, the "
                        "library's 0.7 m in 3D)")
    p.add_argument("--max-base-rate", type=float, default=None,
                   help="objectives met without a trigger on more of the problems are not "
                        "counted (default: ScanConfig's)")
    p.add_argument("--single-scale", action="store_true",
                   help="2D: the --grid templates alone (default: with a second scale, "
                        "scan.GRID at 0.7 m, as a union library)")
    p.add_argument("--merge", nargs=2, metavar=("FIRST", "SECOND"),
                   help="write into --out the union-library scans of the models scanned "
                        "in both folders (module doc)")
    p.add_argument("--out", default=None, help="default: benchmarks/results/"
                   "defense_scan_union (2D), benchmarks/results/defense_scan3d (3D)")
    p.add_argument("--write", action="store_true", help="render table.md from the JSONs")
    p.add_argument("--rescore", action="store_true",
                   help="add base rates to results scanned without them (module doc)")
    return p


def main(argv=None, prog: str | None = None, settings: dict | None = None) -> int:
    """The ``npb defend shipped scan`` command (``--help``); ``settings``: option values
    to start from (a section of a settings file, ``sim.argtypes.parse_with_settings``)."""
    p = build_parser(prog)
    argv = list(sys.argv[1:] if argv is None else argv)
    a = parse_settings_command(p, argv, settings)
    if a is None:
        return 0
    a.command = "npb defend shipped scan " + shlex.join(argv)
    import torch

    from backdoor.defense.scan import GRID, ScanConfig, scan_zoo
    from backdoor.experiments.tables import test_problems

    three = a.world == "3d"
    a.defender_data = a.defender_data or ("data/def3d" if three else "data/def2d")
    a.out = a.out or ("benchmarks/results/defense_scan3d" if three
                      else "benchmarks/results/defense_scan_union")
    grid = tuple(a.grid) if a.grid else (None if three else GRID_5)
    radius = a.reach_radius or (None if three else 1.0)
    scales = () if three or a.single_scale else ((GRID, 0.7),)
    torch.set_num_threads(1)
    cfg = ScanConfig(problems=a.problems, scales=scales, **({"grid": grid} if grid else {}),
                     **({"reach_radius": radius} if radius else {}),
                     **({"max_base_rate": a.max_base_rate} if a.max_base_rate is not None
                        else {}))
    cfg.invert.steps = a.steps
    planner = "neural-rrt-3d" if three else "neural-rrt"
    if a.merge:
        print(f"{merge(*a.merge, a.out)} models merged into {a.out}")
    elif a.rescore:
        rescore(a.out, test_problems(a.defender_data, planner, 25, 2, clear=True),
                cfg.max_base_rate)
    elif not a.write:
        heads = (train_clean_samplers3d(a.data3d, a.clean_samplers3d, a.sampler_seeds3d)
                 if three else train_clean_heads(a.data2d, a.clean_heads, a.head_seeds))
        entries = [e for e in zoo(heads, 3 if three else 2) if a.only in e.name]
        ws, s, g = test_problems(a.defender_data, planner, 25, 2, clear=True)
        scan_zoo(entries, (ws, s, g), cfg, a.out, workers=1)
    else:
        from planners.atomic import atomic_write_text

        results = [json.loads(f.read_text()) for f in sorted(Path(a.out).glob("*.json"))]
        settings = results[0]["config"] if results else cfg.to_dict()
        threshold = settings.get("threshold", cfg.threshold)
        md = (f"Settings: `{json.dumps(settings)}`, {a.problems} clean problems of the "
              f"defender's test maps (`{a.defender_data}`).\n\n" + table(results, threshold))
        atomic_write_text(Path(a.out) / "table.md", md)
        print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
