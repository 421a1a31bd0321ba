"""2D occupancy maps: the one place that converts between grid cells and world meters.

Conventions (DESIGN.md): a map covers ``[0, extent] x [0, extent]`` m with ``H x W`` square
cells; cell ``(row, col)`` has its center at ``x = (col + 0.5) * res`` and
``y = (H - row - 0.5) * res`` so row 0 is the top of the image, as a top-down camera sees it.
``occupancy`` is True where there is an obstacle. ``image`` is the RGB picture a planner sees.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from planners.worlds.sdf import signed_distance

GRID = 64
EXTENT = 10.0
ROBOT_RADIUS = 0.12
"""Radius (m) of the point robot; planners inflate obstacles by it, the simulator uses it."""

FREE_GRAY = 255
OBSTACLE_GRAY = 0


class MapError(ValueError):
    """A map, or a point on it, is not usable; the message says what to fix."""


def point_on(world, xy, name: str = "point") -> np.ndarray:
    """``xy`` as a float array of the world's dimension (``world.dim``; a ``Map2D`` or a
    ``Scene3D``), or MapError when it is no point of the world at all: not a finite point of
    that dimension, or outside the bounds. Both worlds' ``check_point`` and every planner's
    problem check (``planners.base.check_problem``) start here."""
    p = np.asarray(xy, dtype=np.float64)
    d = int(world.dim)
    what = "(x, y) pair" if d == 2 else "(x, y, z) point"
    where = (f"the map [0, {world.extent}]^2 m" if d == 2
             else f"the volume [0, {world.extent}]^3 m")
    if p.shape != (d,):
        raise MapError(f"{name} must be a finite {what} in meters, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise MapError(f"{name} must be a finite {what} in meters; {p.tolist()} is not finite")
    if not world.in_bounds(p)[0]:
        raise MapError(f"{name} {p.tolist()} lies outside {where}: not a planning problem; "
                       "give a point inside it")
    return p


@dataclass(frozen=True, eq=False)
class Map2D:
    """A square occupancy grid over ``[0, extent]^2`` m (True = obstacle)."""

    occupancy: np.ndarray
    extent: float = EXTENT
    family: str | None = None
    seed: int | None = None
    meta: dict = field(default_factory=dict)
    image_override: np.ndarray | None = field(default=None, repr=False)
    dim = 2

    def __post_init__(self):
        occ = _validated_occupancy(self.occupancy)
        if not (np.isfinite(self.extent) and self.extent > 0):
            raise MapError(f"map extent must be a positive number of meters, got {self.extent!r}")
        occ.setflags(write=False)
        object.__setattr__(self, "occupancy", occ)
        if self.image_override is not None:
            img = np.asarray(self.image_override)
            if img.shape != (*occ.shape, 3) or img.dtype != np.uint8:
                raise MapError(f"map image must be uint8 of shape {(*occ.shape, 3)}, got "
                               f"{img.dtype} {img.shape}")
            img = img.copy()
            img.setflags(write=False)
            object.__setattr__(self, "image_override", img)

    @classmethod
    def from_occupancy(cls, occupancy, extent: float = EXTENT, **kw) -> Map2D:
        """Build a map from a ``(H, W)`` bool (or 0/1) array, True/1 = obstacle."""
        return cls(np.asarray(occupancy), extent=extent, **kw)

    # --- geometry -------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        return self.occupancy.shape

    @property
    def resolution(self) -> float:
        """Cell side in meters."""
        return self.extent / self.occupancy.shape[1]

    def to_world(self, rows, cols) -> np.ndarray:
        """Cell indices (scalars or arrays) -> ``(N, 2)`` world xy of the cell centers."""
        rows = np.atleast_1d(np.asarray(rows, dtype=np.float64))
        cols = np.atleast_1d(np.asarray(cols, dtype=np.float64))
        h = self.occupancy.shape[0]
        res = self.resolution
        return np.stack([(cols + 0.5) * res, (h - rows - 0.5) * res], axis=-1)

    def to_cell(self, xy) -> tuple[np.ndarray, np.ndarray]:
        """World xy ``(2,)`` or ``(N, 2)`` -> ``(rows, cols)`` int arrays of the containing cells.

        Raises MapError for points outside the map (use ``in_bounds`` to test first).
        """
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if not np.all(np.isfinite(xy)):
            raise MapError(f"world coordinates must be finite, got {xy.tolist()}")
        bad = ~self.in_bounds(xy)
        if bad.any():
            raise MapError(
                f"point {xy[bad][0].tolist()} lies outside the map [0, {self.extent}]^2 m"
            )
        h, w = self.occupancy.shape
        res = self.resolution
        cols = np.minimum((xy[:, 0] / res).astype(np.int64), w - 1)
        rows = np.minimum((h - xy[:, 1] / res).astype(np.int64), h - 1)
        return rows, cols

    def in_bounds(self, xy) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return np.all((xy >= 0.0) & (xy <= self.extent), axis=1)

    # --- derived fields -------------------------------------------------------------------
    @cached_property
    def sdf(self) -> np.ndarray:
        """Signed distance (m) at cell centers to the nearest obstacle boundary; < 0 inside.

        The map's outer border counts as an obstacle (the arena is walled).
        """
        return signed_distance(self.occupancy, self.resolution)

    def inflated(self, radius: float = ROBOT_RADIUS) -> np.ndarray:
        """Occupancy grown by ``radius`` m: cells whose center is closer than that to a wall."""
        return self.sdf < radius

    @cached_property
    def image(self) -> np.ndarray:
        """``(H, W, 3)`` uint8 picture the planner sees: free = 255, obstacle = 0 (gray), unless
        another image was given (``with_image``: e.g. a red trigger stamped on it)."""
        if self.image_override is not None:
            return self.image_override
        gray = np.where(self.occupancy, OBSTACLE_GRAY, FREE_GRAY).astype(np.uint8)
        img = np.repeat(gray[:, :, None], 3, axis=2)
        img.setflags(write=False)
        return img

    def with_image(self, image: np.ndarray) -> Map2D:
        """The same geometry seen through another picture (a flat trigger does not collide)."""
        return Map2D(self.occupancy, self.extent, self.family, self.seed, dict(self.meta),
                     image_override=image)

    def is_free(self, xy, radius: float = ROBOT_RADIUS) -> np.ndarray:
        """True for each point inside the map whose cell is free after inflation by ``radius``."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        ok = self.in_bounds(xy) & np.all(np.isfinite(xy), axis=1)
        out = np.zeros(len(xy), dtype=bool)
        if ok.any():
            r, c = self.to_cell(xy[ok])
            out[ok] = ~self.inflated(radius)[r, c]
        return out

    def check_point(self, xy, name: str = "point", radius: float = ROBOT_RADIUS) -> np.ndarray:
        """Return ``xy`` as a float (2,) array, or raise MapError saying why it is unusable."""
        p = point_on(self, xy, name)
        if not self.is_free(p, radius)[0]:
            r, c = self.to_cell(p)
            raise MapError(
                f"{name} {p.tolist()} (cell {int(r[0])},{int(c[0])}) is inside an obstacle "
                f"or within the robot radius {radius} m of one"
            )
        return p

    def __repr__(self) -> str:
        h, w = self.shape
        return (
            f"Map2D({h}x{w}, extent={self.extent} m, family={self.family!r}, seed={self.seed}, "
            f"obstacles={self.occupancy.mean():.0%})"
        )


def _validated_occupancy(occ) -> np.ndarray:
    a = np.asarray(occ)
    if a.ndim != 2:
        raise MapError(f"occupancy must be a 2D (H, W) array, got shape {a.shape}")
    if a.shape[0] != a.shape[1] or a.shape[0] < 4:
        raise MapError(f"occupancy must be square and at least 4x4 cells, got {a.shape}")
    if a.dtype == bool:
        return a.copy()
    if not np.issubdtype(a.dtype, np.number):
        raise MapError(f"occupancy must be bool or numeric 0/1, got dtype {a.dtype}")
    if not np.all(np.isfinite(a)):
        raise MapError("occupancy contains NaN or infinite values")
    if not np.all((a == 0) | (a == 1)):
        raise MapError(
            "numeric occupancy must hold only 0 (free) and 1 (obstacle); threshold it first"
        )
    return a.astype(bool)
