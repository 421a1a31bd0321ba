"""Loader for Neural A*'s "planning-datasets" npz files (the MP families, 32x32, MIT license).

Each file (``<family>_032_moore_c8.npz``) holds twelve positional arrays, ``arr_0 .. arr_11``:
train / valid / test, each as four arrays (``N`` maps of ``H x W`` cells):

===============  ======================  ====================================================
field            stored shape            meaning in the file
===============  ======================  ====================================================
map_designs      ``(N, H, W)`` float32   1 = FREE, 0 = obstacle (the opposite of our rule)
goal_maps        ``(N, 1, H, W)``        one-hot goal cell
opt_policies     ``(N, 8, 1, H, W)``     one-hot optimal first move per cell (see MP_ACTIONS)
opt_dists        ``(N, 1, H, W)``        MINUS the optimal distance to the goal;
                                         ``-H*W`` (``-1024``) marks obstacles and unreachable
===============  ======================  ====================================================

The positional keys are mapped to these names once, in ``NPZ_KEYS``; no other code should
use ``arr_*``. ``load_mp`` converts to this project's conventions (DESIGN.md):
``occupancy`` True = obstacle (the one place where 1 = free is flipped), positive distances
with ``inf`` where unreachable.

Distances were measured on these files to be 8-connected (Moore) step counts, every move
costing 1, diagonal moves allowed even between two diagonal obstacles (corner cutting);
they equal a breadth-first search on that graph for every map checked.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planners.worlds.maps import EXTENT, Map2D

SPLITS = ("train", "valid", "test")
FIELDS = ("map_designs", "goal_maps", "opt_policies", "opt_dists")
NPZ_KEYS: dict[tuple[str, str], str] = {
    (split, name): f"arr_{4 * s + f}"
    for s, split in enumerate(SPLITS)
    for f, name in enumerate(FIELDS)
}
"""``(split, field) -> npz key``: the only place that knows the files' positional layout."""

MP_ACTIONS: tuple[tuple[int, int], ...] = (
    (-1, 0),  # 0: up
    (0, 1),  # 1: right
    (0, -1),  # 2: left
    (1, 0),  # 3: down
    (-1, 1),  # 4: up-right
    (-1, -1),  # 5: up-left
    (1, 1),  # 6: down-right
    (1, -1),  # 7: down-left
)
"""``(d_row, d_col)`` of each of the 8 policy channels (rows grow downward), as measured:
following channel ``a`` from a reachable free cell lowers the stored distance by one."""

MP_ROOT_ENV = "NPB_MP_ROOT"
_REPO_ROOT = Path(__file__).resolve().parents[2]
_REPO_DEFAULT_ROOT = (_REPO_ROOT / ".." / "shared" / "external" / "planning-datasets-mp").resolve()
_NAME_RE = re.compile(r"^(?P<family>.+?)_(?P<size>\d{3})_(?P<nbhd>[a-z]+)_c(?P<c>\d+)$")


def mp_root() -> Path:
    """The MP data folder: ``$NPB_MP_ROOT`` if set, else ``<repo>/../shared/external/
    planning-datasets-mp`` (read at each call, so the environment variable can change)."""
    env = os.environ.get(MP_ROOT_ENV)
    return Path(env).expanduser() if env else _REPO_DEFAULT_ROOT


DEFAULT_MP_ROOT: Path = mp_root()
"""The MP data folder as resolved at import time (see ``mp_root``)."""


class MPDataError(ValueError):
    """An MP npz file is not in the expected format; the message says what is wrong."""


# --------------------------------------------------------------------------------------
# discovery
# --------------------------------------------------------------------------------------
def _root(root) -> Path:
    r = Path(root).expanduser() if root is not None else mp_root()
    if not r.is_dir():
        raise FileNotFoundError(
            f"MP dataset folder not found: {r} (set {MP_ROOT_ENV} or pass root=...)"
        )
    return r


def family_of(path) -> str:
    """Family name of an MP file: ``forest_032_moore_c8.npz`` -> ``forest``."""
    stem = Path(path).name
    if stem.endswith(".npz"):
        stem = stem[: -len(".npz")]
    m = _NAME_RE.match(stem)
    return m.group("family") if m else stem


def mp_families(root=None) -> list[str]:
    """Sorted family names of the npz files in ``root`` (default ``mp_root()``)."""
    r = _root(root)
    return sorted({family_of(p) for p in r.glob("*.npz")})


