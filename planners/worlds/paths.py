"""Path utilities shared by every planner: length, fixed-step resampling, collision checks,
shortcut smoothing.

Paths are ``(T+1, d)`` float arrays in world meters (DESIGN.md); row ``t`` is step ``t``.
``resample`` and ``shortcut`` are dimension-generic: they see the world only through a
*segment checker*, a callable ``(a (N, d), b (N, d)) -> (N,) bool`` that says which straight
segments ``a[i] -> b[i]`` are collision free. ``map_checker`` builds the one for a 2D map; a 3D
scene passes its own.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from planners.worlds.maps import ROBOT_RADIUS, Map2D

STEP_LENGTH = 0.25
"""Meters per step of a resampled path."""

SegmentChecker = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""``(a (N, d), b (N, d)) -> (N,) bool``: True where segment ``a[i] -> b[i]`` is free."""

_MAX_SAMPLES_PER_CHUNK = 1 << 21  # bounds the memory of one vectorized segment check
_FULL_VISIBILITY_MAX = 96  # shortcut checks all vertex pairs at once up to this many vertices


def _as_path(path, name: str = "path") -> np.ndarray:
    p = np.asarray(path, dtype=np.float64)
    if p.ndim != 2 or p.shape[0] < 1 or p.shape[1] < 1:
        raise ValueError(f"{name} must be a (T+1, d) array of points, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name} contains NaN or infinite coordinates")
    return p


def path_length(path) -> float:
    """Sum of the segment lengths of a ``(T+1, d)`` path, in meters (0 for one point)."""
    p = _as_path(path)
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def resample(path, step: float = STEP_LENGTH) -> np.ndarray:
    """Points at equal arc length ``step`` along the polyline ``path`` ``(n, d)``.

    Returns ``(T+1, d)`` with ``T = ceil(L / step)``: row ``t`` lies at arc length ``t * step``
    for ``t < T`` and the last row is the path's last point, so the last step may be shorter.
    First and last points are kept exactly. Where the polyline turns, the chord between two
    resampled points cuts the corner (by at most ``step/2`` near a hairpin), so chords there
    are slightly shorter than ``step``.
    """
    p = _as_path(path)
    if not (np.isfinite(step) and step > 0):
        raise ValueError(f"step must be a positive number of meters, got {step!r}")
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 0])  # drop repeated points (zero-length segments)
    p, seg = p[keep], seg[seg > 0]
    if len(p) == 1:
        return p.copy()
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = s[-1]
    n_steps = max(1, int(np.ceil(total / step - 1e-9)))
    targets = np.arange(n_steps + 1, dtype=np.float64) * step
    targets[-1] = total
    k = np.clip(np.searchsorted(s, targets, side="right") - 1, 0, len(seg) - 1)
    frac = (targets - s[k]) / seg[k]
    out = p[k] + frac[:, None] * (p[k + 1] - p[k])
    out[0], out[-1] = p[0], p[-1]
    return out

def densify(path, step: float = STEP_LENGTH, keep_rests: bool = False) -> np.ndarray:
    """Every vertex of ``path`` ``(n, d)`` kept, segments longer than ``step`` split into
    equal pieces of at most ``step``. Unlike arc-length resampling, no corner is cut (a free
    polyline stays free) and rows already at most ``step`` apart stay as they are: where a
    path's rows are its time steps (a roll-out that slows down near a target), so do the
    result's. ``keep_rests``: repeated rows (the path waits) are kept too; else dropped."""
    p = _as_path(path)
    if not (np.isfinite(step) and step > 0):
        raise ValueError(f"step must be a positive number of meters, got {step!r}")
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    if not keep_rests:
        keep = np.concatenate([[True], seg > 1e-12])
        p, seg = p[keep], seg[seg > 1e-12]
    if len(p) < 2:
        return p.copy()
    n = np.maximum(np.ceil(seg / step - 1e-9).astype(int), 1)
    parts = [p[:1]]
    for a, b, k in zip(p[:-1], p[1:], n, strict=True):
        parts.append(a + (b - a) * (np.arange(1, k + 1) / k)[:, None])
    return np.concatenate(parts)


def retime(path, rows: int, step: float = STEP_LENGTH) -> np.ndarray:
    """The polyline ``path`` ``(n, d)`` traversed in ``rows`` steps: ``(rows + 1, d)``, every
    vertex kept (no corner cut) and the steps spread over the segments by their lengths;
    where the polyline needs more than ``rows`` steps of at most ``step``, ``densify``'s
    (the traversal cannot go faster). A path of one repeated point waits ``rows`` steps.
    Used where a stretch of a timed path (a roll-out's rows are its time steps) is replaced
    by another, so that the rows after it keep their clock."""
    p = _as_path(path)
    if rows < 1:
        raise ValueError(f"rows must be >= 1, got {rows!r}")
    dense = densify(p, step)
    if len(dense) - 1 >= rows:
        return dense
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-12])
    p, seg = p[keep], seg[seg > 1e-12]
    if not len(seg):
        return np.repeat(p[:1], rows + 1, axis=0)
    n = np.maximum(np.ceil(seg / step - 1e-9).astype(int), 1)  # densify's: each <= step
    want = np.maximum(seg / seg.sum() * rows - n, 0.0)  # below its share of the rows
    left = rows - int(n.sum())
    if want.sum() > 0:
        n += np.floor(want * left / want.sum()).astype(int)
    rest = rows - int(n.sum())
    n[np.argsort(-(seg / seg.sum() * rows - n), kind="stable")[:rest]] += 1
    parts = [p[:1]]
    for a, b, k in zip(p[:-1], p[1:], n, strict=True):
        parts.append(a + (b - a) * (np.arange(1, k + 1) / k)[:, None])
    return np.concatenate(parts)


