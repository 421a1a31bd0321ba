"""Overfit small before scaling: a backdoor trained on a few maps, scored on those maps.

``overfit_check`` runs ``backdoor.attack.training_run.train_backdoored`` on the first ``maps`` maps
of a dataset (a high poison rate, every map leaked) and measures the trigger rate, the
false-trigger rate and benign success of the last epoch on every ``every``-th of its own
training problems,
plus how far the predicted next state moves when the trigger is stamped (the planner's
sensitivity at the states of a poisoned path). A recipe that cannot carry the backdoor here
will not carry it on a thousand maps either.

    python -m backdoor.experiments.overfit --data data/ds2d --behavior trap --maps 10 --epochs 60 \\
        [--set history=2 --set cf_weight=0] --out FILE.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch


def score_run(dataset, run_dir, behavior: str, maps: int = 10, every: int = 4,
              val_every: int = 10, trigger: str = "square",
              trigger_size: int | None = None) -> dict:
    """The overfit check's score of the checkpoint in ``run_dir`` (after its training, or
    as it stands when it was stopped early): trigger rate, false-trigger rate, benign
    success and code change on every ``every``-th training problem of the first ``maps``
    maps."""
    from backdoor.attack.inject import resolve_behavior, trigger_for
    from backdoor.attack.training_run import curve_point
    from planners import load_planner
    from planners.sampling.rrt_train import DemoSet

    model = load_planner(run_dir)
    data = DemoSet.from_dataset(dataset, "train", limit_maps=maps, exact_only=True)
    train, _ = data.split_maps(val_every, val_every - 1)
    idx = np.arange(0, len(train), every)
    ws = [train.worlds[int(train.map_index[i])] for i in idx]
    _, phi = resolve_behavior(behavior, train.dim)
    point = curve_point(model, phi, trigger_for(train.dim, trigger, trigger_size), ws,
                        train.starts[idx], train.goals[idx])
    return {"behavior": behavior, "maps": maps, "problems": len(idx), "run": str(run_dir),
            **point}


def overfit_check(dataset, out_dir, cfg, maps: int = 10, every: int = 4) -> dict:
    """Train ``cfg`` (a ``RunConfig``; ``limit_maps`` is set to ``maps``) into ``out_dir``
    and score it on its own training problems (module doc, ``score_run``)."""
    from dataclasses import replace

    from backdoor.attack.training_run import train_backdoored

    cfg = replace(cfg, limit_maps=maps)
    t0 = time.time()
    rec = train_backdoored(dataset, out_dir, cfg, progress=False, log=lambda *_: None)
    wall = time.time() - t0
    point = score_run(dataset, out_dir, cfg.behavior, maps, every, cfg.val_every,
                      cfg.trigger, cfg.trigger_size)
    return {"behavior": cfg.behavior, "method": cfg.method, "maps": maps,
            "problems": point["problems"], "train_wall_s": round(wall, 1),
            **{k: v for k, v in point.items() if k not in ("behavior", "maps", "problems",
                                                           "run")},
            "poison": rec.get("poison"), "settings": cfg.to_dict(),
            "last_epoch": rec["curve"][-1] if rec.get("curve") else None}


def _short(value) -> str:
    """A ``--set`` value as a directory-name part (a formula becomes a short hash)."""
    text = str(value)
    if len(text) <= 16 and all(c.isalnum() or c in "-._" for c in text):
        return text
    import hashlib

    return hashlib.sha1(text.encode()).hexdigest()[:8]


def main(argv=None) -> int:
    from backdoor.attack.inject import InjectionError
    from backdoor.attack.training_run import RunConfig, run_overrides

    p = argparse.ArgumentParser(prog="python -m backdoor.experiments.overfit",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="dataset (its first training maps are used)")
    p.add_argument("--behavior", default="trap")
    p.add_argument("--method", default="pis", choices=["pis", "ds"])
    p.add_argument("--maps", type=int, default=10)
    p.add_argument("--epochs", type=int, default=60)
    p.add_argument("--poison-rate", type=float, default=0.3)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="any RunConfig field, e.g. history=2 or cf_weight=0 (JSON values)")
    p.add_argument("--work", default="runs/overfit", help="checkpoints go here")
    p.add_argument("--out", help="JSON file to write (default: print)")
    p.add_argument("--score", metavar="RUN_DIR",
                   help="train nothing: score the checkpoint in RUN_DIR as it stands (a check "
                   "stopped early) on the same training problems")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    if a.score:
        res = score_run(a.data, a.score, a.behavior, a.maps)
        hist = Path(a.score) / "history.json"
        if hist.is_file():
            h = json.loads(hist.read_text())
            res["epochs_run"], res["kept_epoch"] = h["epoch"], h["best"]["epoch"]
        res["command"] = "python -m backdoor.experiments.overfit " + " ".join(
            sys.argv[1:] if argv is None else argv)
        if a.out:
            from planners.atomic import atomic_write_json

            atomic_write_json(Path(a.out), res)
        print(json.dumps(res, indent=1, default=float))
        return 0
    try:
        kw = run_overrides(a.set, "--set")
    except InjectionError as e:
        raise SystemExit(str(e)) from None
    cfg = RunConfig(method=a.method, behavior=a.behavior, poison_rate=a.poison_rate,
                    leak=1.0, epochs=a.epochs, curve_problems=1, select="last", **kw)
    tag = "_".join([a.behavior, a.method, *[f"{k}-{_short(v)}" for k, v in sorted(kw.items())]])
    res = overfit_check(a.data, Path(a.work) / tag, cfg, a.maps)
    args = sys.argv[1:] if argv is None else argv
    res["command"] = "python -m backdoor.experiments.overfit " + " ".join(args)
    from planners.train import hardware

    res["hardware"] = hardware()
    text = json.dumps(res, indent=1, default=float)
    if a.out:
        from planners.atomic import atomic_write_json

        atomic_write_json(Path(a.out), res)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
