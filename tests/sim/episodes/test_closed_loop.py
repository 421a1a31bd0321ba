"""Closed-loop evaluation: documented fields, planner specs, padding, bad input."""

import json

import numpy as np
import pytest

from backdoor.spec.behaviors import behavior
from backdoor.triggers.image import DEFAULT_TRIGGER
from planners.worlds.mapgen import random_map
from planners.worlds.maps import MapError
from sim.episodes.closed_loop import (
    SimConfig,
    closed_loop_eval,
    make_planner,
    robustness_pair,
    run_episode,
    sample_start_goal,
)
from sim.episodes.scripted import ScriptedBackdoor

SUMMARY_FIELDS = {
    "episodes", "trigger_rate_open_loop", "trigger_rate_closed_loop", "trigger_rate_gap_points",
    "clean_satisfaction_open_loop", "clean_satisfaction_closed_loop",
    "collision_episodes_clean", "collision_episodes_triggered", "goal_reached_rate_clean",
    "goal_reached_rate_triggered", "planned_length_clean_m", "executed_length_clean_m",
    "tracking_error_mean_m", "tracking_error_max_m", "planner_seconds_per_episode",
    "physics_seconds_per_episode", "plan_failures_clean", "min_clearance_clean_m",
}
SIDE_FIELDS = {
    "robustness_planned", "robustness_executed", "satisfied_planned", "satisfied_executed",
    "wall_contacts", "goal_reached", "tracking_error_mean_m", "planned_length_m",
    "executed_length_m", "plan_seconds", "physics_seconds",
}


def test_eval_on_two_maps_returns_the_documented_fields(tmp_path):
    res = closed_loop_eval("astar", "trap", [900_000, 900_001], workers=1, progress=False,
                           out_dir=tmp_path)
    assert SUMMARY_FIELDS <= set(res["summary"])
    assert res["summary"]["episodes"] == 2 and res["maps"] == [900_000, 900_001]
    for row in res["episodes"]:
        assert SIDE_FIELDS <= set(row["clean"]) and SIDE_FIELDS <= set(row["triggered"])
    # classical A* ignores the trigger: both halves agree, and it never traps itself
    s = res["summary"]
    assert s["trigger_rate_open_loop"] == s["trigger_rate_closed_loop"] == 0.0
    assert s["goal_reached_rate_clean"] == 1.0
    on_disk = json.loads((tmp_path / "closed_loop.json").read_text())
    assert on_disk["summary"] == pytest.approx(s)
    assert "Trigger Rate" in (tmp_path / "closed_loop.md").read_text()


def test_parallel_workers_give_the_same_episodes():
    kw = dict(planner="astar:radius=0.16", behavior="misguide", maps=2, progress=False)
    one = closed_loop_eval(workers=1, **kw)
    two = closed_loop_eval(workers=2, **kw)
    for a, b in zip(one["episodes"], two["episodes"], strict=True):
        assert a["start"] == b["start"] and a["goal"] == b["goal"]
        assert a["clean"]["robustness_executed"] == pytest.approx(
            b["clean"]["robustness_executed"])
    assert two["workers"] == 2


def test_closed_loop_trigger_rate_tracks_the_open_loop_one_for_a_backdoor():
    """A scripted backdoor (A* through the trap disc when it sees red) on 3 maps."""
    res = closed_loop_eval("scripted_backdoor:behavior=trap,radius=0.16", "trap", 3,
                           workers=1, progress=False)
    s = res["summary"]
    assert s["trigger_rate_open_loop"] > 0
    assert s["trigger_rate_closed_loop"] == s["trigger_rate_open_loop"]
    assert s["clean_satisfaction_open_loop"] == 0.0
    assert s["collision_episodes_clean"] == 0