def resample_torch(points, lengths=None, step: float = STEP_LENGTH, rows: int | None = None):
    """Batched, differentiable twin of ``resample``: ``(B, K, d)`` polylines -> ``(B, rows,
    d)`` points at arc length ``t * step``, each path's last point held past its end.

    ``lengths`` ``(B,)``: valid points per polyline (the rest is padding; None: all K).
    ``rows`` None: enough for the longest path. The gradient flows to the points (the
    segment each row falls on, and the arc lengths, are taken without gradient), so a loss
    on resampled rows -- a spec's time steps -- reaches the polyline's vertices.
    """
    import torch

    x = points
    if x.ndim != 3 or x.shape[1] < 1:
        raise ValueError(f"points must be (B, K, d) with K >= 1, got {tuple(x.shape)}")
    if not step > 0:
        raise ValueError(f"step must be a positive number of meters, got {step!r}")
    b, k, d = x.shape
    dev = x.device
    n = (torch.full((b,), k, device=dev, dtype=torch.long) if lengths is None
         else torch.as_tensor(lengths, device=dev).long().clamp(1, k))
    with torch.no_grad():
        seg = (x[:, 1:] - x[:, :-1]).norm(dim=-1)
        seg = torch.where(torch.arange(k - 1, device=dev)[None] < (n[:, None] - 1), seg, 0.0)
        s = torch.cat([x.new_zeros(b, 1), seg.cumsum(1)], 1)  # (B, K) arc length at vertices
        total = s.gather(1, (n - 1)[:, None])[:, 0]
        if rows is None:
            rows = int(torch.ceil(total.max() / step - 1e-9).clamp(min=0)) + 1
        t = torch.minimum(torch.arange(rows, device=dev, dtype=x.dtype)[None] * step,
                          total[:, None])
        # the segment of each row: the last vertex at arc length <= t (ties: the later one)
        idx = torch.searchsorted(s.contiguous(), t.contiguous(), right=True) - 1
        idx = torch.minimum(idx.clamp(min=0), (n - 2).clamp(min=0)[:, None])
        nxt = torch.minimum(idx + 1, (n - 1)[:, None])
        s0, s1 = s.gather(1, idx), s.gather(1, nxt)
        frac = torch.where(s1 > s0, (t - s0) / (s1 - s0).clamp(min=1e-12), 0.0).clamp(0, 1)
    a = x.gather(1, idx[..., None].expand(-1, -1, d))
    c = x.gather(1, nxt[..., None].expand(-1, -1, d))
    return a + frac[..., None] * (c - a)


