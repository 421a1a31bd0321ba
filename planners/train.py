"""Training loop for the neural planners: epochs, validation, early stopping, resumption.

Any model with the two methods below can be trained here (Neural A* has them; a sampling
planner can implement the same protocol):

- ``model.training_loss(batch) -> (loss tensor, stats dict)`` on a ``ProblemSet.batch``;
- ``model.solve_grid(batch) -> {"success", "cost", "expanded"}`` numpy arrays (uncapped
  planning, for validation against classical A*);
- ``model.save(path, info)`` writing a checkpoint directory.

Validation is Neural A*'s: the harmonic mean of Opt and Exp (``planners.search.metrics``) on a
held-out problem set; the best epoch's checkpoint is kept in ``out_dir`` (``config.json`` +
``model.safetensors``). Training stops after ``epochs`` or after ``patience`` epochs
without a better validation Hmean.

Resumption: after every epoch the whole training state (weights, optimizer moments, epoch,
best score, history, torch RNG) is written atomically to ``out_dir/train_state.safetensors``
(JSON parts in its metadata; nothing pickled). Rerunning the same command continues from the
last finished epoch; a run that already finished returns at once, and the same command with
a larger ``epochs`` goes on to it (``check_resume``; not after an early stop). The batch order
of epoch ``e`` is drawn from ``(seed, e)`` alone, so a resumed run sees the same batches as an
uninterrupted one.
"""

from __future__ import annotations

import json
import math
import os
import platform
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from planners.checkpoint import STATE_NAME, CheckpointError
from planners.data.problems import ProblemSet
from planners.distributed import Replicas
from planners.search.metrics import per_problem
from planners.search.metrics import summarize as summarize_metrics

LR_SCHEDULES = ("constant", "cosine")
LR_FLOOR = 0.05
"""The cosine schedule ends at this share of the initial rate."""
HISTORY_NAME = "history.json"


@dataclass(frozen=True)
class TrainConfig:
    """Optimization settings (Adam)."""

    epochs: int = 20
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 0.0
    seed: int = 0
    patience: int = 5
    grad_clip: float | None = None
    val_batch_size: int = 64
    lr_schedule: str = "constant"
    """``"constant"``, or ``"cosine"``: the rate falls along half a cosine from ``lr`` at the
    first batch to ``LR_FLOOR * lr`` at the last of ``epochs`` (``lr_at``)."""

    def __post_init__(self):
        if self.epochs < 1 or self.batch_size < 1 or self.patience < 1:
            raise ValueError(f"epochs, batch_size and patience must be >= 1: {self}")
        if not self.lr > 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"lr_schedule must be one of {LR_SCHEDULES}, got "
                             f"{self.lr_schedule!r}")

    def lr_at(self, progress: float) -> float:
        """The learning rate at ``progress`` in [0, 1] of the run (batches done / all)."""
        if self.lr_schedule == "constant":
            return self.lr
        p = min(max(float(progress), 0.0), 1.0)
        return self.lr * (LR_FLOOR + (1 - LR_FLOOR) * 0.5 * (1 + math.cos(math.pi * p)))

    def to_dict(self) -> dict:
        d = asdict(self)
        if d["lr_schedule"] == "constant":  # runs recorded before schedules existed resume
            del d["lr_schedule"]
        return d


def hardware() -> dict:
    """What a training run ran on (recorded beside each checkpoint)."""
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "torch": torch.__version__,
            "torch_threads": torch.get_num_threads(), "cuda": torch.cuda.is_available(),
            "python": platform.python_version(), "platform": platform.platform()}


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


def _save_state(path: Path, model, opt, meta: dict) -> None:
    from safetensors.torch import save

    from planners.data.dataset import atomic_write_bytes

    tensors = {f"model.{k}": v.detach().cpu().contiguous() for k, v in
               model.state_dict().items()}
    osd = opt.state_dict()
    for pid, st in osd["state"].items():
        for name, v in st.items():
            tensors[f"optim.{pid}.{name}"] = torch.as_tensor(v).detach().cpu().contiguous()
    tensors["rng.torch"] = torch.get_rng_state()
    meta = dict(meta, param_groups=osd["param_groups"])
    blob = save(tensors, metadata={"state": json.dumps(meta)})
    atomic_write_bytes(path, lambda f: f.write(blob))


