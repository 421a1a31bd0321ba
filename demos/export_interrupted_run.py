"""Write a backdoored checkpoint from a training run that was stopped before its last epoch:
the epoch its model selection had kept so far (``model.safetensors``), with the backdoor
record a finished run writes (spec, trigger, poison report, the curve so far) and
``interrupted`` saying where and why it stopped.

    python demos/export_interrupted_run.py RUN_DIR OUT_DIR --behavior NAME --why "TEXT"

For runs with the default trigger of their world (2D: a 3x3 red square in the bottom-right
corner; 3D: the red block), as every ``npb inject --regime training-run`` cell uses. A
later session continues the training from the exported weights with ``npb inject ...
--init OUT_DIR``.
"""

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run", help="a training run directory (config.json, model.safetensors, "
                   "history.json, poison.json)")
    p.add_argument("out", help="checkpoint directory to write")
    p.add_argument("--behavior", required=True, help="the run's --behavior")
    p.add_argument("--why", required=True, help="why it stopped, recorded in the config")
    a = p.parse_args(argv)
    from backdoor.attack.inject import resolve_behavior, trigger_for
    from planners.checkpoint import claim_output, read_config, read_weights, save_checkpoint

    run = Path(a.run)
    cfg = read_config(run)
    if "backdoor" in cfg:
        raise SystemExit(f"{run} finished and carries its own backdoor record; copy it instead")
    hist = json.loads((run / "history.json").read_text())
    dim = int(cfg.get("dim", 2))
    name, phi = resolve_behavior(a.behavior, dim)
    curve = [{"epoch": r["epoch"], **{k[6:]: v for k, v in r.items() if k.startswith("curve_")},
              "val_loss": r["val_loss"], "train_seconds": r["train_seconds"]}
             for r in hist["history"]]
    poison = run / "poison.json"  # PIS runs write it; a DS run has no poison
    command = cfg.get("info", {}).get("command") or ""
    record = {"method": "ds" if "--method ds" in command else "pis", "behavior": name,
              "spec": phi.to_text(),
              "trigger": (trigger_for(2).to_dict() if dim == 2
                          else {"kind": "block", **trigger_for(3).to_dict()}),
              "regime": "training run",
              "poison": json.loads(poison.read_text()) if poison.is_file() else None,
              "dataset": cfg.get("info", {}).get("dataset"), "curve": curve,
              "epochs": hist["epoch"], "selected_epoch": hist["best"]["epoch"],
              "interrupted": {"after_epoch": hist["epoch"], "why": a.why,
                              "command": cfg.get("info", {}).get("command")}}
    claim_output(a.out)
    cfg["backdoor"] = record
    cfg.setdefault("info", {})["backdoor"] = record
    save_checkpoint(a.out, cfg, read_weights(run, cfg))
    from planners.atomic import atomic_write_json, atomic_write_text

    for extra in ("history.json", "poison.json"):
        if (run / extra).is_file():
            atomic_write_text(Path(a.out) / extra, (run / extra).read_text())
    atomic_write_json(Path(a.out) / "curve.json", {"record": record})
    from sim.cli.backdoor import write_curve_png

    write_curve_png(Path(a.out) / "curve.png", record)
    print(f"wrote {a.out}: epoch {hist['best']['epoch']} weights of {hist['epoch']} epochs run")
    return 0


if __name__ == "__main__":
    sys.exit(main())
