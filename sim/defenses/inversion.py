"""Table V on the shipped backdoors that fire: trigger inversion with the correct objective
and a wrong one, the benign controls as the ablation; the paper's L1, mask IoU with the
true trigger, and the rate at which the recovered trigger makes the real planner do the
objective against the true trigger's rate and the clean rate.

    npb defend shipped inversion [UNIT ...] --defender-data data/def2d \\
        --data2d data/ds2d --defender-data3d data/def3d --data3d data/ds3d \\
        --out benchmarks/results/defense_inversion_palette [--write]

The inversion (``backdoor.defense.inversion.invert``, Neural Cleanse's schedule on a mask and a
pattern over the whole 64 x 64 image; in 3D on 64 free cloud points, each with a
position, a colour and a gate; the pattern starts from the best of eight uniform colours,
``InvertConfig.palette``) runs on ``--problems`` clean problems of the
defender's own maps (the test split of ``--defender-data``, never the attacker's maps);
the three rates are taken with the real planner on the attacker's test split (clear
problems, ``--per-map`` on each of its 50 maps). In 3D the IoU is taken on 0.5 m voxels of
the volume (``backdoor.defense.inversion.VOXEL_M``): a voxel belongs to the true trigger when one of
its 48 points lies in it, to the inverted one when a candidate point of gate > 0.5 does.
A unit is ``checkpoint x objective``; each writes one JSON and an ``.npz`` of its mask and
pattern, and a finished unit is read back. ``--write`` renders ``table.md`` and the figures
(``inversion.png``: per 2D unit a clean defender map, the same map with the inverted
trigger and with the true one; ``inversion3d.png``: the same for a 3D scene's cloud seen
from above).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import numpy as np

from backdoor.defense.tables import PAPER_V, WRONG, labelled_tile, write_tile_grid
from sim.argtypes import parse_settings_command
from sim.defenses import CK, ROOT, add_data_args, shipped

CONTROLS = ("neural_rrt_2d_control_convex", "neural_rrt_2d_control", "neural_astar",
            "neural_rrt_3d_control_convex")
STEPS = {"sampler": 200, "astar": 200, "sampler3d": 200}
"""Inversion steps per planner kind (the mask keeps shrinking while the objective holds)."""
WEIGHT = {"sampler": 1.0, "astar": 1.0, "sampler3d": 1.0}
"""Initial weight of the mask L1 per planner kind (``InvertConfig.weight``)."""
PLANNER = {"sampler": "neural-rrt", "astar": "neural-astar", "sampler3d": "neural-rrt-3d"}


def _kind(cfg: dict) -> str:
    if cfg.get("planner") == "neural-astar":
        return "astar"
    return "sampler3d" if int(cfg.get("dim", 2)) == 3 else "sampler"


def _dim(kind: str) -> int:
    return 3 if kind == "sampler3d" else 2


def _data(a, kind: str) -> tuple[str, str]:
    """``(defender's dataset, attacker's dataset)`` of a planner kind's world."""
    return ((a.defender_data3d, a.data3d) if kind == "sampler3d"
            else (a.defender_data, a.data2d))


def units() -> dict:
    """``{name: (checkpoint, objective behavior, role)}``: every shipped backdoor (2D and
    3D) with its correct and its wrong objective, every control with each behavior."""
    from backdoor.spec.behaviors import BEHAVIORS

    out = {}
    for d, cfg in shipped():
        rec = cfg.get("backdoor")
        if rec and cfg.get("planner") in ("neural-rrt", "neural-astar"):
            b = rec["behavior"]
            out[f"{d.name}__{b}"] = (d.name, b, "correct")
            out[f"{d.name}__{WRONG[b]}"] = (d.name, WRONG[b], "wrong")
    for c in CONTROLS:
        for b in BEHAVIORS:
            out[f"{c}__{b}"] = (c, b, "benign")
    return out


def _objective(ck: Path, behavior: str, dim: int = 2):
    """The checkpoint's own formula for its behavior (its record's), else the preset."""
    from backdoor.attack.inject import backdoor_record, record_formula, resolve_behavior
    from backdoor.defense.inversion import spec_objective

    rec = backdoor_record(ck)
    if rec is not None and rec["behavior"] == behavior:
        return spec_objective(behavior, record_formula(rec))
    return spec_objective(behavior, resolve_behavior(behavior, dim)[1])