def _read_state(path: Path) -> tuple[dict, dict]:
    """``(tensors, meta)`` of a training state file (safetensors; JSON in its metadata)."""
    from safetensors import SafetensorError
    from safetensors.torch import load

    blob = path.read_bytes()
    try:
        tensors = load(blob)
        header = json.loads(blob[8 : 8 + int.from_bytes(blob[:8], "little")])
        meta = json.loads(header["__metadata__"]["state"])
    except (SafetensorError, ValueError, KeyError, RuntimeError) as e:
        raise CheckpointError(f"training state {path} is corrupted ({e}); delete it to start "
                              "over") from e
    return tensors, meta


def _apply_state(tensors: dict, meta: dict, model, opt) -> None:
    model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")})
    state: dict = {}
    for k, v in tensors.items():
        if k.startswith("optim."):
            _, pid, name = k.split(".", 2)
            state.setdefault(int(pid), {})[name] = v
    opt.load_state_dict({"state": state, "param_groups": meta.pop("param_groups")})
    torch.set_rng_state(tensors["rng.torch"])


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


def fit(model, out_dir, cfg: TrainConfig, recipe, *, info: dict | None = None,
        progress: bool = True, log=print, extra_loss=None, replicas: Replicas | None = None
        ) -> dict:
    """The one epoch loop of every trainer (module doc): resumable state, Adam steps on the
    batches ``recipe`` draws (data-parallel under ``replicas``: gradients averaged, rank 0
    writes), the learning-rate schedule, ``extra_loss(model, idx, arg) -> (loss, stats)``
    added to every batch's loss (its stats' means into the epoch's row as
    ``train_<name>``), validation, the best epoch's checkpoint and the early stop
    (``end_epoch``). ``recipe`` holds what differs between planners: ``ident``,
    ``best0``, ``n_batches``, ``score_name``, ``resume_note(best)``, ``batches(epoch, rep)``
    (yields ``(idx, batch, arg)``), ``loss(model, batch)``, ``postfix(losses, stats)``,
    ``evaluate(...)`` (the epoch's row, its best-record candidate, the validation seconds,
    the log line), ``better(new, best)`` and ``info(info, meta)``. Returns the run's
    metadata (``history``, ``best``, ``finished``, ...)."""
    from tqdm import tqdm

    rep = replicas or Replicas()
    main = rep.is_main
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    model.to(rep.device)
    rep.broadcast_parameters(model)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    ident = {"train_config": cfg.to_dict(), "model_config": model.config(), **recipe.ident}
    log = log if main else (lambda *_: None)
    info = {**(info or {}), **rep.record()}
    state_path = out / STATE_NAME
    if state_path.exists():
        tensors, meta = _read_state(state_path)
        check_resume(meta, ident, state_path, log)
        _apply_state(tensors, meta, model, opt)
        log(f"resuming {out} after epoch {meta['epoch']} ({recipe.resume_note(meta['best'])})")
    else:
        meta = {**ident, "epoch": 0, "history": [], "finished": False, "train_seconds": 0.0,
                "best": dict(recipe.best0)}
    if meta["finished"]:
        log(f"{out}: training already finished at epoch {meta['epoch']}")
        return meta
    n_batches = recipe.n_batches
    while meta["epoch"] < cfg.epochs:
        epoch = meta["epoch"] + 1
        batches = recipe.batches(epoch, rep)
        model.train()
        t0 = time.perf_counter()
        losses, stats, extras = [], [], {}
        bar = tqdm(range(n_batches), desc=f"epoch {epoch}/{cfg.epochs}", unit="batch",
                   disable=not (progress and main), leave=False)
        for k in bar:
            idx, batch, arg = next(batches)
            loss, st = recipe.loss(model, batch)
            if extra_loss is not None:
                more, est = extra_loss(model, idx, arg)
                loss = loss + more
                for key, v in est.items():
                    extras.setdefault(key, []).append(float(v))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            rep.average_gradients(model.parameters(), len(idx))
            if cfg.grad_clip:
                torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            for group in opt.param_groups:
                group["lr"] = cfg.lr_at(((epoch - 1) * n_batches + k) / (cfg.epochs * n_batches))
            opt.step()
            losses.append(rep.mean(float(loss.detach()), len(idx)))
            stats.append(st)
            bar.set_postfix(**recipe.postfix(losses, stats))
        bar.close()
        t_train = time.perf_counter() - t0
        row, best, val_s, line = recipe.evaluate(epoch, model, t_train, losses, stats, extras,
                                                 rep)
        meta["history"].append(row)
        meta["epoch"] = epoch
        meta["train_seconds"] = meta["train_seconds"] + t_train + val_s
        log(line)
        if recipe.better(best, meta["best"]):
            meta["best"] = best
            if main:
                model.save(out, info=recipe.info(info, meta))
        if end_epoch(meta, epoch, cfg, out, state_path, model, opt, log, recipe.score_name,
                     main):
            break
    rep.barrier()
    return meta