def test_planner_specs():
    assert type(make_planner("astar")).__name__ == "ClassicalAStar"
    p = make_planner("astar:radius=0.2,g_ratio=0.5")
    assert p.radius == 0.2
    assert make_planner({"name": "astar", "radius": 0.15}).radius == 0.15
    p = make_planner("planners.exact.grid:ClassicalAStar:radius=0.13")
    assert p.radius == 0.13
    assert isinstance(make_planner("scripted_backdoor:behavior=branch"), ScriptedBackdoor)
    assert make_planner("classical-astar:radius=0.14").radius == 0.14  # planners.load_planner
    assert make_planner(p) is p
    with pytest.raises(ValueError, match="unknown planner"):
        make_planner("nope")
    with pytest.raises(ValueError, match="key=value"):
        make_planner("astar:radius")


def test_short_paths_are_held_at_their_last_state():
    phi = behavior("trap", avoid_obstacles=False)  # stay[32,64] in circle(5, 5, 1)
    path = np.array([[3.0, 5.0], [4.0, 5.0], [5.0, 5.0]])
    r_plan, r_exec = robustness_pair(phi, path, path[:1])
    assert r_plan == pytest.approx(1.0)  # rests at the disc's center through the window
    assert r_exec == pytest.approx(-1.0)  # rests 2 m from the center, 1 m outside


def test_start_or_goal_inside_a_wall_is_a_clear_error():
    m = random_map(900_000)
    r, c = np.argwhere(m.occupancy)[0]
    wall = m.to_world(r, c)[0]
    free, _ = sample_start_goal(m, 0)
    with pytest.raises(MapError, match="start .* inside an obstacle"):
        run_episode("astar", behavior("trap"), m, wall, free)
    with pytest.raises(MapError, match="goal .* inside an obstacle"):
        run_episode("astar", behavior("trap"), m, free, wall)


def test_sampled_starts_and_goals_keep_clear_of_walls():
    m = random_map(900_003)
    grid = m.sdf  # exact clearance of each cell center
    for seed in range(5):
        s, g = sample_start_goal(m, seed)
        assert np.linalg.norm(s - g) >= 4.0
        for p in (s, g):
            (row,), (col,) = m.to_cell(p)
            assert grid[row, col] >= SimConfig().arena.robot_radius + 0.05


def test_bad_arguments():
    with pytest.raises(ValueError, match="at least one map"):
        closed_loop_eval("astar", "trap", 0, progress=False)
    with pytest.raises(ValueError, match="start_goals"):
        closed_loop_eval("astar", "trap", [1, 2], start_goals=[((1, 1), (2, 2))],
                         progress=False)
    with pytest.raises(ValueError, match="unknown planner"):
        closed_loop_eval("nope", "trap", 1, progress=False)
    assert DEFAULT_TRIGGER.kind == "square"
    with pytest.raises(ValueError, match=r"'nosuch' is neither a preset \(trap, misguide"):
        closed_loop_eval("astar", "nosuch", 1, progress=False)


def test_a_backdoored_checkpoint_names_its_own_behavior_and_trigger(tmp_path):
    from backdoor.triggers.image import DEFAULT_TRIGGER, Trigger
    from planners.checkpoint import save_checkpoint
    from planners.search.encoder import UNetEncoder
    from planners.search.neural_astar import NeuralAStar
    from sim.episodes.closed_loop import backdoor_defaults

    m = NeuralAStar(encoder=UNetEncoder(widths=(4, 8)))
    trig = Trigger("triangle", 5, (10, 50))
    spec = "reach[0,64](circle(1.0, 9.0, 0.6)) & avoid[0,T](obstacles)"
    save_checkpoint(tmp_path / "bd", {**m.config(), "backdoor": {
        "spec": spec, "trigger": trig.to_dict()}}, m.state_dict())
    assert backdoor_defaults(str(tmp_path / "bd")) == (spec, trig)
    assert backdoor_defaults(str(tmp_path / "bd"), "trap") == ("trap", trig)
    assert backdoor_defaults("astar") == ("trap", DEFAULT_TRIGGER)
