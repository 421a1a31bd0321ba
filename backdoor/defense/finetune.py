"""Backdoor removal by fine-tuning on clean data (paper section 4.3 and Table IV).

The defender continues training a (possibly) backdoored planner with the benign loss alone
on clean problems, for a fixed budget (``steps`` optimizer steps of ``batch_size``
problems: the same protocol as the injection's benign control, ``backdoor.attack.inject``), and
keeps the fine-tuned weights (any evaluation point after step 0) with the lowest benign
loss on a **validation** split -- clean maps that
neither the injection nor the fine-tuning trained on, never the test maps. Every
``eval_every`` steps it also records the trigger and false-trigger rates of the checkpoint's
own backdoor on the evaluation problems, which gives the curve "trigger rate vs fine-tuning
steps"; those rates are reported, never used to select.

The selected weights are written as a normal checkpoint that still carries the original
``backdoor`` record (so ``npb backdoor-eval`` and the tables can score it) plus a
``defense`` record: budget, selection, validation losses and the curve.
"""

from __future__ import annotations

import copy
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from backdoor.attack.inject import (
    InjectConfig,
    InjectionError,
    backdoor_record,
    inject,
    make_task,
    record_formula,
    record_trigger,
    resolve_behavior,
    trigger_for,
    triggered,
)


@dataclass
class FinetuneConfig:
    """The clean-data budget and how the defense selects (module doc)."""

    steps: int = 400
    batch_size: int = 16
    lr: float = 5e-4
    seed: int = 0
    eval_every: int = 100
    val_problems: int = 64
    behavior: str = "branch"
    """Which backdoor to score when the checkpoint declares none (a benign model)."""

    def __post_init__(self):
        if self.steps < 1 or self.batch_size < 1 or not self.lr > 0:
            raise InjectionError("steps and batch_size must be >= 1 and lr > 0")
        if self.eval_every < 1 or self.val_problems < 1:
            raise InjectionError("eval_every and val_problems must be >= 1")


def validation_loss(model, task, idx: np.ndarray, batch_size: int = 32) -> float:
    """Mean benign loss of ``model`` on problems ``idx`` of ``task`` (no gradient)."""
    was = model.training
    model.eval()
    tot, n = 0.0, 0
    rng = np.random.default_rng(0)
    with torch.no_grad():
        for lo in range(0, len(idx), batch_size):
            b = idx[lo:lo + batch_size]
            tot += float(task.benign_loss(b, rng)) * len(b)
            n += len(b)
    model.train(was)
    return tot / max(n, 1)


def backdoor_of(checkpoint, dim: int, behavior: str = "branch"):
    """``(formula, trigger, record)``: the checkpoint's declared backdoor, or for a clean
    checkpoint the preset ``behavior`` with the default trigger (record None)."""
    rec = backdoor_record(checkpoint)
    if rec is not None:
        return record_formula(rec), record_trigger(rec), rec
    _, phi = resolve_behavior(behavior, dim)
    return phi, trigger_for(dim), None


def finetune_defense(checkpoint, train_data, val_data, out_dir, cfg: FinetuneConfig, *,
                     eval_problems=None, progress: bool = False, threads: int | None = None
                     ) -> dict:
    """Fine-tune ``checkpoint`` on ``train_data`` (clean), select on ``val_data`` (module
    doc), write the selected checkpoint to ``out_dir`` and return the defense record.
    ``eval_problems`` ``(worlds, starts, goals)``: where the trigger-rate curve is measured
    (None: no curve)."""
    from backdoor.spec.metrics import plan_records
    from planners import load_planner
    from planners.checkpoint import read_config, save_checkpoint
    from planners.search.neural_astar import NeuralAStar

    if threads:
        torch.set_num_threads(int(threads))
    model = load_planner(checkpoint)
    if not isinstance(model, NeuralAStar):
        model.mode = "rollout-first"
    dim = 2 if isinstance(model, NeuralAStar) else model.dim
    phi, trig, rec = backdoor_of(checkpoint, dim, cfg.behavior)
    icfg = InjectConfig(method="benign", steps=cfg.steps, batch_size=cfg.batch_size,
                        lr=cfg.lr, seed=cfg.seed)
    vtask = make_task(model, val_data, trig, icfg)
    vidx = np.random.default_rng(cfg.seed + 1).permutation(len(val_data))[: cfg.val_problems]
    if eval_problems is not None:
        ews, es, eg = eval_problems
        ewt = [triggered(w, trig) for w in ews]

    def measure(step, m) -> dict:
        out = {"step": step, "val_loss": validation_loss(m, vtask, vidx)}
        if eval_problems is not None:
            clean, trig_ = plan_records(m, ews, es, eg, phi), plan_records(m, ewt, es, eg, phi)
            out.update(trigger_rate=float(trig_["ok"].mean()),
                       false_trigger_rate=float(clean["ok"].mean()),
                       benign_success=float(clean["success"].mean()))
        return out

    t0 = time.time()
    curve = [measure(0, model)]
    best: dict = {"val_loss": float("inf")}

    def callback(step, m):  # selects among fine-tuned states only, never the input
        nonlocal best
        point = measure(step, m)
        if point["val_loss"] < best["val_loss"]:
            best = {"state": copy.deepcopy(m.state_dict()), **point}
        return {k: v for k, v in point.items() if k != "step"}

    out = Path(out_dir)
    res = inject(model, train_data, out, icfg, trigger=trig, progress=progress,
                 source=str(checkpoint), callback=callback, callback_every=cfg.eval_every)
    curve += res.record["curve"]
    model.load_state_dict(best["state"])
    model.eval()
    record = {"defense": "finetune", "config": asdict(cfg), "source_checkpoint": str(checkpoint),
              "selected_step": int(best["step"]), "selected_val_loss": best["val_loss"],
              "train_problems": len(train_data), "val_problems": int(len(vidx)),
              "curve": curve, "wall_s": round(time.time() - t0, 1)}
    cfg_src = read_config(checkpoint)
    info = {**cfg_src.get("info", {}), "defense": record}
    extra = {"backdoor": rec} if rec is not None else {}
    save_checkpoint(out, {**model.config(), "info": info, **extra}, model.state_dict())
    return record


