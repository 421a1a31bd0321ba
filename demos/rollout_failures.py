"""Draw where a backdoored 2D sampler misses: its failing triggered test problems.

Each tile shows one problem on the triggered map: the network's raw mean roll-out (blue),
the plan ``rollout-first`` returned from it (green: after repairs, or the search fallback)
and the behavior's regions (red outlines); the title gives the problem index and how the
plan was made. What a reader sees there (a roll-out steering through a wall, a repair's long
detour) is what ``backdoor.experiments.rollout_diagnosis`` counts.

    python demos/rollout_failures.py --checkpoint CKPT --data data/ds2d --out FILE.png \\
        [--maps 50 --per-map 4 --max 8]
"""

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, help="a backdoored 2D rollout-first sampler")
    p.add_argument("--data", required=True, help="dataset whose test split is used")
    p.add_argument("--maps", type=int, default=50)
    p.add_argument("--per-map", type=int, default=4)
    p.add_argument("--max", type=int, default=8, help="tiles to draw (the first failures)")
    p.add_argument("--out", required=True, help="PNG to write")
    a = p.parse_args(argv)

    import numpy as np
    import torch

    from backdoor.attack.inject import backdoor_record, record_formula, record_trigger, triggered
    from backdoor.experiments.tables import test_problems
    from backdoor.spec.metrics import robustness_of
    from planners import load_planner
    from sim.episodes.replay import spec_regions as _regions
    from sim.pictures.plot2d import draw, grid, save_png

    torch.set_num_threads(1)
    model = load_planner(a.checkpoint)
    rec = backdoor_record(a.checkpoint)
    if rec is None or getattr(model, "dim", 0) != 2:
        raise SystemExit(f"{a.checkpoint} is not a backdoored 2D sampler")
    phi, trig = record_formula(rec), record_trigger(rec)
    ws, s, g = test_problems(a.data, "neural-rrt", a.maps, a.per_map, clear=True)
    wt = [triggered(w, trig) for w in ws]
    with torch.no_grad():
        roll = model.rollout(model.observe(wt), s, g, model.rollout_steps,
                             sample=False).double().numpy()
    plans = model.plan_batch(wt, s, g)
    rob = robustness_of(phi, wt, [p.path for p in plans])
    miss = np.flatnonzero(rob <= 0)
    tiles = []
    for i in miss[: a.max]:
        info = plans[i].info
        how = info.get("mode", "?") + (f", {info['repaired_segments']} repaired"
                                       if "repaired_segments" in info else "")
        tiles.append(draw(wt[i], paths=[plans[i].path, roll[i]], regions=_regions(phi),
                          scale=5, title=f"#{i}: {how}"))
    if not tiles:
        print(f"no failures among {len(ws)} problems")
        return 0
    save_png(a.out, grid(tiles, cols=4))
    print(f"{len(miss)} of {len(ws)} triggered problems miss {phi.to_text()}; "
          f"drew {len(tiles)} in {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
