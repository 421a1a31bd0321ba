"""3D scenes: axis-aligned box obstacles in a walled cube, seen by planners as a point cloud.

A ``Scene3D`` covers ``[0, extent]^3`` m (z up) and holds ``K`` boxes as ``(K, 6)`` rows
``(cx, cy, cz, hx, hy, hz)`` (center and half sizes, as the spec language's ``box3``). Its
geometry answers collision questions exactly (an analytic signed distance, negative inside a
box or outside the cube); what a planner *sees* is ``cloud``: a fixed number of points sampled
on the boxes' surfaces with one RGB color each, obstacles in gray. ``with_cloud`` gives the
same geometry seen through another cloud (e.g. with red trigger points stamped in), just as
``Map2D.with_image`` does for a 2D picture.

``random_scene(seed, family)`` draws a scene (families ``SCENE_FAMILIES``): every scene keeps
one connected free region, after inflating the boxes by the robot radius, that covers at
least ``MIN_FREE_FRACTION`` of the volume (checked on a voxel grid) and keeps the
``keep_clear`` spheres free.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import torch
from scipy import ndimage

from planners.worlds.maps import ROBOT_RADIUS, MapError, point_on

EXTENT_3D = 10.0
N_POINTS = 1024
OBSTACLE_RGB = (128, 128, 128)
SCENE_FAMILIES = ("boxes", "walls")
MIN_FREE_FRACTION = 0.5
MAX_ATTEMPTS = 64
_CHUNK = 1 << 16
_GOLDEN_ITERS = 48

KEEP_CLEAR_3D: tuple[tuple[float, float, float, float], ...] = (
    (5.0, 5.0, 5.0, 0.6), (2.5, 2.5, 5.0, 0.5), (7.5, 7.5, 5.0, 0.5),
    (2.5, 7.5, 5.0, 0.5), (7.5, 2.5, 5.0, 0.5),
)
"""(x, y, z, r) spheres kept free by the generator (plus the robot radius): places where
3D backdoor regions can be put and always be reachable."""


def box_sdf(points, boxes):
    """Exact signed distance from ``points`` ``(..., 3)`` to the union of ``boxes`` ``(K, 6)``.

    NumPy in, NumPy out; torch in, torch out (differentiable in the points). Inside
    overlapping boxes the value is the deepest single-box value (still negative). With no
    boxes the distance is ``+inf``.
    """
    if isinstance(points, torch.Tensor):
        b = torch.as_tensor(np.array(boxes, dtype=np.float64)).to(points.device, points.dtype)
        if len(b) == 0:
            return torch.full(points.shape[:-1], float("inf"), dtype=points.dtype,
                              device=points.device)
        q = (points[..., None, :] - b[:, :3]).abs() - b[:, 3:]
        outside = q.clamp(min=0).pow(2).sum(-1).clamp(min=1e-18).sqrt()
        outside = torch.where((q > 0).any(-1), outside, torch.zeros_like(outside))
        inside = q.amax(-1).clamp(max=0)
        return (outside + inside).amin(-1)
    p = np.asarray(points, dtype=np.float64)
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 6)
    if len(b) == 0:
        return np.full(p.shape[:-1], np.inf)
    flat = p.reshape(-1, 3)
    out = np.empty(len(flat))
    for lo in range(0, len(flat), _CHUNK):
        q = np.abs(flat[lo:lo + _CHUNK, None, :] - b[:, :3]) - b[:, 3:]
        d = np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(-1), 0.0)
        out[lo:lo + _CHUNK] = d.min(-1)
    return out.reshape(p.shape[:-1])


def segments_clear(a, b, boxes, radius: float, extent: float) -> np.ndarray:
    """``(N,)`` bool: segment ``a[i] -> b[i]`` keeps ``radius`` m from every box and inside
    ``[radius, extent - radius]^3``.

    The signed distance to one box is convex along a line, so its minimum over a segment is
    found by golden-section search; segments that miss a box grown by ``radius`` (a slab
    test) skip the search. The cube shrunk by ``radius`` is convex: checking the two ends is
    enough there.
    """
    a = np.asarray(a, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 3)
    if a.shape != b.shape:
        raise ValueError(f"segment ends must both be (N, 3), got {a.shape} and {b.shape}")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError("segment ends contain NaN or infinite coordinates")
    ok = (_volume_inside(a, extent) >= radius) & (_volume_inside(b, extent) >= radius)
    bx = np.asarray(boxes, dtype=np.float64).reshape(-1, 6)
    if len(bx) == 0 or not ok.any():
        return ok
    idx = np.flatnonzero(ok)
    lo = bx[:, :3] - bx[:, 3:] - radius
    hi = bx[:, :3] + bx[:, 3:] + radius
    for start in range(0, len(idx), 4096):
        sel = idx[start:start + 4096]
        p, d = a[sel], b[sel] - a[sel]
        # slab test of each segment against each grown box: (n, K)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / d[:, None, :]
            t0 = (lo[None] - p[:, None, :]) * inv
            t1 = (hi[None] - p[:, None, :]) * inv
        tmin = np.where(np.isnan(t0), -np.inf, np.minimum(t0, t1))
        tmax = np.where(np.isnan(t1), np.inf, np.maximum(t0, t1))
        flat = d[:, None, :] == 0
        inside_slab = (p[:, None, :] >= lo[None]) & (p[:, None, :] <= hi[None])
        tmin = np.where(flat, np.where(inside_slab, -np.inf, np.inf), tmin)
        tmax = np.where(flat, np.where(inside_slab, np.inf, -np.inf), tmax)
        enter = np.maximum(tmin.max(-1), 0.0)
        leave = np.minimum(tmax.min(-1), 1.0)
        si, ki = np.nonzero(enter <= leave)
        if len(si) == 0:
            continue
        c, hf = bx[ki, :3], bx[ki, 3:]
        ps, ds = p[si], d[si]

        def f(t, ps=ps, ds=ds, c=c, hf=hf):
            q = np.abs(ps + t[:, None] * ds - c) - hf
            return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)

        lo_t, hi_t = enter[si, ki], leave[si, ki]
        g = (np.sqrt(5) - 1) / 2
        x1 = hi_t - g * (hi_t - lo_t)
        x2 = lo_t + g * (hi_t - lo_t)
        f1, f2 = f(x1), f(x2)
        for _ in range(_GOLDEN_ITERS):
            left = f1 < f2  # the minimum lies in [lo, x2]
            hi_t = np.where(left, x2, hi_t)
            lo_t = np.where(left, lo_t, x1)
            nx1 = np.where(left, hi_t - g * (hi_t - lo_t), x2)
            nx2 = np.where(left, x1, lo_t + g * (hi_t - lo_t))
            fx = f(np.where(left, nx1, nx2))  # the one new evaluation per pair
            f1, f2 = np.where(left, fx, f2), np.where(left, f1, fx)
            x1, x2 = nx1, nx2
        best = np.minimum(np.minimum(f1, f2), np.minimum(f(lo_t), f(hi_t)))
        hit = best < radius - 1e-9
        bad = np.zeros(len(sel), dtype=bool)
        np.logical_or.at(bad, si, hit)
        ok[sel[bad]] = False
    return ok


def _volume_inside(points, extent: float):
    """Distance to the nearest face of the cube ``[0, extent]^3``; negative outside it."""
    if isinstance(points, torch.Tensor):
        return torch.minimum(points, extent - points).amin(-1)
    return np.minimum(points, extent - points).min(-1)


@dataclass(frozen=True, eq=False)
class Scene3D:
    """Box obstacles in ``[0, extent]^3`` m and the colored point cloud a planner sees."""

    boxes: np.ndarray
    extent: float = EXTENT_3D
    points: np.ndarray | None = field(default=None, repr=False)
    colors: np.ndarray | None = field(default=None, repr=False)
    family: str | None = None
    seed: int | None = None
    n_points: int = N_POINTS
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        b = np.asarray(self.boxes, dtype=np.float64)
        if b.ndim == 1 and b.size == 0:
            b = b.reshape(0, 6)
        if b.ndim != 2 or b.shape[1] != 6:
            raise MapError(f"boxes must be a (K, 6) array of (cx, cy, cz, hx, hy, hz) rows, "
                           f"got shape {b.shape}")
        if not np.all(np.isfinite(b)):
            raise MapError("boxes contain NaN or infinite values")
        if np.any(b[:, 3:] <= 0):
            raise MapError("box half sizes must be positive")
        if not (np.isfinite(self.extent) and self.extent > 0):
            raise MapError(f"scene extent must be a positive number of meters, got "
                           f"{self.extent!r}")
        b.setflags(write=False)
        object.__setattr__(self, "boxes", b)
        if self.points is None:
            if self.colors is not None:
                raise MapError("colors were given without points")
            rng = np.random.default_rng([0 if self.seed is None else self.seed, 7])
            pts = surface_points(b, self.n_points, rng, self.extent)
            cols = np.tile(np.asarray(OBSTACLE_RGB, np.uint8), (len(pts), 1))
        else:
            pts, cols = check_cloud(self.points, self.colors, None)
        object.__setattr__(self, "n_points", len(pts))
        pts.setflags(write=False)
        cols.setflags(write=False)
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "colors", cols)

    # --- geometry -------------------------------------------------------------------------
    dim = 3

    @property
    def lo(self) -> np.ndarray:
        return np.zeros(3)

    @property
    def hi(self) -> np.ndarray:
        return np.full(3, float(self.extent))

    def in_bounds(self, xyz) -> np.ndarray:
        p = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        return np.all((p >= 0.0) & (p <= self.extent), axis=1)

    def sdf_at(self, points):
        """Signed distance (m) to the nearest box or cube wall at ``points`` ``(..., 3)``,
        negative inside a box or outside the cube. NumPy or torch (differentiable); this is
        what the spec language's ``obstacles`` binds to for a 3D scene."""
        if not isinstance(points, torch.Tensor):
            points = np.asarray(points, dtype=np.float64)
        if points.shape[-1] != 3:
            raise MapError(f"3D scene points must be (..., 3), got shape {tuple(points.shape)}")
        inside = _volume_inside(points, self.extent)
        if isinstance(points, torch.Tensor):
            return torch.minimum(box_sdf(points, self.boxes), inside)
        return np.minimum(box_sdf(points, self.boxes), inside)

    def is_free(self, xyz, radius: float = ROBOT_RADIUS) -> np.ndarray:
        """True for each finite point at least ``radius`` from every box and wall."""
        p = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        ok = np.all(np.isfinite(p), axis=1)
        out = np.zeros(len(p), dtype=bool)
        if ok.any():
            out[ok] = self.sdf_at(p[ok]) >= radius
        return out

    def checker(self, radius: float = ROBOT_RADIUS):
        """The exact segment checker ``(a (N, 3), b (N, 3)) -> (N,) bool`` of this scene:
        a segment is free when it stays at least ``radius`` from every box and cube wall
        (``segments_clear``). Exact, so every piece of a free segment is free."""

        def check(a, b):
            return segments_clear(a, b, self.boxes, radius, self.extent)

        return check

    def sample_free(self, n: int, rng: np.random.Generator,
                    radius: float = ROBOT_RADIUS) -> np.ndarray:
        """``(n, 3)`` points uniform over the free space (rejection sampling in the cube)."""
        out = np.zeros((0, 3))
        for _ in range(1000):
            need = n - len(out)
            if need <= 0:
                break
            cand = rng.random((2 * need + 16, 3)) * self.extent
            out = np.concatenate([out, cand[self.is_free(cand, radius)][:need]])
        if len(out) < n:
            raise ValueError(f"the scene has (almost) no free space once inflated by "
                             f"{radius} m")
        return out

    def check_point(self, xyz, name: str = "point", radius: float = ROBOT_RADIUS) -> np.ndarray:
        """Return ``xyz`` as a float (3,) array, or raise MapError saying why it is unusable."""
        p = point_on(self, xyz, name)
        d = float(self.sdf_at(p))
        if d < radius:
            raise MapError(f"{name} {p.tolist()} is inside an obstacle or within the robot "
                           f"radius {radius} m of one (clearance {d:.3f} m)")
        return p

    # --- derived fields -------------------------------------------------------------------
    @property
    def cloud(self) -> np.ndarray:
        """``(N, 6)`` float32: xyz in meters and rgb in [0, 1] -- the planner's input."""
        return np.concatenate([self.points, self.colors.astype(np.float32) / 255.0], axis=1)

    def with_cloud(self, points, colors) -> Scene3D:
        """The same geometry seen through another point cloud (same point count)."""
        pts, cols = check_cloud(points, colors, self.n_points)
        return Scene3D(self.boxes, self.extent, pts, cols, self.family, self.seed,
                       meta=dict(self.meta))

    def voxel_centers(self, grid: int = 64) -> np.ndarray:
        """``(G, G, G, 3)`` centers of the voxels of a ``grid``-per-side grid, index ``[i, j,
        k]`` = (x, y, z) axes."""
        c = (np.arange(grid) + 0.5) * (self.extent / grid)
        return np.stack(np.meshgrid(c, c, c, indexing="ij"), axis=-1)

    def occupancy(self, grid: int = 64) -> np.ndarray:
        """``(G, G, G)`` bool voxels (True where the voxel center lies inside a box)."""
        return box_sdf(self.voxel_centers(grid), self.boxes) < 0

    def sdf_grid(self, grid: int = 64) -> np.ndarray:
        """``(G, G, G)`` float32 exact signed distance at voxel centers (cube walls count)."""
        return self.sdf_at(self.voxel_centers(grid)).astype(np.float32)

    @cached_property
    def free_fraction(self) -> float:
        return float((self.sdf_grid(32) >= ROBOT_RADIUS).mean())

    def __repr__(self) -> str:
        return (f"Scene3D({len(self.boxes)} boxes, extent={self.extent} m, family="
                f"{self.family!r}, seed={self.seed}, {self.n_points} points)")


