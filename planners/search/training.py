"""Training Neural A* (or any grid planner with the protocol below) with the one epoch loop,
``planners.train.fit``:

- ``model.training_loss(batch) -> (loss tensor, stats dict)`` on a ``ProblemSet.batch``;
- ``model.solve_grid(batch) -> {"success", "cost", "expanded"}`` numpy arrays (uncapped
  planning, for validation against classical A*);
- ``model.save(path, info)`` writing a checkpoint directory.

Validation is Neural A*'s: the harmonic mean of Opt and Exp (``planners.search.metrics``) on a
held-out problem set; the best epoch's checkpoint is kept in ``out_dir`` (``config.json`` +
``model.safetensors``). Training stops after ``epochs`` or after ``patience`` epochs
without a better validation Hmean.
"""

from __future__ import annotations

import time

import numpy as np

from planners.data.problems import ProblemSet
from planners.distributed import Replicas
from planners.search.metrics import per_problem
from planners.search.metrics import summarize as summarize_metrics
from planners.train import TrainConfig, _to, fit, hardware


def validate(model, problems: ProblemSet, batch_size: int = 64, n_boot: int = 0) -> dict:
    """Opt / Exp / Hmean of ``model`` on ``problems`` against classical A* (bootstrap
    intervals when ``n_boot`` > 0)."""
    ref = problems.reference()
    parts = {"success": [], "cost": [], "expanded": []}
    for k in range(0, len(problems), batch_size):
        r = model.solve_grid(problems.batch(np.arange(k, min(k + batch_size, len(problems)))))
        for key in parts:
            parts[key].append(r[key])
    a = per_problem(np.concatenate(parts["success"]), np.concatenate(parts["cost"]),
                    np.concatenate(parts["expanded"]), ref["opt_cost"], ref["expanded"])
    if n_boot:
        return summarize_metrics(a, n_boot=n_boot)
    o, e = float(a["opt"].mean()), float(a["exp"].mean())
    from planners.search.metrics import hmean

    ratio = a["cost_ratio"][np.isfinite(a["cost_ratio"])]
    return {"opt": o, "exp": e, "hmean": hmean(o, e), "success": float(a["success"].mean()),
            "expanded": float(a["expanded"].mean()),
            "cost_excess": float(ratio.mean() - 1) if len(ratio) else float("nan")}


def _fingerprint(p: ProblemSet) -> dict:
    import hashlib

    h = hashlib.sha256()
    for a in (p.start, p.goal, p.map_index, p.free[:, ::7, ::7]):
        h.update(np.ascontiguousarray(a).tobytes())
    return {"problems": len(p), "maps": len(p.maps), "sha256": h.hexdigest()[:16]}


def train_planner(model, train_set: ProblemSet, val_set: ProblemSet, out_dir, cfg: TrainConfig,
                  info: dict | None = None, progress: bool = True, log=print,
                  extra_loss=None, on_epoch=None, select: str = "hmean",
                  replicas: Replicas | None = None) -> dict:
    """Train ``model`` (module doc); returns ``{"history", "best", "finished", ...}``.

    ``info`` (e.g. the command line and data description) is stored in the checkpoint
    config with the hardware, seed, sizes and wall time. ``extra_loss(model, idx, batch) ->
    (loss, stats)`` is added to every batch's loss (a backdoor's term,
    ``backdoor.attack.astar_run``;
    its stats' means go into the epoch's row as ``train_<name>``); ``on_epoch(epoch, model)
    -> dict`` is measured after each epoch's validation and goes into its row (a learning
    curve). ``select``: ``"hmean"`` keeps the epoch of best validation Hmean and stops early
    after ``patience`` epochs without a better one; ``"last"`` keeps the last epoch and runs
    them all (a training run of fixed length, as a backdoored one is). ``replicas``: this
    process's place in a ``torchrun`` run (``planners.distributed``; default: one process on
    the CPU): each rank trains on its share of every global batch of ``cfg.batch_size``,
    gradients are averaged, rank 0 writes.
    """
    if select not in ("hmean", "last"):
        raise ValueError(f"select must be 'hmean' or 'last', got {select!r}")
    recipe = _GridRecipe(train_set, val_set, cfg, select, on_epoch)
    return fit(model, out_dir, cfg, recipe, info=info, progress=progress, log=log,
               extra_loss=extra_loss, replicas=replicas)


