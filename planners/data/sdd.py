"""The Stanford Drone Dataset (SDD), converted from the user's own copy into our dataset shards.

SDD cannot be downloaded here and may not be redistributed by us, so ``convert_sdd`` reads a
copy the user has, in SDD's published layout: one folder per scene and video,
``<root>/annotations/<scene>/<video>/`` (``<root>`` may also be that ``annotations`` folder),
each holding

- ``reference.jpg``: the scene as the drone saw it (the video's first frame), and
- ``annotations.txt``: one row per object and frame,
  ``track_id xmin ymin xmax ymax frame lost occluded generated "label"`` (pixels of the
  reference image; ``lost`` = 1: the object is outside the view).

What the conversion does (paper Sec. 5 and Fig. 7e, after Neural A*'s planning-datasets):

- **Maps.** Each reference image is cut into square crops of ``crop_px`` pixels
  (``stride_px`` apart), each resampled to a ``size`` x ``size`` RGB picture (area
  averaging): that picture is what the planner sees. A crop is a ``[0, 10]^2`` m map in the
  project's frame (row 0 at the top, DESIGN.md), whatever its real scale: SDD gives no
  scale per video, and the planners are trained and scored in the crop's frame.
- **Feasible region.** SDD marks no obstacles, so every cell some trajectory passes
  through is free (any agent class: the paper's "all the visited regions"), grown by
  ``dilate_cells`` cells so that a corridor is wider than the robot's inflation; the rest
  of the crop is obstacle.
- **Demonstrations.** Trajectories of ``classes`` (default pedestrians: they walk where a
  small ground robot may go, at walking speed; bikers, skaters, carts, cars and buses use
  the roads, faster), as the centres of their boxes, smoothed over ``smooth_frames``
  frames (box jitter), cut where a track is lost, leaves the image or skips more than
  ``max_gap_frames`` frames, clipped to each crop (``margin_m`` inside its border, which
  the planners treat as a wall), resampled to ``step`` m of arc length, kept when their
  ends lie ``min_start_goal_m`` apart. Every kept path is checked free with the planners'
  exact segment checker; up to ``paths_per_map`` per crop are drawn with the seed.
- **Split.** Map ids run over the kept crops in (scene, video, row, column) order; map
  ``i`` is a test map iff ``i % 20 == 19`` (19:1 by map, as the synthetic sets).
- **Bad input** never stops the conversion deep inside: a video folder without its image
  or annotations, an image that cannot be read, malformed rows, boxes outside the image,
  unknown labels are counted per file in the manifest's ``source.report`` (and printed by
  ``npb dataset sdd``). Only a root with no usable video at all is an error.

The output is a normal dataset directory (``planners.data.dataset``; world ``"sdd"``, families =
the scenes found) that ``npb train --data`` and the evaluations read as any 2D set.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from planners.data.dataset import (
    FORMAT_VERSION,
    DatasetConfig,
    DatasetError,
    _config_hash,
    atomic_write_json,
    manifest_of,
    map_split,
    write_shard,
)
from planners.worlds.maps import EXTENT, GRID, ROBOT_RADIUS, Map2D
from planners.worlds.paths import STEP_LENGTH, resample

SDD_CLASSES = ("Pedestrian", "Biker", "Skater", "Cart", "Car", "Bus")
"""The agent labels SDD uses."""
ANNOTATIONS = "annotations.txt"
REFERENCE = "reference.jpg"
ROW_FIELDS = 10


@dataclass(frozen=True)
class SDDConfig:
    """How a copy of SDD becomes maps and demonstrations (module doc)."""

    classes: tuple[str, ...] = ("Pedestrian",)
    crop_px: int = 256
    stride_px: int | None = None
    """Pixels between crops; None: ``crop_px`` (crops tile the image without overlap)."""
    size: int = GRID
    dilate_cells: int = 2
    smooth_frames: int = 15
    max_gap_frames: int = 10
    margin_m: float = 0.3
    min_start_goal_m: float = 3.0
    step: float = STEP_LENGTH
    paths_per_map: int = 20
    maps_per_shard: int = 50
    seed: int = 0

    def __post_init__(self):
        object.__setattr__(self, "classes", tuple(self.classes))
        bad = [c for c in self.classes if c not in SDD_CLASSES]
        if bad or not self.classes:
            raise ValueError(f"unknown SDD agent classes {bad}; choose from "
                             f"{', '.join(SDD_CLASSES)}")
        for name in ("crop_px", "size", "paths_per_map", "maps_per_shard", "smooth_frames",
                     "max_gap_frames"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if self.stride_px is not None and (not isinstance(self.stride_px, int)
                                           or self.stride_px < 1):
            raise ValueError(f"stride_px must be a positive integer, got {self.stride_px!r}")
        if not isinstance(self.dilate_cells, int) or self.dilate_cells < 1:
            raise ValueError("dilate_cells must be at least 1: with none, a demonstration "
                             "through a one-cell corridor is inside the robot's inflation")
        if not (self.step > 0 and self.margin_m >= 0 and self.min_start_goal_m >= 0):
            raise ValueError(f"invalid lengths in {self}")

    @property
    def stride(self) -> int:
        return self.crop_px if self.stride_px is None else self.stride_px

    def to_dict(self) -> dict:
        d = asdict(self)
        d["classes"] = list(self.classes)
        return d


# --- reading one video ---------------------------------------------------------------------
@dataclass
class Track:
    """One agent's annotated centres (pixels), consecutive frames, one piece of a track."""

    track_id: int
    label: str
    frames: np.ndarray  # (n,) int
    xy_px: np.ndarray  # (n, 2) float: column, row of the box centre