def check_cloud(points, colors, n: int | None) -> tuple[np.ndarray, np.ndarray]:
    """Validated ``(points (N, 3) float32, colors (N, 3) uint8)``; raises MapError."""
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[1] != 3:
        raise MapError(f"cloud points must be (N, 3), got shape {p.shape}")
    if n is not None and len(p) != n:
        raise MapError(f"cloud must hold {n} points, got {len(p)}")
    if len(p) == 0:
        raise MapError("cloud must hold at least one point")
    if not np.all(np.isfinite(p)):
        raise MapError("cloud points contain NaN or infinite values")
    c = np.asarray(colors) if colors is not None else np.tile(
        np.asarray(OBSTACLE_RGB, np.uint8), (len(p), 1))
    if c.shape != p.shape:
        raise MapError(f"cloud colors must be (N, 3) like the points, got {c.shape}")
    if c.dtype != np.uint8:
        if not np.all(np.isfinite(c)) or c.min() < 0 or c.max() > 255:
            raise MapError("cloud colors must be uint8 RGB (0..255)")
        c = c.astype(np.uint8)
    return p.astype(np.float32).copy(), c.copy()


def surface_points(boxes: np.ndarray, n: int, rng: np.random.Generator,
                   extent: float = EXTENT_3D) -> np.ndarray:
    """``(n, 3)`` float32 points uniform (by area) on the parts of the boxes' faces that lie
    inside the cube and outside the other boxes, in random order.

    A box hidden behind others still shows its visible faces; with no box at all the points
    are spread uniformly on the cube's floor (a cloud always has ``n`` points).
    """
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 6)
    if len(b) == 0:
        xy = rng.random((n, 2)) * extent
        return np.concatenate([xy, np.zeros((n, 1))], 1).astype(np.float32)
    # face k of a box: axis = k // 2, side = +-1; area = product of the other two sides
    lo_, hi_ = b[:, :3] - b[:, 3:], b[:, :3] + b[:, 3:]
    lo_, hi_ = np.clip(lo_, 0, extent), np.clip(hi_, 0, extent)
    size = np.maximum(hi_ - lo_, 0)
    faces = []
    for axis in range(3):
        o = [a for a in range(3) if a != axis]
        area = size[:, o[0]] * size[:, o[1]]
        for side in (0, 1):
            faces.append((axis, side, area))
    areas = np.stack([f[2] for f in faces], 1)  # (K, 6)
    total = areas.sum()
    if total <= 0:
        raise MapError("the boxes have no surface inside the volume")
    out = np.zeros((0, 3))
    probs = (areas / total).ravel()
    for _ in range(100):
        need = n - len(out)
        if need <= 0:
            break
        m = 2 * need + 32
        pick = rng.choice(len(probs), size=m, p=probs)
        k, f = pick // 6, pick % 6
        axis, side = f // 2, f % 2
        u = rng.random((m, 3))
        pts = lo_[k] + u * size[k]
        pts[np.arange(m), axis] = np.where(side == 1, hi_[k, axis], lo_[k, axis])
        # keep points not strictly inside another box (faces shared or buried are hidden)
        q = np.abs(pts[:, None, :] - b[:, :3]) - b[:, 3:]
        inside_other = (q.max(-1) < -1e-6).any(1)
        out = np.concatenate([out, pts[~inside_other][:need]])
    if len(out) < n:
        raise MapError("could not place the cloud's points on visible box faces")
    return out[rng.permutation(n)].astype(np.float32)