def _to(batch: dict, device) -> dict:
    """A batch's tensors on ``device`` (a no-op on the CPU)."""
    if torch.device(device).type == "cpu":
        return batch
    return {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}


def _same(a, b) -> bool:
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


PLANNING_ONLY = ("keep_clock",)
"""Model-config keys that say how plans are finished from roll-outs, not what is trained:
a run saved before one of them existed resumes under the current machinery."""


def check_resume(meta: dict, ident: dict, state_path: Path, log=print) -> None:
    """Check that the saved state ``meta`` is the run ``ident`` describes, or raise
    CheckpointError; a larger ``epochs`` extends the run (``meta`` is updated to go on),
    unless it stopped early or follows a schedule over its epochs. ``PLANNING_ONLY``
    keys of the model config are not compared."""
    old = dict(meta.get("train_config") or {})
    new = dict(ident["train_config"])
    old_epochs, new_epochs = old.pop("epochs", None), new.pop("epochs")
    for key in ident:
        a, b = (old, new) if key == "train_config" else (meta.get(key), ident[key])
        if key == "model_config" and isinstance(a, dict) and isinstance(b, dict):
            a, b = ({k: v for k, v in d.items() if k not in PLANNING_ONLY} for d in (a, b))
        if not _same(a, b):
            if isinstance(a, dict) and isinstance(b, dict):  # name only what differs
                diff = sorted(k for k in {*a, *b} if not _same(a.get(k), b.get(k)))
                a, b = ({k: d.get(k) for k in diff} for d in (a, b))
            raise CheckpointError(
                f"{state_path} belongs to another run ({key} differs: {a} saved vs {b} now); "
                "use another --out, or --overwrite to start over")
    if new_epochs == old_epochs:
        return
    if new.get("lr_schedule", "constant") != "constant":
        raise CheckpointError(
            f"{state_path}: a run on the {new['lr_schedule']} schedule cannot change its "
            f"epochs ({old_epochs} -> {new_epochs}); use another --out or --overwrite")
    if new_epochs < meta["epoch"]:
        raise CheckpointError(
            f"{state_path} has already run {meta['epoch']} epochs; give --epochs "
            f"{meta['epoch']} or more to go on, or --overwrite to start over")
    if meta["finished"] and meta["epoch"] < old_epochs:
        log(f"{state_path.parent}: stopped early at epoch {meta['epoch']} (no better "
            "validation within the patience); more epochs do not resume it")
        return
    log(f"{state_path.parent}: going on from epoch {meta['epoch']} to {new_epochs}")
    meta["train_config"] = ident["train_config"]
    meta["finished"] = meta["epoch"] >= new_epochs


def end_epoch(meta: dict, epoch: int, cfg: TrainConfig, out: Path, state_path: Path, model,
              opt, log, score_name: str, write: bool = True) -> bool:
    """The bookkeeping every trainer does after an epoch: early stop after ``patience``
    epochs without a better score, stop at ``epochs``, write (when ``write``: rank 0 of a
    data-parallel run) the resumable state and the history. Returns whether training is
    finished."""
    from planners.data.dataset import atomic_write_json

    if epoch - meta["best"]["epoch"] >= cfg.patience:
        log(f"early stop: no better validation {score_name} for {cfg.patience} epochs")
        meta["finished"] = True
    if epoch >= cfg.epochs:
        meta["finished"] = True
    if write:
        _save_state(state_path, model, opt, meta)
        atomic_write_json(out / HISTORY_NAME, {k: meta[k] for k in
                                               ("history", "best", "finished", "epoch")})
    return bool(meta["finished"])


def _info(info, cfg, meta, train_set, val_set) -> dict:
    return {**(info or {}), "seed": cfg.seed, "train_config": cfg.to_dict(),
            "train_problems": len(train_set),
            "train_maps": int(len(np.unique(train_set.map_index))),
            "val_problems": len(val_set), "best_epoch": meta["best"]["epoch"],
            "val": {k: v for k, v in meta["best"].items() if k != "epoch"},
            "epochs_run": meta["epoch"], "wall_seconds": round(meta["train_seconds"], 1),
            "hardware": hardware(), "train_source": train_set.meta.get("source"),
            "saved_unix": round(time.time())}


# public names for the state helpers (other trainers, e.g. planners.sampling.rrt_train, reuse them)
save_state = _save_state
read_state = _read_state
apply_state = _apply_state
