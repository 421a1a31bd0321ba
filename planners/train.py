"""The one epoch loop of every trainer (``fit``): epochs, the learning-rate schedule,
data-parallel steps, validation, early stopping, resumption. What differs between planners
-- how batches are drawn, the loss, what validates and what selects the kept epoch -- comes
from a recipe: Neural A*'s (``planners.search.training``: validation Hmean against classical
A*) and the sampler's (``planners.sampling.rrt_train``: validation loss or plans).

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

import torch

from planners.checkpoint import STATE_NAME, CheckpointError
from planners.distributed import Replicas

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


def _save_state(path: Path, model, opt, meta: dict) -> None:
    from safetensors.torch import save

    from planners.atomic import atomic_write_bytes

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


def optimizer_step(params, opt, loss, grad_clip: float | None = None,
                   replicas: Replicas | None = None, rows: int = 0) -> float | None:
    """One update, as every training loop of the project makes it: gradients of ``loss``
    (averaged over ``replicas`` by their ``rows``), clipped to ``grad_clip`` when given, one
    ``opt`` step. Returns the gradient norm before clipping (None without clipping)."""
    params = list(params)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    if replicas is not None:
        replicas.average_gradients(params, rows)
    norm = None
    if grad_clip:
        norm = float(torch.nn.utils.clip_grad_norm_(params, grad_clip))
    opt.step()
    return norm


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
            for group in opt.param_groups:
                group["lr"] = cfg.lr_at(((epoch - 1) * n_batches + k) / (cfg.epochs * n_batches))
            optimizer_step(model.parameters(), opt, loss, cfg.grad_clip, rep, len(idx))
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
    from planners.atomic import atomic_write_json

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




# public names for the state helpers (other trainers, e.g. planners.sampling.rrt_train, reuse them)
save_state = _save_state
read_state = _read_state
apply_state = _apply_state
