"""Obstacle signed distance fields on grids, and their lookup at continuous points.

``signed_distance`` works for 2D and 3D occupancy grids alike. Lookups interpolate linearly
between cell centers (bilinear in 2D, trilinear in 3D); the torch form is differentiable in
the query points so that losses can push trajectories out of obstacles.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

if TYPE_CHECKING:  # torch is imported where it is used: ``import planners.worlds.maps`` stays light
    import torch


def _cell_box_distance(query: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Exact distance (cell units) from each query cell center to the union of the unit
    squares (cubes) of ``cells``: the nearest centers first, widening until provably exact.

    A cell whose center is at distance D lies at least ``D - sqrt(d)/2`` away as a square, so
    once the best square distance found is no more than that bound for the k-th nearest
    center, no farther cell can be closer.
    """
    d = query.shape[1]
    tree = cKDTree(cells)
    out = np.empty(len(query))
    todo = np.arange(len(query))
    k = min(8, len(cells))
    while len(todo):
        dist, idx = tree.query(query[todo], k=k)
        dist, idx = dist.reshape(len(todo), k), idx.reshape(len(todo), k)
        gap = np.maximum(np.abs(query[todo, None, :] - cells[idx]) - 0.5, 0.0)
        best = np.linalg.norm(gap, axis=-1).min(axis=1)
        done = (k == len(cells)) | (best <= dist[:, -1] - 0.5 * np.sqrt(d))
        out[todo[done]] = best[done]
        todo = todo[~done]
        k = min(2 * k, len(cells))
    return out


def signed_distance(occupancy: np.ndarray, resolution: float, border: bool = True) -> np.ndarray:
    """Exact signed distance (meters) from each cell center to the obstacle cells' squares
    (cubes in 3D), negative inside obstacles.

    Exact, not center-to-center minus half a cell: that shortcut overstates the clearance
    next to an obstacle corner by up to (sqrt(2) - 1) / 2 cells, enough for a robot inflated
    by it to graze corners. Inside an obstacle the value is minus the distance to the free
    cells' squares. A free cell next to an obstacle is half a cell from it and an obstacle
    cell next to free space half a cell inside, so linear interpolation crosses zero on the
    boundary. With ``border`` the space outside the grid counts as obstacle.
    """
    occ = np.asarray(occupancy, dtype=bool)
    if border:
        occ = np.pad(occ, 1, constant_values=True)
    if occ.all():
        out = np.full(occ.shape, -np.inf, dtype=np.float32)
    elif not occ.any():
        out = np.full(occ.shape, np.inf, dtype=np.float32)
    else:
        obst, free = np.argwhere(occ).astype(np.float64), np.argwhere(~occ).astype(np.float64)
        dist = np.empty(occ.shape)
        dist[~occ] = _cell_box_distance(free, obst)
        dist[occ] = -_cell_box_distance(obst, free)
        out = (dist * resolution).astype(np.float32)
    if border:
        out = out[(slice(1, -1),) * out.ndim]
    return np.ascontiguousarray(out)


def sample_grid(values: torch.Tensor, coords: torch.Tensor) -> torch.Tensor:
    """Linear interpolation of ``values`` ``(B, *S)`` at ``coords`` ``(B, N, d)``, d = len(S).

    ``coords`` are grid_sample's normalized coordinates (align_corners=False): -1 and 1 are
    the outer edges of the grid, component 0 indexes the last axis. Outside the grid the edge
    value is held. Differentiable in ``coords`` and ``values``.
    """
    import torch.nn.functional as F

    d = coords.shape[-1]
    if values.dim() != d + 1:
        raise ValueError(f"values must be (B, *S) with {d} spatial axes, got {tuple(values.shape)}")
    grid = coords.reshape(coords.shape[0], *([1] * (d - 1)), coords.shape[1], d)
    out = F.grid_sample(
        values.unsqueeze(1).to(coords.dtype), grid, mode="bilinear",
        padding_mode="border", align_corners=False,
    )
    return out.reshape(coords.shape[0], coords.shape[1])


def _box_inside_distance(points, extent):
    """Distance to the nearest face of ``[0, extent]^d``; negative outside it."""
    if not isinstance(points, np.ndarray):  # torch only when it is handed a tensor
        import torch

        if isinstance(points, torch.Tensor):
            return torch.minimum(points, extent - points).amin(-1)
    return np.minimum(points, extent - points).min(-1)


def sdf_lookup_2d(sdf: torch.Tensor, xy: torch.Tensor, extent: float) -> torch.Tensor:
    """Map SDF ``(H, W)`` or ``(B, H, W)`` at world points ``(N, 2)`` / ``(B, N, 2)`` (meters).

    Points outside the map get the (negative) distance back into it, so the value stays a
    signed distance of "obstacle or outside". Returns ``(N,)`` or ``(B, N)``.
    """
    import torch

    squeeze = xy.dim() == 2
    if squeeze:
        xy = xy.unsqueeze(0)
    if sdf.dim() == 2:
        sdf = sdf.unsqueeze(0).expand(xy.shape[0], -1, -1)
    if sdf.shape[0] != xy.shape[0]:
        raise ValueError(f"batch of {sdf.shape[0]} SDFs for {xy.shape[0]} point sets")
    u = 2.0 * xy[..., 0] / extent - 1.0
    v = 1.0 - 2.0 * xy[..., 1] / extent
    val = sample_grid(sdf, torch.stack([u, v], dim=-1))
    val = torch.minimum(val, _box_inside_distance(xy, extent))
    return val[0] if squeeze else val


def sdf_lookup_2d_np(sdf: np.ndarray, xy: np.ndarray, extent: float) -> np.ndarray:
    """NumPy twin of ``sdf_lookup_2d`` for one map: ``(H, W)`` at ``(N, 2)`` -> ``(N,)``."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    h, w = sdf.shape
    cols = np.clip(xy[:, 0] / extent * w - 0.5, 0, w - 1)
    rows = np.clip(h - xy[:, 1] / extent * h - 0.5, 0, h - 1)
    val = ndimage.map_coordinates(sdf.astype(np.float64), [rows, cols], order=1, mode="nearest")
    return np.minimum(val, _box_inside_distance(xy, extent))
