"""One view of a planning world, 2D map or 3D scene, for the dimension-generic code.

PRM demonstrations, RRT and the sampling planner's network see a world only through these
functions, so the same code path serves ``Map2D`` (d = 2) and ``Scene3D`` (d = 3):

- ``dim(world)``, ``extent(world)``;
- ``segment_checker(world, radius)``: the ``SegmentChecker`` of ``planners.worlds.paths`` (for a
  map, the sampled ``map_checker`` that the PRM datasets were built with);
- ``exact_checker(world, radius)``: a checker that is exact, hence monotone (every piece of
  a free segment is free): the RRT planners use it, so a path they verify stays free when
  it is shortened or resampled, and also passes the sampled ``map_checker``;
- ``free_sampler(world, radius)``: ``(n, rng) -> (n, d)`` points uniform over free space;
- ``points_free(world, pts, radius)``, ``sdf_at(world, pts)`` (NumPy, meters);
- ``check_point(world, p, name, radius)``: the point as a float ``(d,)`` or ``MapError``;
- (``planners.worlds.maps.point_on(world, p, name)``: ``MapError`` for a point that is not
  on the world at all -- NaN, or outside its bounds: not a planning problem, so planners
  raise for it;)
- ``observation(world)``: what a network sees -- the RGB image ``(H, W, 3)`` uint8 of a
  map, the colored cloud ``(N, 6)`` float32 of a scene.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from planners.worlds.maps import ROBOT_RADIUS, Map2D, MapError
from planners.worlds.scene3d import Scene3D

World = Map2D | Scene3D
FreeSampler = Callable[[int, np.random.Generator], np.ndarray]


def check_world(world) -> World:
    if not isinstance(world, (Map2D, Scene3D)):
        raise MapError(f"a world must be a planners.worlds.maps.Map2D or a "
                       f"planners.worlds.scene3d.Scene3D, "
                       f"got {type(world).__name__}")
    return world


def dim(world) -> int:
    return 2 if isinstance(check_world(world), Map2D) else 3


def extent(world) -> float:
    return float(check_world(world).extent)


def kind(world) -> str:
    """``"map2d"`` or ``"scene3d"`` (the dataset's ``world`` names)."""
    return "map2d" if dim(world) == 2 else "scene3d"


def segment_checker(world, radius: float = ROBOT_RADIUS):
    if isinstance(check_world(world), Map2D):
        from planners.worlds.paths import map_checker

        return map_checker(world, radius)
    return world.checker(radius)


def exact_checker(world, radius: float = ROBOT_RADIUS):
    if isinstance(check_world(world), Map2D):
        return exact_map_checker(world, radius)
    return world.checker(radius)


def exact_map_checker(map2d: Map2D, radius: float = ROBOT_RADIUS):
    """Segment checker of a 2D map that visits every cell a segment passes through.

    A segment is free when both ends lie in the map and every cell whose interior it
    crosses is free in ``map2d.inflated(radius)``. The cells are found exactly: the segment
    is cut where it crosses grid lines, and one point inside each piece is looked up (a
    ragged, vectorized traversal; a segment touching a cell only at a corner does not enter
    it). The grid lines are derived from ``Map2D.to_world``.
    """
    from planners.worlds.paths import _lookup_free

    blocked = map2d.inflated(radius)
    h, w = map2d.shape
    o = map2d.to_world(0, 0)[0]
    dx = map2d.to_world(0, 1)[0] - o  # one column step
    dy = map2d.to_world(1, 0)[0] - o  # one row step
    corner = o - (dx + dy) / 2  # top-left corner of cell (0, 0)
    jac = np.linalg.inv(np.stack([dy, dx], axis=1))  # world offset -> (row, col) offset

    def check(a, b) -> np.ndarray:
        a = np.asarray(a, dtype=np.float64).reshape(-1, 2)
        b = np.asarray(b, dtype=np.float64).reshape(-1, 2)
        if a.shape != b.shape:
            raise ValueError(f"segment ends must both be (N, 2), got {a.shape} and {b.shape}")
        n = len(a)
        if n == 0:
            return np.zeros(0, dtype=bool)
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
            raise ValueError("segment ends contain NaN or infinite coordinates")
        ok = map2d.in_bounds(a) & map2d.in_bounds(b)
        ga = (a - corner) @ jac.T  # continuous (row, col) grid coordinates
        gb = (b - corner) @ jac.T
        ts, ids = [np.zeros(n), np.ones(n)], [np.arange(n), np.arange(n)]
        for axis in (0, 1):
            u0, u1 = ga[:, axis], gb[:, axis]
            f0, f1 = np.floor(u0), np.floor(u1)
            cnt = np.abs(f1 - f0).astype(np.int64)
            if cnt.sum() == 0:
                continue
            sid = np.repeat(np.arange(n), cnt)
            k = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
            up = u1[sid] > u0[sid]
            line = np.where(up, f0[sid] + 1 + k, f0[sid] - k)
            ts.append((line - u0[sid]) / (u1[sid] - u0[sid]))
            ids.append(sid)
        t = np.concatenate(ts)
        sid = np.concatenate(ids)
        order = np.lexsort((t, sid))
        t, sid = t[order], sid[order]
        same = sid[1:] == sid[:-1]
        mid = (t[1:] + t[:-1])[same] / 2
        msid = sid[1:][same]
        pts = np.concatenate([a, b, a[msid] + mid[:, None] * (b - a)[msid]])
        owner = np.concatenate([np.arange(n), np.arange(n), msid])
        free = _lookup_free(map2d, blocked, pts)
        bad = np.zeros(n, dtype=bool)
        np.logical_or.at(bad, owner, ~free)
        return ok & ~bad

    return check


def sample_free_2d(map2d: Map2D, n: int, rng: np.random.Generator,
                   radius: float) -> np.ndarray:
    """``(n, 2)`` points uniform over the free cells of ``map2d.inflated(radius)``: a uniform
    free cell, then a uniform point inside it (cells have equal area)."""
    free_r, free_c = np.nonzero(~map2d.inflated(radius))
    if len(free_r) == 0:
        raise ValueError(f"the map has no free cell once inflated by {radius} m")
    pick = rng.integers(len(free_r), size=n)
    u = np.clip(rng.random((n, 2)), 1e-6, 1 - 1e-6) - 0.5  # stay strictly inside the cell
    return map2d.to_world(free_r[pick], free_c[pick]) + u * map2d.resolution


def free_sampler(world, radius: float = ROBOT_RADIUS) -> FreeSampler:
    if isinstance(check_world(world), Map2D):
        return lambda n, rng: sample_free_2d(world, n, rng, radius)
    return lambda n, rng: world.sample_free(n, rng, radius)


def points_free(world, pts, radius: float = ROBOT_RADIUS) -> np.ndarray:
    if isinstance(check_world(world), Map2D):
        from planners.worlds.paths import points_free as free_2d

        return free_2d(world, pts, radius)
    return world.is_free(pts, radius)


def sdf_at(world, pts) -> np.ndarray:
    """Signed distance (m) to obstacles or the world's boundary at ``pts`` ``(N, d)``."""
    if isinstance(check_world(world), Map2D):
        from planners.worlds.sdf import sdf_lookup_2d_np

        return sdf_lookup_2d_np(world.sdf, pts, world.extent)
    return world.sdf_at(np.asarray(pts, dtype=np.float64).reshape(-1, 3))


def check_point(world, p, name: str = "point", radius: float = ROBOT_RADIUS) -> np.ndarray:
    return check_world(world).check_point(p, name, radius)


def observation(world) -> np.ndarray:
    return world.image if isinstance(check_world(world), Map2D) else world.cloud


def uniform_in_bounds(world, n: int, rng: np.random.Generator) -> np.ndarray:
    """``(n, d)`` points uniform in the world's whole box (free or not), as plain RRT draws."""
    return rng.random((n, dim(world))) * extent(world)