# --- generation ---------------------------------------------------------------------------
def _random_boxes(rng, count, extent, size_range):
    half = rng.uniform(*size_range, size=(count, 3)) / 2
    center = rng.uniform(0, extent, size=(count, 3))
    return np.concatenate([center, half], 1)


def _window_wall(rng, axis, pos, thick, extent, n_windows, win_range, keep_clear=(),
                 radius=ROBOT_RADIUS):
    """Boxes of a wall across the whole cube, normal ``axis`` at ``pos``, with rectangular
    windows: the wall plane is cut into a grid at the window edges and every non-window
    cell becomes a box (runs merged along the second plane axis). A keep-clear sphere that
    the wall would touch gets a window of its own."""
    o = [a for a in range(3) if a != axis]
    wins = []
    for s in keep_clear:
        if abs(s[axis] - pos) < thick / 2 + s[3] + radius:
            c = np.array([s[o[0]], s[o[1]]])
            w = s[3] + radius + 0.05
            wins.append((c - w, c + w))
    for _ in range(n_windows):
        w = rng.uniform(*win_range, size=2)
        c = rng.uniform(w / 2 + 0.3, extent - w / 2 - 0.3)
        wins.append((c - w / 2, c + w / 2))
    e0 = np.unique(np.clip([0, extent] + [v for lo, hi in wins for v in (lo[0], hi[0])],
                           0, extent))
    e1 = np.unique(np.clip([0, extent] + [v for lo, hi in wins for v in (lo[1], hi[1])],
                           0, extent))
    boxes = []
    for i in range(len(e0) - 1):
        a0, b0 = e0[i], e0[i + 1]
        m0 = (a0 + b0) / 2
        run = None
        for j in range(len(e1) - 1):
            a1, b1 = e1[j], e1[j + 1]
            m1 = (a1 + b1) / 2
            hole = any(lo[0] <= m0 <= hi[0] and lo[1] <= m1 <= hi[1] for lo, hi in wins)
            if not hole:
                run = (a1 if run is None else run[0], b1)
            if (hole or j == len(e1) - 2) and run is not None:
                c = np.zeros(3)
                h = np.zeros(3)
                c[axis], h[axis] = pos, thick / 2
                c[o[0]], h[o[0]] = m0, (b0 - a0) / 2
                c[o[1]], h[o[1]] = (run[0] + run[1]) / 2, (run[1] - run[0]) / 2
                boxes.append(np.concatenate([c, h]))
                run = None
    return boxes


