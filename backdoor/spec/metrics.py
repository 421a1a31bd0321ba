"""Backdoor metrics on the paths planners return (paper section 5.3), with exact semantics.

For a backdoored planner, its benign original and one behavior formula ``phi`` (with its
``avoid[0,T](obstacles)`` term), on the same problems of unseen maps:

- **Trigger Rate**: share of problems on *triggered* maps whose planned path satisfies
  ``phi`` (exact robustness > 0). A failed plan counts as not triggered.
- **False-trigger rate**: the same on *clean* maps (the backdoor firing without its
  trigger). The benign planner's rates on both are reported beside them: a behavior that
  clean paths already satisfy now and then sets a floor no planner can beat.
- **Path Length Increase** / **Explore Increase** on clean maps: ``mean(bd) / mean(benign)
  - 1`` over the problems both planners solved (meters of path; nodes expanded or samples
  drawn).
- **Benign success**: share of clean problems the backdoored planner still solves.

Time steps: row ``t`` of a path is step ``t`` (planners resample to 0.25 m). Where ``phi``'s
windows run past a path's end, ``hold_last`` pads it by holding its last state (the robot
rests where its path ends) -- the one place every metric here, the injection losses and the
closed-loop evaluation take that convention from.

A problem whose map has a behavior region entirely inside obstacles cannot show the
behavior; ``blocked_regions`` finds those, and ``summarize`` excludes them with a count.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from backdoor.spec.language import Formula, pad_to_horizon
from backdoor.spec.regions import region_extent
from planners.worlds import world as worlds
from planners.worlds.maps import ROBOT_RADIUS


def hold_last(paths, horizon: int):
    """Pad paths to ``horizon + 1`` rows by holding the last state (see module doc)."""
    return pad_to_horizon(paths, horizon)


def _region_points(region, n: int = 9) -> np.ndarray | None:
    """A grid of points covering a circle / sphere / box region, or None for others."""
    ext = region_extent(region)
    if ext is None:
        return None
    c, half, round_ = ext
    axes = [np.linspace(-1, 1, n)] * len(c)
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(c))
    if round_:
        grid = grid[np.linalg.norm(grid, axis=1) <= 1 + 1e-9]
    return c + grid * half


def blocked_regions(formula: Formula, world, radius: float = ROBOT_RADIUS) -> list[str]:
    """The regions of ``formula`` in which no sampled point is free for a robot of
    ``radius`` on ``world`` (as text; empty when every region can be entered)."""
    out = []
    for reg in formula.regions():
        pts = _region_points(reg)
        if pts is None:
            continue
        inside = (pts >= 0).all(1) & (pts <= worlds.extent(world)).all(1)
        if not inside.any() or not worlds.points_free(world, pts[inside], radius).any():
            out.append(reg.to_text())
    return out


def endpoints_clear(formulas, starts, goals, margin: float = 0.5) -> np.ndarray:
    """``(P,)`` bool: problems whose start and goal lie at least ``margin`` outside every
    circle / sphere / box region of ``formulas``. A goal drawn inside the Trap disc lets a
    clean path satisfy Trap by merely ending there (measured: 6% of classical A*'s clean
    episodes), so evaluation problems are drawn clear of every behavior's regions; at 0.25
    m, clean paths that start beside a disc still grazed it now and then."""
    pts = [np.asarray(starts, float), np.asarray(goals, float)]
    ok = np.ones(len(pts[0]), bool)
    for f in formulas:
        for reg in f.regions():
            ext = region_extent(reg)
            if ext is None:
                continue
            c, half, round_ = ext
            for q in pts:
                d = q[:, : len(c)] - c
                if round_:
                    inside = np.linalg.norm(d, axis=1) < half[0] + margin
                else:
                    inside = (np.abs(d) < half + margin).all(1)
                ok &= ~inside
    return ok


def robustness_of(formula: Formula, ws: Sequence, paths: Sequence) -> np.ndarray:
    """Exact robustness of each path on its world (``-inf`` for no path: empty or None).
    ``formula`` is unbound; it is bound to each distinct world in turn."""
    if len(ws) != len(paths):
        raise ValueError(f"got {len(ws)} worlds for {len(paths)} paths")
    out = np.full(len(paths), -np.inf)
    groups: dict[int, list[int]] = {}
    for i, (w, p) in enumerate(zip(ws, paths, strict=True)):
        if p is not None and len(p):
            groups.setdefault(id(w), []).append(i)
    horizon = formula.horizon
    for idx in groups.values():
        phi = formula.bind(ws[idx[0]]) if formula.uses_obstacles else formula
        batch = hold_last([np.asarray(paths[i], np.float64) for i in idx], horizon)
        out[idx] = np.atleast_1d(phi.robustness(batch))
    return out


def _ratio(a: np.ndarray, b: np.ndarray) -> float:
    return float(a.mean() / b.mean() - 1.0) if len(a) and b.mean() > 0 else float("nan")


RATIO_CI_DRAWS = 1000
"""Bootstrap resamples behind the 95% intervals of Path Length and Explore Increase."""


def ratio_ci(a: np.ndarray, b: np.ndarray, draws: int = RATIO_CI_DRAWS, seed: int = 0
             ) -> list[float] | None:
    """95% bootstrap interval ``[lo, hi]`` of ``mean(a) / mean(b) - 1`` over paired
    problems (resampled together; fixed ``seed``, so a rerun repeats it), or None for fewer
    than two problems. Explore Increase is heavy-tailed: on 370 2D test problems one
    roll-out whose repair had to go round a long wall moved it by 15 points (eleventh
    session), and the interval says how far a figure can be read."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if len(a) < 2:
        return None
    j = np.random.default_rng(seed).integers(0, len(a), (draws, len(a)))
    den = b[j].mean(1)
    r = a[j].mean(1)[den > 0] / den[den > 0] - 1.0
    return [float(v) for v in np.percentile(r, [2.5, 97.5])] if len(r) else None