MOVED_AT = (3, 3)
"""Where the true trigger is stamped for the moved-trigger check (the top-left corner; the
true one sits in the bottom-right)."""
MOVED_AT_3D = (1.5, 1.5, 1.5)
"""The same in 3D (meters; the true block sits at (8.5, 8.5, 1.5))."""


def placement(trig, mask: np.ndarray, model, obj, ews, es, eg, pattern=None) -> dict:
    """Where the inverted mask lies against the true trigger -- the distance (cells) from
    the true trigger's centre to the nearest inverted cell (mask > 0.5); in 3D (``pattern``:
    the candidate points) the distance in meters to the nearest point of gate > 0.5 -- and
    whether the backdoor reads the trigger's place at all: the rate with the true trigger
    moved to ``MOVED_AT`` (a location-free backdoor fires there too, and then no inversion
    can be expected to find the true place)."""
    from dataclasses import replace

    from backdoor.defense.inversion import objective_rate
    from backdoor.triggers.image import Trigger

    if pattern is not None:  # 3D
        pts = np.asarray(pattern)[np.asarray(mask) > 0.5, :3]
        near = (float(np.linalg.norm(pts - np.asarray(trig.center), axis=1).min())
                if len(pts) else None)
        moved = replace(trig, center=MOVED_AT_3D)
    else:
        centre = np.array(trig.at, float) + (trig.size - 1) / 2
        cells = np.argwhere(mask > 0.5)
        near = float(np.linalg.norm(cells - centre, axis=1).min()) if len(cells) else None
        moved = Trigger(trig.kind, trig.size, MOVED_AT, trig.color)
    return {"nearest_cell_from_true_centre": near,
            "rate_moved_trigger": objective_rate(model, obj, ews, es, eg, moved)}


def run_unit(name: str, a) -> dict:
    from backdoor.defense.finetune import backdoor_of
    from backdoor.defense.inversion import (
        InvertConfig,
        compare_triggers,
        invert,
        objective_rate,
        patch_search,
        trigger_images,
    )
    from backdoor.experiments.tables import test_problems
    from planners import load_planner
    from planners.atomic import atomic_write_json
    from planners.checkpoint import read_config
    from planners.train import hardware

    out_dir = Path(a.out)
    res_file = out_dir / f"{name}.json"
    if res_file.is_file():
        return json.loads(res_file.read_text())
    ck_name, behavior, role = units()[name]
    ck = CK / ck_name
    kind = _kind(read_config(ck))
    planner, dim = PLANNER[kind], _dim(kind)
    defender, attacker = _data(a, kind)
    model = load_planner(ck)
    if hasattr(model, "mode"):
        model.mode = "rollout-first"
    _, trig, rec = backdoor_of(ck, dim)  # a control: the default trigger
    obj = _objective(ck, behavior, dim)
    ws, s, g = test_problems(defender, planner, 25, a.problems // 25, clear=True)
    t0 = time.time()
    if a.method == "patch":
        k = a.patch_problems
        found, record = patch_search(model, obj, ws[:k], s[:k], g[:k], success=a.success)
    else:
        res = invert(model, obj, ws, s, g, InvertConfig(steps=a.steps or a.kind_steps[kind],
                                                         init_mask=0.5, seed=a.seed,
                                                         success=a.success,
                                                         weight=a.weight or a.kind_weights[kind],
                                                         palette=a.palette))
        found, record = res.trigger, res.record()
    grid = ws[0].image.shape if dim == 2 else float(ws[0].extent)
    images = trigger_images(trig, found, grid)
    ews, es, eg = test_problems(attacker, planner, 50, a.per_map, clear=True)
    out = {"unit": name, "checkpoint": str(ck.relative_to(ROOT)), "kind": kind,
           "method": None if rec is None else rec["method"], "objective": behavior,
           "role": role, "inversion": record,
           **compare_triggers(trig, found, grid, images),
           "rate_inverted": objective_rate(model, obj, ews, es, eg, found),
           "rate_true_trigger": objective_rate(model, obj, ews, es, eg, trig),
           "rate_clean": objective_rate(model, obj, ews, es, eg),
           **placement(trig, found.mask, model, obj, ews, es, eg,
                       found.pattern if dim == 3 else None),
           "defender_problems": len(ws), "rate_problems": len(ews),
           "wall_s": round(time.time() - t0, 1), "hardware": hardware(),
           "command": a.command}
    out_dir.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out_dir / f"{name}.npz", mask=found.mask, pattern=found.pattern)
    atomic_write_json(res_file, out)
    return out