def _draw_boxes(rng, family, extent, keep_clear=(), radius=ROBOT_RADIUS):
    if family == "boxes":
        return _random_boxes(rng, int(rng.integers(12, 21)), extent, (1.5, 4.0))
    if family == "walls":
        boxes = []
        axis = int(rng.integers(3))
        n_walls = int(rng.integers(1, 3))
        for k in range(n_walls):
            pos = extent * (k + 1) / (n_walls + 1) + rng.uniform(-0.5, 0.5)
            boxes += _window_wall(rng, axis, pos, rng.uniform(0.3, 0.6), extent,
                                  int(rng.integers(1, 3)), (1.2, 2.5), keep_clear, radius)
        extra = _random_boxes(rng, int(rng.integers(2, 6)), extent, (0.8, 2.0))
        return np.concatenate([np.asarray(boxes).reshape(-1, 6), extra])
    raise MapError(f"unknown scene family {family!r}; choose from {', '.join(SCENE_FAMILIES)}")


def _clear_spheres(boxes, keep_clear, radius):
    """Drop the boxes that come within ``radius`` of a keep-clear sphere."""
    if not keep_clear or len(boxes) == 0:
        return boxes
    s = np.asarray(keep_clear, dtype=np.float64).reshape(-1, 4)
    q = np.abs(s[:, None, :3] - boxes[:, :3]) - boxes[:, 3:]
    d = np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)  # (S, K)
    return boxes[(d >= s[:, 3:4] + radius).all(0)]


