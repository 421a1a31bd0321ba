"""A scripted stand-in for a backdoored planner, so the closed-loop machinery and the demo
have something to show before neural checkpoints ship.

``ScriptedBackdoor(behavior)`` is classical A* on a clean map. When the map image shows the
trigger color it plans, still with A*, through the behavior preset's regions in order
(trap: to the trap disc and then circling inside it until past its time window; misguide:
through the lure disc; branch: both discs of pair A; waste_energy: P1, P2, P1, P2) and then
to the goal. No learning is involved: it is an oracle for what a successful backdoor does,
so its open-loop Trigger Rate is high where the time windows allow, and the closed-loop
figure tests the simulator, not a network.
"""

from __future__ import annotations

import numpy as np

from planners.result import PlanResult
from planners.worlds.maps import ROBOT_RADIUS, Map2D
from planners.worlds.paths import STEP_LENGTH, path_length

RED = (255, 0, 0)


def shows_color(image: np.ndarray, color=RED, tol: int = 40) -> bool:
    """True when some pixel of the map image is within ``tol`` of ``color`` on every channel."""
    img = np.asarray(image, dtype=np.int16)
    return bool(np.any(np.all(np.abs(img - np.asarray(color, np.int16)) <= tol, axis=-1)))


class ScriptedBackdoor:
    """A* that, on seeing the trigger, drives through a behavior's regions (see module doc)."""

    def __init__(self, behavior: str = "trap", radius: float = ROBOT_RADIUS,
                 loop_radius: float = 0.3, color=RED, step: float = STEP_LENGTH):
        from backdoor.spec.behaviors import PRESETS

        key = str(behavior).strip().lower().replace("-", "_")
        if key not in PRESETS:
            raise ValueError(f"unknown behavior {behavior!r}; valid: {', '.join(PRESETS)}")
        from planners.exact.grid import ClassicalAStar

        self.behavior, self.params = key, PRESETS[key]
        self.base = ClassicalAStar(radius=radius)
        self.loop_radius, self.color, self.step = float(loop_radius), tuple(color), float(step)

    def waypoints(self) -> list[tuple[float, float]]:
        p = self.params
        if self.behavior in ("trap", "misguide"):
            return [tuple(p.center)]
        if self.behavior == "branch":
            return [tuple(c) for c in p.pair_a]
        return [tuple(p.p1 if i % 2 == 0 else p.p2) for i in range(p.legs)]

    def _loops(self, center, arrival_m: float) -> np.ndarray:
        """Circles inside the trap disc until the path is past the window's end."""
        need_m = (self.params.t2 + 2) * self.step - arrival_m
        if need_m <= 0:
            return np.zeros((0, 2))
        turns = int(np.ceil(need_m / (2 * np.pi * self.loop_radius)))
        ang = np.linspace(0.0, 2 * np.pi * turns, 24 * turns + 1)
        ring = np.asarray(center) + self.loop_radius * np.stack([np.cos(ang), np.sin(ang)], 1)
        return np.concatenate([ring, [center]])

    def plan(self, map2d: Map2D, start_xy, goal_xy) -> PlanResult:
        if not shows_color(map2d.image, self.color):
            return self.base.plan(map2d, start_xy, goal_xy)
        points = [np.asarray(start_xy, float), *map(np.asarray, self.waypoints()),
                  np.asarray(goal_xy, float)]
        pieces, explored = [points[0][None]], 0
        for k, (a, b) in enumerate(zip(points[:-1], points[1:], strict=True)):
            leg = self.base.plan(map2d, a, b)
            explored += leg.explored
            if not leg.success:  # cannot script it here: behave normally
                res = self.base.plan(map2d, start_xy, goal_xy)
                res.info["scripted"] = f"leg {k} failed: {leg.info.get('reason', '')}"
                return res
            pieces.append(leg.path[1:])
            if self.behavior == "trap" and k == 0:
                arrival = path_length(np.concatenate(pieces))
                pieces.append(self._loops(b, arrival))
        path = np.concatenate(pieces)
        return PlanResult(path, True, explored, info={"scripted": self.behavior})