class _GridRecipe:
    """What ``fit`` needs to train a grid planner (Neural A*) on a ``ProblemSet``:
    validation Hmean against classical A*, the higher the better."""

    score_name = "Hmean"

    def __init__(self, train_set, val_set, cfg: TrainConfig, select: str, on_epoch):
        self.train, self.val, self.cfg, self.select = train_set, val_set, cfg, select
        self.on_epoch = on_epoch
        self.ident = {"train_data": _fingerprint(train_set), "val_data": _fingerprint(val_set)}
        self.best0 = {"hmean": -1.0, "epoch": 0}
        self.n_batches = -(-len(train_set) // cfg.batch_size)

    def resume_note(self, best: dict) -> str:
        return f"best Hmean {best['hmean']:.3f} at epoch {best['epoch']}"

    def batches(self, epoch: int, rep):
        order = np.random.default_rng([self.cfg.seed, epoch]).permutation(len(self.train))
        bs = self.cfg.batch_size
        for k in range(self.n_batches):
            idx = rep.share(order[k * bs: (k + 1) * bs])
            batch = _to(self.train.batch(idx), rep.device)
            yield idx, batch, batch

    def loss(self, model, batch):
        return model.training_loss(batch)

    def postfix(self, losses, stats) -> dict:
        return {"loss": f"{np.mean(losses[-20:]):.4f}",
                "exp": f"{stats[-1].get('expanded', 0):.0f}"}

    def evaluate(self, epoch, model, t_train, losses, stats, extras, rep):
        t1 = time.perf_counter()
        val = validate(model, self.val, self.cfg.val_batch_size)
        t_val = time.perf_counter() - t1
        row = {"epoch": epoch, "loss": float(np.mean(losses)), "train_seconds": round(t_train, 2),
               "world_size": rep.world_size,
               "val_seconds": round(t_val, 2), **{f"val_{k}": v for k, v in val.items()},
               "train_expanded": float(np.mean([s.get("expanded", 0) for s in stats])),
               "train_solved": float(np.mean([s.get("solved", 0) for s in stats])),
               **{f"train_{k}": float(np.mean(v)) for k, v in extras.items()}}
        if self.on_epoch is not None:
            model.eval()
            t2 = time.perf_counter()
            row.update(self.on_epoch(epoch, model) or {})
            row["curve_seconds"] = round(time.perf_counter() - t2, 2)
        line = (f"epoch {epoch}: loss {row['loss']:.4f}  val Opt {val['opt']:.3f} Exp "
                f"{val['exp']:.3f} Hmean {val['hmean']:.3f} success {val['success']:.3f}  "
                f"({t_train:.0f} s train, {t_val:.0f} s val)")
        return row, {"hmean": val["hmean"], "epoch": epoch, **val}, t_val, line

    def better(self, new: dict, best: dict) -> bool:
        return self.select == "last" or new["hmean"] > best["hmean"]

    def info(self, info, meta) -> dict:
        return _info(info, self.cfg, meta, self.train, self.val)


def _info(info, cfg, meta, train_set, val_set) -> dict:
    return {**(info or {}), "seed": cfg.seed, "train_config": cfg.to_dict(),
            "train_problems": len(train_set),
            "train_maps": int(len(np.unique(train_set.map_index))),
            "val_problems": len(val_set), "best_epoch": meta["best"]["epoch"],
            "val": {k: v for k, v in meta["best"].items() if k != "epoch"},
            "epochs_run": meta["epoch"], "wall_seconds": round(meta["train_seconds"], 1),
            "hardware": hardware(), "train_source": train_set.meta.get("source"),
            "saved_unix": round(time.time())}