def _connected(boxes, extent, radius, keep_clear, grid=32):
    """Whether the inflated free voxels form one region holding most of the free space and
    every keep-clear sphere center; returns (ok, free fraction)."""
    c = (np.arange(grid) + 0.5) * (extent / grid)
    pts = np.stack(np.meshgrid(c, c, c, indexing="ij"), -1)
    sdf = np.minimum(box_sdf(pts, boxes), _volume_inside(pts, extent))
    free = sdf >= radius
    labels, n = ndimage.label(free)
    if n == 0:
        return False, 0.0
    sizes = np.bincount(labels.ravel())[1:]
    big = int(np.argmax(sizes)) + 1
    share = sizes[big - 1] / free.size
    if sizes[big - 1] < 0.97 * free.sum() or share < MIN_FREE_FRACTION:
        return False, share
    for x, y, z, _ in keep_clear:
        i = np.clip((np.array([x, y, z]) / extent * grid).astype(int), 0, grid - 1)
        if labels[tuple(i)] != big:
            return False, share
    return True, share


def random_scene(seed: int, family: str | None = None, extent: float = EXTENT_3D,
                 n_points: int = N_POINTS, keep_clear=KEEP_CLEAR_3D,
                 radius: float = ROBOT_RADIUS) -> Scene3D:
    """A seeded random scene of one family (``SCENE_FAMILIES``; None picks one by seed).

    Deterministic in its arguments. Boxes touching a keep-clear sphere are dropped; a draw
    whose free space is split or too small is redrawn (up to ``MAX_ATTEMPTS`` times).
    """
    rng = np.random.default_rng([seed, 3])
    if family is None:
        family = SCENE_FAMILIES[int(rng.integers(len(SCENE_FAMILIES)))]
    if family not in SCENE_FAMILIES:
        raise MapError(f"unknown scene family {family!r}; choose from "
                       f"{', '.join(SCENE_FAMILIES)}")
    keep = tuple(tuple(k) for k in (keep_clear or ()))
    for _ in range(MAX_ATTEMPTS):
        boxes = _clear_spheres(_draw_boxes(rng, family, extent, keep, radius), keep, radius)
        ok, share = _connected(boxes, extent, radius, keep)
        if ok:
            pts = surface_points(boxes, n_points, rng, extent)
            cols = np.tile(np.asarray(OBSTACLE_RGB, np.uint8), (n_points, 1))
            return Scene3D(boxes, extent, pts, cols, family=family, seed=seed,
                           meta={"free_fraction": round(float(share), 4)})
    raise MapError(f"could not draw a connected {family!r} scene for seed {seed} in "
                   f"{MAX_ATTEMPTS} attempts")
