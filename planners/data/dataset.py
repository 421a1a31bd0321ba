"""Expert-demonstration datasets on disk: shards of (map, start, goal, path) plus a manifest.

Layout of a dataset directory::

    params.json          the generation config (written first; a resume must match it)
    shard_00000.npz      maps and their PRM paths (no pickles: plain arrays)
    shard_00000.json     the shard's sha256 and counts, written after the shard itself
    manifest.json        format version, config, counts and every shard's checksum (last)

Each shard is a pure function of ``(config, shard_index)`` (``generate_shard``), so shards can
be mapped over worker processes here or over machines elsewhere. Files are written to a
temporary name and renamed, so a killed run leaves only whole shards; rerunning the same
command skips shards whose checksum verifies and redoes the rest.

Split by map, 19:1: global map ``i`` is a test map iff ``i % 20 == 19``, so test maps are
never seen in training.

Worlds: ``DatasetConfig.world`` is ``"map2d"`` (the default: 2D occupancy maps of
``planners.worlds.mapgen``, stored as packed bits), ``"scene3d"`` (3D box scenes of
``planners.worlds.scene3d``: their boxes, ragged with offsets, and their colored point clouds) or
``"sdd"`` (2D maps converted from the user's copy of the Stanford Drone Dataset by
``planners.data.sdd``: packed occupancy plus the RGB picture the planner sees, ``map_image``; its
families are the scenes found). Paths are ``(T+1, d)`` with d = 2 or 3; everything else
(shards, checksums, split, manifest) is shared. A 2D config prints exactly as before the 3D
option existed, so old 2D datasets still resume.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import time
from collections import OrderedDict
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
from torch.utils.data import Dataset as TorchDataset

from planners.atomic import atomic_write_bytes, atomic_write_json, sha256
from planners.engine import Backend, map_units
from planners.worlds.mapgen import FAMILIES, generate
from planners.worlds.maps import GRID, Map2D
from planners.data.prm import PRMConfig, expert_paths
from planners.worlds.scene3d import N_POINTS, SCENE_FAMILIES, Scene3D, random_scene

FORMAT_VERSION = 2
"""The format this code writes. 2: families laid out by ``family_index`` (every block of
``TEST_EVERY`` map ids, and so the test split, covers every family); 1 cycled them by map id.
A shard holds its maps, so reading does not depend on the layout (``READABLE_VERSIONS``),
but generation refuses to resume a directory of another format: its missing shards would be
drawn in the other layout, a dataset of mixed layouts."""
READABLE_VERSIONS = (1, 2)
TEST_EVERY = 20
SPLITS = ("train", "test")
WORLDS = ("map2d", "scene3d", "sdd")
WORLD_FAMILIES = {"map2d": FAMILIES, "scene3d": SCENE_FAMILIES}
"""Families each generated world draws from; an ``"sdd"`` dataset's are its scenes."""


class DatasetError(RuntimeError):
    """A dataset directory is missing, corrupted, of another format, or of other parameters."""


