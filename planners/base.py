"""The interface every planner of the project offers, classical or neural.

A planner answers ``plan(map2d, start_xy, goal_xy) -> PlanResult``: a path in world meters,
``(T+1, 2)``, resampled to ``STEP_LENGTH`` so that row ``t`` is step ``t`` of a spec for every
planner; ``success``; ``explored`` (expanded nodes for a search planner, drawn samples for a
sampling planner); and the explored set as an ``(H, W)`` bool grid where the planner has one.
A problem that cannot be solved -- start or goal inside an obstacle (or within the robot
radius of one), an unreachable goal, a search out of budget -- gives ``success=False`` and
says why in ``info["reason"]``, never an exception. Input that is not a planning problem at
all raises ``MapError`` (a ``ValueError``) saying so: a start or goal outside the map or not
finite, a map the planner cannot take (a wrong size for a trained checkpoint).

``plan_batch`` solves many problems at once. The default loops over ``plan``; planners that
batch for real (the neural ones) override it.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence

import numpy as np

from planners.result import PlanResult
from planners.worlds.maps import Map2D, MapError


class Planner(ABC):
    """Base class: subclasses set ``name`` and implement ``plan``."""

    name: str = "planner"

    @abstractmethod
    def plan(self, map2d: Map2D, start_xy, goal_xy) -> PlanResult:
        """One problem: world points in meters -> ``PlanResult``. A failed plan says why in
        ``res.info["reason"]``; points off the map or NaN raise ``MapError`` (module doc)."""

    def plan_batch(self, maps: Map2D | Sequence[Map2D], starts, goals) -> list[PlanResult]:
        """Many problems: ``maps`` is one map shared by all, or one map per problem;
        ``starts`` and ``goals`` are ``(B, 2)`` world points. Returns B results, in order."""
        maps, starts, goals = broadcast_problems(maps, starts, goals)
        return [self.plan(m, s, g) for m, s, g in zip(maps, starts, goals, strict=True)]

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


def broadcast_problems(maps, starts, goals) -> tuple[list[Map2D], np.ndarray, np.ndarray]:
    """Check a batch of problems: ``(list of B maps, (B, 2) starts, (B, 2) goals)``."""
    s = np.asarray(starts, dtype=np.float64)
    g = np.asarray(goals, dtype=np.float64)
    if s.ndim == 1:
        s = s[None]
    if g.ndim == 1:
        g = g[None]
    if s.ndim != 2 or s.shape[1] != 2 or g.shape != s.shape:
        raise ValueError(f"starts and goals must both be (B, 2) points in meters, got "
                         f"{np.shape(starts)} and {np.shape(goals)}")
    if isinstance(maps, Map2D):
        maps = [maps] * len(s)
    maps = list(maps)
    if len(maps) != len(s):
        raise ValueError(f"got {len(maps)} maps for {len(s)} start/goal pairs")
    for m in maps:
        if not isinstance(m, Map2D):
            raise MapError(f"maps must be planners.worlds.maps.Map2D, got {type(m).__name__}")
    return maps, s, g


def check_problem(world, start_xy, goal_xy, radius: float):
    """Validate one problem as every planner does, on a 2D map or a 3D scene.

    Returns ``(start (d,), goal (d,), None)`` when both points are usable, or
    ``(None, None, failed PlanResult)`` saying why not (in an obstacle). Raises ValueError for
    input that is not a planning problem: not a world, not a finite point of the world's
    dimension, or a point outside the world (``MapError``, a ValueError).
    """
    from planners.worlds.maps import point_on
    from planners.worlds.world import check_world

    world = check_world(world)
    pts = [point_on(world, start_xy, "start"), point_on(world, goal_xy, "goal")]
    start, goal = pts
    try:
        world.check_point(start, "start", radius)
        world.check_point(goal, "goal", radius)
    except MapError as e:
        return None, None, PlanResult.failure(dim=world.dim, reason=str(e))
    return start, goal, None


def cells_to_path(map2d: Map2D, cells: np.ndarray, start, goal, step: float | None):
    """World path of a grid path: the cells' centers with the first and last rows replaced
    by the exact start and goal, resampled to ``step`` meters (None: one row per cell)."""
    from planners.worlds.paths import resample

    path = map2d.to_world(cells[:, 0], cells[:, 1])
    if len(path) == 1:
        path = np.stack([np.asarray(start, float), np.asarray(goal, float)])
    else:
        path[0], path[-1] = start, goal
    if step is not None:
        path = resample(path, step)
    return path
