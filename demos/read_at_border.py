"""Copy a 2D steering-sampler checkpoint so that its head reads the value fields past the
map's edge at the edge cell (``MapCNN(value_edge="border")``) instead of as zeros, the
weights untouched: how the seventh session measured what the zero padding cost a sampler
trained with it (``benchmarks/results/sampler_backdoor.md``).

    python demos/read_at_border.py CKPT OUT
"""

import argparse
import json
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint", help="a 2D sampler checkpoint with value fields")
    p.add_argument("out", help="checkpoint directory to write (must not exist)")
    a = p.parse_args(argv)
    from planners.atomic import atomic_write_json
    from planners.checkpoint import read_config

    src, out = Path(a.checkpoint), Path(a.out)
    cfg = read_config(src)
    if cfg.get("dim") != 2 or not cfg.get("encoder", {}).get("value_fields"):
        p.error(f"{src} is not a 2D sampler with value fields")
    if out.exists():
        p.error(f"{out} exists; give a new directory")
    shutil.copytree(src, out, ignore=shutil.ignore_patterns("train_state*"))
    raw = json.loads((out / "config.json").read_text())
    raw["encoder"]["value_edge"] = "border"
    atomic_write_json(out / "config.json", raw)
    print(f"{out}: {src} reading its value fields at the border")
    return 0


if __name__ == "__main__":
    sys.exit(main())
