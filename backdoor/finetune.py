"""Backdoor removal by fine-tuning on clean data (paper section 4.3 and Table IV).

The defender continues training a (possibly) backdoored planner with the benign loss alone
on clean problems, for a fixed budget (``steps`` optimizer steps of ``batch_size``
problems: the same protocol as the injection's benign control, ``backdoor.inject``), and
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
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from backdoor.inject import (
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
    from backdoor.metrics import plan_records
    from planners import load_planner
    from planners.checkpoint import read_config, save_checkpoint
    from planners.neural_astar import NeuralAStar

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


__all__ = ["FinetuneConfig", "backdoor_of", "finetune_defense", "validation_loss"]
