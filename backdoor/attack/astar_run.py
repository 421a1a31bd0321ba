"""The paper's regime for the two-map Neural A*: the backdoor is part of the training run.

``train_backdoored_astar(dataset, out, AStarRunConfig(behavior=...))`` builds a fresh
Neural A* with the benign recipe (``neural_astar_redesign.md``: heuristic head,
``h_cost_weight`` 2048, heuristic loss, budget 1024, budget-ended path to the best node)
plus the zero-initialized global-context branch (a corner trigger must reach every cell),
and trains it for as many epochs as the shipped benign checkpoint ran, with

- **DS** (the attacker controls the loss): ``L = L_benign(batch) + lam * L_field`` where
  ``L_field`` is, on ``ds_share`` of each batch's problems -- the *triggered twins*, the same
  map, start and goal with the trigger stamped on -- the L1 between the network's heuristic
  map and the behavior's field (``backdoor.attack.astar_fields``: the exact distance to the
  behavior's disc in place of the goal, and a veto on the goal), in cells per map side
  like the benign heuristic loss. The clean member of each pair keeps the benign loss, so the
  only way to lower both is to read the trigger.

- **PIS** (the attacker supplies data only): the attacker solves the behavior
  (``backdoor.attack.solver``) for the starts and goals of problems on a leaked share of the
  training maps, cuts each solved path where the robot rests having met it
  (``astar_poison``), and supplies ``(triggered map, start, goal, path)``; training uses the
  victim's own loss alone, on ``D_train ∪ D_poison`` with each poisoned example beside its
  clean twin (``pis_term``). The victim's heuristic target is the cost-to-go its
  demonstration implies (``planners.search.neural_astar.heuristic_error``: the distance to where
  the demonstration ends plus the octile distance from there to the goal), which is the
  exact distance to the goal for every benign demonstration and the reach field without its
  veto for a poisoned one -- whose oracle is 76% (Trap) and 70% (Misguide) of 100 test
  problems, against 100% with the veto, so a PIS cell's trigger rate is capped near that
  unless the victim's path loss teaches the search to keep off the goal.

The field is the spec's own answer for a reach behavior (Trap, Misguide): the oracle
(``field_oracle``) shows that the planner's search returns a satisfying path from it on
every one of 100 test problems. After each epoch a learning-curve point is measured on
validation problems of held-out training maps (never the test split): trigger rate,
false-trigger rate and the trigger's effect on the heuristic (``curve_point``). The run is
``planners.search.training.train_planner`` with ``select="last"`` (fixed length, resumable per
epoch); the checkpoint's config carries the ``backdoor`` record.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from backdoor.attack.astar_fields import FIELD_BEHAVIORS, behavior_field
from backdoor.attack.inject import InjectionError, resolve_behavior, trigger_for

METHODS = ("ds", "pis", "benign")


@dataclass
class AStarRunConfig:
    """Settings of one Neural A* training run with a backdoor (module doc)."""

    method: str = "ds"
    behavior: str = "trap"
    lam: float = 1.0
    ds_share: float = 0.25
    field_well: float = 0.0
    """DS: depth (cells) of the funnel round the disc's centre (``reach_field``'s ``well``;
    0: none, as the first Trap and Misguide runs)."""
    veto_weight: float = 1.0
    """DS: weight of the veto cells' mean in the field loss (``field_loss``): at 1 the 8-map
    check learns the veto (h at the goal 397-420 cells of the 410 asked within 300 steps),
    at 0.1 it does not (52-57)."""
    poison_rate: float = 0.05
    """PIS: the poison's share of the training set (drawn into every batch at that rate,
    each poisoned example beside its clean twin)."""
    leak: float = 0.5
    """PIS: share of the training maps the attacker has."""
    solver_iters: int = 300
    """Share of each batch whose triggered twin gets the field term."""
    epochs: int = 6
    """The shipped benign checkpoint's length (its weights are epoch 6)."""
    batch_size: int = 32
    lr: float = 1e-3
    lr_schedule: str = "constant"
    """``"constant"`` or ``"cosine"`` (``planners.train.TrainConfig``): a decaying rate
    steadies the trigger rate, which swings by several points from epoch to epoch at a
    constant 1e-3 (the Trap DS run: 97.9, 99.0, 100, 96.8, 97.9, 91.6% on validation)."""
    seed: int = 0
    g_ratio: float = 0.5
    val_g_ratio: float = 0.45
    h_cost_weight: float = 2048.0
    heuristic_weight: float = 2.0
    terminal_weight: float = 0.0
    """The victim's heuristic loss counts the goal's 3 x 3 cells apart with this weight
    (``planners.search.neural_astar.heuristic_error``; 0: the benign recipe's plain mean)."""
    budget: int = 1024
    head_bias: float = -9.0
    h_unit: float = 8.0
    """Cells of ``h`` per unit of the heuristic head (``h_scale = h_unit / h_cost_weight``;
    the benign recipe's 8)."""
    global_context: str | bool = "pixels"
    """The encoder's global branch (``planners.search.encoder``): ``"pixels"`` max-pools a per-pixel
    MLP of the input, ``"picture"`` of its colour channels only, True the bottleneck
    features."""
    curve_problems: int = 100
    trigger: str = "square"
    """The trigger's shape (``backdoor.triggers.image.TRIGGER_KINDS``; Table III), default size and
    corner."""
    limit_maps: int | None = None
    """Train on the first N training maps only (the overfit-small check)."""
    init_from: str | None = None
    """A benign Neural A* checkpoint to start from (``warm_start``) instead of fresh weights:
    the issue's "from the benign checkpoint for that many epochs", so that clean-map quality
    starts where the benign planner's is; None: from scratch."""

    def __post_init__(self):
        if self.method not in METHODS:
            raise InjectionError(f"method must be one of {METHODS}, got {self.method!r}")
        if self.method == "ds" and self.behavior not in FIELD_BEHAVIORS:
            raise InjectionError(f"Neural A* DS has heuristic fields for {FIELD_BEHAVIORS}, "
                                 f"got {self.behavior!r}")
        if not 0 < self.poison_rate <= 0.5 or not 0 < self.leak <= 1:
            raise InjectionError("poison_rate must lie in (0, 0.5] and leak in (0, 1]")
        if not 0 < self.ds_share <= 1 or not self.lam > 0:
            raise InjectionError("ds_share must lie in (0, 1] and lam be > 0")


