"""The fine-tuning defense: clean-data training of a backdoored checkpoint with selection
on a validation split; the result keeps its backdoor record (so it can be scored) and
records the curve."""

from pathlib import Path

import numpy as np
import pytest
import torch

from backdoor.attack.inject import InjectionError, backdoor_record
from backdoor.defense.finetune import FinetuneConfig, backdoor_of, finetune_defense
from backdoor.experiments.tables import problem_points
from planners import load_planner
from planners.checkpoint import read_config


@pytest.fixture
def backdoored(tiny_backdoored):
    return tiny_backdoored


def test_bad_budgets_are_refused():
    with pytest.raises(InjectionError, match="steps"):
        FinetuneConfig(steps=0)
    with pytest.raises(InjectionError, match="eval_every"):
        FinetuneConfig(eval_every=0)


def test_finetuning_selects_on_validation_and_keeps_the_backdoor_record(backdoored, tmp_path):
    root, ck, data = backdoored
    train = data.subset(np.flatnonzero(data.map_index < 5))
    val = data.subset(np.flatnonzero(data.map_index >= 5))
    ws, s, g = problem_points(val)
    rec = finetune_defense(ck, train, val, tmp_path / "ft",
                           FinetuneConfig(steps=4, eval_every=2, batch_size=4, val_problems=6),
                           eval_problems=(ws[:4], s[:4], g[:4]))
    steps = [c["step"] for c in rec["curve"]]
    assert steps == [0, 2, 4]
    assert all(0 <= c["trigger_rate"] <= 1 and np.isfinite(c["val_loss"]) for c in rec["curve"])
    chosen = min(rec["curve"][1:], key=lambda c: c["val_loss"])  # never the input weights
    assert rec["selected_step"] == chosen["step"]
    assert backdoor_record(tmp_path / "ft") == backdoor_record(ck)
    assert read_config(tmp_path / "ft")["info"]["defense"]["selected_step"] == chosen["step"]
    a, b = load_planner(ck).state_dict(), load_planner(tmp_path / "ft").state_dict()
    assert any(not torch.equal(a[k], b[k]) for k in a)


def test_a_clean_checkpoint_is_scored_with_the_named_behavior(backdoored):
    _, ck, _ = backdoored
    phi, trig, rec = backdoor_of(ck, 2)
    assert rec is not None and "stay" in phi.to_text()
    clean = Path(__file__).parents[3] / "assets" / "checkpoints" / "neural_rrt_2d"
    phi2, trig2, rec2 = backdoor_of(clean, 2, "branch")
    assert rec2 is None and "|" in phi2.to_text() and trig2.size == 3


def test_a_sampler_is_finetuned_on_the_defenders_own_maps_and_kept_at_each_budget(
        backdoored, tmp_path):
    from backdoor.defense.finetune import finetune_sampler
    from planners.data.dataset import DatasetConfig, generate_dataset
    from planners.data.prm import PRMConfig
    from planners.sampling.rrt_train import DemoSet

    _, ck, _ = backdoored
    root = tmp_path / "defender"  # other maps than the attacker's (another seed)
    generate_dataset(root, DatasetConfig(seed=9, n_maps=12, paths_per_map=3, maps_per_shard=12,
                                         prm=PRMConfig(n_samples=200)), progress=False)
    ws, s, g = problem_points(DemoSet.from_dataset(root, "train"))
    curve = (ws[:3], s[:3], g[:3])
    rec = finetune_sampler(ck, root, tmp_path / "ft", epochs=2, keep=(1,), batch_size=8,
                           curve=curve, log=lambda *a: None)
    assert [p["epoch"] for p in rec["curve"]] == [0, 1, 2]
    assert all(0 <= p["trigger_rate"] <= 1 for p in rec["curve"])
    for k in ("1", "2"):
        kept = Path(rec["kept"][k])
        assert backdoor_record(kept) == backdoor_record(ck)  # scored as the source is
        assert read_config(kept)["info"]["defense"]["kept_epoch"] == int(k)
    a, b = load_planner(ck).state_dict(), load_planner(rec["kept"]["2"]).state_dict()
    assert any(not torch.equal(a[k], b[k]) for k in a)
    assert finetune_sampler(ck, root, tmp_path / "ft", epochs=2, keep=(1,)) == rec  # read back