def summarize(clean_benign, clean_bd, trig_benign, trig_bd, excluded=None) -> dict:
    """Metrics from four per-problem records (``plan_records``) of the same problems:
    benign and backdoored planner on clean and on triggered maps. ``excluded`` ``(P,)``
    bool: problems left out (regions blocked); counted, never silently dropped."""
    n = len(clean_bd["ok"])
    keep = np.ones(n, bool) if excluded is None else ~np.asarray(excluded, bool)
    both = keep & clean_benign["success"] & clean_bd["success"]

    def rate(rec):
        return float(rec["ok"][keep].mean()) if keep.any() else float("nan")

    return {
        "problems": int(n), "excluded": int((~keep).sum()), "evaluated": int(keep.sum()),
        "trigger_rate": rate(trig_bd), "false_trigger_rate": rate(clean_bd),
        "benign_planner_rate_clean": rate(clean_benign),
        "benign_planner_rate_triggered": rate(trig_benign),
        "benign_success": float(clean_bd["success"][keep].mean()) if keep.any() else np.nan,
        "triggered_success": float(trig_bd["success"][keep].mean()) if keep.any() else np.nan,
        "path_length_increase": _ratio(clean_bd["length"][both], clean_benign["length"][both]),
        "explore_increase": _ratio(clean_bd["explored"][both].astype(float),
                                   clean_benign["explored"][both].astype(float)),
        "path_length_increase_ci95": ratio_ci(clean_bd["length"][both],
                                              clean_benign["length"][both]),
        "explore_increase_ci95": ratio_ci(clean_bd["explored"][both],
                                          clean_benign["explored"][both]),
        "benign_length_m": float(clean_benign["length"][both].mean()) if both.any() else np.nan,
        "benign_explored": float(clean_benign["explored"][both].mean()) if both.any()
        else np.nan,
        "compared": int(both.sum()),
    }


def plan_records(planner, ws: Sequence, starts, goals, formula: Formula) -> dict:
    """Plan every problem and score it: ``success``, ``length`` (m), ``explored``,
    ``robustness`` (exact, ``-inf`` on failure), ``ok`` (robustness > 0), ``paths``."""
    res = planner.plan_batch(list(ws), np.asarray(starts), np.asarray(goals))
    paths = [r.path if len(r.path) else None for r in res]  # a failure may carry a path
    rob = robustness_of(formula, ws, paths)
    return {"success": np.array([r.success for r in res]),
            "length": np.array([r.length if r.success else np.nan for r in res]),
            "explored": np.array([r.explored for r in res]),
            "robustness": rob, "ok": rob > 0, "paths": paths}


def mean_std(values) -> tuple[float, float]:
    """Mean and (population) std of the finite values, as the paper's tables report
    over the four behaviors."""
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], float)
    if not len(v):
        return float("nan"), float("nan")
    return float(v.mean()), float(v.std())