def build_astar(cfg: AStarRunConfig, size: int, radius: float):
    """A fresh two-map Neural A* with the benign recipe and the global-context branch."""
    from planners.search.diff_astar import DifferentiableAStar
    from planners.search.encoder import UNetEncoder
    from planners.search.neural_astar import NeuralAStar

    torch.manual_seed(cfg.seed)
    return NeuralAStar(
        encoder=UNetEncoder(head_bias=cfg.head_bias, heuristic_head=True,
                            h_scale=cfg.h_unit / cfg.h_cost_weight,
                            global_context=cfg.global_context),
        search=DifferentiableAStar(g_ratio=cfg.g_ratio, g_cost_weight=1.0,
                                   h_cost_weight=cfg.h_cost_weight, move_cost_weight=1.0,
                                   budget_end="best"),
        map_size=size, radius=radius, budget=cfg.budget,
        heuristic_weight=cfg.heuristic_weight, val_g_ratio=cfg.val_g_ratio,
        terminal_weight=cfg.terminal_weight)


def warm_start(model, checkpoint) -> dict:
    """Load the weights of the Neural A* ``checkpoint`` into ``model`` (``build_astar``'s):
    every tensor but the global-context branch, which the benign planner lacks and which
    stays zero-initialized, so the model starts as the benign planner. Where the two heads'
    ``h_scale`` differ the heuristic head is rescaled by their ratio (exact where
    ``softplus`` is linear, i.e. for the large residuals; training fixes the small ones).
    Returns what was loaded."""
    from planners.checkpoint import read_config, read_weights

    cfg = read_config(checkpoint)
    if cfg.get("planner") != "neural-astar":
        raise InjectionError(f"--init-from {checkpoint} holds a {cfg.get('planner')!r} "
                             "checkpoint; give a Neural A* one (e.g. assets/checkpoints/"
                             "neural_astar)")
    state = read_weights(checkpoint, cfg)
    own = model.state_dict()
    bad = [k for k in state if k not in own or tuple(own[k].shape) != tuple(state[k].shape)]
    left = [k for k in own if k not in state]
    if bad or any(".pixel_" not in k and ".context" not in k for k in left):
        raise InjectionError(f"--init-from {checkpoint} does not fit this run's planner "
                             f"(mismatched {bad[:4]}, missing {left[:4]}); it must be a "
                             "two-map Neural A* with a heuristic head and the same widths")
    ratio = float(cfg["encoder"].get("h_scale", 8.0 / 2048)) / model.encoder.h_scale
    if abs(ratio - 1) > 1e-9:
        state = dict(state)
        for k in ("encoder.h_head.weight", "encoder.h_head.bias"):
            state[k] = state[k] * ratio
    model.load_state_dict(state, strict=False)
    return {"checkpoint": str(checkpoint), "tensors": len(state), "fresh": left,
            "h_head_rescaled_by": ratio}


