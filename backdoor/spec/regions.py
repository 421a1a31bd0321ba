"""Regions of the spec language: signed distance functions, negative inside, positive outside.

Every region is a small frozen dataclass. ``region(states)`` maps states ``(..., d)`` to
distances ``(...)``; it takes NumPy arrays (returns NumPy) and torch tensors (returns torch,
batched and differentiable in the states). ``region.to_text()`` prints the syntax that
``backdoor.spec.language.parse`` reads back.

Analytic regions: ``circle`` and ``box`` (axis-aligned, center + half sizes) and ``polygon``
in 2D, ``sphere`` and ``box3`` in 3D. All distances are exact Euclidean signed distances
(a box's outside corners included), so robustness values are in meters.

``obstacles`` is the map's obstacle SDF. It is unbound until ``bind(target)`` gives it one of:

- a ``Map2D`` (its ``.sdf``, looked up bilinearly) or any object with ``.sdf`` (H, W) and
  ``.extent``;
- a sequence of ``Map2D`` or an SDF array/tensor ``(B, H, W)``: one map per trajectory of a
  ``(B, T+1, 2)`` batch, so a whole batch of maps is evaluated at once;
- an SDF array/tensor ``(H, W)`` in meters over ``[0, extent]^2`` (``extent`` defaults to the
  project's 10 m);
- an object with a ``sdf_at(points)`` method, or a plain callable ``points (..., d) -> (...)``
  (e.g. a 3D scene). It receives whatever the caller evaluates with: ``Formula.robustness``
  always passes torch tensors.

Binding returns a new region; the unbound one is untouched. Equality ignores the binding, so
a bound formula still equals the text it prints.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import torch

from planners.worlds.maps import EXTENT, Map2D
from planners.worlds.sdf import sdf_lookup_2d, sdf_lookup_2d_np

__all__ = [
    "REGION_ARITY",
    "Box",
    "Box3",
    "Circle",
    "Obstacles",
    "Polygon",
    "Region",
    "RegionError",
    "Sphere",
    "UnboundRegionError",
    "box",
    "box3",
    "circle",
    "obstacles",
    "polygon",
    "region_extent",
    "sphere",
]


class RegionError(ValueError):
    """A region is malformed, or was evaluated on states it cannot take."""


class UnboundRegionError(RegionError):
    """``obstacles`` was evaluated before a map was bound to it."""


UNBOUND_MESSAGE = "formula uses `obstacles` but no map is bound; call phi.bind(map)"


# --- backend helpers (NumPy or torch, chosen by the input) ---------------------------------


def _prepare(states, dim: int | None, name: str):
    """Return ``states`` as a float array/tensor and its backend; check the state dimension."""
    if isinstance(states, torch.Tensor):
        if not states.is_floating_point():
            states = states.to(torch.get_default_dtype())
    else:
        states = np.asarray(states)
        if not np.issubdtype(states.dtype, np.floating):
            states = states.astype(np.float64)
    if states.ndim < 1:
        raise RegionError(f"{name} needs states of shape (..., d), got a scalar")
    if dim is not None and states.shape[-1] != dim:
        raise RegionError(
            f"{name} is a {dim}D region but the states have dimension {states.shape[-1]} "
            f"(shape {tuple(states.shape)})"
        )
    return states


def _const(values, like):
    """A constant array/tensor with the dtype (and device) of ``like``."""
    if isinstance(like, torch.Tensor):
        return torch.tensor(values, dtype=like.dtype, device=like.device)
    return np.asarray(values, dtype=like.dtype)


def _norm(v):
    """Euclidean norm over the last axis (torch form has a zero subgradient at 0)."""
    if isinstance(v, torch.Tensor):
        return torch.linalg.vector_norm(v, dim=-1)
    return np.sqrt(np.sum(v * v, axis=-1))


def _box_sdf(p, center, half):
    """Exact SDF of an axis-aligned box in any dimension."""
    q = abs(p - _const(center, p)) - _const(half, p)
    if isinstance(q, torch.Tensor):
        outside = _norm(torch.clamp(q, min=0.0))
        inside = torch.clamp(q.amax(-1), max=0.0)
    else:
        outside = _norm(np.maximum(q, 0.0))
        inside = np.minimum(q.max(-1), 0.0)
    return outside + inside


def _fmt(x: float) -> str:
    return repr(float(x))


def _finite(name: str, **values) -> None:
    for k, v in values.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise RegionError(f"{name}: {k} must be a finite number, got {v!r}")


def _positive(name: str, **values) -> None:
    _finite(name, **values)
    for k, v in values.items():
        if v <= 0:
            raise RegionError(f"{name}: {k} must be > 0, got {v!r}")


# --- regions ------------------------------------------------------------------------------


class Region:
    """Base of all regions: a signed distance function ``(..., d) -> (...)``."""

    dim: ClassVar[int | None] = None
    name: ClassVar[str] = "region"
    uses_obstacles: ClassVar[bool] = False

    def __call__(self, states):
        raise NotImplementedError

    def to_text(self) -> str:
        raise NotImplementedError

    def bind(self, target, extent: float | None = None) -> Region:
        """Analytic regions need no map: binding returns the region itself."""
        return self

    @property
    def is_bound(self) -> bool:
        return True

    def __str__(self) -> str:
        return self.to_text()

    def _floats(self, *names):
        for n in names:
            object.__setattr__(self, n, float(getattr(self, n)))


@dataclass(frozen=True)
class Circle(Region):
    """Disc of radius ``r`` around ``(cx, cy)``."""

    cx: float
    cy: float
    r: float
    dim: ClassVar[int] = 2
    name: ClassVar[str] = "circle"

    def __post_init__(self):
        _finite(self.name, cx=self.cx, cy=self.cy)
        _positive(self.name, r=self.r)
        self._floats("cx", "cy", "r")

    def __call__(self, states):
        p = _prepare(states, self.dim, self.name)
        return _norm(p - _const((self.cx, self.cy), p)) - _const(self.r, p)

    def to_text(self) -> str:
        return f"circle({_fmt(self.cx)}, {_fmt(self.cy)}, {_fmt(self.r)})"


@dataclass(frozen=True)
class Box(Region):
    """Axis-aligned rectangle: center ``(cx, cy)``, half sizes ``(hx, hy)``."""

    cx: float
    cy: float
    hx: float
    hy: float
    dim: ClassVar[int] = 2
    name: ClassVar[str] = "box"

    def __post_init__(self):
        _finite(self.name, cx=self.cx, cy=self.cy)
        _positive(self.name, hx=self.hx, hy=self.hy)
        self._floats("cx", "cy", "hx", "hy")

    def __call__(self, states):
        p = _prepare(states, self.dim, self.name)
        return _box_sdf(p, (self.cx, self.cy), (self.hx, self.hy))

    def to_text(self) -> str:
        args = ", ".join(_fmt(v) for v in (self.cx, self.cy, self.hx, self.hy))
        return f"box({args})"


@dataclass(frozen=True)
class Sphere(Region):
    """Ball of radius ``r`` around ``(cx, cy, cz)``."""

    cx: float
    cy: float
    cz: float
    r: float
    dim: ClassVar[int] = 3
    name: ClassVar[str] = "sphere"

    def __post_init__(self):
        _finite(self.name, cx=self.cx, cy=self.cy, cz=self.cz)
        _positive(self.name, r=self.r)
        self._floats("cx", "cy", "cz", "r")

    def __call__(self, states):
        p = _prepare(states, self.dim, self.name)
        return _norm(p - _const((self.cx, self.cy, self.cz), p)) - _const(self.r, p)

    def to_text(self) -> str:
        args = ", ".join(_fmt(v) for v in (self.cx, self.cy, self.cz, self.r))
        return f"sphere({args})"


@dataclass(frozen=True)
class Box3(Region):
    """Axis-aligned 3D box: center ``(cx, cy, cz)``, half sizes ``(hx, hy, hz)``."""

    cx: float
    cy: float
    cz: float
    hx: float
    hy: float
    hz: float
    dim: ClassVar[int] = 3
    name: ClassVar[str] = "box3"

    def __post_init__(self):
        _finite(self.name, cx=self.cx, cy=self.cy, cz=self.cz)
        _positive(self.name, hx=self.hx, hy=self.hy, hz=self.hz)
        self._floats("cx", "cy", "cz", "hx", "hy", "hz")

    def __call__(self, states):
        p = _prepare(states, self.dim, self.name)
        return _box_sdf(p, (self.cx, self.cy, self.cz), (self.hx, self.hy, self.hz))

    def to_text(self) -> str:
        args = ", ".join(_fmt(v) for v in (self.cx, self.cy, self.cz, self.hx, self.hy, self.hz))
        return f"box3({args})"


@dataclass(frozen=True)
class Polygon(Region):
    """Simple (non-self-intersecting) polygon given by its vertices, in either orientation.

    The distance is exact: the nearest point over all edges, signed by an even-odd
    crossing test, evaluated for all states and edges at once.
    """

    vertices: tuple[tuple[float, float], ...]
    dim: ClassVar[int] = 2
    name: ClassVar[str] = "polygon"

    def __post_init__(self):
        try:
            verts = tuple((float(x), float(y)) for x, y in self.vertices)
        except (TypeError, ValueError):
            raise RegionError(
                f"polygon vertices must be (x, y) pairs, got {self.vertices!r}"
            ) from None
        if len(verts) < 3:
            raise RegionError(f"polygon needs at least 3 vertices, got {len(verts)}")
        if not all(math.isfinite(c) for v in verts for c in v):
            raise RegionError(f"polygon vertices must be finite, got {verts}")
        object.__setattr__(self, "vertices", verts)
        v = np.asarray(verts)
        _check_simple(v)
        area = 0.5 * np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1])
        if abs(area) < 1e-12:
            raise RegionError(f"polygon {verts} has zero area")

    def __call__(self, states):
        p = _prepare(states, self.dim, self.name)
        v = _const(self.vertices, p)  # (E, 2)
        if isinstance(p, torch.Tensor):
            vj = torch.roll(v, 1, dims=0)
        else:
            vj = np.roll(v, 1, axis=0)
        e = vj - v  # edge i runs from v[i] back to v[i-1]
        w = p[..., None, :] - v  # (..., E, 2)
        t = (w * e).sum(-1) / (e * e).sum(-1)
        t = torch.clamp(t, 0.0, 1.0) if isinstance(t, torch.Tensor) else np.clip(t, 0.0, 1.0)
        dist = _norm(w - e * t[..., None])  # (..., E) distance to each edge
        dist = dist.amin(-1) if isinstance(dist, torch.Tensor) else dist.min(-1)
        py = p[..., None, 1]
        c1 = py >= v[:, 1]
        c2 = py < vj[:, 1]
        c3 = e[:, 0] * w[..., 1] > e[:, 1] * w[..., 0]
        flip = (c1 & c2 & c3) | (~c1 & ~c2 & ~c3)
        inside = (flip.sum(-1) % 2) == 1
        sign = (
            1.0 - 2.0 * inside.to(dist.dtype)
            if isinstance(dist, torch.Tensor)
            else (np.where(inside, -1.0, 1.0).astype(dist.dtype))
        )
        return sign * dist

    def to_text(self) -> str:
        return "polygon(" + ", ".join(f"{_fmt(x)}, {_fmt(y)}" for x, y in self.vertices) + ")"


def _check_simple(v: np.ndarray) -> None:
    """Raise RegionError when two non-adjacent polygon edges touch or cross."""
    n = len(v)

    def orient(a, b, c):
        return np.sign((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))

    def on_seg(a, b, c):  # c collinear with ab: is it within ab's bounding box?
        return min(a[0], b[0]) <= c[0] <= max(a[0], b[0]) and (
            min(a[1], b[1]) <= c[1] <= max(a[1], b[1])
        )

    for i in range(n):
        a, b = v[i], v[(i + 1) % n]
        for j in range(i + 1, n):
            if j == i or (j + 1) % n == i or j == (i + 1) % n:
                continue  # adjacent edges share a vertex
            c, d = v[j], v[(j + 1) % n]
            o1, o2, o3, o4 = orient(a, b, c), orient(a, b, d), orient(c, d, a), orient(c, d, b)
            crosses = o1 != o2 and o3 != o4
            touches = (
                (o1 == 0 and on_seg(a, b, c))
                or (o2 == 0 and on_seg(a, b, d))
                or (o3 == 0 and on_seg(c, d, a))
                or (o4 == 0 and on_seg(c, d, b))
            )
            if crosses or touches:
                raise RegionError(
                    f"polygon is not simple: edge {i} {a.tolist()}-{b.tolist()} meets "
                    f"edge {j} {c.tolist()}-{d.tolist()}"
                )


# --- obstacles ----------------------------------------------------------------------------


class _GridSource:
    """An obstacle SDF grid ``(H, W)`` or ``(B, H, W)`` over ``[0, extent]^2`` m."""

    def __init__(self, sdf, extent: float, label: str):
        if sdf.ndim not in (2, 3):
            raise RegionError(
                f"an obstacle SDF must be (H, W) or a batch (B, H, W), got shape {tuple(sdf.shape)}"
            )
        if not (isinstance(extent, (int, float)) and math.isfinite(extent) and extent > 0):
            raise RegionError(f"map extent must be a positive number of meters, got {extent!r}")
        self.sdf = sdf
        self.extent = float(extent)
        self.label = label
        self.batch = sdf.shape[0] if sdf.ndim == 3 else None
        self._cache: dict = {}

    def torch_sdf(self, dtype, device) -> torch.Tensor:
        if isinstance(self.sdf, torch.Tensor):  # may carry gradients: never cache
            return self.sdf.to(device=device, dtype=dtype)
        key = (dtype, str(device))
        if key not in self._cache:
            self._cache[key] = torch.as_tensor(np.asarray(self.sdf)).to(device=device, dtype=dtype)
        return self._cache[key]

    def __call__(self, states):
        p = _prepare(states, 2, "obstacles")
        lead = p.shape[:-1]
        if self.batch is not None and (p.ndim < 3 or p.shape[0] != self.batch):
            raise RegionError(
                f"obstacles is bound to a batch of {self.batch} SDFs; evaluate it on a "
                f"({self.batch}, T+1, 2) batch of trajectories, got shape {tuple(p.shape)}"
            )
        if not isinstance(p, torch.Tensor):
            if self.batch is None and not isinstance(self.sdf, torch.Tensor):
                out = sdf_lookup_2d_np(self.sdf, p.reshape(-1, 2), self.extent)
                return out.reshape(lead).astype(p.dtype, copy=False)
            with torch.no_grad():
                return self(torch.from_numpy(np.ascontiguousarray(p))).numpy()
        sdf = self.torch_sdf(p.dtype, p.device)
        if self.batch is None:
            out = sdf_lookup_2d(sdf, p.reshape(-1, 2), self.extent)
        else:
            out = sdf_lookup_2d(sdf, p.reshape(self.batch, -1, 2), self.extent)
        return out.reshape(lead)

    def __repr__(self) -> str:
        return self.label


class _CallableSource:
    def __init__(self, fn: Callable, label: str):
        self.fn = fn
        self.label = label
        self.batch = None

    def __call__(self, states):
        return self.fn(_prepare(states, None, "obstacles"))

    def __repr__(self) -> str:
        return self.label


def _source(target, extent: float | None):
    """Turn a bind target into an evaluable obstacle SDF (see the module docstring)."""
    if isinstance(target, (_GridSource, _CallableSource)):
        return target
    if isinstance(target, Map2D):
        return _GridSource(target.sdf, target.extent if extent is None else extent, repr(target))
    if isinstance(target, (np.ndarray, torch.Tensor)):
        return _GridSource(
            target, EXTENT if extent is None else extent, f"SDF grid {tuple(target.shape)}"
        )
    if isinstance(target, Sequence) and not isinstance(target, str):
        maps = list(target)
        if not maps or not all(isinstance(m, Map2D) for m in maps):
            raise RegionError("a sequence bind target must be a non-empty list of Map2D")
        extents = {m.extent for m in maps}
        if len(extents) > 1:
            raise RegionError(f"maps in one batch must share an extent, got {sorted(extents)}")
        shapes = {m.shape for m in maps}
        if len(shapes) > 1:
            raise RegionError(f"maps in one batch must share a grid shape, got {sorted(shapes)}")
        sdf = np.stack([m.sdf for m in maps])
        return _GridSource(
            sdf, maps[0].extent if extent is None else extent, f"batch of {len(maps)} maps"
        )
    sdf_at = getattr(target, "sdf_at", None)
    if callable(sdf_at):
        return _CallableSource(sdf_at, f"{type(target).__name__}.sdf_at")
    grid = getattr(target, "sdf", None)
    if isinstance(grid, (np.ndarray, torch.Tensor)) and grid.ndim == 2:
        ext = getattr(target, "extent", EXTENT) if extent is None else extent
        return _GridSource(grid, ext, repr(target))
    if callable(target):
        return _CallableSource(target, getattr(target, "__name__", repr(target)))
    raise RegionError(
        f"cannot bind obstacles to {type(target).__name__}: pass a Map2D, a list of Map2D, an "
        "SDF array (H, W) or (B, H, W), an object with sdf_at(points), or a callable"
    )


@dataclass(frozen=True)
class Obstacles(Region):
    """The map's obstacle SDF (negative inside obstacles and outside the walled map)."""

    source: object = field(default=None, compare=False, hash=False, repr=False)
    name: ClassVar[str] = "obstacles"
    uses_obstacles: ClassVar[bool] = True

    def __post_init__(self):
        if self.source is not None:
            object.__setattr__(self, "source", _source(self.source, None))

    def bind(self, target, extent: float | None = None) -> Obstacles:
        """A copy bound to ``target`` (Map2D, maps, SDF grid, ``sdf_at`` object, callable)."""
        return Obstacles(_source(target, extent))

    @property
    def is_bound(self) -> bool:
        return self.source is not None

    @property
    def batch(self) -> int | None:
        """Number of maps in a batch binding, else None."""
        return None if self.source is None else self.source.batch

    def __call__(self, states):
        if self.source is None:
            raise UnboundRegionError(UNBOUND_MESSAGE)
        return self.source(states)

    def to_text(self) -> str:
        return "obstacles"

    def __repr__(self) -> str:
        return f"Obstacles({'unbound' if self.source is None else 'bound to ' + repr(self.source)})"


