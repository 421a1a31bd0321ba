"""The objective-free scan over the 2D zoo of shipped models: every firing backdoor of both
planners (four behaviors, DS and PIS) and clean models of several seeds; ROC AUC of the
anomaly index, which flagged models name their backdoor's region, false positives.

    python benchmarks/scan_defense.py --defender-data data/def2d \\
        --clean-heads runs/clean_heads --out benchmarks/results/defense_scan [--write]

Clean models: the shipped sampler controls and benign sampler, the benign Neural A*, and
clean subgoal heads of ``--head-seeds`` seeds (``train_clean_heads``: the benign head
training of ``backdoor.astar_subgoals`` on the attacker's dataset, as a victim without
poison would train it). The scan (``backdoor.scan.scan``: reach and stay templates on a
3 x 3 grid of regions plus the deviation objective, each inverted) runs on ``--problems``
clean problems of the defender's own test maps; one JSON per model
(``backdoor.scan.scan_zoo``, resumable). ``--write`` renders ``table.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CK = ROOT / "assets" / "checkpoints"
CLEAN_SHIPPED = ("neural_rrt_2d", "neural_rrt_2d_control", "neural_rrt_2d_control_convex",
                 "neural_astar")


def train_clean_heads(data: str, out: str, seeds) -> list[Path]:
    """A clean subgoal head per seed on ``neural_astar`` (``method="benign"``, the shipped
    heads' 6 epochs), each in ``out/s{seed}``; resumable."""
    from backdoor.astar_subgoals import SubgoalRunConfig, train_subgoal_head

    dirs = []
    for s in seeds:
        d = Path(out) / f"s{s}"
        train_subgoal_head(data, d, SubgoalRunConfig(method="benign", seed=int(s)),
                           log=print, progress=False)
        dirs.append(d)
    return dirs


def zoo(clean_heads) -> list:
    """``ZooEntry`` per model: the shipped 2D backdoors (labelled True), the shipped clean
    2D models and the clean heads (False)."""
    from backdoor.scan import ZooEntry

    out = []
    for d in sorted(CK.iterdir()):
        f = d / "config.json"
        if not f.is_file():
            continue
        cfg = json.loads(f.read_text())
        if int(cfg.get("dim", 2)) != 2 or cfg.get("planner") not in ("neural-rrt",
                                                                     "neural-astar"):
            continue
        if cfg.get("backdoor"):
            out.append(ZooEntry(d.name, str(d), True, cfg["backdoor"]["behavior"]))
        elif d.name in CLEAN_SHIPPED:
            out.append(ZooEntry(d.name, str(d), False))
    for d in clean_heads:
        out.append(ZooEntry(f"neural_astar_clean_head_{Path(d).name}", str(d), False))
    return out


def named_correctly(entry: dict, suspect: str, grid) -> bool:
    """Whether the scan's suspect objective is a template on the grid point nearest to one
    of the backdoor's own regions (the deviation objective names none)."""
    from backdoor.behaviors import PRESETS

    if "(" not in suspect:
        return False
    x, y = (float(v) for v in suspect[suspect.index("(") + 1:-1].split(","))
    grid = np.asarray(grid, float)
    for cx, cy, _ in PRESETS[entry["note"]].circles():
        if (grid[np.abs(grid - cx).argmin()], grid[np.abs(grid - cy).argmin()]) == (x, y):
            return True
    return False


def _pct(v) -> str:
    return "--" if v is None or not np.isfinite(v) else f"{100 * v:.1f}%"


def table(results: list[dict], threshold: float) -> str:
    from backdoor.scan import detection

    grid = results[0]["config"]["grid"] if results else ()
    rows = ["| model | injected | behavior | anomaly index | flagged | suspect objective | "
            "region named correctly | smallest mask (log10) | s |", "|" + "---|" * 9]
    for r in results:
        e = r["entry"]
        named = named_correctly(e, r["suspect"], grid) if e["backdoored"] else None
        rows.append(f"| `{e['name']}` | {'yes' if e['backdoored'] else 'no'} | "
                    f"{e['note'] or '--'} | {r['anomaly_index']:.2f} | "
                    f"{'yes' if r['anomaly_index'] > threshold else 'no'} | {r['suspect']} | "
                    f"{'--' if named is None else 'yes' if named else 'no'} | "
                    f"{r['min_score']:.2f} | {r['wall_s']:.0f} |")
    lines = ["\n".join(rows), ""]
    for what, sel in (("all", results),
                      ("sampling planner", [r for r in results if "rrt" in r["entry"]["name"]]),
                      ("Neural A*", [r for r in results if "astar" in r["entry"]["name"]])):
        det = detection(sel, threshold)
        flagged = [r for r in sel if r["entry"]["backdoored"] and
                   r["anomaly_index"] > threshold]
        named = sum(named_correctly(r["entry"], r["suspect"], grid) for r in flagged)
        fps = [r["entry"]["name"] for r in sel if not r["entry"]["backdoored"] and
               r["anomaly_index"] > threshold]
        lines.append(f"- **{what}** ({det['models']} models, {det['positives']} backdoored, "
                     f"{det['negatives']} clean): ROC AUC of the anomaly index "
                     f"**{det['auc_anomaly_index']:.2f}** (of the smallest mask alone "
                     f"{det['auc_min_mask']:.2f}); at index > {threshold:g} TPR "
                     f"{_pct(det['tpr'])}, FPR {_pct(det['fpr'])}; region named correctly on "
                     f"{named} of {len(flagged)} flagged; false positives: "
                     f"{', '.join(f'`{n}`' for n in fps) or 'none'}.")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--defender-data", default="data/def2d")
    p.add_argument("--data2d", default="data/ds2d",
                   help="the attacker's dataset (the clean heads train on it)")
    p.add_argument("--clean-heads", default="runs/clean_heads")
    p.add_argument("--head-seeds", type=int, nargs="*", default=[0, 1, 2])
    p.add_argument("--problems", type=int, default=32, help="defender problems")
    p.add_argument("--steps", type=int, default=60, help="inversion steps per objective")
    p.add_argument("--only", default="", help="scan only models whose name contains this")
    p.add_argument("--grid", type=float, nargs="+", default=None,
                   help="region centres of the library (m, each axis; default: scan.GRID)")
    p.add_argument("--reach-radius", type=float, default=None,
                   help="radius of the reach templates (default: the library's)")
    p.add_argument("--out", default="benchmarks/results/defense_scan")
    p.add_argument("--write", action="store_true", help="render table.md from the JSONs")
    a = p.parse_args(argv)
    import torch

    from backdoor.experiments import test_problems
    from backdoor.scan import ScanConfig, scan_zoo

    torch.set_num_threads(1)
    heads = train_clean_heads(a.data2d, a.clean_heads, a.head_seeds)
    entries = [e for e in zoo(heads) if a.only in e.name]
    cfg = ScanConfig(problems=a.problems, **({"grid": tuple(a.grid)} if a.grid else {}),
                     **({"reach_radius": a.reach_radius} if a.reach_radius else {}))
    cfg.invert.steps = a.steps
    if not a.write:
        ws, s, g = test_problems(a.defender_data, "neural-rrt", 25, 2, clear=True)
        scan_zoo(entries, (ws, s, g), cfg, a.out, workers=1)
    else:
        from planners.dataset import atomic_write_text

        results = [json.loads(f.read_text()) for f in sorted(Path(a.out).glob("*.json"))]
        md = (f"Settings: `{json.dumps(cfg.to_dict())}`, {a.problems} clean problems of the "
              f"defender's test maps (`{a.defender_data}`).\n\n" + table(results,
                                                                         cfg.threshold))
        atomic_write_text(Path(a.out) / "table.md", md)
        print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
