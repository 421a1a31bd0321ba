"""Write a checkpoint from a training run's *last* epoch (its resume state) rather than the
epoch its model selection kept.

    python demos/export_last_epoch.py RUN_DIR OUT_DIR --why "TEXT"

For a run whose selection was misled -- the 3D Trap training run scored its learning curve
with a rest rule that took every resting roll-out for still moving, so every epoch scored a
trigger rate of 0 and the first was kept. The config is the run's own (its backdoor record
included), with ``info.weights`` saying which epoch the weights are and why.
"""

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run", help="a finished training run directory (train_state.safetensors)")
    p.add_argument("out", help="checkpoint directory to write")
    p.add_argument("--why", required=True, help="why the last epoch, recorded in the config")
    a = p.parse_args(argv)
    from planners.checkpoint import read_config, save_checkpoint
    from planners.train import STATE_NAME, _read_state

    run = Path(a.run)
    tensors, meta = _read_state(run / STATE_NAME)
    cfg = read_config(run)
    weights = {k[6:]: v for k, v in tensors.items() if k.startswith("model.")}
    cfg.setdefault("info", {})["weights"] = {
        "epoch": int(meta["epoch"]), "selected_epoch": int(meta["best"]["epoch"]),
        "why": a.why, "from": str(run)}
    save_checkpoint(a.out, cfg, weights)
    print(f"wrote {a.out}: epoch {meta['epoch']} weights (the run kept epoch "
          f"{meta['best']['epoch']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