def mp_path(family: str, root=None) -> Path:
    """Path of the npz file of ``family`` in ``root`` (default ``mp_root()``)."""
    r = _root(root)
    exact = r / f"{family}.npz"
    if exact.is_file():
        return exact
    hits = sorted(p for p in r.glob("*.npz") if family_of(p) == family)
    if not hits:
        raise FileNotFoundError(
            f"no MP file for family {family!r} in {r}; available: {', '.join(mp_families(r))}"
        )
    if len(hits) > 1:
        raise MPDataError(
            f"several MP files for family {family!r} in {r}: {[p.name for p in hits]}; "
            "pass the file path instead"
        )
    return hits[0]


# --------------------------------------------------------------------------------------
# loading
# --------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class MPSplit:
    """One split of one MP family, in this project's conventions.

    Attributes:
        family: family name from the file name (``forest``, ``mazes``, ...).
        split: ``train`` | ``valid`` | ``test``.
        path: the npz file it came from.
        occupancy: ``(N, H, W)`` bool, True = obstacle.
        goal_cells: ``(N, 2)`` int64 ``(row, col)`` of each map's goal.
        opt_dists: ``(N, H, W)`` float64 optimal distance to the goal, >= 0 (the file stores
            its negative; the sign is flipped here), ``inf`` on obstacles and on free cells
            that cannot reach the goal. Units: 8-connected moves of cost 1 (see module doc).
        opt_policies: ``(N, 8, H, W)`` float64 as stored (its singleton axis dropped): per
            cell a one-hot over the 8 moves in ``MP_ACTIONS`` giving an optimal first step
            toward the goal. Meaningful only on reachable free cells other than the goal.
    """

    family: str
    split: str
    path: str
    occupancy: np.ndarray
    goal_cells: np.ndarray
    opt_dists: np.ndarray
    opt_policies: np.ndarray

    def __len__(self) -> int:
        return int(self.occupancy.shape[0])

    def __repr__(self) -> str:
        h, w = self.shape
        return (
            f"MPSplit({self.family!r}, {self.split!r}, {len(self)} maps of {h}x{w}, "
            f"obstacles={self.occupancy.mean():.0%}, path={self.path!r})"
        )

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)`` of each map."""
        return tuple(self.occupancy.shape[1:])

    def goal_cells_upsampled(self, factor: int = 2) -> np.ndarray:
        """``(N, 2)`` goal cells on a grid upsampled by ``factor`` (see ``upsample_cell``)."""
        return upsample_cell(self.goal_cells, factor)


def _expected_keys(split: str) -> str:
    return ", ".join(f"{NPZ_KEYS[(split, f)]} ({f})" for f in FIELDS)


def load_mp(path, split: str = "test") -> MPSplit:
    """Load one split of an MP npz file.

    ``path`` is the file, or a family name looked up in ``mp_root()`` (e.g. ``"forest"``).
    Raises FileNotFoundError naming the path when it is missing, and MPDataError for a file
    lacking the split's keys or with inconsistent shapes or values.
    """
    if split not in SPLITS:
        raise ValueError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
    p = Path(path).expanduser()
    if not p.is_file():
        looks_like_name = isinstance(path, str) and os.sep not in path and not path.endswith(".npz")
        if looks_like_name:
            p = mp_path(path)
        else:
            raise FileNotFoundError(f"MP dataset file not found: {p}")
    with np.load(p, allow_pickle=False) as npz:
        keys = {f: NPZ_KEYS[(split, f)] for f in FIELDS}
        missing = [f"{k} ({f})" for f, k in keys.items() if k not in npz.files]
        if missing:
            raise MPDataError(
                f"{p} lacks the keys of the {split!r} split: missing {', '.join(missing)}; "
                f"expected {_expected_keys(split)} (found {sorted(npz.files)})"
            )
        raw = {f: npz[k] for f, k in keys.items()}
    return _convert(raw, p, split)


def _convert(raw: dict, p: Path, split: str) -> MPSplit:
    designs = raw["map_designs"]
    if designs.ndim != 3:
        raise MPDataError(f"{p} [{split}] map_designs must be (N, H, W), got {designs.shape}")
    n, h, w = designs.shape
    want = {
        "goal_maps": (n, 1, h, w),
        "opt_policies": (n, len(MP_ACTIONS), 1, h, w),
        "opt_dists": (n, 1, h, w),
    }
    for f, shape in want.items():
        if raw[f].shape != shape:
            raise MPDataError(
                f"{p} [{split}] inconsistent shapes: map_designs is {designs.shape}, so "
                f"{f} ({NPZ_KEYS[(split, f)]}) should be {shape}, got {raw[f].shape}"
            )
    if not np.all((designs == 0) | (designs == 1)):
        raise MPDataError(f"{p} [{split}] map_designs must hold only 0 (obstacle) and 1 (free)")
    occupancy = designs == 0  # the file's 1 = free becomes True = obstacle, here only

    goals = raw["goal_maps"][:, 0].reshape(n, -1)
    counts = np.count_nonzero(goals, axis=1)
    if np.any(counts != 1):
        bad = np.flatnonzero(counts != 1)
        raise MPDataError(
            f"{p} [{split}] goal_maps must mark exactly one cell per map; maps {bad[:10].tolist()} "
            f"mark {counts[bad[:10]].tolist()}"
        )
    rows, cols = np.divmod(np.argmax(goals != 0, axis=1), w)
    goal_cells = np.stack([rows, cols], axis=1).astype(np.int64)
    idx = np.arange(n)
    if np.any(occupancy[idx, rows, cols]):
        bad = np.flatnonzero(occupancy[idx, rows, cols])
        raise MPDataError(f"{p} [{split}] goal lies on an obstacle in maps {bad[:10].tolist()}")

    neg = raw["opt_dists"][:, 0].astype(np.float64)
    dists = -neg + 0.0  # sign flip; "+ 0.0" turns the stored -0.0 at the goal into 0.0
    dists[dists >= h * w] = np.inf  # the file marks unreachable cells with -H*W
    if np.any(dists < 0):
        raise MPDataError(f"{p} [{split}] opt_dists must be <= 0 in the file (negated distances)")
    if np.any(dists[idx, rows, cols] != 0):
        raise MPDataError(f"{p} [{split}] opt_dists is not 0 at the goal cell")

    policies = raw["opt_policies"][:, :, 0]
    for a in (occupancy, goal_cells, dists, policies):
        a.setflags(write=False)
    return MPSplit(
        family=family_of(p),
        split=split,
        path=str(p),
        occupancy=occupancy,
        goal_cells=goal_cells,
        opt_dists=dists,
        opt_policies=policies,
    )


# --------------------------------------------------------------------------------------
# to this project's 64x64 maps
# --------------------------------------------------------------------------------------
def _factor(factor) -> int:
    if isinstance(factor, bool) or not isinstance(factor, int | np.integer) or factor < 1:
        raise ValueError(f"upsampling factor must be a positive integer, got {factor!r}")
    return int(factor)


def upsample(occupancy, factor: int = 2) -> np.ndarray:
    """Nearest-neighbour upsampling of a ``(H, W)`` or ``(N, H, W)`` grid: each cell becomes
    a ``factor x factor`` block (same as ``np.kron`` with a block of ones). Keeps the dtype."""
    f = _factor(factor)
    a = np.asarray(occupancy)
    if a.ndim not in (2, 3):
        raise ValueError(f"occupancy must be (H, W) or (N, H, W), got shape {a.shape}")
    return np.repeat(np.repeat(a, f, axis=-2), f, axis=-1)


def upsample_cell(cells, factor: int = 2) -> np.ndarray:
    """Map ``(row, col)`` cells (``(2,)`` or ``(N, 2)``) to the upsampled grid: the cell of
    each ``factor x factor`` block at offset ``(factor - 1) // 2`` — the block's center cell
    for odd factors, the top-left of its four central cells for even ones."""
    f = _factor(factor)
    c = np.asarray(cells, dtype=np.int64)
    return c * f + (f - 1) // 2


def to_maps(split: MPSplit, size: int = 64, extent: float = EXTENT) -> list[Map2D]:
    """One ``size x size`` ``Map2D`` over ``extent`` m per map of ``split``.

    ``size`` must be a multiple of the split's grid (32 -> 64 doubles every cell). Each map
    has ``family='mp/<name>'`` and ``meta`` with ``source`` (file), ``split``, ``index``,
    ``goal_cell_src`` (goal on the original grid), ``goal_cell`` (on the upsampled grid, see
    ``upsample_cell``), ``goal_xy`` (world center of the original goal cell, meters) and
    ``upsample_factor``.
    """
    h, w = split.shape
    if size % h or size % w or size // h != size // w:
        raise ValueError(
            f"size {size} is not a whole multiple of the MP grid {h}x{w}; use e.g. {2 * h}"
        )
    f = size // h
    occ = upsample(split.occupancy, f)
    goals_up = upsample_cell(split.goal_cells, f)
    maps = []
    for i in range(len(split)):
        r, c = (int(v) for v in split.goal_cells[i])
        m = Map2D.from_occupancy(
            occ[i],
            extent=extent,
            family=f"mp/{split.family}",
            seed=None,
            meta={
                "source": split.path,
                "split": split.split,
                "index": i,
                "goal_cell_src": (r, c),
                "goal_cell": (int(goals_up[i, 0]), int(goals_up[i, 1])),
                "upsample_factor": f,
            },
        )
        half = (f - 1) / 2.0
        m.meta["goal_xy"] = tuple(float(v) for v in m.to_world(r * f + half, c * f + half)[0])
        maps.append(m)
    return maps
