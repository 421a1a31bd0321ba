"""Planning problems in bulk, for training and evaluating grid planners.

A ``ProblemSet`` holds ``M`` maps (their RGB pictures, their searchable free cells after the
robot-radius inflation, and the ``Map2D`` objects) and ``P`` problems on them: start and goal
as cells and as world points, and a demonstration rasterized to an 8-connected cell path.
Two sources:

- ``from_dataset``: a PRM dataset directory (``planners.data.dataset``), one split;
- ``from_mp``: one split of Neural A*'s MP files (``planners.data.mpdata``) on the native 32x32
  grid with radius 0; the goal is the file's, starts are drawn (seeded) among the cells whose
  optimal distance to the goal is at least 55% of the largest, the union of the three hardness
  ranges Neural A* samples test starts from; the demonstration is an exact shortest path.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from planners.worlds.maps import ROBOT_RADIUS, Map2D


def first_per_map(map_index, k: int) -> np.ndarray:
    """Ascending indices of at most the first ``k`` entries of each map in ``map_index``."""
    mi = np.asarray(map_index)
    order = np.argsort(mi, kind="stable")
    group = mi[order]
    starts = np.r_[0, np.flatnonzero(np.diff(group)) + 1]
    rank = np.arange(len(mi)) - np.repeat(starts, np.diff(np.r_[starts, len(mi)]))
    return np.sort(order[rank < k])


@dataclass(eq=False)
class ProblemSet:
    maps: list[Map2D]
    images: np.ndarray  # (M, H, W, 3) uint8
    free: np.ndarray  # (M, H, W) bool, the cells the search may use
    map_index: np.ndarray  # (P,) int
    start: np.ndarray  # (P, 2) int cells
    goal: np.ndarray  # (P, 2) int cells
    start_xy: np.ndarray  # (P, 2) float meters
    goal_xy: np.ndarray  # (P, 2) float meters
    target_offsets: np.ndarray  # (P + 1,) into target_cells
    target_cells: np.ndarray  # (sum K, 2) int: demonstrations as 8-connected cell paths
    radius: float = ROBOT_RADIUS
    meta: dict = field(default_factory=dict)
    _reference: dict | None = field(default=None, repr=False)

    def __len__(self) -> int:
        return len(self.map_index)

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.free.shape[1:])

    def __repr__(self) -> str:
        h, w = self.shape
        n_maps = len(np.unique(self.map_index))
        return (f"ProblemSet({len(self)} problems on {n_maps} maps of {h}x{w}, "
                f"radius={self.radius}, {self.meta.get('source', '')!r})")

    def target(self, k: int) -> np.ndarray:
        return self.target_cells[self.target_offsets[k] : self.target_offsets[k + 1]]

    def batch(self, idx) -> dict:
        """Tensors for problems ``idx``: ``images`` (B, H, W, 3) uint8, ``free`` (B, H, W)
        bool, ``start``/``goal`` (B, 2) long, ``target`` (B, 1, H, W) float path maps,
        ``end`` (B, 2) long: the demonstration's last cell (the goal, unless a poisoned
        demonstration stops short of it)."""
        import torch

        idx = np.asarray(idx, dtype=np.int64)
        m = self.map_index[idx]
        h, w = self.shape
        tgt = np.zeros((len(idx), h, w), dtype=np.float32)
        end = np.zeros((len(idx), 2), dtype=np.int64)
        for j, k in enumerate(idx):
            c = self.target(int(k))
            tgt[j, c[:, 0], c[:, 1]] = 1.0
            end[j] = c[-1] if len(c) else self.goal[k]
        return {
            "images": torch.from_numpy(self.images[m]),
            "free": torch.from_numpy(self.free[m]),
            "start": torch.from_numpy(self.start[idx]),
            "goal": torch.from_numpy(self.goal[idx]),
            "target": torch.from_numpy(tgt)[:, None],
            "end": torch.from_numpy(end),
        }

    def subset(self, idx) -> ProblemSet:
        """The problems ``idx`` (maps are shared, not copied)."""
        idx = np.asarray(idx, dtype=np.int64)
        cells = [self.target(int(k)) for k in idx]
        offs = np.concatenate([[0], np.cumsum([len(c) for c in cells])]).astype(np.int64)
        ref = None
        if self._reference is not None:
            ref = {k: v[idx] for k, v in self._reference.items()}
        return ProblemSet(
            self.maps, self.images, self.free, self.map_index[idx], self.start[idx],
            self.goal[idx], self.start_xy[idx], self.goal_xy[idx], offs,
            np.concatenate(cells) if cells else np.zeros((0, 2), np.int64), self.radius,
            dict(self.meta), ref)

    def split_maps(self, every: int = 10, offset: int = 5) -> tuple[ProblemSet, ProblemSet]:
        """``(rest, held_out)``: the problems on every ``every``-th map (by position, from
        ``offset``) are held out, e.g. for validation on maps the training never sees."""
        held = (self.map_index % every) == (offset % every)
        return self.subset(np.flatnonzero(~held)), self.subset(np.flatnonzero(held))

    def per_map(self, k: int) -> ProblemSet:
        """At most the first ``k`` problems of each map."""
        return self.subset(first_per_map(self.map_index, k))

    def demo_excess(self) -> np.ndarray:
        """``(P,)`` how much longer each demonstration is than the shortest grid path
        (cost ratio minus 1; inf where the grid has no path). PRM demonstrations are
        mostly near-optimal but a few go the long way round an obstacle."""
        from planners.exact.grid import cells_cost, grid_distances

        out = np.full(len(self), np.inf)
        for k in range(len(self)):
            d = grid_distances(self.free[self.map_index[k]], self.goal[k])[tuple(self.start[k])]
            if np.isfinite(d) and d > 0:
                out[k] = cells_cost(self.target(k)) / d - 1.0
            elif d == 0:
                out[k] = 0.0
        return out

    def reference(self) -> dict:
        """Classical A* on the same cells (computed once): ``expanded`` (P,) and the optimal
        path cost ``opt_cost`` (P,) in cell units (inf where unreachable)."""
        if self._reference is None:
            from planners.exact.grid import ClassicalAStar, cells_cost

            astar = ClassicalAStar(radius=0.0)
            exp = np.zeros(len(self), dtype=np.int64)
            opt = np.full(len(self), np.inf)
            for k in range(len(self)):
                cells, e, _ = astar.plan_cells(self.free[self.map_index[k]], self.start[k],
                                               self.goal[k])
                exp[k] = e
                if cells is not None:
                    opt[k] = cells_cost(cells)
            self._reference = {"expanded": exp, "opt_cost": opt}
        return self._reference

    # --- sources ---------------------------------------------------------------------------
    @classmethod
    def from_dataset(cls, root, split: str = "train", radius: float = ROBOT_RADIUS,
                     limit: int | None = None, map_filter=None) -> ProblemSet:
        """All problems of one split of a PRM dataset (``limit``: the first ones only;
        ``map_filter(map_id) -> bool``: keep only those maps).

        Problems whose start or goal lies in a cell that the inflation blocks are left out
        (every grid planner refuses them); ``meta["dropped_blocked_endpoints"]`` counts them.
        """
        from planners.data.dataset import (
            SPLITS,
            DatasetConfig,
            load_manifest,
            map_from_shard,
            read_shard,
        )

        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
        manifest = load_manifest(root)
        cfg = DatasetConfig.from_dict(manifest["config"])
        if cfg.dim != 2:
            raise ValueError(f"{root} holds {cfg.world} worlds; grid problems need a 2D "
                             "dataset (map2d or sdd)")
        want = 1 if split == "test" else 0
        maps, images, frees, mids = [], [], [], []
        pm, st, gl, sxy, gxy, tcells = [], [], [], [], [], []
        dropped = 0
        for entry in manifest["shards"]:
            arrays = read_shard(root, entry)
            local = {}
            for j in np.flatnonzero(arrays["map_split"] == want):
                mid = int(arrays["map_id"][j])
                if map_filter is not None and not map_filter(mid):
                    continue
                m = map_from_shard(arrays, int(j), cfg)
                local[j] = len(maps)
                maps.append(m)
                images.append(m.image)
                frees.append(~m.inflated(radius))
                mids.append(mid)
            offs = arrays["path_offsets"]
            for p, j in enumerate(arrays["path_map"]):
                if int(j) not in local:
                    continue
                mi = local[int(j)]
                m, free = maps[mi], frees[mi]
                path = arrays["path_points"][offs[p] : offs[p + 1]].astype(np.float64)
                cells = rasterize_path(m, path)
                s, g = cells[0], cells[-1]
                if not (free[s[0], s[1]] and free[g[0], g[1]]):
                    dropped += 1  # an end's cell is blocked once inflated: no grid problem
                    continue
                pm.append(mi)
                st.append(s)
                gl.append(g)
                sxy.append(path[0])
                gxy.append(path[-1])
                tcells.append(cells)
                if limit is not None and len(pm) >= limit:
                    break
            if limit is not None and len(pm) >= limit:
                break
        if not pm:
            raise ValueError(f"no {split} problems in {root}")
        offs = np.concatenate([[0], np.cumsum([len(c) for c in tcells])]).astype(np.int64)
        return cls(maps, np.stack(images), np.stack(frees), np.asarray(pm, np.int64),
                   np.asarray(st, np.int64), np.asarray(gl, np.int64), np.asarray(sxy),
                   np.asarray(gxy), offs, np.concatenate(tcells).astype(np.int64), radius,
                   {"source": f"{root}:{split}", "map_ids": mids,
                    "dropped_blocked_endpoints": dropped})

    @classmethod
    def from_mp(cls, split, starts_per_map: int = 1, seed: int = 0,
                max_maps: int | None = None, min_share: float = 0.55) -> ProblemSet:
        """Problems on one ``MPSplit`` (``planners.data.mpdata.load_mp``), native grid, radius 0."""
        from planners.exact.grid import grid_shortest_path

        rng = np.random.default_rng([seed, len(split)])
        n = len(split) if max_maps is None else min(max_maps, len(split))
        maps, images, frees = [], [], []
        pm, st, gl, sxy, gxy, tcells = [], [], [], [], [], []
        for i in range(n):
            occ = split.occupancy[i]
            m = Map2D.from_occupancy(occ, family=f"mp/{split.family}",
                                     meta={"source": split.path, "split": split.split,
                                           "index": i})
            free = ~occ
            d = split.opt_dists[i]
            fin = np.isfinite(d)
            cand = np.argwhere(fin & (d >= min_share * d[fin].max()) & (d > 0))
            if len(cand) == 0:
                continue
            mi = len(maps)
            maps.append(m)
            images.append(m.image)
            frees.append(free)
            goal = split.goal_cells[i]
            for s in cand[rng.choice(len(cand), size=min(starts_per_map, len(cand)),
                                     replace=False)]:
                cells = grid_shortest_path(free, s, goal)
                if cells is None:
                    continue
                pm.append(mi)
                st.append(s)
                gl.append(goal)
                sxy.append(m.to_world(s[0], s[1])[0])
                gxy.append(m.to_world(goal[0], goal[1])[0])
                tcells.append(cells)
        offs = np.concatenate([[0], np.cumsum([len(c) for c in tcells])]).astype(np.int64)
        return cls(maps, np.stack(images), np.stack(frees), np.asarray(pm, np.int64),
                   np.asarray(st, np.int64), np.asarray(gl, np.int64), np.asarray(sxy),
                   np.asarray(gxy), offs, np.concatenate(tcells).astype(np.int64), 0.0,
                   {"source": f"mp/{split.family}:{split.split}", "family": split.family})

    @staticmethod
    def concat(sets: list[ProblemSet]) -> ProblemSet:
        """One set from several with the same grid size and radius."""
        if len({s.shape for s in sets}) != 1 or len({s.radius for s in sets}) != 1:
            raise ValueError("can only concatenate problem sets of one grid size and radius")
        shift = np.cumsum([0] + [len(s.maps) for s in sets[:-1]])
        tshift = np.cumsum([0] + [len(s.target_cells) for s in sets[:-1]])
        offs = np.concatenate([[0]] + [s.target_offsets[1:] + t for s, t in
                                       zip(sets, tshift, strict=True)])
        cat = np.concatenate
        return ProblemSet(
            [m for s in sets for m in s.maps], cat([s.images for s in sets]),
            cat([s.free for s in sets]),
            cat([s.map_index + k for s, k in zip(sets, shift, strict=True)]),
            cat([s.start for s in sets]), cat([s.goal for s in sets]),
            cat([s.start_xy for s in sets]), cat([s.goal_xy for s in sets]), offs,
            cat([s.target_cells for s in sets]), sets[0].radius,
            {"source": "+".join(str(s.meta.get("source", "")) for s in sets)})


def rasterize_path(map2d: Map2D, path: np.ndarray) -> np.ndarray:
    """A world polyline ``(T+1, 2)`` as an 8-connected ``(K, 2)`` cell path.

    The polyline is sampled at a quarter cell, the cells it crosses are listed in order, and
    a cell is dropped wherever its two neighbours in the list already touch (8-connected),
    so that the staircase corners of a slanted line do not count. A path that loops keeps
    its loop (cells may repeat). The first and last cells
    are those of the path's ends.
    """
    p = np.asarray(path, dtype=np.float64)
    seg = np.diff(p, axis=0)
    n = np.maximum(np.ceil(np.linalg.norm(seg, axis=1) / (map2d.resolution / 4)), 1)
    pts = [p[:1]]
    for a, d, k in zip(p[:-1], seg, n.astype(int), strict=True):
        pts.append(a + d * (np.arange(1, k + 1) / k)[:, None])
    pts = np.concatenate(pts)
    lo, hi = 1e-9, map2d.extent - 1e-9
    r, c = map2d.to_cell(np.clip(pts, lo, hi))
    out: list[tuple[int, int]] = []
    for cell in zip(r.tolist(), c.tolist(), strict=True):
        if out and out[-1] == cell:
            continue
        # one staircase corner at a time: popping further would also eat a path that turns
        # back beside itself (a loop, a U-turn), of which only the two ends would remain
        if (len(out) >= 2 and out[-2] != cell
                and max(abs(out[-2][0] - cell[0]), abs(out[-2][1] - cell[1])) <= 1):
            out.pop()
        out.append(cell)
    return np.asarray(out, dtype=np.int64)