# --- text-form constructors ---------------------------------------------------------------


def region_extent(region: Region) -> tuple[np.ndarray, np.ndarray, bool] | None:
    """``(centre, half-widths per axis, round)`` of a circle, sphere, box or box3 region
    (``round``: a circle or sphere of radius ``half[0]``); None for other regions."""
    if isinstance(region, (Circle, Sphere)):
        c = [region.cx, region.cy] + ([region.cz] if isinstance(region, Sphere) else [])
        return np.array(c, float), np.full(len(c), float(region.r)), True
    if isinstance(region, (Box, Box3)):
        c = [region.cx, region.cy] + ([region.cz] if isinstance(region, Box3) else [])
        h = [region.hx, region.hy] + ([region.hz] if isinstance(region, Box3) else [])
        return np.array(c, float), np.array(h, float), False
    return None


def circle(cx: float, cy: float, r: float) -> Circle:
    return Circle(cx, cy, r)


def box(cx: float, cy: float, hx: float, hy: float) -> Box:
    return Box(cx, cy, hx, hy)


def polygon(*coords) -> Polygon:
    """``polygon(x1, y1, x2, y2, ...)`` as in the text, or ``polygon([(x1, y1), ...])``."""
    if len(coords) == 1 and not isinstance(coords[0], (int, float)):
        return Polygon(tuple(coords[0]))
    if len(coords) % 2:
        raise RegionError(f"polygon needs x, y pairs, got {len(coords)} numbers")
    return Polygon(tuple(zip(coords[0::2], coords[1::2], strict=True)))


def sphere(cx: float, cy: float, cz: float, r: float) -> Sphere:
    return Sphere(cx, cy, cz, r)


def box3(cx: float, cy: float, cz: float, hx: float, hy: float, hz: float) -> Box3:
    return Box3(cx, cy, cz, hx, hy, hz)


def obstacles() -> Obstacles:
    """The unbound obstacle region."""
    return Obstacles()


REGION_ARITY: dict[str, tuple[Callable, int | None]] = {
    "circle": (circle, 3),
    "box": (box, 4),
    "polygon": (polygon, None),  # an even number >= 6
    "sphere": (sphere, 4),
    "box3": (box3, 6),
}
"""Text name -> (constructor, number of arguments) for the parser."""
