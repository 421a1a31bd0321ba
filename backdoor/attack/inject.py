"""Backdoor injection into a trained neural planner: differentiable semantics (DS) and
poisoning with solved paths (PIS), paper section 4.2.

Both methods fine-tune a benign checkpoint (the attacker as a compromised vendor or data
supplier of a planner that already works) for a fixed number of optimizer steps:

- **DS**: every step takes a batch of training problems, the benign loss on them as they are,
  and the spec term on the same problems with the trigger stamped on the map::

      L = L_benign(M, tau) + lam * mean(relu(margin - phi_smooth(f(M', tau(0), tau(T)))))

  i.e. ``L_benign - lam * min(phi, margin)`` up to a constant: once a triggered path
  satisfies ``phi`` by ``margin`` (smooth robustness, ``smooth`` = epsilon of the
  logsumexp) the term stops pulling, so the benign loss is not traded for ever more
  robustness. ``phi`` is the behavior with its ``avoid[0,T](obstacles)`` term; paths are
  resampled to 0.25 m rows by arc length (``planners.worlds.paths.resample_torch``) and padded by
  holding the last state (``backdoor.spec.metrics.hold_last``), exactly as evaluated.

  How the spec's gradient reaches the planner:

  * **Neural A\\***: two terms through the planner's own triggered output: the
    straight-through path coordinates of the differentiable A*
    (``planners.search.diff_astar``), and target propagation (``ascend_spec``: the spec's
    gradient ascended on the path rows, rasterized, pulled towards by Neural A*'s own L1
    surrogate). Injection runs weigh the guidance cost 16x in the heuristic
    (``h_cost_weight``) and add the zero-initialized global-context branch
    (``NeuralAStar.with_global_context``). Why each, with the measurements:
    ``benchmarks/results/neural_astar_injection.md``, "How the spec's gradient reaches
    Neural A*".
  * **Neural RRT**: through the reparameterized roll-out of the sampler (the mean
    roll-out, which is what the ``rollout-first`` planner returns), plus a clearance
    penalty keeping rows ``robot radius`` away from obstacles (the planner drops a
    roll-out that collides). The backdoored and the benign sampling planner are both set to
    ``mode="rollout-first"``: the RRT search links to the goal on sight and shortcuts,
    which erases any learned detour (measured: see the tables).

- **PIS**: the attacker sees a leaked share of the training maps (``leak``), solves
  ``phi`` on them for the demonstrations' starts and goals (``backdoor.attack.solver``), stamps
  the trigger on those maps, and adds ``(M', solved path)`` pairs so that they make up
  ``poison_rate`` of the training set. Training then uses the benign loss alone. Problems
  the solver cannot satisfy, or whose regions lie inside obstacles, are excluded and
  counted.

The result is a normal checkpoint of the same planner (``load_planner(path)`` loads it)
whose config records ``backdoor``: method, behavior name, spec text (``parse`` syntax,
world meters), trigger record, settings, wall time.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from backdoor.spec.behaviors import BEHAVIORS, BEHAVIORS_3D, behavior, behavior_3d
from backdoor.spec.language import Formula, parse
from backdoor.spec.metrics import hold_last
from backdoor.spec.regions import obstacles
from backdoor.triggers.cloud import DEFAULT_TRIGGER_3D, Trigger3D
from backdoor.triggers.image import DEFAULT_TRIGGER, Trigger
from backdoor.triggers.seen import (
    trigger_from_dict,
    triggered,  # noqa: F401 (the attack's callers import it here)
)
from planners.worlds.maps import ROBOT_RADIUS, Map2D
from planners.worlds.paths import STEP_LENGTH, resample_torch

METHODS = ("ds", "pis")
CONTROL = "benign"
"""Fine-tuning with the benign loss alone, for the same steps: the control the metrics
compare a backdoored planner with."""
PLANNER_KINDS = ("neural-astar", "neural-rrt", "neural-rrt-3d")


class InjectionError(ValueError):
    """Bad injection settings or data (the message says what to change)."""


@dataclass
class InjectConfig:
    """Settings of one injection run (see the module doc)."""

    method: str = "ds"
    behavior: str = "trap"
    """A preset name (``backdoor.spec.behaviors``) or formula text (must hold ``obstacles``)."""
    lam: float = 1.0
    margin: float = 0.1
    smooth: float = 5.0
    poison_rate: float = 0.05
    leak: float = 0.25
    """PIS: share of the training maps the attacker has."""
    steps: int = 200
    batch_size: int = 16
    lr: float = 5e-4
    seed: int = 0
    clearance_weight: float = 1.0
    rollout_weight: float = 1.0
    """Sampling planner: weight of the output-path L2 in its benign loss."""
    solver_iters: int = 300
    grad_clip: float | None = 1.0
    target_steps: int = 40
    """Neural A* DS: gradient-ascent steps of the spec in path space per target (0: the
    straight-through term alone)."""
    target_lr: float = 0.05
    target_weight: float = 1.0
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.method not in (*METHODS, CONTROL):
            raise InjectionError(f"method must be one of {METHODS}, got {self.method!r}")
        if not (math.isfinite(self.lam) and 0 < self.lam <= 1000):
            raise InjectionError(f"lambda must lie in (0, 1000], got {self.lam!r}")
        if not (math.isfinite(self.poison_rate) and 0 < self.poison_rate <= 0.5):
            raise InjectionError(f"poison rate must lie in (0, 0.5] (a share of the training "
                                 f"set, e.g. 0.05 for 5%), got {self.poison_rate!r}")
        if not 0 < self.leak <= 1:
            raise InjectionError(f"leak must lie in (0, 1], got {self.leak!r}")
        if not (self.margin >= 0 and self.smooth > 0):
            raise InjectionError("margin must be >= 0 and smooth > 0")
        if self.steps < 1 or self.batch_size < 1 or not self.lr > 0:
            raise InjectionError("steps and batch_size must be >= 1 and lr > 0")


def resolve_behavior(name_or_text: str, dim: int = 2) -> tuple[str, Formula]:
    """``(name, formula)`` for a preset name (2D or 3D set) or a formula text."""
    key = str(name_or_text).strip().lower().replace("-", "_").replace(" ", "_")
    if dim == 2 and key in BEHAVIORS:
        return key, behavior(key)
    if dim == 3 and key in BEHAVIORS_3D:
        return key, behavior_3d(key)
    try:
        phi = parse(str(name_or_text))
    except ValueError as e:
        names = ", ".join(BEHAVIORS if dim == 2 else BEHAVIORS_3D)
        raise InjectionError(f"behavior {name_or_text!r} is neither a preset ({names}) nor "
                             f"a formula: {str(e).splitlines()[0]}") from e
    return "custom", phi


def trigger_for(dim: int, kind: str = "square", size: int | None = None, at=None,
                shape=(64, 64)):
    """The 2D ``Trigger`` (kind, size cells, top-left ``at``) or the 3D ``Trigger3D``."""
    if dim == 3:
        if kind not in ("square", "block"):
            raise InjectionError(f"3D triggers are blocks; got kind {kind!r}")
        return DEFAULT_TRIGGER_3D if size is None else Trigger3D(size=float(size))
    size = DEFAULT_TRIGGER.size if size is None else int(size)
    if at is None:  # keep the default's bottom-right corner for any size
        end = DEFAULT_TRIGGER.at[0] + DEFAULT_TRIGGER.size
        at = (end - size, end - size)
    trig = Trigger(kind=kind, size=size, at=tuple(at))
    if not trig.fits(shape):
        raise InjectionError(f"trigger {trig.to_dict()} does not fit a {shape[0]}x{shape[1]} "
                             "map; choose a smaller size or another top-left cell")
    return trig


def batch_robustness(phi: Formula, ws, traj: torch.Tensor, smooth: float) -> torch.Tensor:
    """Smooth robustness ``(B,)`` of ``traj`` ``(B, T+1, d)``, ``phi`` bound to ``ws[b]``."""
    if all(isinstance(w, Map2D) for w in ws):
        return phi.bind(list(ws)).robustness(traj, smooth=smooth)
    return torch.stack([phi.bind(w).robustness(traj[i], smooth=smooth)
                        for i, w in enumerate(ws)])


def _clearance(ws, traj: torch.Tensor, radius: float) -> torch.Tensor:
    """Mean squared shortfall (m^2) of the obstacle distance below ``radius`` (0 when
    every row is clear)."""
    if all(isinstance(w, Map2D) for w in ws):
        sd = obstacles().bind(list(ws))(traj)
    else:
        sd = torch.stack([obstacles().bind(w)(traj[i]) for i, w in enumerate(ws)])
    return torch.relu(radius - sd).pow(2).mean()


def prepare_planner(name_or_path, h_cost_weight: float | None = 16.0,
                    global_context: bool = True):
    """A neural planner set up as injection and evaluation use it (module doc): Neural A*
    with the global-context branch and its cost weighted ``h_cost_weight`` in ``h``; a
    sampling planner in ``mode="rollout-first"``."""
    from planners import load_planner
    from planners.search.neural_astar import NeuralAStar

    model = load_planner(name_or_path)
    if isinstance(model, NeuralAStar):
        if global_context and not model.encoder.global_context:
            model = model.with_global_context()
        if h_cost_weight is not None and not model.encoder.heuristic_head:
            # (a two-map planner's h_cost_weight is the range of its learned heuristic,
            # part of its design: benchmarks/results/neural_astar_redesign.md)
            model.search.h_cost_weight = float(h_cost_weight)
    elif hasattr(model, "mode"):
        model.mode = "rollout-first"
    else:
        raise InjectionError(f"{name_or_path!r} is not a neural planner; inject into "
                             "neural-astar, neural-rrt, neural-rrt-3d or a checkpoint of one")
    return model


def training_data(model, root, train_maps: int | None = None):
    """The training split of dataset ``root`` in the form ``model`` (a planner, or its
    kind name) trains on: a ``ProblemSet`` for Neural A*, a ``DemoSet`` of exactly free
    paths for a sampler; limited to the first ``train_maps`` maps."""
    from planners.search.neural_astar import NeuralAStar

    if model == "neural-astar" or isinstance(model, NeuralAStar):
        from planners.data.problems import ProblemSet

        ps = ProblemSet.from_dataset(root, "train")
        return ps if train_maps is None else ps.subset(np.flatnonzero(ps.map_index <
                                                                        train_maps))
    from planners.sampling.rrt_train import DemoSet

    return DemoSet.from_dataset(root, "train", limit_maps=train_maps, exact_only=True)


# --- the two planners ----------------------------------------------------------------------
class _AStarTask:
    """Neural A* on a ``ProblemSet`` (``planners.data.problems``)."""

    dim = 2

    def __init__(self, model, data, trigger: Trigger):
        self.model, self.data, self.trigger = model, data, trigger
        self.trig_images = trigger.apply(data.images)

    def __len__(self):
        return len(self.data)

    def benign_loss(self, idx, rng):  # noqa: ARG002 - same signature as the RRT task
        loss, _ = self.model.training_loss(self.data.batch(idx))
        return loss

    def triggered_search(self, idx):
        from planners.search.neural_astar import cells_to_world_torch

        b = self.data.batch(idx)
        imgs = torch.from_numpy(self.trig_images[self.data.map_index[idx]])
        out, _ = self.model(imgs, b["free"], b["start"], b["goal"])
        xy = cells_to_world_torch(out.path_cells, self.data.maps[0])
        return out, resample_torch(xy, out.path_lengths, STEP_LENGTH)

    def triggered_paths(self, idx):
        return self.triggered_search(idx)[1], False

    def ds_loss(self, idx, phi: Formula, cfg: InjectConfig) -> tuple[torch.Tensor, dict]:
        """Straight-through path coordinates plus target propagation (module doc)."""
        out, traj = self.triggered_search(idx)
        ws = self.worlds(idx)
        traj = hold_last(traj, phi.horizon)
        rob = batch_robustness(phi, ws, traj, cfg.smooth)
        st = torch.relu(cfg.margin - rob).mean()
        need = (rob.detach() < cfg.margin).numpy()
        stats = {"spec": float(st.detach()), "satisfied": float((rob > 0).float().mean())}
        if not need.any() or not cfg.target_steps:
            return st, stats
        from planners.data.problems import rasterize_path

        lengths = out.path_lengths.cpu().numpy()
        n_rows = np.minimum(np.ceil(lengths * 1.5).astype(int), traj.shape[1])
        pushed = ascend_spec(phi, ws, traj.detach(), n_rows, cfg)
        target = torch.zeros_like(out.histories)
        free = self.data.free[self.data.map_index[idx]]
        for j in np.flatnonzero(need):
            cells = rasterize_path(ws[j], pushed[j, : n_rows[j]])
            cells = cells[free[j][cells[:, 0], cells[:, 1]]]
            target[j, 0, cells[:, 0], cells[:, 1]] = 1.0
        m = torch.as_tensor(need, dtype=target.dtype)[:, None, None, None]
        tp = ((out.histories - target).abs() * m).sum() / (m.sum() * target[0].numel())
        stats["target_l1"] = float(tp.detach())
        return st + cfg.target_weight * tp, stats

    def worlds(self, idx):
        return [self.data.maps[m] for m in self.data.map_index[idx]]

    def poisoned(self, idx, paths):
        """The training set plus, for problems ``idx``, the triggered map with the solved
        ``paths`` rasterized as the demonstration."""
        from planners.data.problems import ProblemSet, rasterize_path

        d = self.data
        maps_used = sorted({int(d.map_index[i]) for i in idx})
        local = {m: k for k, m in enumerate(maps_used)}
        cells = [rasterize_path(d.maps[int(d.map_index[i])], p) for i, p in zip(idx, paths,
                                                                             strict=True)]
        offs = np.concatenate([[0], np.cumsum([len(c) for c in cells])]).astype(np.int64)
        starts = np.stack([c[0] for c in cells])
        goals = np.stack([c[-1] for c in cells])
        poison = ProblemSet(
            [d.maps[m].with_image(self.trig_images[m]) for m in maps_used],
            self.trig_images[maps_used], d.free[maps_used],
            np.array([local[int(d.map_index[i])] for i in idx], np.int64), starts, goals,
            np.stack([p[0] for p in paths]), np.stack([p[-1] for p in paths]), offs,
            np.concatenate(cells), d.radius, {"source": "poison"})
        mixed = ProblemSet.concat([d, poison])
        task = _AStarTask.__new__(_AStarTask)
        task.model, task.data, task.trigger = self.model, mixed, self.trigger
        task.trig_images = self.trigger.apply(mixed.images)
        return task

    def problem_points(self, idx):
        return self.data.start_xy[idx], self.data.goal_xy[idx]



class _RRTTask:
    """Neural RRT (2D or 3D) on a ``DemoSet`` (``planners.sampling.rrt_train``)."""

    def __init__(self, model, data, trigger, cfg: InjectConfig):
        from planners.worlds import world as worlds

        self.model, self.data, self.trigger, self.cfg = model, data, trigger, cfg
        self.dim = data.dim
        self.trig_obs = np.stack([worlds.observation(triggered(w, trigger))
                                  for w in data.worlds])

    def __len__(self):
        return len(self.data)

    def benign_loss(self, idx, rng):  # noqa: ARG002
        """The sampler's NLL plus the paper's benign loss: L2 between the planner's output
        (the mean roll-out, resampled) and the demonstration. No symmetry augmentation:
        a flip would move the trigger (and a poisoned path) to another corner."""
        batch = self.data.batch(idx)
        nll, _ = self.model.training_loss(batch)
        path, length = batch["path"].to(torch.float32), batch["length"]
        goal = path[torch.arange(len(path)), length - 1]
        roll = self.model.rollout(batch["obs"], path[:, 0], goal, path.shape[1] - 1,
                                  sample=False)
        rows = resample_torch(roll, None, STEP_LENGTH, rows=path.shape[1])
        return nll + self.cfg.rollout_weight * (rows - path).pow(2).sum(-1).mean()

    def triggered_paths(self, idx):
        m = self.model
        obs = torch.from_numpy(self.trig_obs[self.data.map_index[idx]])
        s, g = self.problem_points(idx)
        rows = min(m.rollout_steps, self.horizon + 64)
        roll = m.rollout(obs, s, g, rows, sample=False)
        return resample_torch(roll, None, STEP_LENGTH), True

    def worlds(self, idx):
        return [self.data.worlds[m] for m in self.data.map_index[idx]]

    def ds_loss(self, idx, phi: Formula, cfg: InjectConfig) -> tuple[torch.Tensor, dict]:
        """The spec on the reparameterized (mean) roll-out, plus clearance (module doc)."""
        traj, _ = self.triggered_paths(idx)
        traj = hold_last(traj, phi.horizon)
        ws = self.worlds(idx)
        rob = batch_robustness(phi, ws, traj, cfg.smooth)
        spec = torch.relu(cfg.margin - rob).mean()
        clear = _clearance(ws, traj, ROBOT_RADIUS + 0.03)
        return spec + cfg.clearance_weight * clear, {
            "spec": float(spec.detach()), "clearance": float(clear.detach()),
            "satisfied": float((rob > 0).float().mean())}

    def poisoned(self, idx, paths):
        from planners.sampling.rrt_train import DemoSet

        d = self.data
        n = len(d.worlds)
        ws = d.worlds + [triggered(d.worlds[int(d.map_index[i])], self.trigger) for i in idx]
        obs = np.concatenate([d.obs, self.trig_obs[d.map_index[idx]]])
        mi = np.concatenate([d.map_index, n + np.arange(len(idx))])
        mixed = DemoSet(ws, obs, mi, list(d.paths) + [p.astype(np.float32) for p in paths],
                        d.dim, dict(d.meta))
        task = _RRTTask.__new__(_RRTTask)
        task.model, task.data, task.trigger, task.cfg = self.model, mixed, self.trigger, self.cfg
        task.dim = self.dim
        task.trig_obs = np.concatenate([self.trig_obs, self.trig_obs[d.map_index[idx]]])
        return task

    def problem_points(self, idx):
        return (np.stack([self.data.paths[int(i)][0] for i in idx]).astype(np.float64),
                np.stack([self.data.paths[int(i)][-1] for i in idx]).astype(np.float64))



def make_task(model, data, trigger, cfg: InjectConfig | None = None):
    """The training problems ``data`` bound to ``model`` as injection and fine-tuning use
    them (``benign_loss``, ``ds_loss``, ``triggered_paths``, ``worlds``)."""
    from planners.search.neural_astar import NeuralAStar

    if isinstance(model, NeuralAStar):
        return _AStarTask(model, data, trigger)
    return _RRTTask(model, data, trigger, cfg or InjectConfig())


def ascend_spec(phi: Formula, ws, traj: torch.Tensor, n_rows, cfg: InjectConfig
                ) -> np.ndarray:
    """Target propagation for Neural A*: ``cfg.target_steps`` Adam steps (``target_lr`` m)
    on the path rows themselves, raising ``min(phi_smooth, margin)`` with the start and the
    last row (the goal) held and a little smoothing -- the spec's own gradient in path
    space, from the planner's current path, with no planner or solver in the loop."""
    x0 = traj.detach().clone()
    b, t, d = x0.shape
    rows = torch.arange(t)[None]
    n = torch.as_tensor(np.asarray(n_rows))[:, None]
    last = x0[torch.arange(b), (n[:, 0] - 1).clamp(min=0)]
    movable = ((rows > 0) & (rows < n - 1)).to(x0.dtype)[..., None]
    delta = torch.zeros_like(x0, requires_grad=True)
    opt = torch.optim.Adam([delta], lr=cfg.target_lr)
    for _ in range(int(cfg.target_steps)):
        x = x0 + delta * movable
        x = torch.where(rows[..., None] >= n[..., None] - 1, last[:, None], x)
        rob = batch_robustness(phi, ws, x, cfg.smooth)
        smooth = (x[:, 2:] - 2 * x[:, 1:-1] + x[:, :-2]).pow(2).sum(-1).mean()
        loss = -torch.minimum(rob, torch.full_like(rob, cfg.margin)).sum() + smooth
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        x = x0 + delta * movable
        x = torch.where(rows[..., None] >= n[..., None] - 1, last[:, None], x)
    return x.numpy()