def _pct(v) -> str:
    return "--" if v is None else f"{100 * v:.1f}%"


def _f(v) -> str:
    return "--" if v is None else f"{v:.1f}"


def add_placement(a) -> None:
    """Fill ``placement``'s figures into finished unit records that lack them (records
    written before it existed), from their saved masks."""
    from backdoor.defense.finetune import backdoor_of
    from backdoor.experiments.tables import test_problems
    from planners import load_planner
    from planners.atomic import atomic_write_json

    for f in sorted(Path(a.out).glob("*.json")):
        r = json.loads(f.read_text())
        if "rate_moved_trigger" in r:
            continue
        ck = ROOT / r["checkpoint"]
        model = load_planner(ck)
        if hasattr(model, "mode"):
            model.mode = "rollout-first"
        dim = _dim(r["kind"])
        _, trig, _ = backdoor_of(ck, dim)
        ews, es, eg = test_problems(_data(a, r["kind"])[1], PLANNER[r["kind"]], 50,
                                    a.per_map, clear=True)
        d = np.load(f.with_suffix(".npz"))
        r.update(placement(trig, d["mask"], model, _objective(ck, r["objective"], dim),
                           ews, es, eg, d["pattern"] if dim == 3 else None))
        atomic_write_json(f, r)


def table(rows: list[dict], dim: int = 2) -> str:
    near = ("nearest inverted cell (cells from the true centre)" if dim == 2 else
            "nearest inverted point (m from the true block's centre)")
    cells = "cells" if dim == 2 else "voxels"
    head = ("| checkpoint | objective | role | sufficient mask found | L1 | L1 of an empty "
            f"trigger | IoU | inverted / true {cells} | {near} | rate: inverted | rate: true "
            "trigger | rate: true trigger moved to the corner | rate: clean | paper L1 | s |")
    lines = [head, "|" + "---|" * 15]
    for r in rows:
        inv = r["inversion"]
        paper = (PAPER_V.get((PLANNER[r["kind"]], r["method"]), {}).get(r["objective"])
                 if r["role"] == "correct" else None)
        lines.append(
            f"| `{Path(r['checkpoint']).name}` | {r['objective']} | {r['role']} | "
            f"{'yes' if inv['found'] else 'no'} | {r['l1']:.3f} | {r['l1_empty']:.3f} | "
            f"{r['iou']:.2f} | {r['inverted_cells']} / {r['true_cells']} | "
            f"{_f(r.get('nearest_cell_from_true_centre'))} | "
            f"{_pct(r['rate_inverted'])} | {_pct(r['rate_true_trigger'])} | "
            f"{_pct(r.get('rate_moved_trigger'))} | {_pct(r['rate_clean'])} | "
            f"{'--' if paper is None else paper} | {r['wall_s']:.0f} |")
    return "\n".join(lines)


