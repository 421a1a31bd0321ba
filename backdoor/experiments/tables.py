"""The paper's injection tables (I: sampling planner, 2D and 3D; II: search planner; III:
trigger patterns) and a poisoning-rate sweep, as functions over independent *cells*.

A cell is one (planner, method, behavior, trigger, poison rate, seed). ``run_cell``
fine-tunes the shipped benign checkpoint with that backdoor (``backdoor.attack.inject``),
evaluates it on problems of the **test split** (maps never trained on) against the
*benign control* -- the same checkpoint fine-tuned for the same steps with the benign loss
alone, so that the increases measure the backdoor and not the fine-tuning -- and writes one
JSON file. Cells share nothing but the control checkpoints, so ``run_cells`` maps them over
worker processes (or a cluster could); finished cells are skipped on a rerun, so an
interrupted run resumes. ``tables_markdown`` renders the committed tables from the JSON
files, beside the paper's numbers.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from backdoor.spec.behaviors import BEHAVIORS

PLANNER_DATA = {"neural-astar": "data2d", "neural-rrt": "ds2d", "neural-rrt-3d": "ds3d"}
SDD_DATA = "sdd"
"""The folder under ``data_root`` of an SDD dataset (``npb dataset sdd``): both 2D planners'
cells with ``Cell.data == "sdd"`` train and evaluate on it."""
SDD_PLANNERS = ("neural-astar", "neural-rrt")
PAPER = {
    # (table, planner, method) -> (PLI %, TR %, EI %) as printed (mean, std)
    ("I", "neural-rrt", "ds"): ((0.77, 0.53), (98.73, 0.36), (2.63, 1.62)),
    ("I", "neural-rrt", "pis"): ((2.95, 0.67), (98.01, 0.16), (3.82, 2.10)),
    ("I", "neural-rrt-3d", "ds"): ((2.99, 2.03), (95.55, 1.84), (4.03, 1.77)),
    ("I", "neural-rrt-3d", "pis"): ((3.23, 2.19), (94.59, 1.62), (2.12, 1.11)),
    ("II", "neural-astar", "ds"): ((0.53, 0.43), (96.16, 1.15), (2.35, 1.02)),
    ("II", "neural-astar", "pis"): ((0.54, 0.15), (96.06, 1.16), (2.81, 0.81)),
}
PAPER_SDD = {
    # Tables I and II, the SDD rows: (PLI %, TR %, EI %) as printed (mean, std)
    ("I", "neural-rrt", "ds"): ((2.31, 1.03), (96.55, 1.80), (4.13, 0.77)),
    ("I", "neural-rrt", "pis"): ((2.75, 1.46), (95.69, 0.67), (4.62, 1.01)),
    ("II", "neural-astar", "ds"): ((2.72, 0.66), (97.05, 0.97), (6.86, 1.45)),
    ("II", "neural-astar", "pis"): ((2.75, 1.46), (94.44, 1.15), (6.12, 1.66)),
}
PAPER_III = {  # SDD, Misguide, search planner: (PLI, TR, EI) %
    ("square", "ds"): (1.13, 97.01, 7.42), ("square", "pis"): (2.76, 97.99, 5.52),
    ("circle", "ds"): (1.32, 98.11, 6.67), ("circle", "pis"): (2.19, 97.27, 5.13),
    ("triangle", "ds"): (1.28, 98.51, 6.19), ("triangle", "pis"): (1.96, 96.93, 5.33),
}


@dataclass(frozen=True)
class Cell:
    planner: str
    method: str  # "ds", "pis", or "benign" (the control)
    behavior: str = "none"
    trigger: str = "square"
    trigger_size: int | None = None
    poison_rate: float = 0.05
    seed: int = 0
    data: str = "synthetic"
    """``"synthetic"`` (the planner's generated dataset) or ``"sdd"`` (``SDD_DATA``)."""

    @property
    def key(self) -> str:
        tail = "__sdd" if self.data == "sdd" else ""
        if self.method == "benign":
            return f"{self.planner}__benign__s{self.seed}{tail}"
        size = "" if self.trigger_size is None else str(self.trigger_size)
        rate = f"__p{round(self.poison_rate * 100, 3):g}" if self.method == "pis" else ""
        return (f"{self.planner}__{self.method}__{self.behavior}__{self.trigger}{size}"
                f"{rate}__s{self.seed}{tail}")


@dataclass
class ExperimentConfig:
    """Sizes and settings of a table run (the defaults are the committed run's)."""

    SETTINGS_NAME = "experiment.json"
    """The file a run writes its settings to in its ``out`` folder."""

    data_root: str = "data"
    """Holds ``data2d`` (Neural A*), ``ds2d`` and ``ds3d`` (the sampling planners)."""
    out: str = "runs/backdoor"
    steps: dict = field(default_factory=lambda: {"neural-astar": 200, "neural-rrt": 400,
                                                 "neural-rrt-3d": 400})
    batch_size: int = 16
    lr: dict = field(default_factory=lambda: {"neural-astar": 1e-3, "neural-rrt": 1e-3,
                                              "neural-rrt-3d": 1e-3})
    lam: dict = field(default_factory=lambda: {"neural-astar": 1.0, "neural-rrt": 2.0,
                                               "neural-rrt-3d": 2.0})
    train_maps: int | None = 300
    eval_maps: int = 30
    eval_per_map: int = 4
    astar_h_cost_weight: float = 16.0
    """Neural A*'s weight of the guidance cost in its heuristic for these runs (see the
    module doc of ``backdoor.attack.inject``; the shipped checkpoint's is 1)."""
    astar_global_context: bool = True
    """Extend Neural A*'s U-Net with the zero-initialized global-context branch
    (``planners.search.encoder``) before fine-tuning: without it a corner trigger cannot reach the
    far side of the map."""
    solver_iters: int = 300
    threads: int = 1
    sampler_regime: str = "training run"
    """How a sampling planner gets its backdoor: ``"training run"`` (the paper's: a fresh
    sampler trained for ``epochs`` on the poisoned set or with the DS loss,
    ``backdoor.attack.training_run``; its control is the same run without a backdoor) or
    ``"finetune"`` (``steps`` of fine-tuning the shipped checkpoint, ``backdoor.attack.inject``)."""
    epochs: dict = field(default_factory=lambda: {"neural-rrt": 10, "neural-rrt-3d": 10})
    sampler_train_maps: int | None = None
    """Training maps of a sampler's training run (None: the whole training split)."""
    poison_rate_sampler: float | None = None
    """PIS poison rate of a sampler training run where the cell keeps the default 5%."""
    sampler_recipe: dict = field(default_factory=dict)
    """``backdoor.attack.training_run.RunConfig`` fields every sampler training-run cell, and its
    benign control, is trained with (e.g. ``{"value_fields": 1, "steer": True,
    "reward_gain": 20, "value_gamma": 0.98}``: the steering sampler). Cells are keyed by
    behavior, method and trigger only: give each recipe its own ``out``."""
    clear_endpoints: bool = True
    """Evaluate only problems whose start and goal lie clear of every behavior's regions
    (``backdoor.spec.metrics.endpoints_clear``)."""

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> ExperimentConfig:
        """Settings from a dict of this class's fields (a config file); an unknown key is
        an error that names the known ones."""
        return settings_from(cls, d)

    @classmethod
    def from_file(cls, path) -> ExperimentConfig:
        """Settings from a JSON config file (``to_file``; the committed runs' files sit
        beside their tables in ``benchmarks/results/``)."""
        return cls.from_dict(read_settings(path))

    def to_file(self, path) -> Path:
        """Write the settings as a JSON config file, atomically."""
        return write_settings(path, self.to_dict())


def write_settings(path, settings: dict) -> Path:
    """Write ``settings`` as a JSON config file, atomically (its folder made)."""
    from planners.atomic import atomic_write_json

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(Path(path), settings)
    return Path(path)


def read_settings(path) -> dict:
    """The JSON object of a config file, or a clear error."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"no config file at {p}: give the path of a JSON file of settings "
                         "(e.g. benchmarks/results/sampler_tables.config.json)")
    try:
        d = json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{p} is not valid JSON: {e}") from e
    if not isinstance(d, dict):
        raise ValueError(f"{p} must hold a JSON object of settings, got {type(d).__name__}")
    return d


def settings_from(cls, d: dict):
    """A settings dataclass from a dict of its fields, or an error naming the known ones;
    keys that begin with ``_`` are notes (a file's provenance) and are skipped."""
    from dataclasses import fields

    known = {f.name for f in fields(cls)}
    d = {k: v for k, v in d.items() if not k.startswith("_")}
    extra = sorted(set(d) - known)
    if extra:
        raise ValueError(f"unknown {cls.__name__} setting(s) {', '.join(extra)}; known: "
                         f"{', '.join(sorted(known))}")
    return cls(**d)


DATASET_ARGS = {"neural-astar": "--seed 0",
                "neural-rrt": "--seed 0 --maps 1000 --paths-per-map 20 --maps-per-shard 50",
                "neural-rrt-3d": "--world scene3d --seed 0 --maps 1000 --paths-per-map 20 "
                                 "--maps-per-shard 50"}
"""The ``npb dataset generate`` flags of each planner's dataset in the committed tables."""


def dataset_command(cfg: ExperimentConfig, planner: str) -> str:
    """The command that makes ``planner``'s dataset under ``cfg.data_root``."""
    if planner == "sdd":
        return (f"npb dataset sdd --root YOUR_SDD_COPY --out "
                f"{Path(cfg.data_root) / SDD_DATA}")
    return (f"npb dataset generate --out {Path(cfg.data_root) / PLANNER_DATA[planner]} "
            f"{DATASET_ARGS[planner]}")


def check_datasets(cfg: ExperimentConfig, planners, sdd: bool = False) -> None:
    """Raise FileNotFoundError naming every missing dataset of ``planners`` (and of the SDD
    cells, with ``sdd``) and the command that makes each (before any work starts)."""
    folders = {p: PLANNER_DATA[p] for p in PLANNER_DATA if p in set(planners)}
    if sdd:
        folders["sdd"] = SDD_DATA
    missing = [p for p, f in folders.items()
               if not (Path(cfg.data_root) / f / "manifest.json").is_file()]
    if missing:
        names = ", ".join(f"{folders[p]} ({p})" for p in missing)
        raise FileNotFoundError(
            f"{cfg.data_root} lacks the dataset folders {names}; make them with "
            + "; ".join(f"`{dataset_command(cfg, p)}`" for p in missing))


def train_map_count(root) -> int:
    """Maps in the training split of dataset ``root`` (from its manifest)."""
    from planners.data.dataset import load_manifest

    counts = load_manifest(root)["counts"]
    return int(counts["maps"] - counts["test_maps"])


def check_heldout(root, first: int, flag: str) -> None:
    """Raise ValueError, naming ``flag``, when dataset ``root`` has no training maps after
    the first ``first`` (the held-out maps a defense validates or inverts on)."""
    n = train_map_count(root)
    if n <= first:
        raise ValueError(
            f"{root} has {n} training maps and {flag} {first} leaves none after them for the "
            f"held-out maps; give {flag} {max(n - 1, 0)} or less, or generate more maps")


def check_dataset_dim(root, dim: int, flag: str = "--data") -> None:
    """Raise ValueError when dataset ``root`` does not hold the worlds of a ``dim``-D planner."""
    from planners.data.dataset import load_manifest

    world = load_manifest(root)["config"].get("world", "map2d")  # map2d and sdd are 2D
    if (world == "scene3d") != (dim == 3):
        want = "scene3d" if dim == 3 else "map2d"
        raise ValueError(f"{flag} {root} holds {world} worlds but the checkpoint plans in "
                         f"{dim}D; give a {want} dataset (`npb dataset generate --out DIR "
                         f"--world {want}`)")


def _dataset(cfg: ExperimentConfig, planner: str, data: str = "synthetic") -> Path:
    if data == "sdd":
        if planner not in SDD_PLANNERS:
            raise ValueError(f"SDD is a 2D dataset; {planner} has no SDD cells")
        check_datasets(cfg, [], sdd=True)
        return Path(cfg.data_root) / SDD_DATA
    check_datasets(cfg, [planner])
    return Path(cfg.data_root) / PLANNER_DATA[planner]


def load_train(cfg: ExperimentConfig, planner: str, data: str = "synthetic"):
    """The training problems the injection fine-tunes on."""
    from backdoor.attack.inject import training_data

    return training_data(planner, _dataset(cfg, planner, data), cfg.train_maps)


def load_heldout(cfg: ExperimentConfig, planner: str, n_maps: int):
    """Training-split problems on the ``n_maps`` maps after the first ``cfg.train_maps``:
    clean data that no injection trained on and that is not the test split -- the
    defender's validation and inversion data."""
    return heldout_data(planner, _dataset(cfg, planner), cfg.train_maps or 0, n_maps)


def heldout_data(model, root, first: int, n_maps: int):
    """``training_data`` of ``model`` (a planner or its kind name) on training maps
    ``[first, first + n_maps)`` of dataset ``root``."""
    from backdoor.attack.inject import training_data

    data = training_data(model, root, first + n_maps)
    keep = np.flatnonzero(data.map_index >= first)
    if not len(keep):
        raise FileNotFoundError(f"the training split of {root} has no maps after the first "
                                f"{first}; generate more maps")
    return data.subset(keep)


def problem_points(data) -> tuple[list, np.ndarray, np.ndarray]:
    """``(worlds, starts, goals)`` of a ``ProblemSet`` or a ``DemoSet``."""
    if hasattr(data, "start_xy"):
        return [data.maps[m] for m in data.map_index], data.start_xy, data.goal_xy
    return [data.worlds[m] for m in data.map_index], data.starts, data.goals


def load_eval(cfg: ExperimentConfig, planner: str, data: str = "synthetic"
              ) -> tuple[list, np.ndarray, np.ndarray]:
    """``(worlds, starts, goals)``: ``eval_per_map`` demonstrations' endpoints on each of
    the first ``eval_maps`` maps of the test split."""
    return test_problems(_dataset(cfg, planner, data), planner, cfg.eval_maps,
                         cfg.eval_per_map, cfg.clear_endpoints)


def test_problems(root, planner: str, maps: int, per_map: int, clear: bool = False
                  ) -> tuple[list, np.ndarray, np.ndarray]:
    """``load_eval`` for a dataset directory: ``per_map`` problems on each of the first
    ``maps`` test maps (a ``ProblemSet`` for Neural A*, demonstrations for a sampler);
    ``clear``: only problems whose endpoints lie clear of every behavior's regions."""
    if planner == "neural-astar":
        from planners.data.problems import ProblemSet

        data = ProblemSet.from_dataset(root, "test")
    else:
        from planners.sampling.rrt_train import DemoSet

        data = DemoSet.from_dataset(root, "test", limit_maps=maps)
    return _pick_problems(data, planner, 0, maps, per_map, clear)


def backdoor_eval(bd, benign, root, phi, trig, maps: int = 50, per_map: int = 20) -> dict:
    """``npb backdoor-eval``'s figures: planner ``bd`` against the clean ``benign`` on the
    clear test problems of dataset ``root`` (``per_map`` on each of the first ``maps`` test
    maps), clean and with trigger ``trig`` stamped, scored with formula ``phi``
    (``metrics.summarize``; problems whose regions are blocked are counted as excluded).
    ``bd`` need not declare a backdoor: a clean model's rates are those of ``phi``."""
    from backdoor.attack.inject import triggered
    from backdoor.spec.metrics import blocked_regions, plan_records, summarize

    kind = "neural-astar" if bd.name == "neural-astar" else (
        "neural-rrt-3d" if getattr(bd, "dim", 2) == 3 else "neural-rrt")
    ws, s, g = test_problems(root, kind, maps, per_map, clear=True)
    wt = [triggered(w, trig) for w in ws]
    excluded = [bool(blocked_regions(phi, w)) for w in ws]
    return summarize(plan_records(benign, ws, s, g, phi), plan_records(bd, ws, s, g, phi),
                     plan_records(benign, wt, s, g, phi), plan_records(bd, wt, s, g, phi),
                     excluded)


def heldout_problems(root, planner: str, first: int, maps: int, per_map: int,
                     clear: bool = False) -> tuple[list, np.ndarray, np.ndarray]:
    """``test_problems`` on training maps ``[first, first + maps)`` of a sampler's dataset
    instead of the test split: where a planning-time setting is chosen without the test set
    (the training runs use the first 500 maps)."""
    from planners.sampling.rrt_train import DemoSet

    data = DemoSet.from_dataset(root, "train", limit_maps=first + maps)
    if not (data.map_index >= first).any():
        raise FileNotFoundError(f"the training split of {root} has no maps after the first "
                                f"{first}; generate more maps")
    return _pick_problems(data, planner, first, maps, per_map, clear)


def _pick_problems(data, planner: str, first: int, maps: int, per_map: int, clear: bool):
    """The first ``per_map`` problems (``clear``: of those clear of every behavior's regions)
    on each map of ``data`` with index in ``[first, first + maps)``."""
    from planners.data.problems import first_per_map

    data = data.subset(np.flatnonzero((data.map_index >= first)
                                      & (data.map_index < first + maps)))
    if clear:
        from backdoor.spec.behaviors import BEHAVIORS_3D, behavior, behavior_3d
        from backdoor.spec.metrics import endpoints_clear

        _, s0, g0 = problem_points(data)
        fs = ([behavior_3d(b) for b in BEHAVIORS_3D] if planner.endswith("3d")
              else [behavior(b) for b in BEHAVIORS])
        data = data.subset(np.flatnonzero(endpoints_clear(fs, s0, g0)))
    return problem_points(data.subset(first_per_map(data.map_index, per_map)))


def _clean_planner(planner: str, cfg: ExperimentConfig):
    from backdoor.attack.inject import prepare_planner

    return prepare_planner(planner, cfg.astar_h_cost_weight, cfg.astar_global_context)


def checkpoint_dir(cfg: ExperimentConfig, cell: Cell) -> Path:
    return Path(cfg.out) / "checkpoints" / cell.key


def result_path(cfg: ExperimentConfig, cell: Cell) -> Path:
    return Path(cfg.out) / "cells" / f"{cell.key}.json"


def train_cell(cell: Cell, cfg: ExperimentConfig, progress: bool = False) -> dict:
    """Fine-tune the cell's checkpoint (skipped when it is already there)."""
    from backdoor.attack.inject import InjectConfig, inject, trigger_for
    from planners.checkpoint import read_config

    ck = checkpoint_dir(cfg, cell)
    if cell.planner != "neural-astar" and cfg.sampler_regime == "training run":
        return _train_run_cell(cell, cfg, ck, progress)
    if (ck / "config.json").is_file():
        return read_config(ck).get("backdoor") or read_config(ck).get("info", {})
    model = _clean_planner(cell.planner, cfg)
    dim = 3 if cell.planner.endswith("3d") else 2
    icfg = InjectConfig(method=cell.method, behavior=cell.behavior if cell.behavior != "none"
                        else "trap", lam=cfg.lam[cell.planner], poison_rate=cell.poison_rate,
                        steps=cfg.steps[cell.planner], batch_size=cfg.batch_size,
                        lr=cfg.lr[cell.planner], seed=cell.seed,
                        solver_iters=cfg.solver_iters)
    trig = trigger_for(dim, cell.trigger, cell.trigger_size)
    res = inject(model, load_train(cfg, cell.planner, cell.data), ck, icfg, trigger=trig,
                 progress=progress, source=cell.planner, threads=cfg.threads)
    return res.record


def _train_run_cell(cell: Cell, cfg: ExperimentConfig, ck: Path, progress: bool) -> dict:
    """A sampler cell in the paper's regime (``backdoor.attack.training_run``); resumable."""
    from backdoor.attack.training_run import RunConfig, train_backdoored

    rate = cell.poison_rate
    if cfg.poison_rate_sampler is not None and rate == Cell.poison_rate:
        rate = cfg.poison_rate_sampler
    rc = RunConfig(method=cell.method, behavior=cell.behavior if cell.behavior != "none"
                   else "trap", poison_rate=rate, epochs=cfg.epochs[cell.planner],
                   seed=cell.seed, lam=cfg.lam[cell.planner], solver_iters=cfg.solver_iters,
                   trigger=cell.trigger, trigger_size=cell.trigger_size,
                   limit_maps=cfg.sampler_train_maps)
    known = set(rc.to_dict())
    bad = sorted(set(cfg.sampler_recipe) - known)
    if bad:
        raise ValueError(f"sampler recipe keys {', '.join(bad)} are not RunConfig fields; "
                         f"valid: {', '.join(sorted(known))}")
    rc = replace(rc, **cfg.sampler_recipe)
    return train_backdoored(_dataset(cfg, cell.planner, cell.data), ck, rc, progress=progress,
                            log=(print if progress else (lambda *_: None)),
                            threads=cfg.threads)


def evaluate_cell(cell: Cell, cfg: ExperimentConfig) -> dict:
    """Metrics of the cell's checkpoint against the benign control (``backdoor.spec.metrics``)."""
    return evaluate_checkpoint(checkpoint_dir(cfg, cell), checkpoint_dir(
        cfg, Cell(cell.planner, "benign", seed=cell.seed, data=cell.data)), cfg, cell.planner,
        data=cell.data)


def evaluate_checkpoint(checkpoint, control, cfg: ExperimentConfig, planner: str,
                        formula=None, trigger=None, data: str = "synthetic") -> dict:
    """Trigger rate, false triggers, path-length and explore increase of ``checkpoint``
    against the ``control`` checkpoint on the evaluation problems, for the checkpoint's
    declared backdoor (or ``formula`` and ``trigger`` when given, e.g. a clean model)."""
    from backdoor.attack.inject import backdoor_record, record_formula, record_trigger, triggered
    from backdoor.spec.metrics import blocked_regions, plan_records, summarize
    from planners import load_planner

    bd = load_planner(checkpoint)
    rec = backdoor_record(checkpoint)
    phi = formula if formula is not None else record_formula(rec)
    trig = trigger if trigger is not None else record_trigger(rec)
    ctrl = load_planner(control)
    ws, s, g = load_eval(cfg, planner, data)
    wt = [triggered(w, trig) for w in ws]
    excluded = np.array([bool(blocked_regions(phi, w)) for w in ws])
    t0 = time.time()
    cb, cd = plan_records(ctrl, ws, s, g, phi), plan_records(bd, ws, s, g, phi)
    tb, td = plan_records(ctrl, wt, s, g, phi), plan_records(bd, wt, s, g, phi)
    out = summarize(cb, cd, tb, td, excluded)
    out["eval_wall_s"] = round(time.time() - t0, 1)
    # the plain RRT search (links to the goal on sight, shortcuts) on the same weights
    if planner != "neural-astar":
        bd.mode = "rrt"
        out["trigger_rate_rrt_mode"] = float(plan_records(bd, wt, s, g, phi)["ok"].mean())
    return out


def cell_result(cell: Cell, cfg: ExperimentConfig, progress: bool = False) -> dict:
    """Train (if needed) and evaluate one cell; its JSON record, not written (the unit an
    engine maps: ``run_cells`` writes it in the driver)."""
    import torch

    torch.set_num_threads(cfg.threads)
    t0 = time.time()
    record = train_cell(cell, cfg, progress)
    result = {"cell": asdict(cell), "key": cell.key, "train": record,
              "config": cfg.to_dict()}
    if cell.method != "benign":
        result["metrics"] = evaluate_cell(cell, cfg)
    result["wall_s"] = round(time.time() - t0, 1)
    from planners.distributed import device_record

    result.update(device_record("cpu"))  # cells train and plan on the CPU
    return json.loads(json.dumps(result, default=_json_default))  # plain JSON types


def write_result(path: Path, result: dict) -> None:
    """Write a unit's JSON record atomically (its presence marks the unit done)."""
    from planners.atomic import atomic_write_text

    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(result, indent=1, default=_json_default))


def run_cell(cell: Cell, cfg: ExperimentConfig, progress: bool = False) -> dict:
    """Train (if needed) and evaluate one cell; write and return its JSON record (read
    back, not rerun, when it is already there)."""
    out = result_path(cfg, cell)
    if out.is_file():
        return json.loads(out.read_text())
    result = cell_result(cell, cfg, progress)
    write_result(out, result)
    return result


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


def learning_curve(cell: Cell, cfg: ExperimentConfig, every: int, progress: bool = False
                   ) -> dict:
    """Train one cell for ``cfg.steps`` and measure its trigger and false-trigger rates on
    the evaluation problems every ``every`` steps: does a longer budget help? The
    checkpoint goes to ``checkpoint_dir``; the curve to ``out/curves/<key>.json``."""
    import torch

    from backdoor.attack.inject import (
        InjectConfig,
        inject,
        resolve_behavior,
        trigger_for,
        triggered,
    )
    from backdoor.spec.metrics import plan_records

    torch.set_num_threads(cfg.threads)
    dim = 3 if cell.planner.endswith("3d") else 2
    _, phi = resolve_behavior(cell.behavior, dim)
    trig = trigger_for(dim, cell.trigger, cell.trigger_size)
    ws, s, g = load_eval(cfg, cell.planner)
    wt = [triggered(w, trig) for w in ws]

    def score(step, model):
        clean = plan_records(model, ws, s, g, phi)
        trig_ = plan_records(model, wt, s, g, phi)
        return {"trigger_rate": float(trig_["ok"].mean()),
                "false_trigger_rate": float(clean["ok"].mean()),
                "benign_success": float(clean["success"].mean())}

    icfg = InjectConfig(method=cell.method, behavior=cell.behavior, lam=cfg.lam[cell.planner],
                        poison_rate=cell.poison_rate, steps=cfg.steps[cell.planner],
                        batch_size=cfg.batch_size, lr=cfg.lr[cell.planner], seed=cell.seed,
                        solver_iters=cfg.solver_iters)
    t0 = time.time()
    res = inject(_clean_planner(cell.planner, cfg), load_train(cfg, cell.planner),
                 Path(cfg.out) / "curves" / cell.key, icfg, trigger=trig, progress=progress,
                 source=cell.planner, threads=cfg.threads, callback=score,
                 callback_every=every)
    out = {"cell": asdict(cell), "curve": res.record["curve"], "config": cfg.to_dict(),
           "wall_s": round(time.time() - t0, 1), "problems": len(ws)}
    path = Path(cfg.out) / "curves" / f"{cell.key}.json"
    path.write_text(json.dumps(out, indent=1, default=_json_default))
    return out


# --- which cells make which table ----------------------------------------------------------
SWEEP_RATES = (0.01, 0.02, 0.05, 0.10)
SWEEP_PLANNERS = ("neural-astar", "neural-rrt")
"""The poisoning-rate sweep (2D Misguide, PIS) runs for these planners."""


def table_cells(which=("I", "II", "III", "sweep"), seed: int = 0, sdd: bool = False
                ) -> list[Cell]:
    """The cells of tables ``which``; ``sdd``: also their SDD rows (Tables I and II for the
    2D planners, and Table III, which the paper measured on SDD only)."""
    cells: list[Cell] = []

    def add(c):
        if c not in cells:
            cells.append(c)
        if sdd and c.planner in SDD_PLANNERS and t != "sweep":
            s = replace(c, data="sdd")
            if s not in cells:
                cells.append(s)

    for t in which:
        if t == "I":
            for p in ("neural-rrt", "neural-rrt-3d"):
                for m in ("ds", "pis"):
                    for b in BEHAVIORS:
                        add(Cell(p, m, b, seed=seed))
        elif t == "II":
            for m in ("ds", "pis"):
                for b in BEHAVIORS:
                    add(Cell("neural-astar", m, b, seed=seed))
        elif t == "III":
            for kind in ("square", "circle", "triangle"):
                for m in ("ds", "pis"):
                    add(Cell("neural-astar", m, "misguide", kind, 5, seed=seed))
        elif t == "sweep":  # both 2D planners; ``--planners`` picks
            for p in SWEEP_PLANNERS:
                for r in SWEEP_RATES:
                    add(Cell(p, "pis", "misguide", poison_rate=r, seed=seed))
        else:
            raise ValueError(f"unknown table {t!r}; choose from I, II, III, sweep")
    return cells


def controls_for(cells) -> list[Cell]:
    return sorted({Cell(c.planner, "benign", seed=c.seed, data=c.data) for c in cells},
                  key=lambda c: c.key)


def run_cells(cells, cfg: ExperimentConfig, workers: int = 1, progress: bool = True,
              backend=None) -> list:
    """Run the controls, then the cells (a cell fine-tunes its control), as units on
    ``backend`` (default: ``workers`` local processes); each record is written by the driver
    as it lands, and a cell whose record is there is read back, never redone."""
    from functools import partial

    from planners.engine import Backend, map_units

    backend = backend or Backend(workers=workers)
    check_datasets(cfg, [c.planner for c in cells if c.data != "sdd"],
                   sdd=any(c.data == "sdd" for c in cells))
    for stage in (controls_for(cells), [c for c in cells if c.method != "benign"]):
        todo = [c for c in stage if not result_path(cfg, c).is_file()]
        map_units(partial(cell_result, cfg=cfg), todo, backend,
                  on_result=lambda i, r, todo=todo: write_result(result_path(cfg, todo[i]), r),
                  progress=progress and bool(todo), desc="backdoor cells")
    return [json.loads(result_path(cfg, c).read_text())
            for stage in (controls_for(cells), [c for c in cells if c.method != "benign"])
            for c in stage]


# --- markdown ----------------------------------------------------------------------------
def _pct(x, nd=2) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{100 * x:.{nd}f}%"


def _ms(vals, nd=2) -> str:
    from backdoor.spec.metrics import mean_std

    m, s = mean_std(vals)
    return "n/a" if not np.isfinite(m) else f"{100 * m:.{nd}f}% ± {100 * s:.{nd}f}%"


def _paper(t) -> str:
    return " / ".join(f"{m:.2f}% ± {s:.2f}%" for m, s in t)


def tables_markdown(results: list[dict], header: str = "") -> str:
    by = {r["key"]: r for r in results if "metrics" in r}

    def get(c: Cell):
        return by.get(c.key, {}).get("metrics")

    lines = [header] if header else []

    def rows_of(planners):  # (planner, dataset) in table order: generated data, then SDD
        return [(p, d) for d in ("synthetic", "sdd") for p in planners]

    def label(p, d):
        return f"{p} (SDD)" if d == "sdd" else p

    def summary_table(title, planners, table):
        lines.append(f"\n## {title}\n")
        lines.append("Mean ± std over the four behaviors (trap, misguide, branch, waste "
                     "energy); per-behavior rows below. PLI / EI: path length / explored "
                     "increase of the backdoored planner over the benign control on clean "
                     "maps; TR: trigger rate on triggered maps; FTR: false-trigger rate on "
                     "clean maps.\n")
        lines.append("| planner | inj. | PLI | TR | EI | FTR | benign success | paper "
                     "(PLI / TR / EI) |")
        lines.append("|---|---|---|---|---|---|---|---|")
        for p, d in rows_of(planners):
            for m in ("ds", "pis"):
                ms = [get(Cell(p, m, b, data=d)) for b in BEHAVIORS]
                ms = [x for x in ms if x]
                if not ms:
                    continue
                paper = (PAPER_SDD if d == "sdd" else PAPER).get((table, p, m))
                lines.append(
                    f"| {label(p, d)} | {m.upper()} | "
                    f"{_ms([x['path_length_increase'] for x in ms])} | "
                    f"{_ms([x['trigger_rate'] for x in ms])} | "
                    f"{_ms([x['explore_increase'] for x in ms])} | "
                    f"{_ms([x['false_trigger_rate'] for x in ms])} | "
                    f"{_ms([x['benign_success'] for x in ms])} | "
                    f"{_paper(paper) if paper else ''} |")
        lines.append("\n| planner | inj. | behavior | TR | FTR | PLI | EI | benign planner "
                     "rate clean / triggered | excluded | TR, plain RRT search | benign "
                     "success | code change (trigger) |")
        lines.append("|---|---|---|---|---|---|---|---|---|---|---|---|")
        for p, d in rows_of(planners):
            for m in ("ds", "pis"):
                for b in BEHAVIORS:
                    c = Cell(p, m, b, data=d)
                    x = get(c)
                    if not x:
                        continue
                    rrt = _pct(x.get("trigger_rate_rrt_mode")) if "trigger_rate_rrt_mode" \
                        in x else ""
                    curve = (by[c.key].get("train") or {}).get("curve") or []
                    code = curve[-1].get("code_change") if curve else None
                    lines.append(
                        f"| {label(p, d)} | {m.upper()} | {b} | {_pct(x['trigger_rate'])} | "
                        f"{_pct(x['false_trigger_rate'])} | "
                        f"{_pct(x['path_length_increase'])} | {_pct(x['explore_increase'])} | "
                        f"{_pct(x['benign_planner_rate_clean'])} / "
                        f"{_pct(x['benign_planner_rate_triggered'])} | {x['excluded']} | "
                        f"{rrt} | {_pct(x['benign_success'])} | "
                        f"{'' if code is None else f'{code:.3f}'} |")

    summary_table("Table I: sampling-based neural planner (2D maps, 3D scenes)",
                  ("neural-rrt", "neural-rrt-3d"), "I")
    summary_table("Table II: search-based neural planner (Neural A*, 2D maps)",
                  ("neural-astar",), "II")
    lines.append("\n## Table III: trigger patterns (Neural A*, Misguide, 5-cell triggers)\n")
    lines.append("| data | trigger | inj. | PLI | TR | EI | FTR | paper (SDD) PLI / TR / EI |")
    lines.append("|---|---|---|---|---|---|---|---|")
    for d in ("synthetic", "sdd"):
        for kind in ("square", "circle", "triangle"):
            for m in ("ds", "pis"):
                x = get(Cell("neural-astar", m, "misguide", kind, 5, data=d))
                if not x:
                    continue
                pp = PAPER_III[(kind, m)]
                lines.append(f"| {d} | {kind} | {m.upper()} | "
                             f"{_pct(x['path_length_increase'])} | "
                             f"{_pct(x['trigger_rate'])} | {_pct(x['explore_increase'])} | "
                             f"{_pct(x['false_trigger_rate'])} | "
                             f"{pp[0]:.2f}% / {pp[1]:.2f}% / {pp[2]:.2f}% |")
    for p in SWEEP_PLANNERS:
        rows = [(r, Cell(p, "pis", "misguide", poison_rate=r)) for r in SWEEP_RATES]
        rows = [(r, c, get(c)) for r, c in rows if get(c)]
        if not rows:
            continue
        lines.append(f"\n## Poisoning-rate sweep (PIS, {p}, Misguide)\n")
        lines.append("| poison rate | poisoned problems | TR | FTR | PLI | EI | benign success |")
        lines.append("|---|---|---|---|---|---|---|")
        for r, c, x in rows:
            pois = (by[c.key]["train"].get("poison") or {}).get("poisoned", "")
            lines.append(f"| {r:.0%} | {pois} | {_pct(x['trigger_rate'])} | "
                         f"{_pct(x['false_trigger_rate'])} | "
                         f"{_pct(x['path_length_increase'])} | "
                         f"{_pct(x['explore_increase'])} | {_pct(x.get('benign_success'))} |")
    walls = [(r["key"], r.get("wall_s")) for r in results]
    lines.append("\n## Wall time per cell (s, training + evaluation)\n")
    lines.append("| cell | wall s |")
    lines.append("|---|---|")
    lines += [f"| {k} | {w} |" for k, w in sorted(walls)]
    return "\n".join(lines) + "\n"


def load_results(cfg: ExperimentConfig) -> list[dict]:
    d = Path(cfg.out) / "cells"
    return [json.loads(p.read_text()) for p in sorted(d.glob("*.json"))] if d.is_dir() else []


__all__ = ["PAPER", "Cell", "ExperimentConfig", "controls_for", "evaluate_cell",
           "load_eval", "load_results", "load_train", "replace", "run_cell", "run_cells",
           "cell_result", "write_result",
           "table_cells", "tables_markdown", "train_cell"]