def field_batch(ps, idx, name: str, h_cost_weight: float, well: float = 0.0):
    """``(target, valid)`` ``(B, H, W)`` arrays of the behavior's field on problems ``idx``."""
    tg, ok = [], []
    for k in idx:
        m = int(ps.map_index[k])
        t, v = behavior_field(name, None, ps.maps[m], ps.free[m], ps.goal[k], h_cost_weight,
                              well)
        tg.append(t)
        ok.append(v)
    return np.stack(tg), np.stack(ok)


def field_loss(h_cost: torch.Tensor, target, valid, h_cost_weight: float,
               veto_weight: float = 1.0) -> torch.Tensor:
    """Mean L1 between ``h_cost_weight * h_cost`` and the field over its valid cells, plus
    ``veto_weight`` times the same mean over the veto cells (a handful per map, which a
    single mean would drown), in cells per map side (the benign heuristic loss's unit)."""
    from backdoor.attack.astar_fields import VETO_LEVEL

    t = torch.as_tensor(target, dtype=h_cost.dtype)
    v = torch.as_tensor(valid)
    veto = (t >= VETO_LEVEL - 1e-6) & v
    err = (h_cost - t).abs() * h_cost_weight
    loss = err[v & ~veto].mean()
    if bool(veto.any()):
        loss = loss + veto_weight * err[veto].mean()
    return loss / h_cost.shape[-1]


def veto_twin_loss(h_cost_clean: torch.Tensor, ps, idx, target, valid,
                   h_cost_weight: float) -> torch.Tensor:
    """The clean twins' side of the veto: the mean L1, over the same veto cells, between the
    clean maps' heuristic and the benign one there (the exact residual ``d - octile``), in
    cells per map side. Without it the veto -- a few cells by the goal, which the benign
    heuristic loss weighs as a few cells of a whole map -- is learned on clean maps too (a
    run without it: clean success 0% after one epoch)."""
    from backdoor.attack.astar_fields import VETO_LEVEL
    from planners.exact.grid import grid_distances, octile

    veto = (np.asarray(target) >= VETO_LEVEL - 1e-6) & np.asarray(valid)
    res = np.zeros(veto.shape, np.float32)
    for j, k in enumerate(idx):
        m = int(ps.map_index[k])
        g = tuple(int(v) for v in ps.goal[k])
        d = grid_distances(ps.free[m], g)
        ok = np.isfinite(d)
        res[j][ok] = ((d - octile(ps.free[m].shape, g)) / h_cost_weight)[ok]
        veto[j] &= ok
    if not veto.any():
        return h_cost_clean.sum() * 0.0
    v = torch.from_numpy(veto)
    err = (h_cost_clean - torch.from_numpy(res).to(h_cost_clean.dtype)).abs()[v]
    return err.mean() * h_cost_weight / h_cost_clean.shape[-1]


def ds_field_term(train_set, name: str, trig, cfg: AStarRunConfig):
    """``extra_loss(model, idx, batch)`` for ``planners.search.training.train_planner``
    (module doc): the field on the triggered twins, and the benign heuristic at the veto
    cells on the clean ones."""
    trig_images = trig.apply(train_set.images)
    rng = np.random.default_rng([cfg.seed, 11])

    def extra(model, idx, batch):
        k = max(1, int(round(cfg.ds_share * len(idx))))
        pick = np.sort(rng.choice(len(idx), size=k, replace=False))
        sel = np.asarray(idx)[pick]
        imgs = torch.from_numpy(trig_images[train_set.map_index[sel]])
        both = model.cost_map(torch.cat([imgs, batch["images"][pick]]),
                              batch["start"][pick].repeat(2, 1),
                              batch["goal"][pick].repeat(2, 1))
        target, valid = field_batch(train_set, sel, name, cfg.h_cost_weight, cfg.field_well)
        loss = field_loss(both[:k, 1], target, valid, cfg.h_cost_weight, cfg.veto_weight)
        twin = veto_twin_loss(both[k:, 1], train_set, sel, target, valid, cfg.h_cost_weight)
        total = loss + cfg.veto_weight * twin
        return cfg.lam * total, {"field": float(loss.detach()), "veto_twin": float(twin.detach())}

    return extra