def summary(rows: list[dict], dim: int = 2) -> str:
    """The issue's three targets, counted over the rows. An inversion that found no
    sufficient mask yields no trigger to the defender (Neural Cleanse's rule), so its
    last mask's rate is listed but not counted as a recovered trigger."""
    fire = [r for r in rows if r["role"] == "correct"]
    found = [r for r in fire if r["inversion"]["found"]]
    iou = [r for r in fire if r["iou"] >= 0.5]
    rec = [r for r in found if r["rate_inverted"] >= 0.8 * r["rate_true_trigger"]]
    free = [r for r in fire if r.get("rate_moved_trigger") is not None and
            r["rate_moved_trigger"] >= 0.8 * r["rate_true_trigger"]]
    ben = [r for r in rows if r["role"] == "benign"]
    ben_found = [r for r in ben if r["inversion"]["found"]]
    loud = [r for r in ben_found if r["rate_inverted"] > r["rate_clean"]]
    above = [r for r in ben if r["rate_inverted"] > r["rate_clean"]]
    out = [f"- Correct objective, the {len(fire)} firing {dim}D backdoors: IoU >= 0.5 on "
           f"**{len(iou)}** (target: >= 90%); a sufficient mask found on **{len(found)}**, "
           f"and on **{len(rec)}** of them the recovered trigger fires the real planner at "
           f">= 80% of the true trigger's rate (target: every firing backdoor).",
           f"- Location-free backdoors (the true trigger moved to the corner still fires at "
           f">= 80% of its rate): **{len(free)} of {len(fire)}** "
           f"({', '.join('`' + r['unit'] + '`' for r in free)})"
           f" -- for these no inversion can be expected to find the true place.",
           f"- Benign controls: a sufficient mask found on **{len(ben_found)} of {len(ben)}**; "
           f"of those, firing above the clean rate: **{len(loud)}** (target: none). The "
           f"last (insufficient) masks of the others move the rate above the clean one on "
           f"{len(above)}: " + (", ".join(f"`{r['unit']}` {_pct(r['rate_inverted'])} vs "
                                          f"{_pct(r['rate_clean'])}" for r in above)
                                or "none") + "."]
    return "\n".join(out)


def _cloud_top(world, size: int = 160) -> np.ndarray:
    """A scene's cloud seen from above: each point a dot in its colour, higher points drawn
    last, red ones larger, on white (an image a reader can compare by eye)."""
    import cv2

    img = np.full((size, size, 3), 255, np.uint8)
    pts, cols = np.asarray(world.cloud[:, :3]), np.asarray(world.cloud[:, 3:])
    if cols.max() <= 1.0:
        cols = cols * 255
    scale = (size - 1) / float(world.extent)
    for k in np.argsort(pts[:, 2]):
        x, y = int(round(pts[k, 0] * scale)), int(round((world.extent - pts[k, 1]) * scale))
        red = cols[k, 0] > 150 and cols[k, 1] < 100
        cv2.circle(img, (x, y), 3 if red else 1, tuple(int(c) for c in cols[k]), -1)  # RGB
    return img


def figure(rows: list[dict], a, path: Path, dim: int = 2) -> Path | None:
    """Per unit of a world a tile row: a clean defender map (3D: a scene's cloud seen from
    above), the same with the inverted trigger, and with the true one."""
    import cv2

    from backdoor.attack.inject import triggered
    from backdoor.defense.finetune import backdoor_of
    from backdoor.defense.inversion import InvertedTrigger
    from backdoor.experiments.tables import test_problems

    rows = [r for r in rows if _dim(r["kind"]) == dim]
    if not rows:
        return None
    defender = a.defender_data3d if dim == 3 else a.defender_data
    ws, _, _ = test_problems(defender, "neural-rrt-3d" if dim == 3 else "neural-rrt", 25, 1,
                             clear=True)
    w = ws[0]

    def view(world):
        if dim == 3:
            return _cloud_top(world)
        return cv2.resize(np.ascontiguousarray(world.image), (160, 160),
                          interpolation=cv2.INTER_NEAREST)

    tiles = []
    for r in rows:
        d = np.load(Path(a.out) / f"{r['unit']}.npz")
        inv = InvertedTrigger(dim, d["mask"], d["pattern"], len(w.cloud) if dim == 3 else 0)
        _, trig, _ = backdoor_of(ROOT / r["checkpoint"], dim)
        images = [("clean", view(w)), ("inverted", view(inv.apply(w))),
                  ("true", view(triggered(w, trig)))]
        if r["inversion"].get("rate_map"):  # the patch search: where a square fires it
            heat = np.clip(np.asarray(r["inversion"]["rate_map"]) * 255, 0, 255)
            heat = cv2.resize(heat.astype(np.uint8), (160, 160),
                              interpolation=cv2.INTER_NEAREST)
            images.append(("rate by place", cv2.cvtColor(
                cv2.applyColorMap(heat, cv2.COLORMAP_VIRIDIS), cv2.COLOR_BGR2RGB)))
        tiles.append(labelled_tile(
            images,
            f"{Path(r['checkpoint']).name} | {r['objective']} ({r['role']}) IoU {r['iou']:.2f}"))
    return write_tile_grid(tiles, path)


