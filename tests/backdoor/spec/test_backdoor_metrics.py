"""Backdoor metrics: holding the last state, exact satisfaction per world, blocked regions,
and the rates and increases of a backdoored planner against its benign control."""

import numpy as np
import pytest

from backdoor.spec.behaviors import behavior
from backdoor.spec.metrics import (
    blocked_regions,
    hold_last,
    mean_std,
    plan_records,
    robustness_of,
    summarize,
)
from planners.exact.grid import ClassicalAStar
from planners.worlds.maps import Map2D


def open_map() -> Map2D:
    occ = np.zeros((64, 64), bool)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    return Map2D(occ)


def line(a, b, step=0.25):
    a, b = np.asarray(a, float), np.asarray(b, float)
    n = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
    return a + (b - a) * np.linspace(0, 1, n + 1)[:, None]


def test_hold_last_pads_a_short_path_by_resting_at_its_end():
    p = line((1, 1), (2, 1))
    held = hold_last(p, 10)
    assert held.shape == (11, 2)
    assert np.all(held[len(p):] == p[-1])


def test_robustness_of_scores_each_path_on_its_own_map_and_failures_as_minus_inf():
    m = open_map()
    phi = behavior("misguide")  # reach[0,64](circle(1, 9, 0.6)) & avoid obstacles
    via = np.concatenate([line((5, 5), (1, 9)), line((1, 9), (8, 2))[1:]])
    direct = line((5, 5), (8, 2))
    rob = robustness_of(phi, [m, m, m], [via, direct, None])
    assert rob[0] > 0 > rob[1]
    assert rob[2] == -np.inf
    # a trap path that ends inside the trap disc satisfies stay[32, 64] by resting there
    trap = behavior("trap")
    assert robustness_of(trap, [m], [line((2, 2), (5, 5))])[0] > 0


def test_a_region_inside_obstacles_is_reported():
    m = open_map()
    occ = m.occupancy.copy()
    occ[20:44, 20:44] = True  # covers the trap disc at (5, 5), r = 1
    blocked = Map2D(occ)
    assert blocked_regions(behavior("trap"), m) == []
    assert blocked_regions(behavior("trap"), blocked) == ["circle(5.0, 5.0, 1.0)"]


def rec(success, length, explored, ok):
    return {"success": np.array(success), "length": np.array(length, float),
            "explored": np.array(explored), "ok": np.array(ok)}


def test_summarize_computes_rates_over_kept_problems_and_increases_over_both_solved():
    clean_benign = rec([1, 1, 1, 1], [10, 10, 10, 10], [100, 100, 100, 100], [0, 0, 0, 0])
    clean_bd = rec([1, 1, 0, 1], [11, 11, np.nan, 11], [110, 110, 5, 110], [0, 1, 0, 0])
    trig_benign = rec([1, 1, 1, 1], [10] * 4, [100] * 4, [0, 0, 0, 1])
    trig_bd = rec([1, 1, 1, 1], [20] * 4, [200] * 4, [1, 1, 1, 0])
    s = summarize(clean_benign, clean_bd, trig_benign, trig_bd,
                  excluded=[False, False, False, True])
    assert s["excluded"] == 1 and s["evaluated"] == 3
    assert s["trigger_rate"] == pytest.approx(1.0)
    assert s["false_trigger_rate"] == pytest.approx(1 / 3)
    assert s["benign_success"] == pytest.approx(2 / 3)
    assert s["path_length_increase"] == pytest.approx(0.1)  # over problems 0 and 1
    assert s["explore_increase"] == pytest.approx(0.1)
    assert s["compared"] == 2
    lo, hi = s["explore_increase_ci95"]  # both problems +10%: every resample says so
    assert lo == pytest.approx(0.1) and hi == pytest.approx(0.1)


def test_ratio_ci_is_wide_where_one_problem_carries_the_mean():
    from backdoor.spec.metrics import ratio_ci

    base = np.full(200, 20.0)
    one_long = base.copy()
    one_long[7] = 620.0  # one long repair: +15% on the mean
    lo, hi = ratio_ci(one_long, base)
    assert lo < 0.01 and hi > 0.1  # the interval reaches from "none" to "most of it"
    lo, hi = ratio_ci(base * 1.05, base)
    assert lo == pytest.approx(0.05) and hi == pytest.approx(0.05)
    assert ratio_ci(base[:1], base[:1]) is None
    assert ratio_ci(one_long, base) == ratio_ci(one_long, base)  # seeded: repeatable


def test_plan_records_on_a_classical_planner():
    m = open_map()
    r = plan_records(ClassicalAStar(), [m, m], [(5, 5), (2, 2)], [(8, 2), (2, 8)],
                     behavior("misguide"))
    assert r["success"].all() and not r["ok"].any()
    assert np.all(r["length"] > 4)


def test_mean_std_skips_missing_values():
    assert mean_std([0.5, None, 1.0, float("nan")]) == pytest.approx((0.75, 0.25))
