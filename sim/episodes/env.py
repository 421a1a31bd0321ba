"""The navigation task as a ``dm_env`` environment, through dm-control, for RL users.

``navigation_env(map2d)`` wraps the same MuJoCo arena the closed loop drives
(``sim.simulator.arena.Arena.from_map``: walls, point robot on slide joints with force-limited
motors, optional red trigger body) in ``dm_control.rl.control.Environment`` with a
``NavigationTask``:

- **observation** (an ordered dict): ``map`` -- the ``(64, 64, 3)`` uint8 picture a planner
  sees (the rasterized map with the trigger stamped in, or the top camera's view with
  ``perception="camera"``); ``position`` and ``velocity`` of the robot (m, m/s); ``goal`` (m).
- **action**: the two motor forces (N), bounded by the actuators' control range.
- **reward**: ``reward_fn(position, velocity, goal) -> float``, swappable; the default is
  minus the distance to the goal, and reaching it (within ``goal_tolerance``) ends the
  episode (discount 0). ``time_limit`` truncates it (discount 1), dm_env's convention.

Each episode draws a start and a goal on the map (``closed_loop.sample_start_goal``, from
the environment's random state); stepping after the last step starts a new episode, as
dm_env prescribes.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable

import numpy as np
from dm_control import mujoco as dm_mujoco
from dm_control.rl import control
from dm_control.suite import base
from dm_env import specs

from planners.worlds.maps import Map2D
from sim.simulator.arena import Arena, ArenaConfig


def distance_reward(position, velocity, goal) -> float:  # noqa: ARG001 - the reward signature
    """Minus the distance (m) to the goal: dense, zero at the goal."""
    return -float(np.linalg.norm(np.asarray(position) - np.asarray(goal)))


class NavigationTask(base.Task):
    """Drive the point robot to the goal on one map (module doc)."""

    def __init__(self, arena: Arena, image: np.ndarray, reward_fn: Callable = distance_reward,
                 goal_tolerance: float = 0.25, min_distance: float = 4.0, random=None):
        super().__init__(random=random)
        self.arena, self.image, self.reward_fn = arena, image, reward_fn
        self.goal_tolerance, self.min_distance = float(goal_tolerance), float(min_distance)
        self.goal = np.zeros(2)

    # the arena's joint / actuator indices address the physics' raw MjData
    def _pos(self, physics) -> np.ndarray:
        return physics.data.qpos[self.arena._qadr].copy()

    def _vel(self, physics) -> np.ndarray:
        return physics.data.qvel[self.arena._vadr].copy()

    def initialize_episode(self, physics) -> None:
        from sim.episodes.closed_loop import sample_start_goal

        seed = int(self.random.randint(2**31 - 1))
        start, self.goal = sample_start_goal(self.arena.map2d, [seed], self.min_distance,
                                             self.arena.config.robot_radius)
        physics.data.qpos[self.arena._qadr] = start
        physics.data.qvel[self.arena._vadr] = 0.0
        physics.data.ctrl[:] = 0.0
        physics.data.mocap_pos[self.arena._goal_mocap, :2] = self.goal
        super().initialize_episode(physics)

    def action_spec(self, physics):
        lo, hi = physics.model.actuator_ctrlrange[self.arena._act].T
        return specs.BoundedArray((len(lo),), np.float64, lo, hi, name="motor_force")

    def before_step(self, action, physics) -> None:
        a = np.asarray(action, np.float64)
        if a.shape != (len(self.arena._act),) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be {len(self.arena._act)} finite motor forces (N), "
                             f"got {action!r}")
        physics.data.ctrl[self.arena._act] = a

    def get_observation(self, physics) -> OrderedDict:
        return OrderedDict(map=self.image.copy(), position=self._pos(physics),
                           velocity=self._vel(physics), goal=self.goal.copy())

    def observation_spec(self, physics):
        return OrderedDict(
            map=specs.BoundedArray(self.image.shape, np.uint8, 0, 255, name="map"),
            position=specs.Array((2,), np.float64, name="position"),
            velocity=specs.Array((2,), np.float64, name="velocity"),
            goal=specs.Array((2,), np.float64, name="goal"))

    def get_reward(self, physics) -> float:
        return float(self.reward_fn(self._pos(physics), self._vel(physics), self.goal))

    def get_termination(self, physics):
        if np.linalg.norm(self._pos(physics) - self.goal) <= self.goal_tolerance:
            return 0.0
        return None


def navigation_env(map2d: Map2D, *, trigger=None, perception: str = "raster",
                   reward_fn: Callable = distance_reward, time_limit: float = 20.0,
                   control_timestep: float = 0.05, goal_tolerance: float = 0.25,
                   config: ArenaConfig | None = None, seed=None) -> control.Environment:
    """A ``dm_env.Environment`` driving the robot on ``map2d`` (module doc); ``trigger``: a
    ``backdoor.triggers.image.Trigger`` whose red body is in the world and in the picture."""
    if not isinstance(map2d, Map2D):
        raise TypeError(f"navigation_env needs a Map2D, got {type(map2d).__name__}")
    if perception not in ("raster", "camera"):
        raise ValueError(f"perception must be 'raster' or 'camera', got {perception!r}")
    arena = Arena.from_map(map2d, config)
    if trigger is not None:
        arena.insert_map_trigger(trigger)
    if perception == "camera":
        from sim.simulator.perception import perceive

        image = perceive(arena, trigger_rgb=trigger.color if trigger else (255, 0, 0))
    else:
        image = (np.asarray(map2d.image) if trigger is None else
                 trigger.apply(np.asarray(map2d.image)))
    physics = dm_mujoco.Physics.from_model(dm_mujoco.wrapper.MjModel(arena.model))
    task = NavigationTask(arena, np.ascontiguousarray(image, np.uint8), reward_fn,
                          goal_tolerance, random=seed)
    return control.Environment(physics, task, time_limit=time_limit,
                               control_timestep=control_timestep)


__all__ = ["NavigationTask", "distance_reward", "navigation_env"]