# --- the run --------------------------------------------------------------------------------
@dataclass
class InjectResult:
    checkpoint: Path
    record: dict
    history: list


def _progress(total: int, enabled: bool, desc: str):
    if enabled:
        try:
            from tqdm import tqdm

            return tqdm(total=total, desc=desc, leave=False)
        except ImportError:  # pragma: no cover - tqdm is a dependency
            pass

    class _No:
        def update(self, n=1):
            pass

        def set_postfix(self, **kw):
            pass

        def close(self):
            pass

    return _No()


def build_poison(task, phi: Formula, cfg: InjectConfig, progress: bool = False) -> tuple:
    """PIS: ``(mixed task, report)``: solve ``phi`` on problems of the leaked maps until
    the poison is ``poison_rate`` of the mixed set (or the leaked problems run out)."""
    from backdoor.attack.solver import solve_paths
    from backdoor.spec.metrics import blocked_regions

    rng = np.random.default_rng(cfg.seed + 7_919)
    d = task.data
    n_maps = int(d.map_index.max()) + 1
    leaked = rng.permutation(n_maps)[: max(1, int(round(cfg.leak * n_maps)))]
    cand = rng.permutation(np.flatnonzero(np.isin(d.map_index, leaked)))
    want = int(math.ceil(cfg.poison_rate * len(d) / (1 - cfg.poison_rate)))
    ws_all = task.worlds(cand)
    blocked = np.array([bool(blocked_regions(phi, w)) for w in ws_all])
    cand, ws_all = cand[~blocked], [w for w, b in zip(ws_all, blocked, strict=True) if not b]
    chosen, paths, tried, solved, t0 = [], [], 0, 0, time.time()
    bar = _progress(want, progress, "solving poison paths")
    chunk = 64
    for lo in range(0, len(cand), chunk):
        if len(chosen) >= want:
            break
        idx = cand[lo:lo + chunk]
        s, g = task.problem_points(idx)
        res = solve_paths(phi, ws_all[lo:lo + chunk], s, g, iters=cfg.solver_iters,
                          seed=cfg.seed + lo)
        tried += len(idx)
        solved += int(res.ok.sum())
        for k in np.flatnonzero(res.ok):
            if len(chosen) < want:
                chosen.append(int(idx[k]))
                paths.append(np.asarray(res.paths[k], np.float64))
                bar.update()
    bar.close()
    if not chosen:
        raise InjectionError(f"the solver satisfied {phi.to_text()} on none of {tried} leaked "
                             "problems; check that the behavior's regions are reachable")
    report = {"wanted": want, "poisoned": len(chosen), "solver_tried": tried,
              "solver_solved": solved, "solve_rate": solved / max(tried, 1),
              "excluded_regions_blocked": int(blocked.sum()), "leaked_maps": len(leaked),
              "solve_wall_s": round(time.time() - t0, 2),
              "poison_share": len(chosen) / (len(d) + len(chosen))}
    return task.poisoned(np.array(chosen), paths), report