@dataclass(frozen=True)
class DatasetConfig:
    """What to generate. Defaults train in minutes on a 2-core machine (8,000 paths)."""

    seed: int = 0
    n_maps: int = 400
    paths_per_map: int = 20
    maps_per_shard: int = 50
    families: tuple[str, ...] | None = None
    """Map (or scene) families, cycled over map ids; None: all of the world's families."""
    size: int = GRID
    prm: PRMConfig = field(default_factory=PRMConfig)
    world: str = "map2d"
    """``"map2d"`` or ``"scene3d"`` (module doc)."""
    n_points: int = N_POINTS
    """Points per 3D scene cloud (unused for 2D)."""

    def __post_init__(self):
        for name in ("n_maps", "paths_per_map", "maps_per_shard", "n_points"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        if self.world not in WORLDS:
            raise ValueError(f"world must be one of {WORLDS}, got {self.world!r}")
        if self.world == "sdd":  # converted, not generated: its families are the scenes found
            if not self.families:
                raise ValueError("an sdd dataset config names its scenes in families")
            object.__setattr__(self, "families", tuple(self.families))
            return
        known = WORLD_FAMILIES[self.world]
        fams = known if self.families is None else tuple(self.families)
        bad = [f for f in fams if f not in known]
        if bad or not fams:
            what = "map" if self.world == "map2d" else "scene"
            raise ValueError(f"unknown {what} families {bad}; choose from {', '.join(known)}")
        object.__setattr__(self, "families", fams)

    @property
    def all_families(self) -> tuple[str, ...]:
        """Every family of this config's world (the index space of ``map_family``)."""
        return self.families if self.world == "sdd" else WORLD_FAMILIES[self.world]

    @property
    def dim(self) -> int:
        return 3 if self.world == "scene3d" else 2

    @property
    def n_shards(self) -> int:
        return -(-self.n_maps // self.maps_per_shard)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["families"] = list(self.families)
        if self.world == "map2d":  # 2D configs print as they did before 3D scenes existed
            del d["world"], d["n_points"]
        elif self.world == "sdd":
            del d["n_points"]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> DatasetConfig:
        d = dict(d)
        prm_keys = {f.name for f in fields(PRMConfig)}
        d["prm"] = PRMConfig(**{k: v for k, v in d.get("prm", {}).items() if k in prm_keys})
        d["families"] = tuple(d["families"]) if d.get("families") else None
        return cls(**d)


def map_split(map_id) -> np.ndarray:
    """0 = train, 1 = test, for global map ids (19:1 by map)."""
    return (np.asarray(map_id) % TEST_EVERY == TEST_EVERY - 1).astype(np.uint8)


def family_index(map_id: int, n_families: int) -> int:
    """Which family map ``map_id`` is drawn from: families cycle within each block of
    ``TEST_EVERY`` maps and shift by one per block, so the test split (the last map of every
    block) covers every family too, not only the one that ``map_id % n`` would give it."""
    return (map_id % TEST_EVERY + map_id // TEST_EVERY) % n_families


def map_seed(cfg: DatasetConfig, map_id: int) -> int:
    return int(np.random.SeedSequence([cfg.seed, map_id]).generate_state(1)[0])


def generate_shard(cfg: DatasetConfig, shard: int) -> dict[str, np.ndarray]:
    """All maps (or scenes) and expert paths of one shard, as arrays; deterministic in
    (cfg, shard)."""
    if cfg.world == "sdd":
        raise DatasetError("sdd datasets are converted from a copy of SDD, not generated: "
                           "`npb dataset sdd --root SDD_DIR --out DIR`")
    ids = np.arange(shard * cfg.maps_per_shard, min((shard + 1) * cfg.maps_per_shard, cfg.n_maps))
    seeds, fams, worlds_ = [], [], []
    path_map, starts, goals, offsets, points = [], [], [], [0], []
    for j, i in enumerate(ids):
        fam = cfg.families[family_index(int(i), len(cfg.families))]
        s = map_seed(cfg, int(i))
        if cfg.world == "map2d":
            m = generate(s, fam, size=cfg.size)
        else:
            m = random_scene(s, fam, n_points=cfg.n_points)
        rng = np.random.default_rng([cfg.seed, int(i), 1])
        for start, goal, path in expert_paths(m, cfg.paths_per_map, rng, cfg.prm):
            path_map.append(j)
            starts.append(start)
            goals.append(goal)
            points.append(np.asarray(path, np.float32))
            offsets.append(offsets[-1] + len(path))
        worlds_.append(m)
        seeds.append(s)
        fams.append(cfg.all_families.index(fam))
    d = cfg.dim
    out = {
        "map_id": ids.astype(np.int64),
        "map_seed": np.asarray(seeds, np.uint64),
        "map_family": np.asarray(fams, np.int8),
        "map_split": map_split(ids),
    }
    if cfg.world == "map2d":
        out["occupancy_bits"] = np.stack([np.packbits(m.occupancy.ravel())
                                          for m in worlds_]).astype(np.uint8)
    else:
        out["box_offsets"] = np.concatenate(
            [[0], np.cumsum([len(m.boxes) for m in worlds_])]).astype(np.int64)
        out["boxes"] = np.concatenate([m.boxes for m in worlds_]).reshape(-1, 6)
        out["cloud_points"] = np.stack([m.points for m in worlds_]).astype(np.float32)
        out["cloud_colors"] = np.stack([m.colors for m in worlds_]).astype(np.uint8)
    out.update({
        "path_map": np.asarray(path_map, np.int32),
        "start": np.asarray(starts, np.float32).reshape(-1, d),
        "goal": np.asarray(goals, np.float32).reshape(-1, d),
        "path_offsets": np.asarray(offsets, np.int64),
        "path_points": np.concatenate(points).astype(np.float32) if points
        else np.zeros((0, d), np.float32),
    })
    return out


def map_from_shard(arrays: dict, j: int, cfg: DatasetConfig) -> Map2D:
    """Map ``j`` (local index) of a 2D shard (``"map2d"`` or ``"sdd"``), seen through its
    stored picture where the shard holds one (``map_image``)."""
    occ = unpack_occupancy(arrays["occupancy_bits"][j], cfg.size)
    image = arrays["map_image"][j] if "map_image" in arrays else None
    return Map2D(occ, family=cfg.all_families[int(arrays["map_family"][j])],
                 seed=int(arrays["map_seed"][j]), meta={"map_id": int(arrays["map_id"][j])},
                 image_override=image)


def scene_from_shard(arrays: dict, j: int, cfg: DatasetConfig) -> Scene3D:
    """Scene ``j`` (local index) of a 3D shard, with its stored cloud."""
    a, b = arrays["box_offsets"][j], arrays["box_offsets"][j + 1]
    return Scene3D(arrays["boxes"][a:b], points=arrays["cloud_points"][j],
                   colors=arrays["cloud_colors"][j],
                   family=cfg.all_families[int(arrays["map_family"][j])],
                   seed=int(arrays["map_seed"][j]), meta={"map_id": int(arrays["map_id"][j])})


# --- files ------------------------------------------------------------------------------
def shard_name(i: int) -> str:
    return f"shard_{i:05d}"


def _shard_counts(arrays) -> dict:
    split_of_path = arrays["map_split"][arrays["path_map"]]
    return {
        "n_maps": int(len(arrays["map_id"])),
        "n_paths": int(len(arrays["path_map"])),
        "n_paths_test": int(split_of_path.sum()),
        "n_maps_test": int(arrays["map_split"].sum()),
    }


def _shard_done(root: Path, i: int, cfg_hash: str) -> dict | None:
    side = root / f"{shard_name(i)}.json"
    data = root / f"{shard_name(i)}.npz"
    if not (side.exists() and data.exists()):
        return None
    try:
        info = json.loads(side.read_text())
    except json.JSONDecodeError:
        return None
    if info.get("config_sha") != cfg_hash or info.get("sha256") != sha256(data):
        return None
    return info


def write_shard(root, i: int, arrays: dict, cfg_hash: str, seconds: float) -> dict:
    """Write shard ``i`` (its npz, then the side file with its checksum); returns the side
    file's record. Used by generation and by converters (``planners.data.sdd``)."""
    data = Path(root) / f"{shard_name(i)}.npz"
    atomic_write_bytes(data, lambda f: np.savez(f, **arrays))
    info = {"name": data.name, "index": i, "sha256": sha256(data), "config_sha": cfg_hash,
            "seconds": round(seconds, 3), **_shard_counts(arrays)}
    atomic_write_json(Path(root) / f"{shard_name(i)}.json", info)
    return info


def shard_unit(job: tuple[dict, int]) -> tuple[int, dict, float]:
    """One generation unit, ``(config dict, shard index) -> (index, arrays, seconds)``: pure
    (it writes nothing), so it can run on any worker; the driver writes the shard."""
    cfg_dict, i = job
    t0 = time.perf_counter()
    arrays = generate_shard(DatasetConfig.from_dict(cfg_dict), i)
    return i, arrays, time.perf_counter() - t0


def _config_hash(cfg: DatasetConfig, extra: dict | None = None) -> str:
    d = cfg.to_dict() if extra is None else {**cfg.to_dict(), "source": extra}
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


def manifest_of(cfg: DatasetConfig, cfg_hash: str, shards: list[dict], seconds: float,
                workers: int, **extra) -> dict:
    """The manifest of a finished dataset (shards in index order); ``extra`` keys are added
    (a converter's ``source`` record)."""
    return {
        "format_version": FORMAT_VERSION,
        "config": cfg.to_dict(),
        "config_sha": cfg_hash,
        "split_rule": f"map_id % {TEST_EVERY} == {TEST_EVERY - 1} -> test",
        "families": list(cfg.all_families),
        "counts": {
            "maps": sum(s["n_maps"] for s in shards),
            "paths": sum(s["n_paths"] for s in shards),
            "test_maps": sum(s["n_maps_test"] for s in shards),
            "test_paths": sum(s["n_paths_test"] for s in shards),
        },
        "shards": [{k: s[k] for k in ("name", "sha256", "n_maps", "n_paths", "n_paths_test",
                                      "n_maps_test")} for s in shards],
        "generated_seconds": round(seconds, 3),
        "shard_seconds_total": round(sum(s["seconds"] for s in shards), 3),
        "workers": workers,
        **extra,
    }


def generate_dataset(root, cfg: DatasetConfig, workers: int = 1, progress: bool = True,
                     backend: Backend | None = None) -> dict:
    """Generate (or finish) the dataset in ``root``; returns the manifest dict. Shards are
    units (``shard_unit``) mapped over ``backend`` (default: ``workers`` local processes);
    the driver writes each shard as it lands, so a rerun generates only the missing ones."""
    from tqdm import tqdm

    backend = backend or Backend(workers=workers)

    if cfg.world == "sdd":
        generate_shard(cfg, 0)  # raises: converted, not generated

    root = Path(root)
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise DatasetError(f"cannot create dataset directory {root}: {e}") from e
    if not os.access(root, os.W_OK):
        raise DatasetError(f"dataset directory {root} is not writable")
    cfg_hash = _config_hash(cfg)
    params = root / "params.json"
    if params.exists():
        old = json.loads(params.read_text())
        try:
            same = DatasetConfig.from_dict(old.get("config", {})).to_dict() == cfg.to_dict()
        except (TypeError, ValueError):
            same = False
        if old.get("format_version") != FORMAT_VERSION:
            raise DatasetError(
                f"{root} holds a dataset of format {old.get('format_version')}, this code "
                f"writes format {FORMAT_VERSION} (families laid out otherwise): resuming it "
                "would mix two layouts; choose another output directory (a finished one "
                "still loads as it is)"
            )
        if not same:
            raise DatasetError(
                f"{root} already holds a dataset with other parameters; choose another "
                "output directory"
            )
    else:
        atomic_write_json(params, {"format_version": FORMAT_VERSION, "config": cfg.to_dict()})

    t0 = time.perf_counter()
    infos: dict[int, dict] = {}
    todo = []
    for i in range(cfg.n_shards):
        done = _shard_done(root, i, cfg_hash)
        if done is None:
            todo.append(i)
        else:
            infos[i] = done
    bar = tqdm(total=cfg.n_shards, initial=len(infos), unit="shard", desc="dataset",
               disable=not progress)

    def land(_, unit):  # in the driver, as each shard arrives: the same for every backend
        i, arrays, seconds = unit
        infos[i] = write_shard(root, i, arrays, cfg_hash, seconds)
        bar.update()

    map_units(shard_unit, [(cfg.to_dict(), i) for i in todo], backend, on_result=land,
              progress=False)
    bar.close()
    shards = [infos[i] for i in range(cfg.n_shards)]
    manifest = manifest_of(cfg, cfg_hash, shards, time.perf_counter() - t0, backend.workers,
                           backend=backend.kind)
    atomic_write_json(root / "manifest.json", manifest)
    return manifest


def load_manifest(root) -> dict:
    """Read and check a dataset's manifest (clear errors for missing or foreign formats)."""
    path = Path(root) / "manifest.json"
    if not path.exists():
        hint = " (generation unfinished: rerun the same command)" if (
            Path(root) / "params.json").exists() else ""
        raise DatasetError(f"no dataset at {root}: {path.name} is missing{hint}")
    try:
        manifest = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise DatasetError(f"{path} is not valid JSON: {e}") from e
    version = manifest.get("format_version")
    if version not in READABLE_VERSIONS:
        raise DatasetError(
            f"{root} is dataset format {version}, this code reads formats "
            f"{', '.join(map(str, READABLE_VERSIONS))}; regenerate it with `npb dataset`"
        )
    return manifest


def read_shard(root, entry: dict, verify: bool = True) -> dict[str, np.ndarray]:
    """Load one shard's arrays, checking its sha256 against the manifest entry first."""
    path = Path(root) / entry["name"]
    if not path.exists():
        raise DatasetError(f"shard {path} listed in the manifest is missing")
    if verify and sha256(path) != entry["sha256"]:
        raise DatasetError(f"shard {path} is corrupted or truncated (checksum mismatch); "
                           "delete it and rerun generation to rebuild it")
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (ValueError, OSError, EOFError) as e:
        raise DatasetError(f"shard {path} cannot be read: {e}") from e


def unpack_occupancy(bits: np.ndarray, size: int) -> np.ndarray:
    return np.unpackbits(bits, axis=-1, count=size * size).reshape(*bits.shape[:-1], size,
                                                                  size).astype(bool)


class PathDataset(TorchDataset):
    """A torch ``Dataset`` over one split, reading shards lazily (a few kept cached).

    Item ``k`` of a 2D dataset is a dict: ``image`` (H, W, 3) uint8, ``occupancy`` (H, W)
    bool, ``start``, ``goal`` (2,), ``path`` (T+1, 2) float32 in meters, ``map_id``. A 3D
    dataset gives ``cloud`` (N, 6) float32 (xyz m, rgb in [0, 1]) instead of image and
    occupancy, and 3-vectors. ``collate`` pads a batch.
    """

    def __init__(self, root, split: str = "train", cache_shards: int = 4, verify: bool = True):
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
        super().__init__()
        self.root = Path(root)
        self.split = split
        self.manifest = load_manifest(root)
        self.cfg = DatasetConfig.from_dict(self.manifest["config"])
        self.verify = verify
        self._cache: OrderedDict[int, tuple[dict, np.ndarray]] = OrderedDict()
        self._cache_size = cache_shards
        key = "n_paths_test"
        counts = [s[key] if split == "test" else s["n_paths"] - s[key]
                  for s in self.manifest["shards"]]
        self._starts = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)

    def __len__(self) -> int:
        return int(self._starts[-1])

    def _shard(self, i: int):
        if i in self._cache:
            self._cache.move_to_end(i)
            return self._cache[i]
        arrays = read_shard(self.root, self.manifest["shards"][i], verify=self.verify)
        want = 1 if self.split == "test" else 0
        idx = np.flatnonzero(arrays["map_split"][arrays["path_map"]] == want)
        self._cache[i] = (arrays, idx)
        if len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return self._cache[i]

    def __getitem__(self, k: int) -> dict:
        if not -len(self) <= k < len(self):
            raise IndexError(f"index {k} out of range for {len(self)} {self.split} paths")
        k %= len(self)
        s = int(np.searchsorted(self._starts, k, side="right") - 1)
        arrays, idx = self._shard(s)
        p = int(idx[k - self._starts[s]])
        j = int(arrays["path_map"][p])
        a, b = arrays["path_offsets"][p], arrays["path_offsets"][p + 1]
        item = {
            "start": arrays["start"][p],
            "goal": arrays["goal"][p],
            "path": arrays["path_points"][a:b],
            "map_id": int(arrays["map_id"][j]),
        }
        if self.cfg.dim == 2:
            m = map_from_shard(arrays, j, self.cfg)
            item.update(occupancy=np.array(m.occupancy), image=np.array(m.image))
        else:
            item["cloud"] = np.concatenate(
                [arrays["cloud_points"][j],
                 arrays["cloud_colors"][j].astype(np.float32) / 255.0], axis=1)
        return item

    def maps(self):
        """Iterate the split's worlds, ``Map2D`` or ``Scene3D`` (for evaluation on unseen
        maps); ``meta["map_id"]`` is the global map id."""
        want = 1 if self.split == "test" else 0
        for i, entry in enumerate(self.manifest["shards"]):
            arrays = read_shard(self.root, entry, verify=self.verify) if i not in self._cache \
                else self._cache[i][0]
            for j in np.flatnonzero(arrays["map_split"] == want):
                if self.cfg.world == "scene3d":
                    yield scene_from_shard(arrays, int(j), self.cfg)
                    continue
                yield map_from_shard(arrays, int(j), self.cfg)

    @staticmethod
    def collate(items: list[dict]) -> dict:
        """Stack items; paths are padded by holding their last state, ``length`` = T+1."""
        import torch

        lengths = [len(it["path"]) for it in items]
        t = max(lengths)
        paths = np.stack([np.concatenate([it["path"], np.repeat(it["path"][-1:], t - n, 0)])
                          for it, n in zip(items, lengths, strict=True)])
        out = {
            key: torch.from_numpy(np.stack([it[key] for it in items]))
            for key in ("image", "occupancy", "cloud") if key in items[0]
        }
        return {
            **out,
            "start": torch.from_numpy(np.stack([it["start"] for it in items])),
            "goal": torch.from_numpy(np.stack([it["goal"] for it in items])),
            "path": torch.from_numpy(paths),
            "length": torch.tensor(lengths),
            "map_id": torch.tensor([it["map_id"] for it in items]),
        }


def summarize(root) -> dict:
    """Counts and path statistics of a dataset, reading every shard (checksums verified)."""
    manifest = load_manifest(root)
    cfg = DatasetConfig.from_dict(manifest["config"])
    names = cfg.all_families
    lengths, steps, fams = [], [], np.zeros(len(names), int)
    for entry in manifest["shards"]:
        a = read_shard(root, entry)
        n = np.diff(a["path_offsets"])
        steps.append(n - 1)
        seg = np.linalg.norm(np.diff(a["path_points"], axis=0), axis=1)
        boundary = np.zeros(len(seg), bool)
        boundary[a["path_offsets"][1:-1] - 1] = True
        seg[boundary] = 0.0
        csum = np.concatenate([[0.0], np.cumsum(seg)])
        lengths.append(csum[a["path_offsets"][1:] - 1] - csum[a["path_offsets"][:-1]])
        fams += np.bincount(a["map_family"], minlength=len(names))
    lengths = np.concatenate(lengths)
    steps = np.concatenate(steps)
    return {
        "root": str(root),
        "format_version": manifest["format_version"],
        "seed": manifest["config"]["seed"],
        **manifest["counts"],
        "train_maps": manifest["counts"]["maps"] - manifest["counts"]["test_maps"],
        "world": cfg.world,
        "maps_per_family": dict(zip(names, fams.tolist(), strict=True)),
        "path_length_m": {"mean": float(lengths.mean()), "min": float(lengths.min()),
                          "max": float(lengths.max())},
        "path_steps": {"mean": float(steps.mean()), "min": int(steps.min()),
                       "max": int(steps.max())},
        "step_m": manifest["config"]["prm"].get("step"),
        "generated_seconds": manifest["generated_seconds"],
    }
