"""The goal-conditioned controller and the time-parameterized path follower."""

import numpy as np
import pytest

from planners.worlds.paths import resample
from sim.simulator.arena import Arena, ArenaError
from sim.simulator.controller import FollowConfig, GoalController, PathFollower, follow_path


def test_controller_is_pd_with_feed_forward_and_saturation():
    c = GoalController(kp=100.0, kd=10.0, max_force=5.0, mass=2.0, damping=1.0)
    np.testing.assert_allclose(c([0, 0], [0, 0], [0.01, -0.02]), [1.0, -2.0])
    # feed-forward: on the reference, at its velocity, only damping and inertia are paid
    np.testing.assert_allclose(c([1, 1], [0.5, 0], [1, 1], [0.5, 0], [0.1, 0]), [0.7, 0.0])
    np.testing.assert_allclose(c([0, 0], [0, 0], [10, -10]), [5.0, -5.0])  # saturated


def test_follower_puts_waypoint_t_at_time_t_times_dt():
    path = np.array([[0.0, 0.0], [0.25, 0.0], [0.25, 0.25]])
    f = PathFollower(path, 0.5)
    for t in range(3):
        np.testing.assert_allclose(f.reference(t * 0.5)[0], path[t])
    pos, vel = f.reference(0.25)
    np.testing.assert_allclose(pos, [0.125, 0.0])
    np.testing.assert_allclose(vel, [0.5, 0.0])
    pos, vel = f.reference(10.0)
    np.testing.assert_allclose(pos, path[-1])
    np.testing.assert_allclose(vel, 0.0)
    assert f.duration == 1.0


def _drive(map2d, corners):
    path = resample(np.asarray(corners, float), 0.25)
    arena = Arena.from_map(map2d)
    ex = follow_path(arena, path)
    return path, ex


def test_straight_path_is_followed_closely_without_contacts(small_map):
    path, ex = _drive(small_map, [[1.0, 1.0], [9.0, 1.0]])
    cfg = FollowConfig()
    assert len(ex.samples) == len(path) + cfg.settle_steps
    np.testing.assert_allclose(ex.times[: len(path)], np.arange(len(path)) * cfg.step_dt)
    assert ex.path_error.max() < 0.05
    assert ex.path_error[4:].mean() < 0.01
    assert ex.wall_contacts == 0 and ex.goal_reached
    assert ex.length == pytest.approx(8.0, abs=0.1)


def test_l_shaped_path_is_followed_closely_without_contacts(small_map):
    path, ex = _drive(small_map, [[1.0, 1.0], [9.0, 1.0], [9.0, 9.0]])
    assert ex.path_error.max() < 0.06
    assert ex.wall_contacts == 0 and ex.goal_reached and ex.min_clearance > 0.3
    assert ex.final_distance < 0.01


def test_follow_validates_the_start_and_the_timing(small_map):
    arena = Arena.from_map(small_map)
    inside = small_map.to_world(16, 16)[0]
    with pytest.raises(Exception, match="inside an obstacle"):
        follow_path(arena, np.array([inside, [1.0, 1.0]]))
    with pytest.raises(ArenaError, match="whole multiple"):
        follow_path(arena, np.array([[1.0, 1.0], [1.2, 1.0]]), FollowConfig(step_dt=0.013))
    with pytest.raises(ArenaError, match="coordinates"):
        follow_path(arena, np.zeros((3, 3)) + 1)


def test_one_point_path_holds_still(small_map):
    arena = Arena.from_map(small_map)
    ex = follow_path(arena, np.array([[2.0, 2.0]]))
    assert len(ex.samples) == 1 + FollowConfig().settle_steps
    assert ex.tracking_error.max() < 1e-9


def test_record_and_stop_at(small_map):
    arena = Arena.from_map(small_map)
    path = resample(np.array([[1.0, 1.0], [9.0, 1.0]]), 0.25)
    ex = follow_path(arena, path, record_dt=0.1, stop_at=2.0)
    assert ex.record.shape[1] == 5
    np.testing.assert_allclose(ex.record[-1, 0], 2.0)
    assert len(ex.samples) == 9  # steps 0..8 at 0.25 s
    np.testing.assert_allclose(ex.record[-1, 1:3], arena.robot_pos)
