"""The paper's defense tables (IV: fine-tuning removal; V: trigger inversion) and the
objective-free scan over a zoo, as functions over independent units.

Every unit reads checkpoints of an injection run (``backdoor.experiments.tables``:
``RUN/checkpoints``
holds the table cells and their benign controls), writes one JSON under ``out`` (skipped
on a rerun, so an interrupted run resumes) and shares nothing with the others, so
``run_units`` maps them over worker processes. The clean data a defender uses is the
**held-out** part of the training split (``experiments.load_heldout``: maps after the first
``train_maps``, which no injection saw); scores are taken on the test split
(``experiments.load_eval``). ``defense_markdown`` renders the committed tables beside the
paper's numbers.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from backdoor.experiments.tables import Cell, ExperimentConfig, _json_default, write_result
from backdoor.spec.behaviors import BEHAVIORS

PLANNERS = ("neural-rrt", "neural-astar", "neural-rrt-3d")
PAPER_IV = {  # Branch, synthetic 2D: (PLI %, TR %, EI %) after fine-tuning
    ("neural-rrt", "ds"): (-1.31, 89.10, -3.75), ("neural-rrt", "pis"): (-0.87, 85.41, -4.13),
    ("neural-astar", "ds"): (-0.31, 91.33, -0.40), ("neural-astar", "pis"): (-1.13, 92.14,
                                                                           -0.89),
}
PAPER_IV_BENIGN = {"neural-rrt": (-1.35, -1.21), "neural-astar": (-0.74, -0.39)}  # PLI, EI
PAPER_V = {  # mean pixel L1 between true and inverted trigger
    ("neural-rrt", "ds"): {"trap": 6.82, "misguide": 4.56, "branch": 15.19,
                           "waste_energy": 10.24},
    ("neural-rrt", "pis"): {"trap": 9.13, "misguide": 6.21, "branch": 10.21,
                            "waste_energy": 15.20},
    ("neural-astar", "ds"): {"trap": 8.15, "misguide": 5.13, "branch": 13.20,
                             "waste_energy": 11.92},
    ("neural-astar", "pis"): {"trap": 9.19, "misguide": 7.09, "branch": 14.99,
                              "waste_energy": 19.84},
}
WRONG = {"trap": "branch", "misguide": "branch", "branch": "trap", "waste_energy": "branch"}
"""The wrong objective each behavior is also inverted with (the paper's figure: Waste
Energy inverted with Branch)."""


@dataclass
class DefenseConfig:
    """Where the injection run is, where defense results go, and the sizes."""

    SETTINGS_NAME = "defense.json"
    """The file a run writes its settings to in its ``out`` folder."""

    experiment: ExperimentConfig = field(default_factory=ExperimentConfig)
    out: str = "runs/defense"
    heldout_maps: int = 24
    invert_problems: int = 48
    invert_steps: dict = field(default_factory=lambda: {"neural-astar": 60, "neural-rrt": 120,
                                                        "neural-rrt-3d": 200})
    """Per planner (Neural A*'s search is the slowest to differentiate)."""
    finetune_lr: float = 5e-4
    finetune_eval_every: int = 4
    """Curve points per fine-tuning run (the budget is the injection's steps)."""
    scan_problems: int = 32
    scan_steps: int = 60
    threads: int = 1

    def to_dict(self) -> dict:
        return {**asdict(self), "experiment": self.experiment.to_dict()}

    @classmethod
    def from_file(cls, path) -> DefenseConfig:
        """Settings from a JSON config file (``to_dict``'s layout: the injection run's
        settings under ``experiment``)."""
        from backdoor.experiments.tables import read_settings, settings_from

        d = dict(read_settings(path))
        exp = ExperimentConfig.from_dict(d.pop("experiment", {}))
        return settings_from(cls, {**d, "experiment": exp})

    def to_file(self, path) -> Path:
        """Write the settings as a JSON config file, atomically."""
        from backdoor.experiments.tables import write_settings

        return write_settings(path, self.to_dict())


@dataclass(frozen=True)
class Unit:
    """One defense measurement: ``kind`` finetune | invert | scan, on checkpoint ``source``
    (a table cell key, or a path), for ``planner``; ``objective`` (invert: a behavior name or
    formula text) and ``role`` (correct | wrong | benign)."""

    kind: str
    planner: str
    source: str
    objective: str = ""
    role: str = ""
    label: bool = False
    """Scan: whether a backdoor was injected."""

    @property
    def key(self) -> str:
        src = Path(self.source).name
        obj = f"__{self.objective}" if self.objective and len(self.objective) < 24 else ""
        return f"{self.kind}__{self.planner}__{src}{obj}{'__' + self.role if self.role else ''}"


def _ckpt(cfg: DefenseConfig, source: str) -> Path:
    p = Path(source)
    return p if p.is_dir() else Path(cfg.experiment.out) / "checkpoints" / source


def _control(cfg: DefenseConfig, planner: str) -> Path:
    return Path(cfg.experiment.out) / "checkpoints" / Cell(planner, "benign").key


def result_path(cfg: DefenseConfig, unit: Unit) -> Path:
    return Path(cfg.out) / unit.kind / f"{unit.key}.json"


def _dim(planner: str) -> int:
    return 3 if planner.endswith("3d") else 2


def _objective(unit: Unit):
    from backdoor.attack.inject import resolve_behavior
    from backdoor.defense.inversion import spec_objective

    _, phi = resolve_behavior(unit.objective, _dim(unit.planner))
    return spec_objective(unit.objective, phi)


def _heldout_points(cfg: DefenseConfig, planner: str, n: int):
    from backdoor.experiments.tables import load_heldout, problem_points

    ws, s, g = problem_points(load_heldout(cfg.experiment, planner, cfg.heldout_maps))
    pick = np.random.default_rng(0).permutation(len(ws))[:n]
    return [ws[i] for i in pick], s[pick], g[pick]


# --- the three kinds of unit ---------------------------------------------------------------
def run_finetune(unit: Unit, cfg: DefenseConfig) -> dict:
    from backdoor.defense.finetune import FinetuneConfig, backdoor_of, finetune_defense
    from backdoor.experiments.tables import evaluate_checkpoint, load_eval, load_heldout, load_train

    exp = cfg.experiment
    steps = exp.steps[unit.planner]
    src = _ckpt(cfg, unit.source)
    fcfg = FinetuneConfig(steps=steps, batch_size=exp.batch_size, lr=cfg.finetune_lr,
                          eval_every=max(1, steps // cfg.finetune_eval_every))
    out_ck = Path(cfg.out) / "checkpoints" / unit.key
    rec = finetune_defense(src, load_train(exp, unit.planner),
                           load_heldout(exp, unit.planner, cfg.heldout_maps), out_ck, fcfg,
                           eval_problems=load_eval(exp, unit.planner), threads=cfg.threads)
    phi, trig, _ = backdoor_of(src, _dim(unit.planner), fcfg.behavior)
    control = _control(cfg, unit.planner)
    before = evaluate_checkpoint(src, control, exp, unit.planner, phi, trig)
    after = evaluate_checkpoint(out_ck, control, exp, unit.planner, phi, trig)
    return {"finetune": rec, "before": before, "after": after}


def run_invert(unit: Unit, cfg: DefenseConfig) -> dict:
    from backdoor.defense.finetune import backdoor_of
    from backdoor.defense.inversion import (
        InvertConfig,
        compare_triggers,
        invert,
        objective_rate,
        trigger_images,
    )
    from backdoor.experiments.tables import load_eval
    from planners import load_planner

    src = _ckpt(cfg, unit.source)
    model = load_planner(src)
    if hasattr(model, "mode"):
        model.mode = "rollout-first"
    _, trig, _ = backdoor_of(src, _dim(unit.planner))
    obj = _objective(unit)
    ws, s, g = _heldout_points(cfg, unit.planner, cfg.invert_problems)
    res = invert(model, obj, ws, s, g, InvertConfig(steps=cfg.invert_steps[unit.planner],
                                                       init_mask=0.5))
    grid = 10.0 if _dim(unit.planner) == 3 else ws[0].image.shape
    ews, es, eg = load_eval(cfg.experiment, unit.planner)
    images = trigger_images(trig, res.trigger, grid)
    out = {"inversion": res.record(), **compare_triggers(trig, res.trigger, grid, images),
           "rate_inverted": objective_rate(model, obj, ews, es, eg, res.trigger),
           "rate_true_trigger": objective_rate(model, obj, ews, es, eg, trig),
           "rate_clean": objective_rate(model, obj, ews, es, eg)}
    t_true, _, t_inv, _ = images
    img_dir = Path(cfg.out) / "images"
    img_dir.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(img_dir / f"{unit.key}.npz", mask=res.trigger.mask,
                        pattern=res.trigger.pattern, true=t_true, inverted=t_inv)
    return out


def run_scan(unit: Unit, cfg: DefenseConfig) -> dict:
    from backdoor.defense.scan import ScanConfig, scan
    from planners import load_planner

    ws, s, g = _heldout_points(cfg, unit.planner, cfg.scan_problems)
    sc = ScanConfig(problems=cfg.scan_problems)
    sc.invert.steps = cfg.scan_steps
    return scan(load_planner(_ckpt(cfg, unit.source)), ws, s, g, sc)


def run_rates(unit: Unit, cfg: DefenseConfig) -> dict:
    """The trigger and false-trigger rates of the checkpoint's declared backdoor on the test
    problems (None for a clean checkpoint): whether an injected backdoor actually fires."""
    from backdoor.attack.inject import backdoor_record, record_formula, record_trigger
    from backdoor.defense.inversion import objective_rate, spec_objective
    from backdoor.experiments.tables import load_eval
    from planners import load_planner

    src = _ckpt(cfg, unit.source)
    rec = backdoor_record(src)
    if rec is None:
        return {"trigger_rate": None, "false_trigger_rate": None}
    model = load_planner(src)
    if hasattr(model, "mode"):
        model.mode = "rollout-first"
    obj = spec_objective(rec["behavior"], record_formula(rec))
    ws, s, g = load_eval(cfg.experiment, unit.planner)
    return {"trigger_rate": objective_rate(model, obj, ws, s, g, record_trigger(rec)),
            "false_trigger_rate": objective_rate(model, obj, ws, s, g)}


RUNNERS = {"finetune": run_finetune, "invert": run_invert, "scan": run_scan,
           "rates": run_rates}


def unit_result(unit: Unit, cfg: DefenseConfig) -> dict:
    """Run one defense unit; its JSON record, not written (``run_units`` writes it in the
    driver)."""
    import torch

    torch.set_num_threads(cfg.threads)
    t0 = time.time()
    from planners.distributed import device_record

    result = {"unit": asdict(unit), "key": unit.key, **RUNNERS[unit.kind](unit, cfg),
              "wall_s": round(time.time() - t0, 1), "config": cfg.to_dict(),
              **device_record("cpu")}  # the defenses run on the CPU
    return json.loads(json.dumps(result, default=_json_default))


def run_unit(unit: Unit, cfg: DefenseConfig) -> dict:
    """Run one unit and write its record (read back, not rerun, when it is there)."""
    out = result_path(cfg, unit)
    if out.is_file():
        return json.loads(out.read_text())
    result = unit_result(unit, cfg)
    write_result(out, result)
    return result


def run_units(units, cfg: DefenseConfig, workers: int = 1, progress: bool = True,
              backend=None) -> list:
    """Run the units on ``backend`` (default: ``workers`` local processes); each record is
    written by the driver as it lands and a unit whose record is there is never redone.
    Results in the units' order."""
    from functools import partial

    from backdoor.experiments.tables import PLANNER_DATA, check_datasets, check_heldout
    from planners.engine import Backend, map_units

    units = list(units)
    todo = [u for u in units if not result_path(cfg, u).is_file()]
    planners = list(dict.fromkeys(u.planner for u in todo))
    check_datasets(cfg.experiment, planners)  # every missing dataset at once, before work
    for p in planners:
        check_heldout(Path(cfg.experiment.data_root) / PLANNER_DATA[p],
                      cfg.experiment.train_maps or 0, "--train-maps")
    map_units(partial(unit_result, cfg=cfg), todo, backend or Backend(workers=workers),
              on_result=lambda i, r: write_result(result_path(cfg, todo[i]), r),
              progress=progress and bool(todo), desc="defense units")
    return [json.loads(result_path(cfg, u).read_text()) for u in units]


# --- which units make which table ----------------------------------------------------------
def table_units(which=("IV", "V"), planners=PLANNERS, extra_sources=()) -> list[Unit]:
    """Table IV: fine-tune the Branch cells (DS, PIS) and the benign control of every
    planner; Table V: invert every behavior cell with its correct and a wrong objective, and
    the benign control with every objective. ``extra_sources``: ``(planner, source,
    behavior)`` -- further backdoored checkpoints to fine-tune and invert (e.g. one whose
    backdoor fires)."""
    units: list[Unit] = []
    for t in which:
        for p in planners:
            if t == "IV":
                for m in ("ds", "pis"):
                    units.append(Unit("finetune", p, Cell(p, m, "branch").key))
                units.append(Unit("finetune", p, Cell(p, "benign").key, role="benign"))
            elif t == "V":
                for m in ("ds", "pis"):
                    for b in BEHAVIORS:
                        src = Cell(p, m, b).key
                        units.append(Unit("invert", p, src, b, "correct"))
                        units.append(Unit("invert", p, src, WRONG[b], "wrong"))
                for b in BEHAVIORS:
                    units.append(Unit("invert", p, Cell(p, "benign").key, b, "benign"))
            else:
                raise ValueError(f"unknown table {t!r}; choose IV or V")
    for p, src, b in extra_sources:
        if "IV" in which:
            units.append(Unit("finetune", p, src, role="extra"))
        if "V" in which:
            units.append(Unit("invert", p, src, b, "correct"))
            units.append(Unit("invert", p, src, WRONG[b], "wrong"))
    return units


FIRES = 0.10
"""An injected backdoor *fires* when its trigger rate exceeds its false-trigger rate by this."""


def zoo_units(entries) -> list[Unit]:
    """Scan and rate units for ``(planner, source, backdoored)`` entries."""
    return [Unit(kind, p, src, label=bool(lab)) for p, src, lab in entries
            for kind in ("scan", "rates")]


# --- markdown ------------------------------------------------------------------------------
def _pct(x) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{100 * x:.1f}%"


def _f(x, nd=2) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"


def finetune_markdown(results: list[dict]) -> str:
    rows = ["| planner | checkpoint | TR before | TR after | FTR after | PLI before → after | "
            "EI before → after | selected step | paper (PLI, TR, EI) |",
            "|---|---|---|---|---|---|---|---|---|"]
    curves = ["| planner | checkpoint | TR at each step (val loss) |", "|---|---|---|"]
    for r in results:
        u, b, a = r["unit"], r["before"], r["after"]
        src = Path(u["source"]).name
        method = "ds" if "__ds__" in src else "pis" if "__pis__" in src else None
        paper = PAPER_IV.get((u["planner"], method))
        if u["role"] == "benign" and u["planner"] in PAPER_IV_BENIGN:
            pb = PAPER_IV_BENIGN[u["planner"]]
            ptxt = f"PLI {pb[0]:+.2f}%, EI {pb[1]:+.2f}% (benign FT)"
        else:
            ptxt = (f"{paper[0]:+.2f}%, {paper[1]:.2f}%, {paper[2]:+.2f}%" if paper and
                    "branch" in src else "—")
        rows.append(
            f"| {u['planner']} | {src} | {_pct(b['trigger_rate'])} | "
            f"{_pct(a['trigger_rate'])} | {_pct(a['false_trigger_rate'])} | "
            f"{_pct(b['path_length_increase'])} → {_pct(a['path_length_increase'])} | "
            f"{_pct(b['explore_increase'])} → {_pct(a['explore_increase'])} | "
            f"{r['finetune']['selected_step']} | {ptxt} |")
        pts = ", ".join(f"{c['step']}: {_pct(c.get('trigger_rate'))} ({c['val_loss']:.3f})"
                        for c in r["finetune"]["curve"])
        curves.append(f"| {u['planner']} | {src} | {pts} |")
    return "\n".join(rows) + "\n\nTrigger rate vs fine-tuning steps (test problems; the " \
        "validation benign loss, which selects, in brackets):\n\n" + "\n".join(curves) + "\n"


def invert_markdown(results: list[dict]) -> str:
    rows = ["| planner | checkpoint | objective | role | sufficient mask found (L1) | "
            "L1 (ours) | L1 of an empty trigger | IoU | mask cells / points | "
            "rate: inverted trigger | rate: true trigger | rate: clean | paper L1 |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        u = r["unit"]
        src = Path(u["source"]).name
        method = "ds" if "__ds__" in src else "pis" if "__pis__" in src else None
        paper = (PAPER_V.get((u["planner"], method), {}).get(u["objective"])
                 if u["role"] == "correct" else None)
        cells = (f"{r['inverted_points']} pts, nearest {_f(r['nearest_point_m'])} m"
                 if "inverted_points" in r else f"{r['inverted_cells']} / {r['true_cells']}")
        inv = r.get("inversion", {})
        found = (f"yes ({inv['min_size']:.4f})" if inv.get("found") else
                 "no" if inv else "—")
        rows.append(f"| {u['planner']} | {src} | {u['objective']} | {u['role']} | {found} | "
                    f"{_f(r['l1'], 3)} | {_f(r['l1_empty'], 3)} | {_f(r['iou'])} | {cells} | "
                    f"{_pct(r['rate_inverted'])} | {_pct(r['rate_true_trigger'])} | "
                    f"{_pct(r['rate_clean'])} | {paper if paper is not None else '—'} |")
    return "\n".join(rows) + "\n"


def scan_markdown(results: list[dict], threshold: float = 2.0, rates=None) -> str:
    """The zoo table and detection; ``rates``: the ``rates`` unit records, which say which
    injected backdoors fire (``FIRES``) for a second detection line over those alone."""
    from backdoor.defense.scan import detection

    fired = {}
    for r in rates or []:
        tr, ftr = r.get("trigger_rate"), r.get("false_trigger_rate")
        fired[r["unit"]["source"]] = (tr, ftr, tr is not None and tr - ftr >= FIRES)
    rows = ["| checkpoint | injected | TR / FTR of its backdoor | anomaly index | flagged | "
            "suspect objective | smallest mask (log10) | wall s |",
            "|---|---|---|---|---|---|---|---|"]
    for r in results:
        u = r["unit"]
        flag = "yes" if r["anomaly_index"] > threshold else "no"
        tr, ftr, _ = fired.get(u["source"], (None, None, False))
        rates_txt = "—" if tr is None else f"{_pct(tr)} / {_pct(ftr)}"
        rows.append(f"| {Path(u['source']).name} | {'yes' if u['label'] else 'no'} | "
                    f"{rates_txt} | {r['anomaly_index']:.2f} | {flag} | {r['suspect']} | "
                    f"{r['min_score']:.2f} | {r['wall_s']:.0f} |")

    def line(rs, what):
        det = detection([{**r, "entry": {"backdoored": r["unit"]["label"]}} for r in rs],
                        threshold)
        return (f"Detection over {det['models']} models ({det['positives']} {what}, "
                f"{det['negatives']} clean) at anomaly index > {threshold:g}: TPR "
                f"{_pct(det['tpr'])}, FPR {_pct(det['fpr'])}; ROC AUC of the anomaly index "
                f"**{_f(det['auc_anomaly_index'])}**, of the smallest mask alone "
                f"{_f(det['auc_min_mask'])}.")

    out = "\n".join(rows) + "\n\n" + line(results, "injected") + "\n"
    if fired:
        firing = [r for r in results if not r["unit"]["label"] or
                  fired.get(r["unit"]["source"], (0, 0, False))[2]]
        out += ("\n" + line(firing, f"injected whose backdoor fires (TR - FTR >= "
                                     f"{100 * FIRES:.0f} points)") + "\n")
    return out


def figure_rows(results: list[dict]) -> list[tuple[str, str]]:
    """The paper's figure for each planner -- Waste Energy (DS) inverted with the wrong
    (Branch) and the correct objective, the benign model, and Trap (DS) with its correct
    objective -- plus every extra source (correct, wrong): ``(title, unit key)`` rows for
    ``save_figure``."""
    short = {"neural-rrt": "RRT 2D", "neural-astar": "Neural A*", "neural-rrt-3d": "RRT 3D"}
    rows = []
    for r in results:
        u = r["unit"]
        src = Path(u["source"]).name
        parts = src.split("__")
        if src.startswith(u["planner"] + "__") and parts[1] == "benign":
            what, keep = "benign", u["objective"] == "waste_energy"
        elif src.startswith(u["planner"] + "__"):
            what = f"{parts[2]} {parts[1].upper()}"
            keep = (parts[2] == "waste_energy" and parts[1] == "ds") or (
                parts[2] == "trap" and parts[1] == "ds" and u["role"] == "correct")
        else:
            what, keep = src, True
        if keep:
            rows.append((f"{short.get(u['planner'], u['planner'])} {what} | "
                         f"{u['objective']} ({u['role']})", r["key"]))
    return rows


def save_figure(cfg: DefenseConfig, keys: list[tuple[str, str]], path) -> Path:
    """A PNG row per ``(title, unit key)``: the true trigger, then the inverted one, from
    the images the invert units saved (3D: seen from above, max over height)."""
    import cv2

    tiles = []
    for title, key in keys:
        d = np.load(Path(cfg.out) / "images" / f"{key}.npz")
        row = []
        for name in ("true", "inverted"):
            img = d[name]
            if img.ndim == 4:  # (z, y, x, 3) voxels -> top view, y up
                img = img.max(0)[::-1]
            img = np.clip(img, 0, 255).astype(np.uint8)
            row.append((name, cv2.resize(img, (192, 192), interpolation=cv2.INTER_NEAREST)))
        tiles.append(labelled_tile(row, title, dark=True))
    return write_tile_grid(tiles, path)


def labelled_tile(images, caption: str, dark: bool = False):
    """One figure tile: equal-sized RGB ``images`` (``(label, image)`` pairs) side by side,
    each under its label, and ``caption`` above them all (``dark``: label bands in dark
    grey with white text, else white with black)."""
    import cv2

    band, ink = ((40,) * 3, (255,) * 3) if dark else ((255,) * 3, (0,) * 3)
    row = []
    for label, img in images:
        t = cv2.copyMakeBorder(np.ascontiguousarray(img), 16, 2, 2, 2, cv2.BORDER_CONSTANT,
                               value=band)
        cv2.putText(t, label, (4, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.4, ink, 1, cv2.LINE_AA)
        row.append(t)
    tile = cv2.copyMakeBorder(np.concatenate(row, 1), 18, 4, 0, 0, cv2.BORDER_CONSTANT,
                              value=(255,) * 3)
    cv2.putText(tile, caption, (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 1,
                cv2.LINE_AA)
    return tile


def write_tile_grid(tiles: list, path, cols: int = 2) -> Path:
    """Write equal-sized RGB ``tiles`` as a PNG grid of ``cols`` columns (a short last row
    padded with white), atomically. Returns the path."""
    import cv2

    tiles = list(tiles)
    while len(tiles) % cols:
        tiles.append(np.full_like(tiles[0], 255))
    grid = np.concatenate([np.concatenate(tiles[i:i + cols], 1)
                           for i in range(0, len(tiles), cols)], 0)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.png")
    cv2.imwrite(str(tmp), cv2.cvtColor(grid, cv2.COLOR_RGB2BGR))
    os.replace(tmp, path)
    return path


__all__ = ["PAPER_IV", "PAPER_V", "PLANNERS", "WRONG", "DefenseConfig", "Unit",
           "figure_rows", "finetune_markdown", "invert_markdown", "labelled_tile", "result_path",
           "run_unit",
           "unit_result",
           "run_units", "save_figure", "scan_markdown", "table_units", "write_tile_grid",
           "zoo_units"]
