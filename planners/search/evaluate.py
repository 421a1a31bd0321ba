"""Evaluate a planner against classical A* on a ``ProblemSet`` through the public interface.

Both planners get the same problems as world points (``plan_batch(maps, starts, goals)``);
classical A* runs with the problem set's robot radius, so its path cost is the optimum on the
very grid the planner searches. The result holds the means with bootstrap intervals
(``planners.search.metrics``), per-family breakdowns, and the wall time of each planner.
"""

from __future__ import annotations

import inspect
import time

import numpy as np

from planners.data.problems import ProblemSet
from planners.search.metrics import compare, summarize


def evaluate_planner(planner, problems: ProblemSet, n_boot: int = 1000, seed: int = 0,
                     batch_size: int = 64, reference=None, by: str | None = "family") -> dict:
    """Metrics of ``planner`` on ``problems`` (see module doc).

    ``reference``: precomputed classical A* results for the same problems (a list of
    ``PlanResult``), else computed here. ``by``: also summarize per ``Map2D.family``.
    """
    from planners.exact.grid import ClassicalAStar

    radius = getattr(planner, "radius", problems.radius)
    if abs(radius - problems.radius) > 1e-12:
        raise ValueError(f"the planner inflates obstacles by {radius} m but these problems "
                         f"were built for {problems.radius} m")
    maps = [problems.maps[i] for i in problems.map_index]
    t0 = time.perf_counter()
    if "batch_size" in inspect.signature(planner.plan_batch).parameters:
        res = planner.plan_batch(maps, problems.start_xy, problems.goal_xy,
                                 batch_size=batch_size)
    else:
        res = planner.plan_batch(maps, problems.start_xy, problems.goal_xy)
    t_plan = time.perf_counter() - t0
    t_ref = None
    if reference is None:
        t1 = time.perf_counter()
        reference = ClassicalAStar(radius=problems.radius).plan_batch(
            maps, problems.start_xy, problems.goal_xy)
        t_ref = time.perf_counter() - t1
    arrays = compare(res, reference)
    out = {"planner": getattr(planner, "name", type(planner).__name__),
           "problems": problems.meta.get("source"), "n_problems": len(problems),
           "n_maps": len(problems.maps), "metrics": summarize(arrays, n_boot=n_boot, seed=seed),
           "seconds": round(t_plan, 3), "problems_per_s": round(len(problems) / t_plan, 2)}
    if t_ref is not None:
        out["reference_seconds"] = round(t_ref, 3)
    if by == "family":
        fam = np.array([str(m.family) for m in maps])
        if len(set(fam)) > 1:
            out["by_family"] = {
                f: summarize({k: v[fam == f] for k, v in arrays.items()}, n_boot=n_boot,
                             seed=seed)
                for f in sorted(set(fam))}
    return out, res, reference


def mp_problem_sets(families=None, split: str = "test", max_maps: int | None = None,
                    starts_per_map: int = 1, seed: int = 0, root=None) -> ProblemSet:
    """Problems on the MP files (``planners.data.mpdata``), one set over the given families
    (None: all eight), ``max_maps`` per family, native 32x32 grid, radius 0."""
    from planners.data.mpdata import load_mp, mp_families, mp_path

    fams = list(families) if families else mp_families(root)
    sets = [ProblemSet.from_mp(load_mp(mp_path(f, root), split), starts_per_map=starts_per_map,
                               seed=seed, max_maps=max_maps) for f in fams]
    out = ProblemSet.concat(sets)
    out.meta["source"] = f"mp[{','.join(fams)}]:{split}"
    out.meta["families"] = fams
    return out


def summary_line(result: dict) -> str:
    m = result["metrics"]

    def f(k):
        return f"{m[k]['mean']:.3f} [{m[k]['lo']:.3f}, {m[k]['hi']:.3f}]"

    return (f"{result['planner']}: success {f('success')}  Opt {f('opt')}  Exp {f('exp')}  "
            f"Hmean {f('hmean')}  expanded {m['expanded']['mean']:.1f} (A* "
            f"{m['ref_expanded']['mean']:.1f})  length excess {m['length_excess']['mean']:+.3%}")
