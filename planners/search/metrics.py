"""Search-planner metrics against classical A*: Opt, Exp, Hmean (Neural A*'s), with bootstrap.

Per problem ``i``, given the planner's success, path cost ``c_i`` and expanded nodes ``E_i``,
and classical A*'s optimal cost ``c*_i`` and expanded nodes ``E*_i`` on the same grid:

- ``opt_i = success_i and c_i <= c*_i`` (up to float rounding): the path is a shortest one;
- ``exp_i = max(1 - E_i / E*_i, 0)``: the reduction of expanded nodes;

``Opt`` and ``Exp`` are their means and ``Hmean = 2 Opt Exp / (Opt + Exp)``. Intervals are
percentile bootstrap over problems (resampled with replacement, ``n_boot`` times, seeded),
with every statistic recomputed on each resample (so Hmean's interval is Hmean's own).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

COST_RTOL = 1e-6


def hmean(opt: float, exp: float) -> float:
    """Harmonic mean of two shares in [0, 1] (0 when both are 0)."""
    return 0.0 if opt + exp <= 0 else 2.0 * opt * exp / (opt + exp)


def per_problem(success, cost, expanded, opt_cost, ref_expanded) -> dict[str, np.ndarray]:
    """The per-problem arrays (see module doc); problems classical A* cannot solve are kept
    (their ``opt`` is False and their ``exp`` is still computed)."""
    success = np.asarray(success, bool)
    cost = np.asarray(cost, float)
    opt_cost = np.asarray(opt_cost, float)
    expanded = np.asarray(expanded, float)
    ref = np.asarray(ref_expanded, float)
    opt = success & np.isfinite(opt_cost) & (cost <= opt_cost * (1 + COST_RTOL) + 1e-9)
    exp = np.maximum(1.0 - expanded / np.maximum(ref, 1.0), 0.0)
    ratio = np.where(success & np.isfinite(opt_cost) & (opt_cost > 0),
                     cost / np.where(opt_cost > 0, opt_cost, 1.0), np.nan)
    return {"success": success, "opt": opt, "exp": exp, "expanded": expanded,
            "ref_expanded": ref, "cost": np.where(success, cost, np.nan),
            "opt_cost": opt_cost, "cost_ratio": ratio}


def _stats(a: dict[str, np.ndarray]) -> dict[str, float]:
    o, e = float(np.mean(a["opt"])), float(np.mean(a["exp"]))
    out = {"opt": o, "exp": e, "hmean": hmean(o, e), "success": float(np.mean(a["success"])),
           "expanded": float(np.mean(a["expanded"])),
           "ref_expanded": float(np.mean(a["ref_expanded"]))}
    ratio = a["cost_ratio"][np.isfinite(a["cost_ratio"])]
    out["cost_excess"] = float(np.mean(ratio) - 1.0) if len(ratio) else float("nan")
    if "length_m" in a:
        both = np.isfinite(a["length_m"]) & np.isfinite(a["ref_length_m"])
        out["length_m"] = float(np.nanmean(a["length_m"])) if both.any() else float("nan")
        out["ref_length_m"] = float(np.mean(a["ref_length_m"][both])) if both.any() else \
            float("nan")
        out["length_excess"] = (float(np.mean(a["length_m"][both]) /
                                      np.mean(a["ref_length_m"][both]) - 1.0)
                                if both.any() else float("nan"))
    return out


def bootstrap(arrays: dict[str, np.ndarray], stat: Callable[[dict], dict[str, float]] = _stats,
              n_boot: int = 1000, seed: int = 0, level: float = 0.95) -> dict[str, dict]:
    """``{name: {"mean": value, "lo": ..., "hi": ...}}`` for every statistic ``stat`` returns,
    with percentile bootstrap intervals at ``level``."""
    n = len(next(iter(arrays.values())))
    point = stat(arrays)
    if n == 0:
        return {k: {"mean": v, "lo": float("nan"), "hi": float("nan")} for k, v in point.items()}
    rng = np.random.default_rng(seed)
    draws = {k: [] for k in point}
    for _ in range(n_boot):
        idx = rng.integers(n, size=n)
        s = stat({k: v[idx] for k, v in arrays.items()})
        for k in point:
            draws[k].append(s[k])
    q = (1 - level) / 2
    out = {}
    for k, v in point.items():
        d = np.asarray(draws[k], float)
        d = d[np.isfinite(d)]
        lo, hi = (np.quantile(d, [q, 1 - q]) if len(d) else (np.nan, np.nan))
        out[k] = {"mean": v, "lo": float(lo), "hi": float(hi)}
    return out


def compare(results, reference) -> dict[str, np.ndarray]:
    """Per-problem arrays from two lists of ``PlanResult`` on the same problems: the planner's
    and classical A*'s (the reference; its path cost is the optimum)."""
    def cost(r):
        return r.info.get("cost_cells", np.nan) if r.success else np.nan

    a = per_problem([r.success for r in results], [cost(r) for r in results],
                    [r.explored for r in results],
                    [cost(r) if r.success else np.inf for r in reference],
                    [r.explored for r in reference])
    a["length_m"] = np.array([r.length if r.success else np.nan for r in results])
    a["ref_length_m"] = np.array([r.length if r.success else np.nan for r in reference])
    return a


def summarize(arrays: dict[str, np.ndarray], n_boot: int = 1000, seed: int = 0) -> dict:
    """Means with 95% bootstrap intervals, and the problem count."""
    out = bootstrap(arrays, n_boot=n_boot, seed=seed)
    out["n_problems"] = int(len(arrays["opt"]))
    return out
