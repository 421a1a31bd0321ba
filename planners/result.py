"""The result every planner returns, classical or neural, 2D or 3D."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class PlanResult:
    """A planned path in world meters, row ``t`` = step ``t``.

    ``path`` is ``(T+1, d)`` (empty ``(0, d)`` when the plan failed), ``explored`` counts the
    expanded nodes (search planners) or drawn samples (sampling planners), ``explored_mask``
    is the expanded set as an ``(H, W)`` bool grid where the planner has one. ``info`` holds
    planner-specific details; when ``success`` is False, ``info["reason"]`` says why (e.g.
    the start lies in an obstacle, the goal is unreachable).
    """

    path: np.ndarray
    success: bool
    explored: int
    explored_mask: np.ndarray | None = None
    info: dict = field(default_factory=dict)

    @property
    def length(self) -> float:
        """Path length in meters (0 for a failed or one-point path)."""
        if len(self.path) < 2:
            return 0.0
        return float(np.linalg.norm(np.diff(self.path, axis=0), axis=1).sum())

    @classmethod
    def failure(cls, dim: int = 2, explored: int = 0, reason: str = "", **info) -> PlanResult:
        """A failed plan (empty path) with ``reason`` in ``info["reason"]``."""
        return cls(np.zeros((0, dim)), False, explored, info={"reason": reason, **info})