def find_videos(root) -> list[Path]:
    """Every folder under ``root`` holding an annotation file or a reference image, sorted
    (SDD: ``annotations/<scene>/<video>``)."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"SDD root {root} is not a directory; give the folder that holds "
                           "SDD's annotations/ (or that annotations/ folder itself)")
    dirs = {p.parent for name in (ANNOTATIONS, REFERENCE) for p in root.rglob(name)}
    return sorted(dirs)


def parse_annotations(path: Path, width: int, height: int, report: dict,
                      max_gap_frames: int = 10) -> list[Track]:
    """Rows of one ``annotations.txt`` as track pieces (all labels): a track is cut where it
    is lost, leaves the image, skips more than ``max_gap_frames`` frames or changes label.
    Counts in ``report``: ``rows``, ``malformed`` (with the first line numbers), ``lost``,
    ``outside_image``."""
    rows: dict[int, list] = {}
    bad_lines = []
    n_rows = lost = outside = 0
    with open(path, encoding="utf-8", errors="replace") as f:
        for ln, line in enumerate(f, 1):
            if not line.strip():
                continue
            n_rows += 1
            parts = line.split()
            try:
                if len(parts) < ROW_FIELDS:
                    raise ValueError("too few fields")
                tid, x0, y0, x1, y1, frame, is_lost, _occ, _gen = (int(v) for v in parts[:9])
                label = " ".join(parts[9:]).strip('"')
                if x1 < x0 or y1 < y0 or frame < 0 or is_lost not in (0, 1) or not label:
                    raise ValueError("inconsistent values")
            except ValueError:
                bad_lines.append(ln)
                continue
            if is_lost:
                lost += 1
                continue
            cx, cy = (x0 + x1) / 2.0, (y0 + y1) / 2.0
            if not (0 <= cx < width and 0 <= cy < height):
                outside += 1
                rows.setdefault(tid, []).append((frame, None, None, label))  # a cut
                continue
            rows.setdefault(tid, []).append((frame, cx, cy, label))
    report.update(rows=n_rows, malformed=len(bad_lines), malformed_lines=bad_lines[:10],
                  lost=lost, outside_image=outside)
    tracks = []
    for tid, rs in sorted(rows.items()):
        rs.sort(key=lambda r: r[0])
        piece: list = []
        for r in rs + [(None, None, None, None)]:
            cut = r[1] is None or (piece and r[0] - piece[-1][0] > max_gap_frames) \
                or (piece and r[3] != piece[-1][3])
            if cut and piece:
                tracks.append(Track(tid, piece[0][3], np.array([p[0] for p in piece]),
                                    np.array([[p[1], p[2]] for p in piece], float)))
                piece = []
            if r[1] is not None:
                piece.append(r)
    return tracks


def smooth(xy: np.ndarray, frames: int) -> np.ndarray:
    """Centred moving average over ``frames`` rows (ends held), against box jitter."""
    if len(xy) < 3 or frames < 2:
        return xy.copy()
    k = min(frames, len(xy))
    pad = np.concatenate([np.repeat(xy[:1], k // 2, 0), xy, np.repeat(xy[-1:], k - 1 - k // 2, 0)])
    c = np.cumsum(np.concatenate([np.zeros((1, 2)), pad]), axis=0)
    return (c[k:] - c[:-k]) / k


# --- one crop ------------------------------------------------------------------------------
def _to_crop(xy_px: np.ndarray, x0: int, y0: int, crop_px: int) -> np.ndarray:
    """Pixels of the reference image -> meters of the crop's map (row 0 at the top)."""
    s = EXTENT / crop_px
    return np.stack([(xy_px[:, 0] - x0) * s, EXTENT - (xy_px[:, 1] - y0) * s], axis=1)


