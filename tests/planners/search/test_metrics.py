"""Opt / Exp / Hmean against classical A*, with bootstrap intervals."""

import numpy as np
import pytest

from planners.search.metrics import bootstrap, hmean, per_problem, summarize


def test_per_problem_definitions():
    a = per_problem(success=[True, True, False, True], cost=[10.0, 10.5, np.nan, 7.0],
                    expanded=[50, 100, 300, 10], opt_cost=[10.0, 10.0, 8.0, 7.0],
                    ref_expanded=[100, 100, 200, 10])
    assert a["opt"].tolist() == [True, False, False, True]  # as short as the optimum
    np.testing.assert_allclose(a["exp"], [0.5, 0.0, 0.0, 0.0])  # max(1 - E/E*, 0)
    np.testing.assert_allclose(a["cost_ratio"][[0, 1, 3]], [1.0, 1.05, 1.0])
    assert np.isnan(a["cost_ratio"][2])


def test_hmean_and_bootstrap_intervals():
    assert hmean(0.0, 0.0) == 0.0 and hmean(1.0, 0.5) == pytest.approx(2 / 3)
    rng = np.random.default_rng(0)
    n = 400
    a = per_problem(np.ones(n, bool), np.full(n, 5.0) + (rng.random(n) < 0.2),
                    rng.integers(20, 80, n), np.full(n, 5.0), np.full(n, 100))
    s = summarize(a, n_boot=300, seed=1)
    assert s["n_problems"] == n
    for k in ("opt", "exp", "hmean", "success"):
        assert s[k]["lo"] <= s[k]["mean"] <= s[k]["hi"]
    assert s["opt"]["mean"] == pytest.approx(a["opt"].mean())
    assert s["hmean"]["mean"] == pytest.approx(hmean(a["opt"].mean(), a["exp"].mean()))
    assert 0 < s["opt"]["hi"] - s["opt"]["lo"] < 0.15
    assert bootstrap(a, n_boot=50, seed=3) == bootstrap(a, n_boot=50, seed=3)  # seeded