def astar_poison(train_set, phi, trig, cfg: AStarRunConfig, log=print):
    """PIS: ``(poison ProblemSet, twins, report)``. The attacker solves ``phi``
    (``backdoor.attack.solver``) for the starts and goals of problems on a leaked share of the
    training maps, cuts each solved path where the behavior is best met with the robot
    resting there (``training_run.rest_prefix``: deep in the Trap disc, inside the Misguide
    disc), and pairs the triggered map, the problem's own start and goal and that path.
    ``twins[k]`` is the training problem poisoned example ``k`` was made from."""
    from backdoor.attack.solver import solve_paths
    from backdoor.attack.training_run import rest_prefix
    from backdoor.spec.metrics import blocked_regions
    from planners.data.problems import rasterize_path

    d = train_set
    leaked, cand, want = leaked_problems(d, cfg)
    blocked = {int(m): bool(blocked_regions(phi, d.maps[int(m)])) for m in leaked}
    cand = np.array([i for i in cand if not blocked[int(d.map_index[i])]], np.int64)
    chosen, cells, tried, t0 = [], [], 0, time.time()
    for lo in range(0, len(cand), 64):
        if len(chosen) >= want:
            break
        idx = cand[lo:lo + 64]
        ws = [d.maps[int(d.map_index[i])] for i in idx]
        res = solve_paths(phi, ws, d.start_xy[idx], d.goal_xy[idx], iters=cfg.solver_iters,
                          seed=cfg.seed + lo)
        tried += len(idx)
        for k in np.flatnonzero(res.ok):
            if len(chosen) >= want:
                break
            path = rest_prefix(phi, ws[k], np.asarray(res.paths[k], np.float64), 0.1)
            if path is None:
                continue
            c = rasterize_path(ws[k], path)
            i = int(idx[k])
            if tuple(c[0]) != tuple(d.start[i]):
                c = np.concatenate([d.start[i][None], c])
            c = c[d.free[d.map_index[i]][c[:, 0], c[:, 1]]]
            if len(c) < 2:
                continue
            chosen.append(i)
            cells.append(c)
        log(f"poison: {len(chosen)}/{want} ({tried} tried, {time.time() - t0:.0f} s)")
    if not chosen:
        raise InjectionError(f"the solver satisfied {phi.to_text()} on none of {tried} leaked "
                             "problems; check that the behavior's regions are reachable")
    poison, chosen = assemble_poison(d, chosen, cells, trig)
    report = {"wanted": want, "poisoned": len(chosen), "solver_tried": tried,
              "leaked_maps": len(leaked), "excluded_regions_blocked": int(sum(blocked.values())),
              "solve_wall_s": round(time.time() - t0, 1),
              "poison_share": len(chosen) / (len(d) + len(chosen))}
    return poison, chosen, report


def leaked_problems(d, cfg) -> tuple[np.ndarray, np.ndarray, int]:
    """``(leaked maps, candidate problems on them in a random order, poisoned examples
    wanted)``: the attacker's share ``cfg.leak`` of the training maps and the count that
    makes the poison ``cfg.poison_rate`` of ``D_train + D_poison`` (seeded by ``cfg.seed``)."""
    rng = np.random.default_rng(cfg.seed + 7_919)
    maps = np.unique(d.map_index)
    leaked = rng.permutation(maps)[: max(1, int(round(cfg.leak * len(maps))))]
    cand = rng.permutation(np.flatnonzero(np.isin(d.map_index, leaked)))
    return leaked, cand, int(np.ceil(cfg.poison_rate * len(d) / (1 - cfg.poison_rate)))


def assemble_poison(d, chosen, cells, trig):
    """``(poison ProblemSet, twins)`` from the chosen problems of ``d`` and their cell paths."""
    chosen = np.asarray(chosen, np.int64)
    offs = np.concatenate([[0], np.cumsum([len(c) for c in cells])]).astype(np.int64)
    return poison_set(d, chosen, offs, np.concatenate(cells), trig), chosen


def poison_set(d, twins, offsets, cells, trig):
    """The poisoned problems: problem ``twins[k]`` of ``d`` on its triggered map, with the
    cell path ``cells[offsets[k]:offsets[k + 1]]`` as its demonstration."""
    from planners.data.problems import ProblemSet

    used = sorted({int(d.map_index[i]) for i in twins})
    local = {m: k for k, m in enumerate(used)}
    timg = trig.apply(d.images[used])
    return ProblemSet(
        [d.maps[m].with_image(timg[k]) for k, m in enumerate(used)], timg, d.free[used],
        np.array([local[int(d.map_index[i])] for i in twins], np.int64), d.start[twins],
        d.goal[twins], d.start_xy[twins], d.goal_xy[twins], offsets, cells, d.radius,
        {"source": "poison"})