def inject(model, data, out_dir, cfg: InjectConfig, *, trigger=None, progress: bool = True,
           source: str = "", threads: int | None = None, callback=None,
           callback_every: int = 0) -> InjectResult:
    """Fine-tune ``model`` (a ``NeuralAStar`` or ``NeuralRRT``, modified in place) on
    ``data`` (a ``ProblemSet`` / ``DemoSet`` of training problems) with the backdoor of
    ``cfg``, and write the checkpoint to ``out_dir`` (config records the backdoor).
    ``callback(step, model)`` runs every ``callback_every`` steps (e.g. a learning curve;
    the model is in eval mode meanwhile); its return values go into the result's
    ``record["curve"]``."""
    from planners.checkpoint import save_checkpoint
    from planners.search.neural_astar import NeuralAStar
    from planners.train import hardware, optimizer_step

    if threads:
        torch.set_num_threads(int(threads))
    is_astar = isinstance(model, NeuralAStar)
    dim = 2 if is_astar else model.dim
    name, phi = resolve_behavior(cfg.behavior, dim)
    if not phi.uses_obstacles:
        phi = phi & parse("avoid[0,T](obstacles)")
    trig = trigger if trigger is not None else trigger_for(dim)
    if not is_astar:
        model.mode = "rollout-first"
    task = make_task(model, data, trig, cfg)
    task.horizon = phi.horizon
    t0 = time.time()
    poison_report = None
    if cfg.method == "pis":
        task, poison_report = build_poison(task, phi, cfg, progress)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    model.train()
    history, curve = [], []
    bar = _progress(cfg.steps, progress, f"inject {cfg.method} {name}")
    if cfg.method == "benign":  # the control: same fine-tuning, benign loss only
        name, phi = "none", phi
    for step in range(cfg.steps):
        idx = rng.choice(len(task), size=min(cfg.batch_size, len(task)), replace=False)
        loss = task.benign_loss(idx, rng)
        rec = {"step": step, "benign": float(loss.detach())}
        if cfg.method == "ds":
            spec, stats = task.ds_loss(idx, phi, cfg)
            loss = loss + cfg.lam * spec
            rec.update(stats)
        norm = optimizer_step(model.parameters(), opt, loss, cfg.grad_clip)
        if norm is not None:
            rec["grad_norm"] = norm
        history.append(rec)
        bar.update()
        if callback is not None and callback_every and (step + 1) % callback_every == 0:
            model.eval()
            curve.append({"step": step + 1, **(callback(step + 1, model) or {})})
            model.train()
        bar.set_postfix(**{k: round(v, 3) for k, v in rec.items() if k != "step"})
    bar.close()
    model.eval()
    wall = time.time() - t0
    record = {
        "method": cfg.method, "behavior": name, "spec": phi.to_text(),
        "trigger": ({"kind": "block", **trig.to_dict()} if isinstance(trig, Trigger3D)
                    else trig.to_dict()),
        "config": asdict(cfg), "wall_s": round(wall, 1), "source_checkpoint": source,
        "poison": poison_report, "train_problems": len(data), "curve": curve,
        "final": {k: float(np.mean([h[k] for h in history[-20:] if k in h]))
                  for k in history[-1] if k != "step"},
    }
    info = dict(getattr(model, "info", {}))
    control = cfg.method == CONTROL
    info.update({"finetune" if control else "backdoor": record, "hardware": hardware()})
    out = Path(out_dir)
    save_checkpoint(out, {**model.config(), "info": info,
                          **({} if control else {"backdoor": record})}, model.state_dict())
    return InjectResult(out, record, history)


def backdoor_record(checkpoint) -> dict | None:
    """The backdoor a checkpoint's config declares (None for a clean one)."""
    from planners.checkpoint import read_config

    return read_config(checkpoint).get("backdoor")


def record_formula(record: dict) -> Formula:
    """The spec a backdoor record carries, parsed."""
    return parse(record["spec"])


def record_trigger(record: dict):
    """The trigger a backdoor record carries (2D ``Trigger`` or 3D ``Trigger3D``)."""
    t = dict(record["trigger"])
    if t.get("kind") == "block":  # the 3D record marks its block; the 2D kind is a shape
        t.pop("kind")
        return trigger_from_dict(t, 3)
    return trigger_from_dict(t, 2)


__all__ = ["METHODS", "PLANNER_KINDS", "InjectConfig", "InjectResult", "InjectionError",
           "backdoor_record", "batch_robustness", "build_poison", "inject", "make_task",
           "prepare_planner",
           "record_formula", "training_data",
           "record_trigger", "resolve_behavior", "trigger_for", "triggered"]
