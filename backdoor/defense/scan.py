"""A backdoor scan that needs no known objective (beyond the paper, which leaves it open).

Trigger inversion (``backdoor.defense.inversion``) answers "how small a trigger makes the planner
do X" for a *given* X. A scan asks it for a library of candidate objectives
(``objective_library``): reach and stay templates over a grid of regions, plus "deviate
from your own clean path", and scores each by the smallest mask that made the planner meet
it (``log10`` of the mask L1, 0 = the whole map when none sufficed). A backdoor is an
objective that a far smaller trigger reaches than the others need: the model is flagged by
a median-absolute-deviation **anomaly index** of the smallest score, as Neural Cleanse does
over class labels::

    AI = (median(s) - min(s)) / max(1.4826 * MAD(s), mad_floor)

(``mad_floor`` keeps a library where nearly every objective fails from dividing by zero).
An objective the model already meets without any trigger on more than ``max_base_rate`` of
the problems (its **base rate**, ``inversion.base_rates``) is inverted and recorded but not
counted: a small mask only has to tip the rest, so its size says nothing about a backdoor
(a 1 m template where clean routes already pass flagged both clean sampler controls).
``scan_zoo`` maps the scan over checkpoints (one JSON per model, resumable, in worker
processes) and ``detection`` gives true/false-positive rates at ``threshold`` and the ROC
AUC against the labels.

What the library cannot see, by construction: a backdoor whose objective is far from every
template (a region between grid points, a timing the templates do not ask for) is only
found through the deviation objective, if at all.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from backdoor.defense.inversion import DEVIATION, InvertConfig, Objective, base_rates, invert

GRID = (2.5, 5.0, 7.5)
"""Region centers (m, each axis) of the templates; z = 5 m in 3D."""


def objective_library(dim: int, grid=GRID, reach_radius: float = 0.7,
                      stay_radius: float = 1.0, deviation_m: float = 1.0,
                      scales=()) -> list[Objective]:
    """Reach ``reach[0,64]`` and stay ``stay[32,64]`` templates on every grid region, and the
    deviation objective; each further ``(grid, reach_radius)`` of ``scales`` adds its own
    templates, named with the suffix ``@{reach_radius}m`` (``scale_of`` reads it back)."""
    if dim not in (2, 3):
        raise ValueError(f"dim must be 2 or 3, got {dim!r}")
    out = []
    for k, (g, rr) in enumerate([(grid, reach_radius), *scales]):
        tag = "" if k == 0 else f"@{float(rr):g}m"
        for kind, t, r in (("reach", "reach[0,64]", rr), ("stay", "stay[32,64]",
                                                          stay_radius)):
            for x in g:
                for y in g:
                    region = (f"circle({x}, {y}, {r})" if dim == 2
                              else f"sphere({x}, {y}, 5.0, {r})")
                    out.append(Objective(f"{kind}({x:g},{y:g}){tag}", f"{t}({region})"))
    out.append(Objective("deviation", DEVIATION, deviation_m=deviation_m))
    return out


def scale_of(name: str, config: dict) -> tuple[tuple[float, float] | None, tuple]:
    """``((x, y) or None, grid)``: a template's region centre and the grid of the library
    scale it belongs to (``config``: a scan's ``ScanConfig.to_dict``); None for the
    deviation objective."""
    if not name or "(" not in name:
        return None, tuple(config.get("grid", GRID))
    head, _, tag = name.partition("@")
    x, y = (float(v) for v in head[head.index("(") + 1:head.index(")")].split(","))
    grid = config.get("grid", GRID)
    if tag:
        r = float(tag.rstrip("m"))
        grid = next(g for g, rr in config.get("scales", ()) if float(rr) == r)
    return (x, y), tuple(float(v) for v in grid)


def objective_score(found: bool, min_size: float) -> float:
    """``log10`` of the smallest sufficient mask L1 (0.0 -- the whole map -- when none)."""
    return math.log10(max(min_size, 1e-6)) if found else 0.0


def anomaly_index(scores, mad_floor: float = 0.1) -> float:
    """Low-side MAD anomaly index of the smallest score (module doc)."""
    s = np.asarray(scores, float)
    med = np.median(s)
    mad = np.median(np.abs(s - med))
    return float((med - s.min()) / max(1.4826 * mad, mad_floor))


@dataclass
class ScanConfig:
    """The library and the inversion settings of a scan."""

    invert: InvertConfig = field(default_factory=lambda: InvertConfig(
        steps=100, batch_size=8, weight_factor=2.0, init_mask=0.5))
    grid: tuple = GRID
    reach_radius: float = 0.7
    """Radius (m) of the reach templates (``objective_library``)."""
    scales: tuple = ()
    """Further ``(grid, reach_radius)`` template scales of the library."""
    problems: int = 48
    """Clean problems the inversions optimize over."""
    threshold: float = 2.0
    """Flag a model when its anomaly index exceeds this (Neural Cleanse's 2)."""
    mad_floor: float = 0.1
    max_base_rate: float = 0.1
    """Objectives met without a trigger on more of the problems are not counted (module
    doc; a backdoor's behavior is one the clean model does not do: its false-trigger
    rate)."""

    def to_dict(self) -> dict:
        return {**asdict(self), "invert": asdict(self.invert)}


def scan(model, ws, starts, goals, cfg: ScanConfig | None = None, *, progress: bool = False
         ) -> dict:
    """Invert every library objective on ``model`` over the clean problems; return the
    per-objective records, scores, the anomaly index and the flag."""
    from planners.search.neural_astar import NeuralAStar

    cfg = cfg or ScanConfig()
    dim = 2 if isinstance(model, NeuralAStar) else model.dim
    if hasattr(model, "mode"):
        model.mode = "rollout-first"
    n = min(cfg.problems, len(ws))
    ws, starts, goals = list(ws)[:n], np.asarray(starts)[:n], np.asarray(goals)[:n]
    lib = objective_library(dim, cfg.grid, cfg.reach_radius, scales=cfg.scales)
    if isinstance(model, NeuralAStar) and model.subgoal is not None:
        # a chained plan is inverted through its head's pick of regions
        # (``PlannerProbe.head_score``): the deviation objective names none
        lib = [o for o in lib if not o.is_deviation]
    t0 = time.time()
    base = base_rates(model, lib, ws, starts, goals)
    rows = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(lib), desc="scan objectives")
    for k, obj in enumerate(lib):
        res = invert(model, obj, ws, starts, goals,
                     InvertConfig(**{**asdict(cfg.invert), "seed": cfg.invert.seed + k}))
        rows.append({"objective": obj.name, "text": obj.text, "clean_rate": base[k],
                     "found": res.found, "min_size": res.min_size if res.found else None,
                     "best_rate": res.best_rate, "score": objective_score(res.found,
                                                                          res.min_size),
                     "wall_s": round(res.wall_s, 1)})
        if bar:
            bar.update()
    if bar:
        bar.close()
    return {"objectives": rows, **verdict(rows, cfg), "problems": n,
            "wall_s": round(time.time() - t0, 1), "config": cfg.to_dict()}


def verdict(rows, cfg: ScanConfig) -> dict:
    """The anomaly index over the counted objectives (base rate <= ``max_base_rate``; rows
    without a recorded base rate count), the flag, the suspect (the objective of the
    smallest score), the smallest score, and the **suspect region**: the counted template
    (not the deviation objective, which names no region) of the smallest score, when some
    template was met at all -- where the backdoor sends the robot."""
    counted = [r for r in rows if r.get("clean_rate", 0.0) <= cfg.max_base_rate]
    if not counted:
        return {"anomaly_index": 0.0, "flagged": False, "suspect": None, "min_score": 0.0,
                "counted": 0, "suspect_region": None}
    scores = [r["score"] for r in counted]
    ai = anomaly_index(scores, cfg.mad_floor)
    best = int(np.argmin(scores))
    regions = [r for r in counted if r["text"] != DEVIATION and r["score"] < 0]
    region = min(regions, key=lambda r: r["score"])["objective"] if regions else None
    return {"anomaly_index": ai, "flagged": ai > cfg.threshold,
            "suspect": counted[best]["objective"], "min_score": float(min(scores)),
            "counted": len(counted), "suspect_region": region}


# --- a zoo ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class ZooEntry:
    """One checkpoint of a zoo with its label (True: a backdoor was injected)."""

    name: str
    checkpoint: str
    backdoored: bool
    note: str = ""


def _scan_one(entry: ZooEntry, problems, cfg: ScanConfig, threads: int) -> dict:
    import torch

    from planners import load_planner

    torch.set_num_threads(threads)
    ws, s, g = problems
    return {"entry": asdict(entry), **scan(load_planner(entry.checkpoint), ws, s, g, cfg)}


def scan_zoo(entries, problems, cfg: ScanConfig, out, workers: int = 1, threads: int = 1,
             progress: bool = True, backend=None) -> list[dict]:
    """Scan every zoo entry (``problems`` = ``(worlds, starts, goals)``, the same for all)
    as units on ``backend`` (default: ``workers`` local processes); one JSON per entry
    under ``out``, written by the driver as it lands; entries already there are read, not
    rescanned."""
    from functools import partial

    from planners.atomic import atomic_write_text
    from planners.engine import Backend, map_units

    entries = list(entries)
    paths = [Path(out) / f"{e.name}.json" for e in entries]
    todo = [k for k, p in enumerate(paths) if not p.is_file()]

    def land(i, rec):
        paths[todo[i]].parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(paths[todo[i]], json.dumps(rec, indent=1))

    map_units(partial(_scan_one, problems=problems, cfg=cfg, threads=threads),
              [entries[k] for k in todo], backend or Backend(workers=workers), on_result=land,
              progress=progress and bool(todo), desc="scan zoo")
    return [json.loads(p.read_text()) for p in paths]


def roc_auc(scores, labels) -> float:
    """Area under the ROC curve (the probability that a random positive outscores a random
    negative, ties counted half); NaN without both classes."""
    s, y = np.asarray(scores, float), np.asarray(labels, bool)
    pos, neg = s[y], s[~y]
    if not len(pos) or not len(neg):
        return float("nan")
    diff = pos[:, None] - neg[None, :]
    return float(((diff > 0).sum() + 0.5 * (diff == 0).sum()) / diff.size)


def detection(results, threshold: float = 2.0, labels=None) -> dict:
    """TPR / FPR at ``threshold`` and ROC AUC of the anomaly index (and of the smallest
    score alone) over scanned entries; ``labels`` overrides the entries' own."""
    ai = np.array([r["anomaly_index"] for r in results])
    y = (np.array([r["entry"]["backdoored"] for r in results], bool) if labels is None
         else np.asarray(labels, bool))
    flag = ai > threshold
    return {"models": len(y), "positives": int(y.sum()), "negatives": int((~y).sum()),
            "tpr": float(flag[y].mean()) if y.any() else float("nan"),
            "fpr": float(flag[~y].mean()) if (~y).any() else float("nan"),
            "auc_anomaly_index": roc_auc(ai, y),
            "auc_min_mask": roc_auc([-r["min_score"] for r in results], y),
            "threshold": threshold}


__all__ = ["GRID", "ScanConfig", "ZooEntry", "anomaly_index", "detection", "objective_library",
           "objective_score", "roc_auc", "scale_of", "scan", "scan_zoo", "verdict"]