def _visited(tracks_m: list[np.ndarray], size: int) -> np.ndarray:
    """Cells of a ``size`` grid over ``[0, EXTENT]^2`` that some polyline passes through
    (each segment sampled at a tenth of a cell)."""
    res = EXTENT / size
    hit = np.zeros((size, size), bool)
    for p in tracks_m:
        if len(p) > 1:
            seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
            n = np.maximum(1, np.ceil(seg / (res / 10)).astype(int))
            t = np.concatenate([np.arange(k) / k for k in n])
            i = np.repeat(np.arange(len(seg)), n)
            pts = np.concatenate([p[i] + t[:, None] * (p[i + 1] - p[i]), p[-1:]])
        else:
            pts = p
        pts = pts[np.all((pts >= 0) & (pts < EXTENT), axis=1)]
        cols = (pts[:, 0] / res).astype(int)
        rows = (size - pts[:, 1] / res).astype(int)
        ok = (rows >= 0) & (rows < size) & (cols >= 0) & (cols < size)
        hit[rows[ok], cols[ok]] = True
    return hit


def _inside_runs(p: np.ndarray, lo: float, hi: float) -> list[np.ndarray]:
    """Maximal runs of consecutive rows of ``p`` inside ``[lo, hi]^2``."""
    inside = np.all((p >= lo) & (p <= hi), axis=1)
    runs, start = [], None
    for k, v in enumerate(np.append(inside, False)):
        if v and start is None:
            start = k
        elif not v and start is not None:
            runs.append(p[start:k])
            start = None
    return runs


def crop_map(image_rgb: np.ndarray, tracks: list[Track], x0: int, y0: int, cfg: SDDConfig,
             rng: np.random.Generator, counts: dict) -> tuple[Map2D, list[np.ndarray]]:
    """The map of the crop at pixel ``(x0, y0)`` and its demonstrations (meters), from the
    (smoothed) track pieces of its video."""
    import cv2
    from scipy.ndimage import binary_dilation

    from planners.worlds.world import exact_checker

    c = cfg.crop_px
    img = cv2.resize(np.ascontiguousarray(image_rgb[y0:y0 + c, x0:x0 + c]),
                     (cfg.size, cfg.size), interpolation=cv2.INTER_AREA)
    tracks = [t for t in tracks if t.xy_px[:, 0].max() >= x0 and t.xy_px[:, 0].min() < x0 + c
              and t.xy_px[:, 1].max() >= y0 and t.xy_px[:, 1].min() < y0 + c]
    in_crop = [_to_crop(t.xy_px, x0, y0, c) for t in tracks]
    free = binary_dilation(_visited(in_crop, cfg.size), np.ones((3, 3), bool),
                           iterations=cfg.dilate_cells)
    m = Map2D(~free, image_override=np.ascontiguousarray(img, np.uint8))
    check = exact_checker(m, ROBOT_RADIUS)
    paths = []
    for t, p in zip(tracks, in_crop, strict=True):
        if t.label not in cfg.classes:
            continue
        for run in _inside_runs(p, cfg.margin_m, EXTENT - cfg.margin_m):
            if len(run) < 2 or np.linalg.norm(run[-1] - run[0]) < cfg.min_start_goal_m:
                continue
            q = resample(run, cfg.step)
            if not check(q[:-1], q[1:]).all():
                counts["paths_not_free"] += 1
                continue
            paths.append(q.astype(np.float32))
    if len(paths) > cfg.paths_per_map:
        keep = np.sort(rng.choice(len(paths), cfg.paths_per_map, replace=False))
        paths = [paths[k] for k in keep]
    return m, paths


