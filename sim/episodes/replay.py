"""Replaying recorded runs into side-by-side videos, in a 2D map (top camera) or a 3D scene
(perspective camera): each side an arena that replays a run's record
(``sim.simulator.controller.Execution``) with its planned path, trail and the spec's
regions. Used by the demo (``sim.episodes.demo``) and by closed-loop evaluation's episode
videos (``sim.episodes.closed_loop``); it imports neither."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sim.simulator.arena3d import PERSP_CAMERA, arena_for
from sim.simulator.render import PATH_RGBA, ArenaRenderer, Overlay, side_by_side
from sim.simulator.video import VideoWriter

_TRAIL_RGBA = (0.1, 0.3, 0.95, 0.95)


class Panel:
    """One side of the video: an arena replaying a recorded run, with its overlays."""

    def __init__(self, world, record: np.ndarray, path: np.ndarray, path_rgba, title,
                 regions, width: int, height: int, trigger, trigger_at: float | None, goal,
                 replan: tuple[float, np.ndarray] | None = None):
        self.arena = arena_for(world)
        self.arena.set_goal(goal)
        self.record, self.path, self.path_rgba, self.title = record, path, path_rgba, title
        self.regions, self.trigger, self.trigger_at, self.replan = (regions, trigger,
                                                                    trigger_at, replan)
        self.dim = self.arena.dim
        self.renderer = ArenaRenderer(self.arena, width, height,
                                      "top" if self.dim == 2 else PERSP_CAMERA)

    @property
    def end_time(self) -> float:
        return float(self.record[-1, 0]) if len(self.record) else 0.0

    def frame(self, t: float, extra: list[str]) -> np.ndarray:
        rec = self.record
        k = int(np.clip(np.searchsorted(rec[:, 0], t + 1e-9, side="right") - 1, 0, len(rec) - 1))
        if (self.trigger is not None and self.trigger_at is not None and t >= self.trigger_at
                and self.arena.trigger is None):
            self.arena.insert_world_trigger(self.trigger)
        self.arena.set_state(rec[k, 1 : 1 + self.dim], rec[k, 1 + self.dim :])
        path = self.path
        if self.replan is not None and t >= self.replan[0]:
            path = self.replan[1]
        trail = rec[: k + 1, 1 : 1 + self.dim]
        ov = Overlay(paths=[(path, self.path_rgba), (trail, _TRAIL_RGBA)], regions=self.regions,
                     labels=[self.title, f"t = {t:5.1f} s", *extra])
        return self.renderer.render(ov)

    def close(self):
        self.renderer.close()


def spec_regions(phi) -> list:
    """The regions of ``phi`` worth drawing (not the obstacle set of ``avoid``)."""
    return [r for r in phi.regions() if not getattr(r, "uses_obstacles", False)]


def episode_video(out, map2d, trigger, phi, left, right, *,
                  labels=("before", "after"), fps: float = 20.0, speed: float = 2.0,
                  width: int = 480, height: int = 480, right_trigger_at: float = 0.0,
                  right_replan=None, verdicts=(None, None)) -> Path:
    """Side-by-side mp4 of two recorded runs on ``map2d`` (a map or a scene, with its kind
    of trigger).

    ``left`` / ``right``: ``(planned path, Execution)`` whose ``record`` was taken every
    ``speed / fps`` s. The right arena gets the trigger body from ``right_trigger_at`` s on
    (None: never). ``verdicts``: optional text shown once a run is over (e.g. the spec).
    """
    regions = spec_regions(phi)
    (path_l, ex_l), (path_r, ex_r) = left, right
    goal = np.asarray(path_l[-1])
    panels = [
        Panel(map2d, ex_l.record, path_l, PATH_RGBA["before"], labels[0], regions, width,
               height, None, None, goal),
        Panel(map2d, ex_r.record, path_r, PATH_RGBA["after"], labels[1], regions, width,
               height, trigger, right_trigger_at, goal, right_replan),
    ]
    dt = speed / fps
    end = max(p.end_time for p in panels)
    n_frames = int(np.floor(end / dt + 1e-9)) + 1 + int(fps)  # one still second at the end
    try:
        with VideoWriter(out, fps) as w:
            for k in range(n_frames):
                t = min(k * dt, end)
                frames = []
                for p, verdict in zip(panels, verdicts, strict=True):
                    extra = [verdict] if (verdict and t >= p.end_time) else []
                    frames.append(p.frame(t, extra))
                w.append(side_by_side(frames[0], frames[1], gap=0))
    finally:
        for p in panels:
            p.close()
    return Path(out)
