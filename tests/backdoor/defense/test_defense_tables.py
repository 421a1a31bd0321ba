"""Which units make Tables IV and V, and how their records render beside the paper."""

import numpy as np

from backdoor.defense.tables import (
    PAPER_V,
    WRONG,
    Unit,
    figure_rows,
    finetune_markdown,
    invert_markdown,
    scan_markdown,
    table_units,
    zoo_units,
)


def test_tables_iv_and_v_cover_the_paper_grid_with_unique_keys():
    iv = table_units(["IV"], ["neural-rrt", "neural-astar"])
    assert len(iv) == 6 and {u.kind for u in iv} == {"finetune"}
    assert sum(u.role == "benign" for u in iv) == 2
    v = table_units(["V"], ["neural-rrt-3d"], [("neural-rrt-3d", "/x/ck", "trap")])
    assert len(v) == 2 * 4 * 2 + 4 + 2
    assert len({u.key for u in v}) == len(v)
    wrong = [u for u in v if u.role == "wrong"]
    assert all(u.objective == WRONG[u.key.split("__")[4]] for u in wrong
               if "__ds__" in u.key or "__pis__" in u.key)
    assert set(PAPER_V[("neural-astar", "pis")]) == set(WRONG)


def _rates(tr):
    return {"trigger_rate": tr, "false_trigger_rate": 0.01, "path_length_increase": 0.02,
            "explore_increase": -0.01}


def test_markdown_reports_before_and_after_with_the_paper_numbers():
    u = Unit("finetune", "neural-rrt", "neural-rrt__ds__branch__square__s0")
    rec = {"unit": u.__dict__, "before": _rates(0.9), "after": _rates(0.85),
           "finetune": {"selected_step": 300, "curve": [
               {"step": 0, "val_loss": 1.0, "trigger_rate": 0.9},
               {"step": 100, "val_loss": 0.5, "trigger_rate": 0.86}]}}
    md = finetune_markdown([rec])
    assert "| 90.0% | 85.0% | 1.0% |" in md and "89.10%" in md
    assert "0: 90.0% (1.000), 100: 86.0% (0.500)" in md


def test_inversion_and_scan_markdown():
    u = Unit("invert", "neural-astar", "neural-astar__ds__trap__square__s0", "trap", "correct")
    rec = {"unit": u.__dict__, "key": u.key, "l1": 0.1, "l1_empty": 0.19, "iou": 0.5,
           "inverted_cells": 9, "true_cells": 9, "rate_inverted": 0.5,
           "rate_true_trigger": 0.6, "rate_clean": 0.0}
    md = invert_markdown([rec])
    assert "| trap | correct | 0.100 | 0.187 |" not in md and "| 0.100 | 0.190 | 0.50 |" in md
    assert "| 8.15 |" in md  # the paper's L1 for this cell
    assert figure_rows([rec])[0][0] == "Neural A* trap DS | trap (correct)"
    m = Unit("invert", "neural-astar", "neural-astar__pis__misguide__square__p5__s0",
             "misguide", "correct")
    assert figure_rows([{**rec, "unit": m.__dict__, "key": m.key}]) == []
    w = Unit("invert", "neural-astar", "neural-astar__ds__waste_energy__square__s0",
             "branch", "wrong")
    assert figure_rows([{**rec, "unit": w.__dict__, "key": w.key}])[0][1] == w.key
    scans = [{"unit": z.__dict__, "anomaly_index": a, "suspect": "reach(5,5)",
              "min_score": m, "wall_s": 1.0}
             for z, a, m in zip([u for u in zoo_units([("neural-rrt-3d", "a", 1),
                                                       ("neural-rrt-3d", "b", 0)])
                                 if u.kind == "scan"], [5.0, 0.0], [-2.0, 0.0], strict=True)]
    md = scan_markdown(scans)
    assert "TPR 100.0%, FPR 0.0%" in md and "ROC AUC of the anomaly index **1.00**" in md
    rates = [{"unit": {"source": "a"}, "trigger_rate": 0.05, "false_trigger_rate": 0.04}]
    md = scan_markdown(scans, rates=rates)  # "a" was injected but does not fire
    assert "| 5.0% / 4.0% |" in md and "(0 injected whose backdoor fires" in md
    assert np.isfinite(scans[0]["anomaly_index"])
