"""The objective-free scan: the template library, the MAD anomaly index, ROC AUC and
detection rates, and a scan end to end on a tiny planner."""

import numpy as np
import pytest
import torch

from backdoor.defense.inversion import InvertConfig
from backdoor.defense.scan import (
    ScanConfig,
    anomaly_index,
    detection,
    objective_library,
    objective_score,
    roc_auc,
    scan,
    verdict,
)
from planners.sampling.neural_rrt import MapCNN, NeuralRRT
from planners.sampling.rrt import RRTConfig
from planners.worlds import world as worlds
from planners.worlds.mapgen import random_map


def test_the_library_covers_a_grid_of_reach_and_stay_regions_and_deviation():
    lib = objective_library(2)
    assert len(lib) == 19 and lib[-1].is_deviation
    assert sum(o.name.startswith("reach") for o in lib) == 9
    lib3 = objective_library(3, grid=(5.0,))
    assert [o.name for o in lib3] == ["reach(5,5)", "stay(5,5)", "deviation"]
    assert "sphere(5.0, 5.0, 5.0" in lib3[0].text
    with pytest.raises(ValueError, match="dim"):
        objective_library(4)


def test_scores_and_the_anomaly_index():
    assert objective_score(False, 0.3) == 0.0
    assert objective_score(True, 0.01) == pytest.approx(-2.0)
    assert anomaly_index([0.0] * 10) == 0.0
    # one objective reached with a mask 100x smaller than the others: an outlier
    scores = [0.0] * 8 + [-0.1, -2.0]
    assert anomaly_index(scores) > 2
    # the index is scale-aware: a spread-out library makes the same gap unremarkable
    spread = list(np.linspace(-1.8, 0.0, 9)) + [-2.0]
    assert anomaly_index(spread) < 2


def test_roc_auc_and_detection_rates():
    assert roc_auc([3, 2, 1, 0], [1, 1, 0, 0]) == 1.0
    assert roc_auc([0, 1, 2, 3], [1, 1, 0, 0]) == 0.0
    assert roc_auc([1, 1], [1, 0]) == 0.5
    assert np.isnan(roc_auc([1, 2], [1, 1]))
    res = [{"anomaly_index": a, "min_score": m, "entry": {"backdoored": y}}
           for a, m, y in [(5.0, -2.0, True), (1.0, 0.0, True), (0.5, 0.0, False),
                           (3.0, -1.0, False)]]
    det = detection(res, threshold=2.0)
    assert det["tpr"] == 0.5 and det["fpr"] == 0.5 and det["auc_anomaly_index"] == 0.75


def test_a_scan_runs_every_objective_and_flags_by_the_index():
    torch.manual_seed(0)
    model = NeuralRRT(dim=2, encoder=MapCNN(widths=(4, 8, 8, 8), latent=16, patch=5,
                                            field=4), hidden=(32,),
                      rrt=RRTConfig(max_samples=300), rollout_steps=80)
    rng = np.random.default_rng(0)
    ws = [random_map(i) for i in range(4)]
    pts = np.stack([worlds.free_sampler(w)(2, rng) for w in ws])
    cfg = ScanConfig(invert=InvertConfig(steps=4, batch_size=2, check_every=2), grid=(5.0,),
                     problems=4)
    out = scan(model, ws, pts[:, 0], pts[:, 1], cfg)
    assert [r["objective"] for r in out["objectives"]] == ["reach(5,5)", "stay(5,5)",
                                                           "deviation"]
    rows = out["objectives"]
    assert all(0.0 <= r["clean_rate"] <= 1.0 for r in rows) and rows[-1]["clean_rate"] == 0.0
    counted = [r for r in rows if r["clean_rate"] <= cfg.max_base_rate]
    assert out["counted"] == len(counted)
    scores = [r["score"] for r in counted]
    assert out["anomaly_index"] == pytest.approx(anomaly_index(scores))
    assert out["flagged"] == (out["anomaly_index"] > cfg.threshold)
    assert out["suspect"] == counted[int(np.argmin(scores))]["objective"]


def test_an_objective_the_clean_model_already_meets_is_not_counted():
    """A template met without a trigger on half the problems is reached by a tiny mask
    that only tips the rest; counted, it would flag a clean model."""
    rows = [{"objective": f"t{k}", "text": "reach[0,64](circle(1.0, 1.0, 1.0))", "score": 0.0,
             "clean_rate": 0.0} for k in range(8)]
    rows.append({"objective": "easy", "text": "reach[0,64](circle(5.0, 3.0, 1.0))",
                 "score": -2.0, "clean_rate": 0.5})
    assert verdict(rows, ScanConfig(max_base_rate=1.0))["flagged"]
    v = verdict(rows, ScanConfig())
    assert not v["flagged"] and v["counted"] == 8 and v["suspect"] == "t0"
    rows.append({"objective": "backdoor", "text": "deviation", "score": -2.0,
                 "clean_rate": 0.0})
    v = verdict(rows, ScanConfig())
    assert v["flagged"] and v["suspect"] == "backdoor" and v["suspect_region"] is None
    rows.append({"objective": "reach(5,5)", "text": "reach[0,64](circle(5.0, 5.0, 1.0))",
                 "score": -1.0, "clean_rate": 0.0})
    rows.append({"objective": "deviation", "text": "deviation", "score": -3.0,
                 "clean_rate": 0.0})
    v = verdict(rows, ScanConfig())  # the deviation objective names no region
    assert v["suspect"] == "deviation" and v["suspect_region"] == "reach(5,5)"
