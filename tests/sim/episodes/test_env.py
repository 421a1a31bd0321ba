"""The navigation task through dm-control as a dm_env environment, checked by dm_env's own
conformance tests, plus what an RL user relies on: the observation, a swappable reward,
termination at the goal and a clear error for a bad action."""

import numpy as np
import pytest
from absl.testing import absltest
from dm_env import StepType, test_utils

from backdoor.triggers.image import DEFAULT_TRIGGER
from planners.worlds.mapgen import random_map
from sim.episodes.env import navigation_env


class NavigationEnvConformance(test_utils.EnvironmentTestMixin, absltest.TestCase):
    def make_object_under_test(self):
        return navigation_env(random_map(3), trigger=DEFAULT_TRIGGER, time_limit=1.0, seed=0)


def test_observation_holds_the_planners_picture_and_the_robot_state():
    env = navigation_env(random_map(1), trigger=DEFAULT_TRIGGER, seed=0)
    ts = env.reset()
    assert ts.step_type == StepType.FIRST
    obs = ts.observation
    assert obs["map"].shape == (64, 64, 3) and obs["map"].dtype == np.uint8
    np.testing.assert_array_equal(obs["map"], DEFAULT_TRIGGER.apply(random_map(1).image))
    assert np.linalg.norm(obs["position"] - obs["goal"]) >= 4.0
    lo, hi = env.action_spec().minimum, env.action_spec().maximum
    ts = env.step(hi)
    assert ts.step_type == StepType.MID and np.all(ts.observation["velocity"] > 0)
    assert ts.reward == pytest.approx(-np.linalg.norm(ts.observation["position"] -
                                                      ts.observation["goal"]))
    assert lo[0] < 0 < hi[0]


def test_a_swapped_reward_and_termination_at_the_goal():
    env = navigation_env(random_map(2), reward_fn=lambda p, v, g: 1.0, goal_tolerance=20.0,
                         seed=1)
    env.reset()
    ts = env.step(np.zeros(2))  # within 20 m of the goal: done at once
    assert ts.step_type == StepType.LAST and ts.discount == 0.0 and ts.reward == 1.0
    assert env.step(np.zeros(2)).step_type == StepType.FIRST  # dm_env: step after LAST resets


def test_bad_actions_and_inputs_are_refused():
    env = navigation_env(random_map(2), seed=0)
    env.reset()
    with pytest.raises(ValueError, match="finite motor forces"):
        env.step(np.array([np.nan, 0.0]))
    with pytest.raises(TypeError, match="Map2D"):
        navigation_env("map")
    with pytest.raises(ValueError, match="perception"):
        navigation_env(random_map(2), perception="sonar")


def test_the_camera_picture_is_what_the_camera_sees(needs_gl):
    m = random_map(5)
    env = navigation_env(m, trigger=DEFAULT_TRIGGER, perception="camera", seed=0)
    seen = env.reset().observation["map"]
    assert np.all(seen == DEFAULT_TRIGGER.apply(m.image), -1).mean() >= 0.99
