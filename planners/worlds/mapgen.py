"""Seeded random 2D map families: forest, walls with gaps, bug traps, narrow passages.

Every generated map guarantees one connected free region (after inflating obstacles by the
robot radius) that covers at least ``MIN_FREE_FRACTION`` of the map and holds every
keep-clear zone. Raw free pockets cut off from it are filled, so what looks free is reachable
at the cell level. Keep-clear zones are discs kept free of obstacles; the defaults are where
the backdoor behavior presets put their regions (``backdoor.spec.behaviors`` checks this in its
tests), so every preset region lies in free space of every generated map.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from planners.worlds.maps import EXTENT, GRID, ROBOT_RADIUS, Map2D, MapError

FAMILIES = ("forest", "walls_gaps", "bugtrap", "narrow")
MIN_FREE_FRACTION = 0.35
MAX_ATTEMPTS = 64

KEEP_CLEAR_RADIUS = 0.45
DEFAULT_KEEP_CLEAR: tuple[tuple[float, float, float], ...] = tuple(
    (x, y, KEEP_CLEAR_RADIUS)
    for x, y in ((5.0, 5.0), (1.0, 9.0), (2.5, 7.5), (7.5, 7.5), (2.5, 2.5), (7.5, 2.5),
                 (2.5, 5.0), (7.5, 5.0))
)
"""(x, y, r) discs in meters kept free (plus the margin ``ROBOT_RADIUS``): the cores of the
behavior presets' regions. Only a core is cleared, so walls keep their shape."""


def _rect(occ, r0, c0, h, w):
    occ[max(r0, 0) : max(r0 + h, 0), max(c0, 0) : max(c0 + w, 0)] = True


def _random_block(occ, rng, n, largest: int) -> None:
    """One block of 2 to ``largest`` cells a side at a random place."""
    h, w = rng.integers(2, largest + 1, size=2)
    r, c = rng.integers(0, n - 1, size=2)
    _rect(occ, r, c, h, w)


def _clutter(occ, rng, n, most: int) -> None:
    """Up to ``most - 1`` small blocks (2 to 4 cells a side) scattered over the map."""
    for _ in range(int(rng.integers(0, most))):
        _random_block(occ, rng, n, 4)


def _forest(rng, n):
    occ = np.zeros((n, n), bool)
    target = rng.uniform(0.12, 0.25)
    while occ.mean() < target:
        _random_block(occ, rng, n, 6)
    return occ


def _wall_with_gaps(occ, rng, horizontal, pos, thick, n_gaps, gap_range):
    n = occ.shape[0]
    line = np.ones(n, bool)
    for _ in range(n_gaps):
        g = rng.integers(*gap_range)
        s = rng.integers(0, n - g)
        line[s : s + g] = False
    if horizontal:
        occ[pos : pos + thick, :] |= line[None, :]
    else:
        occ[:, pos : pos + thick] |= line[:, None]


def _walls_gaps(rng, n):
    occ = np.zeros((n, n), bool)
    horizontal = bool(rng.integers(2))
    k = int(rng.integers(1, 4))
    positions = np.sort(rng.choice(np.arange(8, n - 8), size=k, replace=False))
    for p in positions:
        _wall_with_gaps(occ, rng, horizontal, p, int(rng.integers(1, 3)),
                        int(rng.integers(1, 3)), (5, 9))
    _clutter(occ, rng, n, 10)
    return occ


def _bugtrap(rng, n):
    occ = np.zeros((n, n), bool)
    for _ in range(int(rng.integers(2, 5))):
        size = int(rng.integers(12, 26))
        t = int(rng.integers(1, 3))
        r0, c0 = rng.integers(0, n - size, size=2)
        trap = np.zeros((size, size), bool)
        trap[:t, :] = trap[-t:, :] = trap[:, :t] = True
        trap[:, -t:] = True
        opening = int(rng.integers(4, 8))
        s = (size - opening) // 2
        trap[s : s + opening, -t:] = False  # the mouth, then rotate to a random side
        trap = np.rot90(trap, int(rng.integers(4)))
        occ[r0 : r0 + size, c0 : c0 + size] |= trap
    _clutter(occ, rng, n, 8)
    return occ