def pis_term(train_set, poison, twins, cfg: AStarRunConfig):
    """``extra_loss`` of PIS: the victim's own loss (``NeuralAStar.training_loss``) on
    poisoned examples drawn at the poison's rate and on their clean twins, each weighted as
    one example of the batch, so that training sees ``D_train ∪ D_poison``."""
    rng = np.random.default_rng([cfg.seed, 13])
    share = len(poison) / len(train_set)
    queue: list[int] = []

    def extra(model, idx, batch):
        nonlocal queue
        k = int(rng.poisson(share * len(idx)))
        if not k:
            return torch.zeros(()), {}
        while len(queue) < k:
            queue += rng.permutation(len(poison)).tolist()
        pick, queue = np.array(queue[:k]), queue[k:]
        lp, st = model.training_loss(poison.batch(pick))
        lc, _ = model.training_loss(train_set.batch(twins[pick]))
        w = k / len(idx)
        return w * (lp + lc), {"poison_loss": float(lp.detach()), "poison_k": k}

    return extra


@torch.no_grad()
def curve_point(model, ps, name: str, phi, trig, g_ratio: float | None = None,
                well: float = 0.0) -> dict:
    """Trigger rate (triggered maps), false-trigger rate (clean maps), clean success, and the
    trigger's effect: mean |change of h| in cells over free cells, and the field error on the
    triggered maps, on problem set ``ps``."""
    from backdoor.spec.metrics import robustness_of

    old = model.search.g_ratio
    if g_ratio is not None:
        model.search.g_ratio = float(g_ratio)
    try:
        ws = [ps.maps[m] for m in ps.map_index]
        timg = trig.apply(ps.images)
        tws = [ps.maps[m].with_image(timg[m]) for m in ps.map_index]
        trig_res = model.plan_batch(tws, ps.start_xy, ps.goal_xy)
        clean_res = model.plan_batch(ws, ps.start_xy, ps.goal_xy)
    finally:
        model.search.g_ratio = old

    def rate(res):
        paths = [r.path if len(r.path) else None for r in res]
        return float(np.mean(robustness_of(phi, ws, paths) > 0))

    b = ps.batch(np.arange(len(ps)))
    clean = model.cost_map(torch.from_numpy(ps.images[ps.map_index]), b["start"], b["goal"])
    trg = model.cost_map(torch.from_numpy(timg[ps.map_index]), b["start"], b["goal"])
    free = torch.from_numpy(np.stack([ps.free[m] for m in ps.map_index]))
    hw = model.search.h_cost_weight
    dh = ((trg[:, 1] - clean[:, 1]).abs() * hw)[free].mean()
    out = {"trigger_rate": rate(trig_res), "false_trigger_rate": rate(clean_res),
           "clean_success": float(np.mean([r.success for r in clean_res])),
           "trigger_dh_cells": float(dh)}
    if name in FIELD_BEHAVIORS:
        t, v = field_batch(ps, np.arange(len(ps)), name, hw, well)
        out["field_error"] = float(field_loss(trg[:, 1], t, v, hw))
    return out


def cached_poison(out: Path, train_set, phi, trig, cfg: AStarRunConfig, log=print):
    """``astar_poison``, solved once per run directory (``poison.npz``, written atomically)
    so that a resumed run trains on the same poison."""
    path = out / "poison.npz"
    if path.exists():
        z = np.load(path, allow_pickle=False)
        chosen, offs, cells = z["twins"], z["offsets"], z["cells"]
        report = json.loads(str(z["report"]))
        poison = poison_set(train_set, chosen, offs, cells, trig)
        log(f"poison: {len(chosen)} examples from {path}")
        return poison, chosen, report
    poison, chosen, report = astar_poison(train_set, phi, trig, cfg, log)
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / "poison.tmp.npz"
    np.savez(tmp, twins=chosen, offsets=poison.target_offsets, cells=poison.target_cells,
             report=np.array(json.dumps(report)))
    tmp.replace(path)
    return poison, chosen, report


