"""Training the neural RRT's sampler on PRM demonstrations: in-memory data, augmentation,
epochs with validation, best checkpoint, resumption.

``DemoSet.from_dataset(root, split)`` loads one split of a dataset directory
(``planners.data.dataset``, 2D maps or 3D scenes) into memory: one observation per world (RGB
image or colored cloud), the demonstrations as padded paths. ``DemoSet.split_maps`` holds
out whole maps for validation, so the model is selected on maps it never trained on (the
dataset's own test split stays untouched for the benchmark).

``train_neural_rrt(model, train, val, out_dir, cfg)`` minimizes ``model.training_loss``
with Adam; each epoch's batch order and augmentations come from ``(cfg.seed, epoch)``
alone. Augmentation keeps geometry consistent: paths may be reversed (start and goal
swap), and the world is mapped by a random symmetry of the square / cube -- axis flips and
axis swaps applied to the image (or the cloud's xyz) and to the path alike.

After every epoch the whole training state is written with ``planners.train``'s state
files (safetensors, JSON metadata, nothing pickled); rerunning the same command resumes
from the last finished epoch, and a finished run returns at once. The best epoch on the
validation maps is saved as the checkpoint (``config.json`` + ``model.safetensors``), with
the command, data sizes, hardware and wall time in its config. With ``plan_eval`` the
epoch is picked by planning: the fewest samples on fixed validation problems
(``train_neural_rrt``); otherwise by the validation loss, each example capped at
``VAL_CLIP``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from planners.data.dataset import (
    SPLITS,
    DatasetConfig,
    load_manifest,
    map_from_shard,
    read_shard,
    scene_from_shard,
)
from planners.train import TrainConfig, _to, fit, hardware
from planners.worlds.maps import ROBOT_RADIUS


@dataclass(eq=False)
class DemoSet:
    """Demonstrations in memory: ``obs`` ``(M, ...)`` one observation per world, ``worlds``
    (Map2D or Scene3D), ``map_index`` ``(P,)``, ``paths`` list of ``(T+1, d)`` float32.

    ``twin`` ``(P,)`` (optional): for a demonstration, the index of another one that the
    trainer always puts in the same batch (-1: none) -- e.g. the same problem on the
    unaltered world, so that a loss can only be lowered by what tells the two apart.
    ``fixed`` ``(P,)`` bool (optional): demonstrations never augmented (no reversal, no
    symmetry), for paths whose meaning depends on where things are in the world frame.
    ``goal`` ``(P, d)`` (optional): the goal each problem gives the planner, where a
    demonstration does not end at it (NaN rows: the path's last row); such demonstrations
    are never augmented.
    """

    worlds: list
    obs: np.ndarray
    map_index: np.ndarray
    paths: list
    dim: int
    meta: dict = field(default_factory=dict)
    twin: np.ndarray | None = None
    fixed: np.ndarray | None = None
    goal: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.map_index)

    def __repr__(self) -> str:
        return (f"DemoSet({len(self)} paths on {len(self.worlds)} {self.dim}D worlds, "
                f"{self.meta.get('source', '')!r})")

    @property
    def starts(self) -> np.ndarray:
        return np.stack([p[0] for p in self.paths]).astype(np.float64)

    @property
    def goals(self) -> np.ndarray:
        last = np.stack([p[-1] for p in self.paths]).astype(np.float64)
        if self.goal is None:
            return last
        return np.where(np.isnan(self.goal), last, self.goal)

    @classmethod
    def from_dataset(cls, root, split: str = "train", limit_maps: int | None = None,
                     exact_only: bool = False, radius: float = ROBOT_RADIUS) -> DemoSet:
        """One split of a dataset directory (``limit_maps``: only the first maps).

        ``exact_only``: keep only demonstrations that the planners' exact collision checker
        (``planners.worlds.world.exact_checker`` at ``radius``) finds free. The 2D datasets were
        checked with the sampled ``map_checker``, which lets about one demonstration in
        eight graze a blocked cell (by less than its 4 cm sampling step); a sampler trained
        on those learns moves the RRT then has to reject.
        """
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
        manifest = load_manifest(root)
        cfg = DatasetConfig.from_dict(manifest["config"])
        want = 1 if split == "test" else 0
        ws, mids, mi, paths = [], [], [], []
        for entry in manifest["shards"]:
            a = read_shard(root, entry)
            local = {}
            for j in np.flatnonzero(a["map_split"] == want):
                if limit_maps is not None and len(ws) >= limit_maps:
                    break
                if cfg.dim == 2:
                    w = map_from_shard(a, int(j), cfg)
                else:
                    w = scene_from_shard(a, int(j), cfg)
                local[int(j)] = len(ws)
                ws.append(w)
                mids.append(int(a["map_id"][j]))
            offs = a["path_offsets"]
            for p, j in enumerate(a["path_map"].tolist()):
                if j in local:
                    mi.append(local[j])
                    paths.append(a["path_points"][offs[p]:offs[p + 1]].astype(np.float32))
            if limit_maps is not None and len(ws) >= limit_maps:
                break
        from planners.worlds import world as worlds

        dropped = 0
        if exact_only and paths:
            checkers = {}
            keep = []
            for k, p in enumerate(paths):
                w = ws[mi[k]]
                ck = checkers.setdefault(id(w), worlds.exact_checker(w, radius))
                q = p.astype(np.float64)
                if len(q) < 2 or ck(q[:-1], q[1:]).all():
                    keep.append(k)
            dropped = len(paths) - len(keep)
            mi = [mi[k] for k in keep]
            paths = [paths[k] for k in keep]
        if not paths:
            raise ValueError(f"no {split} demonstrations in {root}")

        obs = np.stack([worlds.observation(w) for w in ws])
        return cls(ws, obs, np.asarray(mi, np.int64), paths, cfg.dim,
                   {"source": f"{root}:{split}", "map_ids": mids, "world": cfg.world,
                    "dropped_not_exact_free": dropped})

    def subset(self, idx) -> DemoSet:
        """Demonstrations ``idx`` (a twin outside ``idx`` is dropped from the pairing)."""
        idx = np.asarray(idx, dtype=np.int64)
        twin = None
        if self.twin is not None:
            pos = np.full(len(self), -1, np.int64)
            pos[idx] = np.arange(len(idx))
            t = self.twin[idx]
            twin = np.where(t >= 0, pos[np.maximum(t, 0)], -1)
        return DemoSet(self.worlds, self.obs, self.map_index[idx],
                       [self.paths[int(i)] for i in idx], self.dim, dict(self.meta), twin,
                       None if self.fixed is None else self.fixed[idx],
                       None if self.goal is None else self.goal[idx])

    def with_twins(self, idx) -> np.ndarray:
        """``idx`` plus the twins of its demonstrations (each index once, ``idx`` first)."""
        idx = np.asarray(idx, dtype=np.int64)
        if self.twin is None:
            return idx
        t = self.twin[idx]
        extra = [int(i) for i in t[t >= 0] if i not in set(idx.tolist())]
        return np.concatenate([idx, np.unique(np.asarray(extra, np.int64))]) if extra else idx

    def split_maps(self, every: int = 10, offset: int = 9) -> tuple[DemoSet, DemoSet]:
        """``(rest, held_out)``: paths on every ``every``-th world (by position) are held
        out."""
        held = (self.map_index % every) == (offset % every)
        return self.subset(np.flatnonzero(~held)), self.subset(np.flatnonzero(held))

    def batch(self, idx, rng: np.random.Generator | None = None) -> dict:
        """Tensors for demonstrations ``idx``: ``obs``, ``path`` ``(B, T+1, d)`` padded by
        holding the goal, ``length``. With ``rng``: random reversal and world symmetry."""
        idx = np.asarray(idx, dtype=np.int64)
        obs = self.obs[self.map_index[idx]]
        paths = [self.paths[int(i)] for i in idx]
        if rng is not None:
            obs = obs.copy()
            paths = [p.copy() for p in paths]
            ext = float(self.worlds[0].extent)
            for k in range(len(idx)):
                if (self.fixed is not None and self.fixed[idx[k]]) or (
                        self.goal is not None and not np.isnan(self.goal[idx[k]]).all()):
                    continue
                if rng.random() < 0.5:
                    paths[k] = paths[k][::-1].copy()
                obs[k], paths[k] = _symmetry(obs[k], paths[k], rng, self.dim, ext)
        lengths = np.array([len(p) for p in paths])
        t = int(lengths.max())
        padded = np.stack([np.concatenate([p, np.repeat(p[-1:], t - len(p), 0)]) for p in paths])
        out = {"obs": torch.from_numpy(np.ascontiguousarray(obs)),
               "path": torch.from_numpy(padded), "length": torch.from_numpy(lengths)}
        if self.goal is not None:
            last = padded[np.arange(len(idx)), lengths - 1]
            g = self.goal[idx]
            out["goal"] = torch.from_numpy(np.where(np.isnan(g), last, g).astype(np.float32))
        return out


def _symmetry(obs: np.ndarray, path: np.ndarray, rng, dim: int, extent: float):
    """A random axis permutation and flips, applied to one world's observation and path."""
    perm = rng.permutation(dim)
    flip = rng.random(dim) < 0.5
    p = path[:, perm]
    p[:, flip] = extent - p[:, flip]
    if dim == 3:
        c = obs.copy()
        xyz = c[:, :3][:, perm]
        xyz[:, flip] = extent - xyz[:, flip]
        c[:, :3] = xyz
        return c, p.astype(np.float32)
    # 2D image (H, W, 3): axis 0 of the image is -y (rows down), axis 1 is x
    img = obs
    if perm[0] == 1:  # swap x and y: (row, col) -> (H-1-col, W-1-row)
        img = img[::-1, ::-1].transpose(1, 0, 2)
    if flip[0]:
        img = img[:, ::-1]
    if flip[1]:
        img = img[::-1]
    return np.ascontiguousarray(img), p.astype(np.float32)


VAL_CLIP = 10.0
"""Per-example cap (nats per coordinate) of the validation loss that selects the epoch."""


@torch.no_grad()
def evaluate_loss(model, data: DemoSet, batch_size: int = 64) -> dict:
    """Validation scores (no augmentation), weighted by examples: ``loss`` is the mean loss
    with every example capped at ``VAL_CLIP`` (the selection score), ``loss_raw`` the plain
    mean, and the RMSE and mean standard deviation in meters."""
    was = model.training
    model.eval()
    tot, raw, n, rm, sg = 0.0, 0.0, 0, 0.0, 0.0
    try:
        for k in range(0, len(data), batch_size):
            batch = data.batch(np.arange(k, min(k + batch_size, len(data))))
            loss, st = model.training_loss(batch, clip=VAL_CLIP)
            e = st["examples"]
            tot += float(loss) * e
            raw += float(model.training_loss(batch)[0]) * e
            rm += st["rmse_m"] ** 2 * e
            sg += st["sigma_m"] * e
            n += e
    finally:
        model.train(was)
    return {"loss": tot / max(n, 1), "loss_raw": raw / max(n, 1),
            "rmse_m": float(np.sqrt(rm / max(n, 1))), "sigma_m": sg / max(n, 1)}


def evaluate_plans(planner, data: DemoSet, n: int | None = None) -> dict:
    """Plan ``n`` demonstrations' problems spread evenly over ``data`` (so over its maps):
    success, mean samples, length ratio to the demonstration."""
    idx = np.arange(len(data))
    if n is not None and n < len(data):
        idx = np.linspace(0, len(data) - 1, n).round().astype(np.int64)
    k = len(idx)
    ws = [data.worlds[int(data.map_index[i])] for i in idx]
    res = planner.plan_batch(ws, data.starts[idx], data.goals[idx])
    ok = np.array([r.success for r in res])
    demo_len = np.array([np.linalg.norm(np.diff(data.paths[i], axis=0), axis=1).sum()
                         for i in idx])
    ratio = np.array([r.length / d for r, d in zip(res, demo_len, strict=True) if r.success])
    return {"problems": k, "success": float(ok.mean()),
            "samples": float(np.mean([r.explored for r in res])),
            "length_ratio": float(ratio.mean()) if len(ratio) else float("nan")}


def _fingerprint(d: DemoSet) -> dict:
    import hashlib

    h = hashlib.sha256()
    h.update(d.map_index.tobytes())
    for p in d.paths[:: max(1, len(d.paths) // 64)]:
        h.update(np.ascontiguousarray(p).tobytes())
    h.update(np.ascontiguousarray(d.obs[:, ::4]).tobytes())
    return {"paths": len(d), "maps": len(d.worlds), "sha256": h.hexdigest()[:16]}


def train_neural_rrt(model, train: DemoSet, val: DemoSet, out_dir, cfg: TrainConfig,
                     info: dict | None = None, progress: bool = True, log=print,
                     plan_eval: int = 0, max_batches: int | None = None,
                     select: str | None = None, extra_loss=None, on_epoch=None,
                     hist_noise: float = 0.0, replicas=None) -> dict:
    """Train (module doc); returns the run's metadata (``history``, ``best``, ...).

    ``plan_eval``: also plan this many validation problems after every epoch (fixed
    problems and seeds). ``select``: what picks the saved epoch (and drives early stopping):
    ``"plan"`` (the default when ``plan_eval``): the fewest mean samples on those problems
    (a failure counts the whole budget) -- what the planner is for; ``"loss"``: the
    validation loss. Measured on held-out maps, the NLL can prefer an early epoch whose
    variances are better calibrated while later epochs plan with half the samples.
    ``"last"``: the last epoch (no early stopping then); ``"on_epoch"``: the lowest
    ``select_score`` that ``on_epoch`` returns (e.g. a backdoor's own validation score).
    ``hist_noise``: the training loss's history noise (``NeuralRRT.training_loss``).
    ``max_batches``: cap the batches per epoch (smoke runs). Every batch holds the twins of
    its demonstrations (``DemoSet.twin``).
    ``extra_loss(model, idx, rng) -> (loss, stats)``: a term added to every batch's loss
    (``idx``: the batch's demonstrations, twins included); its stats are averaged into the
    epoch's row as ``train_<name>``. ``on_epoch(epoch, model) -> dict``: measured after
    every epoch (model in eval mode), its values go into the epoch's row (a learning
    curve). ``replicas``: this process's place in a ``torchrun`` run
    (``planners.distributed``): every rank draws the same global batch (and its random
    reversals and symmetries, as one process would), trains on its share, averages
    gradients; rank 0 writes. The extra term's random draws are the rank's own then.
    """
    from planners.distributed import Replicas

    rep = replicas or Replicas()
    if rep.device.type != "cpu":
        raise ValueError(f"the sampling planner trains and plans on the CPU (its roll-outs "
                         f"and collision checks are numpy); got --device {rep.device}: use "
                         "--device cpu, and torchrun --nproc-per-node N for more cores")
    select = select or ("plan" if plan_eval else "loss")
    if select not in ("plan", "loss", "last", "on_epoch") or (
            select == "plan" and not plan_eval) or (select == "on_epoch" and on_epoch is None):
        raise ValueError(f"select must be 'loss', 'last', 'plan' with plan_eval > 0 or "
                         f"'on_epoch' with an on_epoch callback; got {select!r} with "
                         f"plan_eval={plan_eval}")
    if train.dim != model.dim or val.dim != model.dim:
        raise ValueError(f"a {model.dim}D planner cannot train on {train.dim}D demonstrations")
    recipe = _SamplerRecipe(train, val, cfg, select, plan_eval, max_batches, on_epoch,
                            hist_noise)
    return fit(model, out_dir, cfg, recipe, info=info, progress=progress, log=log,
               extra_loss=extra_loss, replicas=rep)


class _SamplerRecipe:
    """What ``planners.train.fit`` needs to train the sampler on a ``DemoSet``: every batch
    with its demonstrations' twins, the validation loss (and plans), the lower the score
    the better (``select``)."""

    def __init__(self, train: DemoSet, val: DemoSet, cfg: TrainConfig, select: str,
                 plan_eval: int, max_batches: int | None, on_epoch, hist_noise: float):
        self.train, self.val, self.cfg, self.select = train, val, cfg, select
        self.plan_eval, self.on_epoch, self.hist_noise = plan_eval, on_epoch, hist_noise
        self.ident = {"train_data": _fingerprint(train), "val_data": _fingerprint(val),
                      "max_batches": max_batches, "select": select, "plan_eval": plan_eval}
        self.best0 = {"score": float("inf"), "epoch": 0}
        self.score_name = f"{select} score"
        n = -(-len(train) // cfg.batch_size)
        self.n_batches = n if max_batches is None else min(n, max_batches)

    def resume_note(self, best: dict) -> str:
        return f"best {self.select} score {best['score']:.4f} at epoch {best['epoch']}"

    def batches(self, epoch: int, rep):
        """The epoch's batches, from ``(seed, epoch)`` alone; the extra term gets the
        epoch's generator (or, data-parallel, the rank's own)."""
        cfg, train = self.cfg, self.train
        rng = np.random.default_rng([cfg.seed, epoch])
        torch.manual_seed(int(rng.integers(2**31)) + rep.rank)
        order = rng.permutation(len(train))
        for k in range(self.n_batches):
            whole = order[k * cfg.batch_size:(k + 1) * cfg.batch_size]
            idx = train.with_twins(whole)
            batch = train.batch(idx, rng)
            own_rng = rng
            if rep.distributed:  # the rank's rows of the global batch
                mine = train.with_twins(rep.share(whole))
                batch = rows_of(batch, [int(np.flatnonzero(idx == i)[0]) for i in mine])
                idx, own_rng = mine, np.random.default_rng([cfg.seed, epoch, k, rep.rank])
            yield idx, _to(batch, rep.device), own_rng

    def loss(self, model, batch):
        return model.training_loss(batch, noise=self.hist_noise)

    def postfix(self, losses, stats) -> dict:
        return {"loss": f"{np.mean(losses[-20:]):.3f}",
                "rmse": f"{np.mean([s['rmse_m'] for s in stats[-20:]]):.3f}"}

    def evaluate(self, epoch, model, t_train, losses, stats, extras, rep):
        t1 = time.perf_counter()
        val_stats = evaluate_loss(model, self.val, self.cfg.val_batch_size)
        row = {"epoch": epoch, "loss": float(np.mean(losses)),
               "train_rmse_m": float(np.mean([s["rmse_m"] for s in stats])),
               "train_seconds": round(t_train, 2), "world_size": rep.world_size,
               "batches": self.n_batches, **{f"val_{k}": v for k, v in val_stats.items()},
               **{f"train_{k}": float(np.mean(v)) for k, v in extras.items()}}
        if self.plan_eval:
            row.update({f"val_plan_{k}": v for k, v in
                        evaluate_plans(model, self.val, self.plan_eval).items()})
        if self.on_epoch is not None:
            model.eval()
            row.update(self.on_epoch(epoch, model) or {})
            model.train()
        row["val_seconds"] = round(time.perf_counter() - t1, 2)
        extra = (f"  plans: success {row['val_plan_success']:.3f} samples "
                 f"{row['val_plan_samples']:.1f}" if self.plan_eval else "")
        line = (f"epoch {epoch}: loss {row['loss']:.4f}  val loss {val_stats['loss']:.4f} rmse "
                f"{val_stats['rmse_m']:.3f} m sigma {val_stats['sigma_m']:.3f} m{extra}  "
                f"({t_train:.0f} s train, {row['val_seconds']:.0f} s val)")
        score = {"plan": row.get("val_plan_samples"), "loss": val_stats["loss"],
                 "last": -epoch, "on_epoch": row.get("select_score")}[self.select]
        best = {"epoch": epoch, "score": score, "select": self.select, **val_stats,
                **{k: v for k, v in row.items() if k.startswith("val_plan_")}}
        return row, best, row["val_seconds"], line

    def better(self, new: dict, best: dict) -> bool:
        return new["score"] < best["score"]

    def info(self, info, meta) -> dict:
        return _info(info, self.cfg, meta, self.train, self.val)


def rows_of(batch: dict, rows) -> dict:
    """Rows ``rows`` of a ``DemoSet.batch`` (paths cut to their longest, as ``batch`` pads
    them)."""
    rows = torch.as_tensor(rows, dtype=torch.long)
    out = {k: v[rows] for k, v in batch.items()}
    out["path"] = out["path"][:, : int(out["length"].max())]
    return out


def _info(info, cfg, meta, train, val) -> dict:
    return {**(info or {}), "seed": cfg.seed, "train_config": cfg.to_dict(),
            "train_paths": len(train), "train_maps": int(len(np.unique(train.map_index))),
            "val_paths": len(val), "val_maps": int(len(np.unique(val.map_index))),
            "best_epoch": meta["best"]["epoch"],
            "val": {k: v for k, v in meta["best"].items() if k != "epoch"},
            "epochs_run": meta["epoch"], "wall_seconds": round(meta["train_seconds"], 1),
            "seconds_per_epoch": round(meta["train_seconds"] / max(meta["epoch"], 1), 1),
            "hardware": hardware(), "train_source": train.meta.get("source"),
            "saved_unix": round(time.time())}


def train_from_dataset(dataset, out_dir, *, epochs: int = 20, batch_size: int = 32,
                       lr: float = 1e-3, seed: int = 0, patience: int = 5,
                       stride: int = 2, history: int = 2, loss: str = "nll",
                       latent: int = 128, hidden=(256, 256), limit_maps: int | None = None,
                       plan_eval: int = 50, threads: int | None = 1,
                       max_batches: int | None = None, progress: bool = True,
                       exact_only: bool = True, val_every: int = 10,
                       encoder3d: str = "pointnet", command: str | None = None,
                       global_pool: bool = False, time_input: bool = False,
                       log=print, replicas=None) -> dict:
    """Build a neural RRT for the dataset's world (2D map -> CNN, 3D scene -> PointNet) and
    train it on the train split (every ``val_every``-th train map held out for validation);
    resumable.
    ``encoder3d``: ``"pointnet"`` or ``"voxel_pointnet"`` (3D only). ``global_pool``: the
    2D encoder's position-free max-pooled code (``MapCNN``); ``time_input``: the head sees
    the step index (``NeuralRRT``). ``replicas``: data-parallel under ``torchrun``
    (``planners.distributed``). Returns the training metadata with ``checkpoint`` (the
    output directory)."""
    from planners.sampling.neural_rrt import MapCNN, NeuralRRT, PointNet, VoxelPointNet

    if threads:
        torch.set_num_threads(int(threads))
    data = DemoSet.from_dataset(dataset, "train", limit_maps=limit_maps, exact_only=exact_only)
    log(f"{data}: {data.meta['dropped_not_exact_free']} demonstrations dropped (not free for "
        "the exact checker)")
    train, val = data.split_maps(every=val_every, offset=val_every - 1)
    if len(val) == 0 or len(train) == 0:
        raise ValueError(f"{dataset} has too few training maps to hold some out for validation "
                         f"({len(data.worlds)} maps)")
    torch.manual_seed(seed)
    if data.dim == 2:
        size = data.worlds[0].shape[0]
        enc = MapCNN(map_size=size, latent=latent, global_pool=global_pool)
        n_points = None
    else:
        if encoder3d not in ("pointnet", "voxel_pointnet"):
            raise ValueError(f"encoder3d must be 'pointnet' or 'voxel_pointnet', got "
                             f"{encoder3d!r}")
        cls = PointNet if encoder3d == "pointnet" else VoxelPointNet
        enc = cls(extent=data.worlds[0].extent, latent=latent)
        n_points = data.worlds[0].n_points
    kw = {"n_points": n_points} if n_points else {}
    model = NeuralRRT(dim=data.dim, encoder=enc, hidden=hidden, stride=stride,
                      history=history, seed=seed, loss=loss, time_input=time_input, **kw)
    cfg = TrainConfig(epochs=epochs, batch_size=batch_size, lr=lr, seed=seed,
                      patience=patience)
    info = {"command": command, "dataset": str(dataset),
            "dataset_config": load_manifest(dataset)["config"], "torch_threads": threads,
            "dropped_not_exact_free": data.meta["dropped_not_exact_free"]}
    meta = train_neural_rrt(model, train, val, out_dir, cfg, info=info, progress=progress,
                            log=log, plan_eval=plan_eval, max_batches=max_batches,
                            replicas=replicas)
    meta["checkpoint"] = str(out_dir)
    return meta
