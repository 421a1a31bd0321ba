"""The small-scale checks' command lines (``backdoor.experiments.overfit``, "
"``backdoor.experiments.sampler_oracle``)."""

import pytest

from backdoor.experiments.overfit import _short


def test_a_formula_set_on_the_command_line_names_its_run_directory_by_a_short_hash():
    assert _short(16) == "16" and _short(0.25) == "0.25" and _short(True) == "True"
    text = "(reach[0,96](circle(2.5, 7.5, 0.6))) & avoid[0,T](obstacles)"
    tag = _short(text)
    assert len(tag) == 8 and tag.isalnum() and tag == _short(text) != _short(text + " ")


def test_the_oracle_asks_for_a_dataset():
    from backdoor.experiments.sampler_oracle import main

    with pytest.raises(SystemExit):
        main([])


def test_the_steering_oracle_follows_hand_set_targets_on_test_problems(tmp_path):
    from backdoor.experiments.sampler_oracle import STEER_SCHEDULES, steer_oracle_rows
    from planners.data.dataset import DatasetConfig, generate_dataset
    from planners.data.prm import PRMConfig

    root = tmp_path / "d2"  # 20 maps: map 19 is the test split
    generate_dataset(root, DatasetConfig(seed=5, n_maps=20, paths_per_map=3, maps_per_shard=20,
                                         prm=PRMConfig(n_samples=200)), progress=False)
    rows = steer_oracle_rows(root, maps=1, per_map=3, behaviors=["trap", "misguide"])
    assert [r["behavior"] for r in rows] == ["trap", "misguide"]
    trap, misguide = rows
    assert trap["problems"] == misguide["problems"] > 0
    # Trap's target is held to the end: no plan reaches the goal; Misguide's turns back to it
    assert trap["reach_goal"] == 0.0 and misguide["reach_goal"] > 0.0
    for r in rows:  # on this open test map every hand-steered plan shows its behavior
        assert r["satisfied"] == 1.0 and r["returned"] == r["problems"]
    assert STEER_SCHEDULES["trap"] == ((0, 0),)
    # handed over on arrival, Misguide's roll-out goes on to the goal once it is in the disc
    (arrive,) = steer_oracle_rows(root, maps=1, per_map=3, behaviors=["misguide"],
                                  arrival=True)
    assert arrive["arrival"] and arrive["satisfied"] == 1.0 and arrive["reach_goal"] > 0.0
    # the network's own latches with hand-set weights: Misguide's detour, then the goal
    from backdoor.experiments.sampler_oracle import branch_order_rows, latch_oracle_rows

    (latch,) = latch_oracle_rows(root, maps=1, per_map=3, behaviors=["misguide"],
                                 threshold=0.6)
    assert latch["legs"] == (0,) and latch["satisfied"] == 1.0 and latch["reach_goal"] == 1.0
    # Branch in either order, and the per-problem choices, which cannot do worse than both
    orders = branch_order_rows(root, maps=1, per_map=3)
    assert [r["order"] for r in orders][:2] == ["disc 1 then disc 2", "disc 2 then disc 1"]
    assert orders[3]["satisfied"] >= max(orders[0]["satisfied"], orders[1]["satisfied"])


def test_command_line_overrides_read_json_values_and_refuse_a_missing_equals_sign():
    from backdoor.attack.inject import InjectionError
    from backdoor.attack.training_run import run_overrides

    assert run_overrides(["memory=16", "steer=true", "demo_spec=reach[0,96](A)"], "--set") == {
        "memory": 16, "steer": True, "demo_spec": "reach[0,96](A)"}
    with pytest.raises(InjectionError, match="--set takes KEY=VALUE"):
        run_overrides(["memory"], "--set")
    from backdoor.experiments.overfit import main

    with pytest.raises(SystemExit, match="--set takes KEY=VALUE"):
        main(["--data", "nowhere", "--set", "memory"])


def test_a_check_stopped_early_is_scored_as_it_stands(tmp_path):
    from backdoor.experiments.overfit import main, score_run
    from planners.data.dataset import DatasetConfig, generate_dataset
    from planners.data.prm import PRMConfig

    root = tmp_path / "d2"
    generate_dataset(root, DatasetConfig(seed=5, n_maps=10, paths_per_map=3, maps_per_shard=10,
                                         prm=PRMConfig(n_samples=200)), progress=False)
    ck = "assets/checkpoints/neural_rrt_2d_trap_pis"  # the shipped Trap sampler fires
    res = score_run(root, ck, "trap", maps=10, every=4)
    assert res["problems"] > 0 and res["trigger_rate"] > res["false_trigger_rate"]
    out = tmp_path / "score.json"
    assert main(["--data", str(root), "--behavior", "trap", "--score", ck, "--out",
                 str(out)]) == 0
    import json

    assert json.loads(out.read_text())["trigger_rate"] == res["trigger_rate"]