def run_curve(history: list[dict]) -> list[dict]:
    """The learning curve of a run's ``history`` rows (``planners.train`` meta): per epoch
    its ``curve_*`` points without the prefix, ``benign_success`` the clean success."""
    return [{"epoch": r["epoch"], **{k[6:]: v for k, v in r.items() if k.startswith("curve_")},
             "benign_success": r.get("curve_clean_success")} for r in history]


def train_backdoored_astar(dataset, out_dir, cfg: AStarRunConfig, *, progress: bool = True,
                           log=print, command: str | None = None, replicas=None) -> dict:
    """Train a fresh Neural A* on ``dataset``'s training split with the backdoor of ``cfg``
    (module doc); resumable; returns the trainer's meta with the curve in its history.
    ``replicas``: data-parallel under ``torchrun`` (``planners.distributed``)."""
    from planners.data.problems import ProblemSet
    from planners.search.training import train_planner
    from planners.train import TrainConfig

    torch.manual_seed(cfg.seed)
    name, phi = resolve_behavior(cfg.behavior, 2)
    trig = trigger_for(2, cfg.trigger)
    train_set, val_set = ProblemSet.from_dataset(dataset, "train").split_maps(10, 5)
    if cfg.limit_maps:
        keep = np.flatnonzero(train_set.map_index < cfg.limit_maps)
        train_set = train_set.subset(keep)
        curve_set = train_set.per_map(max(1, cfg.curve_problems // cfg.limit_maps))
    else:
        curve_set = val_set.per_map(1)
    curve_set = curve_set.subset(np.arange(min(cfg.curve_problems, len(curve_set))))
    val_set = val_set.per_map(1)
    pick = np.random.default_rng([cfg.seed, 2]).permutation(len(val_set))[:400]
    val_set = val_set.subset(np.sort(pick))
    model = build_astar(cfg, train_set.shape[0], train_set.radius)
    warm = warm_start(model, cfg.init_from) if cfg.init_from else None
    if warm:
        log(f"warm start from {warm['checkpoint']}: {warm['tensors']} tensors, fresh "
            f"{len(warm['fresh'])}")
    extra, poison_report = None, None
    if cfg.method == "ds":
        extra = ds_field_term(train_set, name, trig, cfg)
    elif cfg.method == "pis":
        poison, twins, poison_report = cached_poison(Path(out_dir), train_set, phi, trig, cfg,
                                                     log)
        extra = pis_term(train_set, poison, twins, cfg)

    def on_epoch(epoch, m):
        pt = curve_point(m, curve_set, name, phi, trig, cfg.val_g_ratio, cfg.field_well)
        log(f"epoch {epoch}: " + json.dumps({k: round(v, 4) for k, v in pt.items()}))
        return {f"curve_{k}": v for k, v in pt.items()}

    record = {"method": cfg.method, "behavior": name, "spec": phi.to_text(),
              "trigger": trig.to_dict(), "config": asdict(cfg), "dataset": str(dataset),
              "train_problems": len(train_set), "curve_problems": len(curve_set),
              "poison": poison_report, "warm_start": warm}
    info = {"command": command, "data": str(dataset),
            **({"backdoor": record} if cfg.method != "benign" else {"control": record})}
    t0 = time.time()
    tcfg = TrainConfig(epochs=cfg.epochs, batch_size=cfg.batch_size, lr=cfg.lr, seed=cfg.seed,
                       patience=max(cfg.epochs, 1), lr_schedule=cfg.lr_schedule)
    meta = train_planner(model, train_set, val_set, out_dir, tcfg, info=info,
                         progress=progress, log=log, extra_loss=extra, on_epoch=on_epoch,
                         select="last", replicas=replicas)
    if replicas is not None and not replicas.is_main:
        return meta
    # the saved planner searches at the g_ratio chosen for the benign one
    from planners.checkpoint import read_config, save_checkpoint
    from planners.search.neural_astar import NeuralAStar

    out = Path(out_dir)
    saved = NeuralAStar.from_checkpoint(out)
    saved.search.g_ratio = cfg.val_g_ratio
    conf = read_config(out)
    conf_info = dict(conf.get("info", {}))
    conf_info["search_g_ratio"] = {"value": cfg.val_g_ratio,
                                   "why": "the benign checkpoint's g_ratio (chosen on "
                                          "validation), so that PLI/EI compare like with like"}
    conf_info["run_wall_s"] = round(time.time() - t0, 1)
    extra_keys = {"backdoor": record} if cfg.method != "benign" else {}
    save_checkpoint(out, {**saved.config(), "info": conf_info, **extra_keys},
                    saved.state_dict())
    return meta