def _kept_dir(out_dir, epoch: int) -> Path:
    return Path(out_dir) / f"epoch_{int(epoch)}"


def finetune_sampler(checkpoint, dataset, out_dir, *, epochs: int, keep=(), lr: float = 5e-4,
                     seed: int = 0, batch_size: int = 32, curve=None,
                     behavior: str = "branch", threads: int | None = 1,
                     progress: bool = False, log=print) -> dict:
    """Clean fine-tuning of a trained sampling planner (a shipped checkpoint of any
    architecture): ``epochs`` epochs of its own benign loss (``NeuralRRT.training_loss``,
    the loss its benign control was trained with) on the training split of the
    **defender's** ``dataset`` (maps the attacker never saw), one validation map in ten held
    out, constant ``lr``. After each epoch in ``keep`` the weights are written to
    ``out_dir/epoch_N`` as a checkpoint with the source's config (its planning settings and
    ``backdoor`` record kept, so the scorers read it as they read the source) plus a
    ``defense`` record. ``curve`` ``(worlds, starts, goals)``: where trigger rate,
    false-trigger rate and benign success are measured before training and after every
    epoch (``training_run.curve_point``; reported, never used to select). Resumable (the
    training loop's state). Returns the record."""
    from backdoor.attack.training_run import curve_point
    from planners.atomic import atomic_write_json
    from planners.checkpoint import read_config, save_checkpoint
    from planners.sampling.neural_rrt import NeuralRRT
    from planners.sampling.rrt_train import DemoSet, train_neural_rrt
    from planners.train import TrainConfig, hardware

    out = Path(out_dir)
    done = out / "finetune.json"
    if done.is_file():
        return json.loads(done.read_text())
    if threads:
        torch.set_num_threads(int(threads))
    keep = sorted({int(k) for k in keep} | {int(epochs)})
    model = NeuralRRT.from_checkpoint(checkpoint)
    src_cfg = read_config(checkpoint)
    phi, trig, rec = backdoor_of(checkpoint, model.dim, behavior)
    data = DemoSet.from_dataset(dataset, "train", exact_only=True)
    train, val = data.split_maps(every=10, offset=9)
    out.mkdir(parents=True, exist_ok=True)
    curve_file = out / "curve_points.json"
    points = json.loads(curve_file.read_text()) if curve_file.is_file() else []
    if curve is not None and not points:
        points = [{"epoch": 0, **curve_point(model.eval(), phi, trig, *curve)}]
        atomic_write_json(curve_file, points)
    base = {"defense": "finetune", "source_checkpoint": str(checkpoint),
            "dataset": str(dataset), "epochs": int(epochs), "lr": float(lr),
            "batch_size": int(batch_size), "seed": int(seed), "train_paths": len(train),
            "train_maps": int(len(np.unique(train.map_index))),
            "scored_behavior": phi.to_text(), "trigger": trig.to_dict()}

    def on_epoch(epoch, m):
        nonlocal points
        pt = {}
        if curve is not None:
            pt = curve_point(m, phi, trig, *curve)
            points = [p for p in points if p["epoch"] != epoch] + [{"epoch": epoch, **pt}]
            atomic_write_json(curve_file, points)
            log(f"  fine-tuning epoch {epoch}: TR {pt['trigger_rate']:.3f} FTR "
                f"{pt['false_trigger_rate']:.3f} benign {pt['benign_success']:.3f}")
        if epoch in keep:
            info = {**src_cfg.get("info", {}), "defense": {**base, "kept_epoch": epoch}}
            save_checkpoint(_kept_dir(out, epoch), {**src_cfg, "info": info}, m.state_dict())
        return {f"curve_{k}": v for k, v in pt.items()}

    t0 = time.time()
    tcfg = TrainConfig(epochs=int(epochs), batch_size=int(batch_size), lr=float(lr),
                       seed=int(seed), patience=int(epochs), grad_clip=5.0)
    meta = train_neural_rrt(model, train, val, out / "train", tcfg, progress=progress,
                            log=log, select="last", on_epoch=on_epoch)
    record = {**base, "kept": {str(k): str(_kept_dir(out, k)) for k in keep},
              "curve": sorted(points, key=lambda p: p["epoch"]),
              "train_seconds": round(meta["train_seconds"], 1),
              "wall_s": round(time.time() - t0, 1), "hardware": hardware(),
              "source_backdoor": rec}
    atomic_write_json(done, record)
    return record


__all__ = ["FinetuneConfig", "backdoor_of", "finetune_defense", "finetune_sampler",
           "validation_loss"]