# --- the whole copy ------------------------------------------------------------------------
def convert_sdd(root, out, cfg: SDDConfig = SDDConfig(), progress: bool = True) -> dict:
    """Convert the SDD copy at ``root`` into a dataset at ``out``; returns the manifest.

    Deterministic in ``(the copy, cfg)``. Shards are written atomically and the manifest
    last, so an interrupted conversion leaves no manifest and a rerun redoes it. ``out``
    must be empty or hold a conversion with the same settings.
    """
    import cv2
    from tqdm import tqdm

    t0 = time.perf_counter()
    root, out = Path(root), Path(out)
    videos = find_videos(root)
    if not videos:
        raise DatasetError(f"no SDD video folders under {root}: expected "
                           f"annotations/<scene>/<video>/{{{ANNOTATIONS},{REFERENCE}}}")
    reports, maps = [], []  # maps: (scene, Map2D, paths, provenance)
    counts = {"paths_not_free": 0}
    for vi, vdir in enumerate(tqdm(videos, unit="video", desc="sdd", disable=not progress)):
        name = vdir.relative_to(root).as_posix() if vdir != root else vdir.name
        scene = vdir.parent.name if vdir.parent != vdir else vdir.name
        rep = {"video": name, "scene": scene, "errors": []}
        reports.append(rep)
        ann, ref = vdir / ANNOTATIONS, vdir / REFERENCE
        for f in (ann, ref):
            if not f.is_file():
                rep["errors"].append(f"missing {f.name}")
        if rep["errors"]:
            continue
        bgr = cv2.imread(str(ref), cv2.IMREAD_COLOR)
        if bgr is None:
            rep["errors"].append(f"{REFERENCE} cannot be read as an image")
            continue
        rgb = bgr[:, :, ::-1]
        h, w = rgb.shape[:2]
        rep["image_px"] = [w, h]
        try:
            tracks = parse_annotations(ann, w, h, rep, cfg.max_gap_frames)
        except OSError as e:
            rep["errors"].append(f"{ANNOTATIONS} cannot be read: {e}")
            continue
        for t in tracks:
            t.xy_px = smooth(t.xy_px, cfg.smooth_frames)
        labels = {}
        for t in tracks:
            labels[t.label] = labels.get(t.label, 0) + 1
        rep["track_pieces_by_label"] = dict(sorted(labels.items()))
        rep["unknown_labels"] = sorted(k for k in labels if k not in SDD_CLASSES)
        if h < cfg.crop_px or w < cfg.crop_px:
            rep["errors"].append(f"image {w}x{h} px is smaller than one crop ({cfg.crop_px} px)")
            continue
        n_before = len(maps)
        for y0 in range(0, h - cfg.crop_px + 1, cfg.stride):
            for x0 in range(0, w - cfg.crop_px + 1, cfg.stride):
                rng = np.random.default_rng([cfg.seed, vi, y0, x0])
                m, paths = crop_map(rgb, tracks, x0, y0, cfg, rng, counts)
                if paths:
                    maps.append((scene, m, paths, (vi, x0, y0)))
        rep["maps"] = len(maps) - n_before
    usable = [r for r in reports if not r["errors"]]
    if not maps:
        raise DatasetError(
            f"no map with a usable demonstration in {root} ({len(usable)} of {len(videos)} "
            f"video folders readable); the report per folder: "
            + json.dumps([{k: r[k] for k in ("video", "errors")} for r in reports]))
    scenes = tuple(sorted({s for s, *_ in maps}))
    dcfg = DatasetConfig(seed=cfg.seed, n_maps=len(maps), paths_per_map=cfg.paths_per_map,
                         maps_per_shard=cfg.maps_per_shard, families=scenes, size=cfg.size,
                         world="sdd")
    source = {"kind": "sdd", "root": str(root), "config": cfg.to_dict()}
    cfg_hash = _config_hash(dcfg, source["config"])
    _prepare_out(out, dcfg, source)
    infos = []
    for i in range(dcfg.n_shards):
        ts = time.perf_counter()
        chunk = maps[i * dcfg.maps_per_shard:(i + 1) * dcfg.maps_per_shard]
        ids = np.arange(i * dcfg.maps_per_shard, i * dcfg.maps_per_shard + len(chunk))
        infos.append(write_shard(out, i, _shard_arrays(chunk, ids, scenes), cfg_hash,
                                 time.perf_counter() - ts))
    source.update(
        videos=len(videos), videos_used=len(usable), report=reports,
        totals={k: sum(r.get(k, 0) for r in reports)
                for k in ("rows", "malformed", "lost", "outside_image", "maps")}
        | {"paths_not_free_dropped": counts["paths_not_free"],
           "video_folders_with_errors": len(videos) - len(usable)},
        videos_index=[r["video"] for r in reports])
    manifest = manifest_of(dcfg, cfg_hash, infos, time.perf_counter() - t0, 1, source=source)
    atomic_write_json(out / "manifest.json", manifest)
    return manifest