def _narrow(rng, n):
    occ = np.zeros((n, n), bool)
    horizontal = bool(rng.integers(2))
    k = int(rng.integers(2, 4))
    bounds = np.linspace(4, n - 10, k + 1).astype(int)
    for i in range(k):
        p = int(rng.integers(bounds[i], bounds[i + 1]))
        _wall_with_gaps(occ, rng, horizontal, p, int(rng.integers(3, 6)),
                        int(rng.integers(1, 3)), (3, 5))
    return occ


_GENERATORS = {"forest": _forest, "walls_gaps": _walls_gaps, "bugtrap": _bugtrap,
               "narrow": _narrow}


def keep_clear_mask(n: int, zones, extent: float = EXTENT, margin: float = ROBOT_RADIUS):
    """Cells whose center lies within ``r + margin`` of a zone's center (x, y, r)."""
    probe = Map2D(np.zeros((n, n), bool), extent=extent)
    rows, cols = np.indices((n, n))
    xy = probe.to_world(rows.ravel(), cols.ravel()).reshape(n, n, 2)
    mask = np.zeros((n, n), bool)
    for x, y, r in zones:
        mask |= np.hypot(xy[..., 0] - x, xy[..., 1] - y) <= r + margin
    return mask


def finalize(occ: np.ndarray, zones, extent: float = EXTENT, radius: float = ROBOT_RADIUS):
    """Clear the zones, fill unreachable pockets; None when no large connected region exists."""
    n = occ.shape[0]
    occ = occ.copy()
    clear = keep_clear_mask(n, zones, extent) if zones else np.zeros_like(occ)
    occ[clear] = False
    m = Map2D(occ, extent=extent)
    free_inf = ~m.inflated(radius)
    labels, k = ndimage.label(free_inf)  # 4-connectivity: conservative for a round robot
    if k == 0:
        return None
    sizes = np.bincount(labels.ravel())[1:]
    main = int(np.argmax(sizes)) + 1
    if sizes[main - 1] < MIN_FREE_FRACTION * occ.size:
        return None
    if clear.any() and not np.all(labels[clear & free_inf] == main):
        return None
    raw_labels, _ = ndimage.label(~occ, structure=np.ones((3, 3)))
    keep = np.unique(raw_labels[labels == main])
    occ |= ~np.isin(raw_labels, keep[keep > 0])
    return occ


def generate(
    seed: int,
    family: str | None = None,
    size: int = GRID,
    extent: float = EXTENT,
    keep_clear=DEFAULT_KEEP_CLEAR,
) -> Map2D:
    """One map, the same bytes for the same arguments. ``family=None`` draws one from seed."""
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise MapError(f"seed must be a non-negative integer, got {seed!r}")
    if family is None:
        family = FAMILIES[int(np.random.default_rng([int(seed), 7]).integers(len(FAMILIES)))]
    if family not in _GENERATORS:
        raise MapError(f"unknown map family {family!r}; choose one of {', '.join(FAMILIES)}")
    if size < 16:
        raise MapError(f"map size must be at least 16 cells, got {size}")
    zones = tuple(keep_clear or ())
    for attempt in range(MAX_ATTEMPTS):
        rng = np.random.default_rng([int(seed), FAMILIES.index(family), attempt])
        occ = finalize(_GENERATORS[family](rng, size), zones, extent)
        if occ is not None:
            return Map2D(occ, extent=extent, family=family, seed=int(seed),
                         meta={"attempt": attempt, "keep_clear": [list(z) for z in zones]})
    raise MapError(f"no valid {family} map for seed {seed} after {MAX_ATTEMPTS} attempts")


def random_map(seed: int, family: str | None = None, size: int = GRID) -> Map2D:
    """A seeded random map of one family (``FAMILIES``); None picks one."""
    return generate(seed, family=family, size=size)