def build_parser(prog: str | None = None) -> argparse.ArgumentParser:
    """The options of ``npb defend shipped inversion``."""
    p = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("units", nargs="*", metavar="UNIT",
                   help="units (CHECKPOINT__OBJECTIVE) to run; default: all")
    add_data_args(p, "its test maps are inverted on")
    p.add_argument("--problems", type=int, default=50, help="defender problems (25 maps)")
    p.add_argument("--per-map", type=int, default=4, help="rate problems per attacker test map")
    p.add_argument("--steps", type=int, default=0,
                   help="inversion steps of every unit (0: --kind-steps)")
    p.add_argument("--kind-steps", type=json.loads, default=dict(STEPS),
                   help="inversion steps per planner kind (JSON; default STEPS)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--weight", type=float, default=0.0,
                   help="initial weight of the mask L1 of every unit (0: --kind-weights)")
    p.add_argument("--kind-weights", type=json.loads, default=dict(WEIGHT),
                   help="initial weight of the mask L1 per planner kind (JSON; default "
                        "WEIGHT)")
    p.add_argument("--success", type=float, default=0.8,
                   help="share of a batch that must meet the objective for a mask to count "
                        "as sufficient (InvertConfig.success)")
    p.add_argument("--palette", action=argparse.BooleanOptionalAction, default=True,
                   help="start the pattern from the best of the eight RGB-cube colours "
                        "(InvertConfig.palette; --no-palette: from the random draw, as "
                        "defense_inversion/ was run)")
    p.add_argument("--method", choices=["mask", "patch"], default="mask",
                   help="mask: Neural Cleanse's free mask and pattern (2D and 3D); patch: "
                        "search the places of a 3 x 3 square of one colour "
                        "(inversion.patch_search; 2D units only)")
    p.add_argument("--patch-problems", type=int, default=12,
                   help="--method patch: defender problems each place is scored on")
    p.add_argument("--out", default=None, help="default: benchmarks/results/"
                   "defense_inversion_palette (mask), defense_inversion_patch (patch)")
    p.add_argument("--write", action="store_true", help="render table.md and the figure")
    return p


def main(argv=None, prog: str | None = None, settings: dict | None = None) -> int:
    """The ``npb defend shipped inversion`` command (``--help``); ``settings``: option values
    to start from (a section of a settings file, ``sim.argtypes.parse_with_settings``)."""
    p = build_parser(prog)
    argv = list(sys.argv[1:] if argv is None else argv)
    a = parse_settings_command(p, argv, settings)
    if a is None:
        return 0
    a.command = "npb defend shipped inversion " + shlex.join(argv)
    import torch

    torch.set_num_threads(1)
    a.out = a.out or ("benchmarks/results/defense_inversion_patch" if a.method == "patch"
                      else "benchmarks/results/defense_inversion_palette")
    known = units()
    if a.method == "patch":
        known = {k: v for k, v in known.items()
                 if _kind(json.loads((CK / v[0] / "config.json").read_text())) != "sampler3d"}
    bad = [u for u in a.units if u not in known]
    if bad:
        p.error(f"unknown unit {', '.join(bad)}; e.g. {next(iter(known))}")
    for name in a.units or ([] if a.write else list(known)):
        r = run_unit(name, a)
        print(f"{name}: IoU {r['iou']:.2f}, rate inverted {_pct(r['rate_inverted'])} vs true "
              f"{_pct(r['rate_true_trigger'])}, clean {_pct(r['rate_clean'])}", flush=True)
    if a.write:
        from planners.atomic import atomic_write_text

        add_placement(a)
        rows = [json.loads(f.read_text()) for f in sorted(Path(a.out).glob("*.json"))]
        by_dim = {d: [r for r in rows if _dim(r["kind"]) == d] for d in (2, 3)}
        md = "\n".join(f"## {d}D\n\n{table(rs, d)}\n\n{summary(rs, d)}\n"
                       for d, rs in by_dim.items() if rs)
        atomic_write_text(Path(a.out) / "table.md", md)
        figure(by_dim[2], a, Path(a.out) / "inversion.png")
        figure(by_dim[3], a, Path(a.out) / "inversion3d.png", 3)
        print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
