"""``backdoor.experiments.rollout_diagnosis``: where a sampler's backdoor is lost between its raw
roll-out and the returned plan, measured for both repair modes on a tiny trained sampler."""

import pytest

from backdoor.attack.training_run import RunConfig, train_backdoored
from backdoor.experiments.rollout_diagnosis import diagnose
from planners.data.dataset import DatasetConfig, generate_dataset
from planners.data.prm import PRMConfig

TINY = dict(widths=(4, 8, 8, 8), latent=16, hidden=(32,), epochs=1, batch_size=8,
            curve_problems=2, rollout_steps=100, solver_iters=60, val_every=4)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    base = tmp_path_factory.mktemp("diag")
    root = base / "d2"  # 20 maps: map 19 is the test split
    generate_dataset(root, DatasetConfig(seed=5, n_maps=20, paths_per_map=3, maps_per_shard=20,
                                         prm=PRMConfig(n_samples=200)), progress=False)
    train_backdoored(root, base / "trap", RunConfig(behavior="trap", leak=1.0,
                                                    poison_rate=0.2, **TINY),
                     progress=False, log=lambda *_: None)
    return root, base / "trap"


def test_diagnosis_splits_the_trigger_rate_into_network_and_machinery(trained):
    root, ck = trained
    out = diagnose(ck, ck, root, maps=2, per_map=2, windows=[(64, 128)])
    assert out["spec"].startswith("stay[64,128](circle(5.0, 5.0, 1.0))")
    n = out["problems"]
    assert n > 0
    for k in ("raw_triggered_behavior_without_obstacles", "raw_triggered_collision_free",
              "raw_benign_collision_free"):
        assert 0.0 <= out[k] <= 1.0
    assert set(out["repairs"]) == {"rrt", "grid"}
    for mode in out["repairs"].values():
        trig = mode["triggered"]
        assert 0 <= trig["fallback"] <= n and 0 <= trig["repaired"] <= n
        assert 0.0 <= trig["rate declared"] <= 1.0 and "rate [64,128]" in trig
        assert 0 <= mode["benign_clean"]["reached_goal"] <= n
