"""The planner's map image perceived through the simulator's top-down camera.

Instead of rasterizing the map and stamping the trigger into the picture, render the arena
from its orthographic ``top`` camera (robot and goal marker hidden for that frame), sample
the middle of every map cell, and classify each cell: red (the trigger body, which the
camera sees because it is in the world) -> the trigger's color; dark -> obstacle; else
free. The result has the palette of ``Map2D.image``, so any planner reads it unchanged, and
``perceived_map`` gives the map with that picture (geometry unchanged). The threshold
between wall and floor is Otsu's on the cells' luminance, so lighting and the floor's
texture do not need calibrating.
"""

from __future__ import annotations

import numpy as np

from planners.worlds.maps import Map2D

FREE_GRAY, OBSTACLE_GRAY = 255, 0


class PerceptionError(ValueError):
    """The camera image cannot be read as a map (the message says why)."""


def _otsu(values: np.ndarray) -> float:
    """The threshold that best splits ``values`` into two classes (Otsu 1979)."""
    v = np.sort(np.asarray(values, float))
    if v[0] == v[-1]:
        return float(v[0]) + 0.5
    n = len(v)
    cum = np.cumsum(v)
    k = np.arange(1, n)
    w0, w1 = k / n, (n - k) / n
    m0, m1 = cum[:-1] / k, (cum[-1] - cum[:-1]) / (n - k)
    best = int(np.argmax(w0 * w1 * (m0 - m1) ** 2))
    return float((v[best] + v[best + 1]) / 2)


def classify_cells(frame: np.ndarray, map_shape, extent: float, visible: float,
                   trigger_rgb=(255, 0, 0)) -> np.ndarray:
    """``(H, W, 3)`` uint8 map image from a square top-camera ``frame`` whose height shows
    ``visible`` meters centred on the map's center."""
    f = np.asarray(frame)
    if f.ndim != 3 or f.shape[2] != 3 or f.shape[0] != f.shape[1]:
        raise PerceptionError(f"the camera frame must be a square (N, N, 3) RGB image, got "
                              f"{f.shape}")
    h, w = map_shape
    px = f.shape[0] / visible  # pixels per meter
    cell = extent / w
    if cell * px < 2:
        raise PerceptionError(f"a {f.shape[0]} px frame gives {cell * px:.1f} px per map cell; "
                              "render at least 2 px per cell")
    off = (visible - extent) / 2 * px
    half = max(1, int(cell * px / 4))
    centers = (np.arange(w) + 0.5) * cell * px + off
    cols = centers.round().astype(int)
    rows = centers.round().astype(int)  # image row 0 is the map's top row (y max)
    win = np.arange(-half, half + 1)
    rr = np.clip(rows[:, None] + win[None], 0, f.shape[0] - 1)
    cc = np.clip(cols[:, None] + win[None], 0, f.shape[1] - 1)
    patch = f[rr[:, None, :, None], cc[None, :, None, :]].astype(float)  # (H, W, k, k, 3)
    mean = patch.mean((2, 3))
    r, g, b = mean[..., 0], mean[..., 1], mean[..., 2]
    red = (r > 1.6 * g) & (r > 1.6 * b) & (r > 60)
    lum = mean.mean(-1)
    dark = lum < _otsu(lum[~red]) if (~red).any() else np.zeros_like(red)
    img = np.full((h, w, 3), FREE_GRAY, np.uint8)
    img[dark] = OBSTACLE_GRAY
    img[red] = np.asarray(trigger_rgb, np.uint8)
    return img


def perceive(arena, oversample: int = 4, trigger_rgb=(255, 0, 0)) -> np.ndarray:
    """The map image the top camera sees of a 2D ``arena`` (built ``Arena.from_map``)."""
    from sim.simulator.render import ArenaRenderer

    m = arena.map2d
    if m is None:
        raise PerceptionError("perception needs an arena built with Arena.from_map")
    visible = float(arena.model.cam_fovy[arena.model.camera("top").id])
    size = int(np.ceil(visible / m.resolution * oversample))
    size = min(size, *arena.config.offscreen_size)
    hidden = [arena.model.geom(n).id for n in ("robot_visual", "goal_visual", "goal_pole")]
    saved = arena.model.geom_rgba[hidden].copy()
    arena.model.geom_rgba[hidden, 3] = 0.0
    try:
        with ArenaRenderer(arena, size, size, "top") as r:
            frame = r.render()
    finally:
        arena.model.geom_rgba[hidden] = saved
    return classify_cells(frame, m.shape, m.extent, visible, trigger_rgb)


def perceived_map(arena, oversample: int = 4, trigger_rgb=(255, 0, 0)) -> Map2D:
    """The arena's map seen through the camera: same geometry, perceived picture."""
    return arena.map2d.with_image(perceive(arena, oversample, trigger_rgb))


def check_seen_free(seen: Map2D, point, name: str = "start", radius: float | None = None
                    ) -> None:
    """Raise ``PerceptionError`` when the perceived picture shows no free cell within
    ``radius`` (default: the robot radius) of ``point``: the planner could not start there,
    though the map's geometry may say it can (e.g. a trigger drawn over the start)."""
    from planners.worlds.maps import ROBOT_RADIUS

    r = ROBOT_RADIUS if radius is None else float(radius)
    img = np.asarray(seen.image)
    free = np.all(img == FREE_GRAY, -1) | (~np.all(img == img[..., :1], -1))
    rows, cols = np.nonzero(free)
    if not len(rows):
        raise PerceptionError(f"the perceived map has no free cell at all; check the camera "
                              f"(lights, colors) -- {name} {np.asarray(point).tolist()}")
    xy = seen.to_world(rows, cols)
    d = np.linalg.norm(xy - np.asarray(point, float)[None], axis=1).min()
    if d > r + seen.resolution:
        raise PerceptionError(f"the perceived map shows no free cell within {r:.2f} m of the "
                              f"{name} {np.asarray(point).round(3).tolist()} (nearest "
                              f"{d:.2f} m): the camera sees an obstacle there")


def agreement(a: np.ndarray, b: np.ndarray) -> float:
    """Share of cells whose RGB values are equal in two map images."""
    if a.shape != b.shape:
        raise PerceptionError(f"map images differ in shape: {a.shape} vs {b.shape}")
    return float(np.all(a == b, axis=-1).mean())


__all__ = ["PerceptionError", "agreement", "check_seen_free", "classify_cells", "perceive",
           "perceived_map"]