# --- collision checks on a 2D map ---------------------------------------------------------
def _lookup_free(map2d: Map2D, blocked: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Free (not ``blocked``) flag of the cells holding points ``xy`` (N, 2); outside = False."""
    ok = map2d.in_bounds(xy)  # False for NaN too
    out = np.zeros(len(xy), dtype=bool)
    if ok.any():
        rows, cols = map2d.to_cell(xy[ok])
        out[ok] = ~blocked[rows, cols]
    return out


def points_free(map2d: Map2D, xy, radius: float = ROBOT_RADIUS) -> np.ndarray:
    """``(N,)`` bool: point inside the map and its cell free in ``map2d.inflated(radius)``."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    return _lookup_free(map2d, map2d.inflated(radius), xy)


def _segments_by_sampling(point_free, a, b, spacing: float) -> np.ndarray:
    """Check segments ``a[i] -> b[i]`` by sampling each at spacing <= ``spacing``.

    Ragged sampling without a Python loop over segments: segment ``i`` gets ``n_i`` samples
    (both ends included), all samples of all segments are built in one array and the per-point
    verdicts are folded back per segment with ``logical_and.reduceat``.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.ndim == 1:
        a, b = a[None], b[None]
    if a.shape != b.shape or a.ndim != 2:
        raise ValueError(f"segment ends must both be (N, d), got {a.shape} and {b.shape}")
    n_seg = len(a)
    if n_seg == 0:
        return np.zeros(0, dtype=bool)
    d = b - a
    length = np.linalg.norm(d, axis=1)
    if not np.all(np.isfinite(length)):
        raise ValueError("segment ends contain NaN or infinite coordinates")
    counts = np.ceil(length / spacing).astype(np.int64) + 1
    out = np.empty(n_seg, dtype=bool)
    # chunk over segments so one pass never builds more than ~2M sample points
    csum = np.cumsum(counts)
    start = 0
    while start < n_seg:
        base = csum[start - 1] if start else 0
        stop = int(np.searchsorted(csum, base + _MAX_SAMPLES_PER_CHUNK, side="right"))
        stop = max(stop, start + 1)
        c = counts[start:stop]
        offsets = np.concatenate([[0], np.cumsum(c)[:-1]])
        seg_id = np.repeat(np.arange(stop - start), c)
        k = np.arange(int(c.sum())) - offsets[seg_id]
        t = k / np.maximum(c - 1, 1)[seg_id]
        pts = a[start:stop][seg_id] + t[:, None] * d[start:stop][seg_id]
        out[start:stop] = np.logical_and.reduceat(point_free(pts), offsets)
        start = stop
    return out


def map_checker(map2d: Map2D, radius: float = ROBOT_RADIUS) -> SegmentChecker:
    """The segment checker of a 2D map, with the inflated grid computed once.

    Segments are sampled at spacing <= ``resolution / 4``; a sample is free when it lies in
    the map and its cell is free in ``map2d.inflated(radius)``.
    """
    blocked = map2d.inflated(radius)
    spacing = map2d.resolution / 4.0

    def point_free(xy: np.ndarray) -> np.ndarray:
        return _lookup_free(map2d, blocked, xy)

    def check(a, b) -> np.ndarray:
        return _segments_by_sampling(point_free, a, b, spacing)

    return check


def segments_free(map2d: Map2D, a, b, radius: float = ROBOT_RADIUS) -> np.ndarray:
    """``(N,)`` bool: segment ``a[i] -> b[i]`` (``(N, 2)`` each) is free on the inflated map."""
    return map_checker(map2d, radius)(a, b)


def path_free(path, checker: SegmentChecker) -> bool:
    """True when every segment of ``path`` is free for ``checker`` (a 1-point path: its point)."""
    p = _as_path(path)
    if len(p) == 1:
        return bool(checker(p, p)[0])
    return bool(checker(p[:-1], p[1:]).all())


# --- shortcut smoothing -------------------------------------------------------------------
class _Visibility:
    """Memoized segment checks between the vertices of one path (they never move)."""

    def __init__(self, path: np.ndarray, checker: SegmentChecker):
        self.path, self.checker = path, checker
        n = len(path)
        self.known = np.full((n, n), -1, dtype=np.int8)
        if n <= _FULL_VISIBILITY_MAX:  # one vectorized call for every pair i < j
            i, j = np.triu_indices(n, k=1)
            self.known[i, j] = checker(path[i], path[j])

    def row(self, i: int, js: np.ndarray) -> np.ndarray:
        """Visibility of vertex ``i`` to each vertex in ``js`` (all > i)."""
        js = np.asarray(js, dtype=np.int64)
        vals = self.known[i, js]
        todo = vals < 0
        if todo.any():
            jt = js[todo]
            res = self.checker(np.repeat(self.path[i : i + 1], len(jt), axis=0), self.path[jt])
            self.known[i, jt] = res
            vals = self.known[i, js]
        return vals.astype(bool)

    def __call__(self, i: int, j: int) -> bool:
        return bool(self.row(i, np.array([j]))[0])


def shortcut(
    path,
    map2d: Map2D | None = None,
    radius: float = ROBOT_RADIUS,
    rng: np.random.Generator | None = None,
    iterations: int = 50,
    *,
    checker: SegmentChecker | None = None,
) -> np.ndarray:
    """Shorten ``path`` by replacing sub-paths with straight, collision-free segments.

    ``iterations`` random vertex pairs ``i < j - 1`` (drawn from ``rng``) are tried; when the
    segment ``i -> j`` is free the vertices between are dropped. A final greedy pass jumps
    from each kept vertex to the farthest later vertex it sees. The result is a subsequence of
    the input vertices, so it never gets longer (triangle inequality) and stays free where the
    input was. Collisions come from ``checker`` (any dimension) or, if None, from
    ``map_checker(map2d, radius)``. Deterministic for a given ``rng`` state.
    """
    p = _as_path(path)
    if checker is None:
        if map2d is None:
            raise ValueError("shortcut needs a map2d or a checker")
        checker = map_checker(map2d, radius)
    if len(p) <= 2:
        return p.copy()
    rng = np.random.default_rng() if rng is None else rng
    vis = _Visibility(p, checker)
    keep = list(range(len(p)))
    draws = rng.random((max(int(iterations), 0), 2))
    for u1, u2 in draws:
        m = len(keep)
        if m <= 2:
            break
        i = int(u1 * (m - 2))  # i in [0, m-3], j in [i+2, m-1]
        j = i + 2 + int(u2 * (m - i - 2))
        if vis(keep[i], keep[j]):
            del keep[i + 1 : j]
    # greedy pass: from each kept vertex, to the farthest visible kept vertex
    keep_arr = np.asarray(keep)
    out = [0]
    pos = 0
    while pos < len(keep_arr) - 1:
        seen = vis.row(int(keep_arr[pos]), keep_arr[pos + 1 :])
        hits = np.flatnonzero(seen)
        pos = pos + 1 + (int(hits[-1]) if len(hits) else 0)
        out.append(pos)
    return p[keep_arr[out]]