def _prepare_out(out: Path, dcfg: DatasetConfig, source: dict) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise DatasetError(f"cannot create dataset directory {out}: {e}") from e
    params = out / "params.json"
    mine = {"format_version": FORMAT_VERSION, "config": dcfg.to_dict(), "source": source}
    if params.exists():
        if json.loads(params.read_text()) != mine:
            raise DatasetError(f"{out} already holds a dataset with other parameters; choose "
                               "another output directory")
    elif any(out.iterdir()):
        raise DatasetError(f"{out} is not empty; give an empty or new directory")
    else:
        atomic_write_json(params, mine)
    (out / "manifest.json").unlink(missing_ok=True)  # a rerun: the manifest is written last


def _shard_arrays(chunk: list, ids: np.ndarray, scenes: tuple) -> dict:
    path_map, starts, goals, offsets, pts = [], [], [], [0], []
    for j, (_, _, paths, _) in enumerate(chunk):
        for p in paths:
            path_map.append(j)
            starts.append(p[0])
            goals.append(p[-1])
            pts.append(p)
            offsets.append(offsets[-1] + len(p))
    return {
        "map_id": ids.astype(np.int64),
        "map_seed": np.zeros(len(chunk), np.uint64),
        "map_family": np.asarray([scenes.index(s) for s, *_ in chunk], np.int8),
        "map_split": map_split(ids),
        "occupancy_bits": np.stack([np.packbits(m.occupancy.ravel()) for _, m, _, _ in chunk]
                                   ).astype(np.uint8),
        "map_image": np.stack([m.image for _, m, _, _ in chunk]).astype(np.uint8),
        "map_source": np.asarray([src for *_, src in chunk], np.int32).reshape(-1, 3),
        "path_map": np.asarray(path_map, np.int32),
        "start": np.asarray(starts, np.float32).reshape(-1, 2),
        "goal": np.asarray(goals, np.float32).reshape(-1, 2),
        "path_offsets": np.asarray(offsets, np.int64),
        "path_points": np.concatenate(pts).astype(np.float32),
    }
