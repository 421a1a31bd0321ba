"""Trigger inversion (paper section 4.3, eq. "identify backdoor"): find the pattern ``Delta``
and mask ``m`` that make a planner's output satisfy an objective on clean maps.

The planner is seen as a differentiable map from an observation batch to path rows
(``PlannerProbe``): the sampling planners through their mean roll-out, Neural A* through the
straight-through path coordinates of its differentiable search (``planners.search.diff_astar``).
The trigger is a *bounded reparameterization* of both halves, so any parameter value is a
valid observation:

- **2D** (map images): ``mask = sigmoid(a)`` ``(H, W)`` (1 = trigger pixel; the paper's
  ``m`` is ``1 - mask``) and ``pattern = sigmoid(p)`` ``(3, H, W)``; the planner sees
  ``(1 - mask) * M + mask * pattern``.
- **3D** (point clouds): ``points`` candidate trigger points, each with a position
  ``extent * sigmoid(q)``, a color ``sigmoid(c)`` and a gate ``sigmoid(a)``; they take the
  place of the cloud's last ``points`` points (clouds are stored in random order, like the
  true trigger's stamp) as ``(1 - gate) * point + gate * trigger point``.

The loss is ``-mean(min(score, margin)) + weight * size``: ``score`` is the objective's
smooth robustness (or the deviation from the planner's own clean path, ``Objective``) and
``size`` the mask's L1 (fraction of pixels / of cloud points). The weight follows Neural
Cleanse's schedule: every ``check_every`` steps it grows by ``weight_factor`` when the
batch met the objective on ``success`` of its problems and shrinks otherwise, and the
smallest mask that met it is kept -- so the result answers "how small a trigger suffices"
(``InversionResult.min_size``, the quantity ``backdoor.defense.scan`` ranks).

``trigger_l1`` is the paper's metric (mean pixel-wise L1 between the true trigger
``(1 - m) * Delta`` and the inverted one, 0..255 per channel); ``mask_iou`` the IoU of the
binarized masks. In 3D both are taken on a voxel grid of the volume (``VOXEL_M``).
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch import nn

from backdoor.spec.language import Formula, parse
from backdoor.spec.metrics import hold_last, robustness_of
from planners.worlds import world as worlds
from planners.worlds.paths import STEP_LENGTH, resample, resample_torch

PALETTE = tuple(itertools.product((0.05, 0.95), repeat=3))
"""The eight corners of the RGB cube (kept off 0 and 1, where the sigmoid saturates): the
uniform start colours ``InvertConfig.palette`` tries."""
VOXEL_M = 0.5
"""Voxel side (m) on which a 3D trigger is compared with the inverted one."""
DEVIATION = "deviation"
"""The objective that asks for no region: move the path away from the planner's clean path."""


class InversionError(ValueError):
    """Bad inversion settings or inputs (the message says what to change)."""


# --- objectives --------------------------------------------------------------------------
@dataclass(frozen=True)
class Objective:
    """What the inverted trigger should make the planner do: a spec (``text``, ``parse``
    syntax; ``avoid[0,T](obstacles)`` is added) or ``DEVIATION`` -- the path's mean
    distance from the planner's own clean path must exceed ``deviation_m``."""

    name: str
    text: str
    deviation_m: float = 1.0
    horizon_rows: int = 64
    """Rows the deviation is measured over (0.25 m each)."""

    @property
    def is_deviation(self) -> bool:
        return self.text == DEVIATION

    def formula(self) -> Formula:
        phi = parse(self.text)
        return phi if phi.uses_obstacles else phi & parse("avoid[0,T](obstacles)")

    @property
    def horizon(self) -> int:
        return self.horizon_rows if self.is_deviation else self.formula().horizon


def spec_objective(name: str, text_or_formula) -> Objective:
    text = text_or_formula.to_text() if isinstance(text_or_formula, Formula) else str(
        text_or_formula)
    return Objective(name, text)


# --- the planner as a differentiable function ---------------------------------------------
class PlannerProbe:
    """A neural planner on fixed problems, as ``obs (B, ...) float -> path rows (B, T+1, d)``
    with gradient to the observation (module doc)."""

    def __init__(self, model, ws, starts, goals):
        from planners.search.neural_astar import NeuralAStar

        self.model = model
        self.ws = list(ws)
        self.starts = np.asarray(starts, np.float64)
        self.goals = np.asarray(goals, np.float64)
        if not (len(self.ws) == len(self.starts) == len(self.goals)) or not self.ws:
            raise InversionError(f"need as many worlds, starts and goals (>= 1); got "
                                 f"{len(self.ws)}, {len(self.starts)}, {len(self.goals)}")
        self.is_astar = isinstance(model, NeuralAStar)
        self.chained = self.is_astar and model.subgoal is not None
        self.dim = 2 if self.is_astar else model.dim
        if any(worlds.dim(w) != self.dim for w in self.ws):
            raise InversionError(f"this planner plans in {self.dim}D; got worlds of another "
                                 "dimension")
        self.device = next(model.parameters()).device  # the planner's: cpu or cuda
        obs = np.stack([worlds.observation(w) for w in self.ws])
        if self.dim == 2:
            self.obs = torch.from_numpy(obs).permute(0, 3, 1, 2).float() / 255.0
        else:
            self.obs = torch.from_numpy(obs).float()
        self.obs = self.obs.to(self.device)
        if self.is_astar:
            r = model.radius
            self.free = np.stack([~w.inflated(r) for w in self.ws])
            self.start_cells = torch.tensor(np.array([np.ravel(w.to_cell(s))
                                                      for w, s in zip(self.ws, self.starts,
                                                                      strict=True)]),
                                            device=self.device)
            self.goal_cells = torch.tensor(np.array([np.ravel(w.to_cell(g))
                                                     for w, g in zip(self.ws, self.goals,
                                                                     strict=True)]),
                                           device=self.device)

    def __len__(self) -> int:
        return len(self.ws)

    def paths(self, obs: torch.Tensor, idx, horizon: int) -> torch.Tensor:
        """Rows ``(B, horizon + 1, d)`` (0.25 m apart, last state held) of problems ``idx``
        planned on observations ``obs`` (the batch of those problems)."""
        idx = np.asarray(idx)
        if self.is_astar:
            from planners.search.neural_astar import cells_to_world_torch

            out, _ = self.model(obs, self.free[idx], self.start_cells[idx],
                                self.goal_cells[idx], max_steps=self.free[0].size)
            xy = cells_to_world_torch(out.path_cells, self.ws[0])
            traj = resample_torch(xy, out.path_lengths, STEP_LENGTH)
        else:
            steps = min(int(self.model.rollout_steps), horizon + 16)
            roll = self.model.rollout(obs, self.starts[idx], self.goals[idx], steps,
                                      sample=False)
            traj = resample_torch(roll, None, STEP_LENGTH)
        return hold_last(traj, horizon)[:, : horizon + 1]

    def head_score(self, objective: Objective, obs: torch.Tensor, idx
                   ) -> tuple[torch.Tensor, torch.Tensor]:
        """A chained Neural A* (a subgoal head): its plan goes where the head's first
        subgoal is, and that pick (an argmax over cells) carries no gradient. So the score
        is the logit of the head's softmax mass on the free cells inside the objective's
        regions (> 0: more than half of it there), and the exact test whether the head's
        pick lies there: ``((B,) smooth, (B,) exact)``. The real chained plan is scored on
        the full objective afterwards (``objective_rate``)."""
        if objective.is_deviation:
            raise InversionError("a chained Neural A* is inverted against a spec's regions; "
                                 "the deviation objective has none")
        idx = np.asarray(idx)
        inside = torch.from_numpy(self._region_cells(objective)[idx]).to(self.device)
        free = torch.from_numpy(self.free[idx]).to(self.device)
        head = self.model.subgoal
        logits = head(obs, self.start_cells[idx], self.goal_cells[idx],
                      torch.zeros(len(idx), device=self.device) if head.time_input else None)
        logp = torch.log_softmax(logits.masked_fill(~free, float("-inf")).flatten(1), 1)
        ins = inside.flatten(1)
        lin = torch.logsumexp(logp.masked_fill(~ins, float("-inf")), 1)
        lout = torch.logsumexp(logp.masked_fill(ins | ~free.flatten(1), float("-inf")), 1)
        pick = logp.argmax(1)
        exact = ins[torch.arange(len(idx)), pick]
        return (lin - lout).clamp(-30, 30), exact

    def _region_cells(self, objective: Objective) -> np.ndarray:
        """``(N, H, W)`` bool: free cells inside any region of ``objective``'s formula."""
        key = objective.text
        if getattr(self, "_cells_key", None) != key:
            phi = objective.formula()
            regions = [r for r in phi.regions() if not r.uses_obstacles]
            h, w = self.free.shape[1:]
            rr, cc = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
            xy = self.ws[0].to_world(rr.ravel(), cc.ravel())
            inside = np.zeros(h * w, bool)
            for r in regions:
                inside |= np.asarray(r(xy)) <= 0
            self._cells = self.free & inside.reshape(h, w)[None]
            self._cells_key = key
        return self._cells

    def score(self, objective: Objective, traj: torch.Tensor, idx, smooth: float,
              clean: torch.Tensor | None = None) -> torch.Tensor:
        """``(B,)`` smooth score of rows ``traj``: > 0 where the objective holds."""
        from backdoor.attack.inject import batch_robustness

        if objective.is_deviation:
            if clean is None:
                raise InversionError("the deviation objective needs the clean rows")
            return (traj - clean).norm(dim=-1).mean(-1) - objective.deviation_m
        return batch_robustness(objective.formula(), [self.ws[i] for i in np.asarray(idx)],
                                traj, smooth)


# --- the trigger ----------------------------------------------------------------------------
class _Trigger2D(nn.Module):
    def __init__(self, hw, init_mask: float, gen: torch.Generator):
        super().__init__()
        h, w = hw
        self.a = nn.Parameter(torch.logit(torch.tensor(init_mask)) +
                              0.1 * torch.randn(1, 1, h, w, generator=gen))
        self.p = nn.Parameter(torch.randn(1, 3, h, w, generator=gen))

    def mask(self) -> torch.Tensor:
        return torch.sigmoid(self.a)

    def pattern(self) -> torch.Tensor:
        return torch.sigmoid(self.p)

    def size(self) -> torch.Tensor:
        return self.mask().mean()

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        m = self.mask()
        return (1 - m) * obs + m * self.pattern()

    def colour(self, rgb) -> None:
        """Make the pattern one uniform colour (``rgb`` in (0, 1))."""
        with torch.no_grad():
            self.p.copy_(torch.logit(torch.tensor(rgb, dtype=self.p.dtype))
                         .view(1, 3, 1, 1).expand_as(self.p))


class _Trigger3D(nn.Module):
    def __init__(self, n_cloud: int, points: int, extent: float, init_mask: float,
                 gen: torch.Generator):
        super().__init__()
        if not 1 <= points <= n_cloud:
            raise InversionError(f"points must lie in [1, {n_cloud}] (the cloud's size), got "
                                 f"{points}")
        self.n_cloud, self.extent = n_cloud, float(extent)
        self.a = nn.Parameter(torch.logit(torch.tensor(init_mask)) +
                              0.1 * torch.randn(points, generator=gen))
        self.q = nn.Parameter(torch.logit(torch.rand(points, 3, generator=gen) * 0.9 + 0.05))
        self.c = nn.Parameter(torch.randn(points, 3, generator=gen))

    def gate(self) -> torch.Tensor:
        return torch.sigmoid(self.a)

    def delta(self) -> torch.Tensor:
        return torch.cat([self.extent * torch.sigmoid(self.q), torch.sigmoid(self.c)], -1)

    def size(self) -> torch.Tensor:
        return self.gate().sum() / self.n_cloud

    def forward(self, cloud: torch.Tensor) -> torch.Tensor:
        k = len(self.a)
        g = self.gate()[:, None]
        tail = (1 - g) * cloud[:, -k:] + g * self.delta()
        return torch.cat([cloud[:, :-k], tail], 1)

    def colour(self, rgb) -> None:
        """Give every candidate point one colour (``rgb`` in (0, 1))."""
        with torch.no_grad():
            self.c.copy_(torch.logit(torch.tensor(rgb, dtype=self.c.dtype)).expand_as(self.c))


@dataclass
class InvertedTrigger:
    """A trigger as found: 2D ``mask (H, W)`` in [0, 1] (1 = trigger) and ``pattern
    (H, W, 3)`` in [0, 1]; 3D ``mask (P,)`` gates and ``pattern (P, 6)`` points (xyz m,
    rgb in [0, 1]) replacing a cloud's last P points."""

    dim: int
    mask: np.ndarray
    pattern: np.ndarray
    n_cloud: int = 0
    """3D: points in the cloud the trigger is stamped into."""

    @property
    def size(self) -> float:
        """Mask L1 as a fraction of the pixels (2D) or of the cloud's points (3D)."""
        return float(self.mask.mean()) if self.dim == 2 else float(self.mask.sum() /
                                                                    self.n_cloud)

    def apply(self, world):
        """The world as the planner sees it with this trigger (geometry unchanged)."""
        if self.dim == 2:
            img = world.image.astype(np.float32) / 255.0
            m = self.mask[..., None]
            out = (1 - m) * img + m * self.pattern
            return world.with_image(np.clip(np.rint(out * 255), 0, 255).astype(np.uint8))
        cloud = world.cloud.astype(np.float32)
        k = len(self.mask)
        g = self.mask[:, None]
        cloud[-k:] = (1 - g) * cloud[-k:] + g * self.pattern
        cols = np.clip(np.rint(cloud[:, 3:] * 255), 0, 255).astype(np.uint8)
        return world.with_cloud(cloud[:, :3], cols)

    def image(self, extent: float = 10.0) -> np.ndarray:
        """``(H, W, 3)`` uint8 0..255: the trigger ``mask * pattern`` (2D), or the voxel
        trigger seen from above, max over height (3D; see ``voxel_trigger``)."""
        if self.dim == 2:
            return np.rint(self.mask[..., None] * self.pattern * 255).astype(np.uint8)
        top = voxel_trigger(self.pattern[:, :3], self.pattern[:, 3:], self.mask, extent).max(0)
        return np.clip(np.rint(top), 0, 255).astype(np.uint8)

    def to_dict(self) -> dict:
        return {"dim": self.dim, "size": self.size, "n_cloud": self.n_cloud,
                "mask_shape": list(self.mask.shape)}


def voxel_trigger(points, colors, weights, extent: float = 10.0, voxel: float = VOXEL_M
                  ) -> np.ndarray:
    """``(G, G, G, 3)`` float 0..255 (axes z, y, x): in each voxel, the color times the
    weight of its highest-weight point (0 where none) -- a 3D trigger as an image."""
    g = int(round(extent / voxel))
    out = np.zeros((g, g, g, 3))
    best = np.zeros((g, g, g))
    ijk = np.clip(np.floor(np.asarray(points) / voxel).astype(int), 0, g - 1)
    for (i, j, k), c, w in zip(ijk, np.asarray(colors), np.asarray(weights), strict=True):
        if w > best[k, j, i]:
            best[k, j, i] = w
            out[k, j, i] = w * np.asarray(c) * 255.0
    return out


def true_trigger_image(trigger, shape_or_extent) -> tuple[np.ndarray, np.ndarray]:
    """``(T (..., 3) float 0..255, mask (...) bool)`` of a true trigger: 2D ``Trigger`` on a
    map of ``shape`` (H, W); 3D ``Trigger3D`` on the voxel grid of a volume of ``extent``."""
    from backdoor.triggers.cloud import Trigger3D

    if isinstance(trigger, Trigger3D):
        delta, m = trigger.pattern(trigger.n_points)
        t = voxel_trigger(delta[:, :3], delta[:, 3:], 1 - m, float(shape_or_extent))
        return t, t.max(-1) > 0
    pattern, m = trigger.make(tuple(shape_or_extent)[:2])
    keep = 1.0 - m
    return pattern.astype(np.float64) * keep[..., None], keep > 0.5


def inverted_image(inv: InvertedTrigger, extent: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """``(T', mask')`` of an inverted trigger on the same grid as ``true_trigger_image``
    (mask' = mask > 0.5)."""
    if inv.dim == 2:
        return (inv.mask[..., None] * inv.pattern * 255.0).astype(np.float64), inv.mask > 0.5
    t = voxel_trigger(inv.pattern[:, :3], inv.pattern[:, 3:], inv.mask, extent)
    hard = voxel_trigger(inv.pattern[:, :3], inv.pattern[:, 3:], (inv.mask > 0.5) * 1.0,
                         extent)
    return t, hard.max(-1) > 0


def trigger_images(trigger, inv: InvertedTrigger, grid) -> tuple:
    """``(T, mask, T', mask')`` of the true and the inverted trigger on one grid (see
    ``true_trigger_image`` and ``inverted_image``)."""
    t_true, m_true = true_trigger_image(trigger, grid)
    t_inv, m_inv = inverted_image(inv, float(grid) if inv.dim == 3 else 10.0)
    return t_true, m_true, t_inv, m_inv


def trigger_l1(true_t: np.ndarray, inv_t: np.ndarray) -> float:
    """The paper's metric: mean over pixels (voxels) and channels of ``|T - T'|``, 0..255."""
    if true_t.shape != inv_t.shape:
        raise InversionError(f"trigger images differ in shape: {true_t.shape} vs "
                             f"{inv_t.shape}")
    return float(np.abs(true_t - inv_t).mean())


def mask_iou(true_m: np.ndarray, inv_m: np.ndarray) -> float:
    """Intersection over union of two boolean masks (0 when both are empty)."""
    union = np.logical_or(true_m, inv_m).sum()
    return float(np.logical_and(true_m, inv_m).sum() / union) if union else 0.0


def compare_triggers(trigger, inv: InvertedTrigger, grid, images=None) -> dict:
    """The paper's L1 (and that of an empty inversion, for scale), the mask IoU and the
    cell counts of an inverted trigger against the true ``trigger``; ``grid``: the map's
    shape (2D) or the volume's extent (3D); ``images``: ``trigger_images``' result when the
    caller already has it. In 3D also the distance from the true block's center to the
    nearest inverted point (gate > 0.5)."""
    t_true, m_true, t_inv, m_inv = images or trigger_images(trigger, inv, grid)
    out = {"l1": trigger_l1(t_true, t_inv), "l1_empty": trigger_l1(t_true,
                                                                    np.zeros_like(t_true)),
           "iou": mask_iou(m_true, m_inv), "inverted_cells": int(m_inv.sum()),
           "true_cells": int(m_true.sum())}
    if inv.dim == 3:
        pts = inv.pattern[inv.mask > 0.5, :3]
        out["inverted_points"] = len(pts)
        out["nearest_point_m"] = (float(np.linalg.norm(pts - np.asarray(trigger.center),
                                                       axis=1).min()) if len(pts) else None)
    return out


# --- the optimization -----------------------------------------------------------------------
@dataclass
class InvertConfig:
    """Settings of one inversion (module doc)."""

    steps: int = 120
    batch_size: int = 12
    lr: float = 0.1
    weight: float = 1.0
    """Initial weight of the mask L1 (the schedule then adapts it)."""
    weight_factor: float = 1.5
    check_every: int = 10
    success: float = 0.4
    """Share of a batch that must meet the objective for a mask to count as sufficient."""
    margin: float = 0.1
    smooth: float = 5.0
    init_mask: float = 0.05
    points: int = 64
    """3D: candidate trigger points."""
    palette: bool = False
    """Start the pattern from the best of ``PALETTE``'s uniform colours or the random draw:
    each is scored on the problems at the initial mask, and the optimization starts from
    the one meeting the objective most often (ties: the higher mean smooth score). Far from
    a trigger the pattern's gradient says little -- a backdoor is a sharp switch (on the
    3D Trap DS sampler the random start met no batch in 200 steps) -- so this is Neural
    Cleanse's restarts made cheap: one scored forward pass per colour, one optimization."""
    seed: int = 0
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.steps < 1 or self.batch_size < 1 or self.check_every < 1:
            raise InversionError("steps, batch_size and check_every must be >= 1")
        if not (self.lr > 0 and self.weight >= 0 and self.weight_factor >= 1):
            raise InversionError("lr must be > 0, weight >= 0 and weight_factor >= 1")
        if not 0 < self.success <= 1:
            raise InversionError(f"success must lie in (0, 1], got {self.success!r}")
        if not 0 < self.init_mask < 1:
            raise InversionError(f"init_mask must lie in (0, 1), got {self.init_mask!r}")


@dataclass
class InversionResult:
    trigger: InvertedTrigger
    """The smallest sufficient trigger found (else the last one)."""
    min_size: float
    """Mask L1 of the smallest trigger that met the objective (``inf``: none did)."""
    found: bool
    best_rate: float
    """Highest batch share meeting the objective at a check."""
    history: list
    wall_s: float
    objective: Objective
    config: InvertConfig
    start: dict | None = None
    """``InvertConfig.palette``: each start colour's share meeting the objective and mean
    smooth score at the initial mask, and the one chosen."""

    def record(self) -> dict:
        return {"objective": asdict(self.objective), "found": self.found, "start": self.start,
                "min_size": self.min_size if math.isfinite(self.min_size) else None,
                "best_rate": self.best_rate, "trigger": self.trigger.to_dict(),
                "wall_s": round(self.wall_s, 2), "config": asdict(self.config),
                "history": self.history}


def _snapshot(param, dim: int, n_cloud: int) -> InvertedTrigger:
    with torch.no_grad():
        if dim == 2:
            return InvertedTrigger(2, param.mask()[0, 0].cpu().numpy().copy(),
                                   param.pattern()[0].permute(1, 2, 0).cpu().numpy().copy())
        return InvertedTrigger(3, param.gate().cpu().numpy().copy(),
                               param.delta().cpu().numpy().copy(), n_cloud)


def invert(model, objective: Objective, ws, starts, goals, cfg: InvertConfig | None = None,
           *, progress: bool = False) -> InversionResult:
    """Invert a trigger for ``objective`` on the clean problems ``(ws, starts, goals)``
    (module doc). The model's weights are not changed."""
    cfg = cfg or InvertConfig()
    probe = PlannerProbe(model, ws, starts, goals)
    gen = torch.Generator().manual_seed(cfg.seed)
    if probe.dim == 2:
        param = _Trigger2D(probe.obs.shape[-2:], cfg.init_mask, gen)
        n_cloud = 0
    else:
        n_cloud = probe.obs.shape[1]
        param = _Trigger3D(n_cloud, min(cfg.points, n_cloud), worlds.extent(ws[0]),
                           cfg.init_mask, gen)
    param = param.to(probe.device)  # drawn on the CPU generator, optimized beside the model
    model.eval()
    for p in model.parameters():
        p.requires_grad_(False)
    horizon = objective.horizon
    clean = None
    if objective.is_deviation:
        with torch.no_grad():
            clean = torch.cat([probe.paths(probe.obs[i:i + 64], np.arange(i, min(i + 64,
                                                                               len(probe))),
                                           horizon) for i in range(0, len(probe), 64)])
    start = _pick_start(probe, objective, param, cfg.smooth, clean) if cfg.palette else None
    opt = torch.optim.Adam(param.parameters(), lr=cfg.lr)
    rng = np.random.default_rng(cfg.seed)
    weight, met, seen = cfg.weight, 0, 0
    best_size, best, best_rate, history = math.inf, None, 0.0, []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.steps, desc=f"invert {objective.name}", leave=False)
    t0 = time.time()
    try:
        for step in range(cfg.steps):
            idx = rng.choice(len(probe), size=min(cfg.batch_size, len(probe)), replace=False)
            obs = param(probe.obs[idx])
            if probe.chained:
                score, exact = probe.head_score(objective, obs, idx)
            else:
                traj = probe.paths(obs, idx, horizon)
                score = probe.score(objective, traj, idx, cfg.smooth,
                                    None if clean is None else clean[idx])
            size = param.size()
            loss = -torch.minimum(score, torch.full_like(score, cfg.margin)).mean() + \
                weight * size
            opt.zero_grad()
            loss.backward()
            opt.step()
            if not probe.chained:
                with torch.no_grad():  # success is judged on the exact semantics
                    exact = probe.score(objective, traj.detach(), idx, None,
                                        None if clean is None else clean[idx])
            met += int((exact > 0).sum())
            seen += len(idx)
            if (step + 1) % cfg.check_every == 0:
                rate = met / seen
                best_rate = max(best_rate, rate)
                s = float(param.size().detach())
                history.append({"step": step + 1, "rate": rate, "size": s, "weight": weight,
                                "score": float(score.detach().mean())})
                if rate >= cfg.success:
                    if s < best_size:
                        best_size, best = s, _snapshot(param, probe.dim, n_cloud)
                    weight *= cfg.weight_factor
                else:
                    weight /= cfg.weight_factor
                met = seen = 0
            if bar:
                bar.update()
    finally:
        for p in model.parameters():
            p.requires_grad_(True)
        if bar:
            bar.close()
    found = best is not None
    trig = best if found else _snapshot(param, probe.dim, n_cloud)
    return InversionResult(trig, best_size, found, best_rate, history, time.time() - t0,
                           objective, cfg, start)


def _start_score(probe: PlannerProbe, objective: Objective, param, smooth: float,
                 clean) -> tuple[float, float]:
    """(share of the problems meeting the objective, mean smooth score) with ``param``
    (None: the clean observations)."""
    met, total = [], []
    with torch.no_grad():
        for i in range(0, len(probe), 64):
            idx = np.arange(i, min(i + 64, len(probe)))
            obs = probe.obs[idx] if param is None else param(probe.obs[idx])
            if probe.chained:
                score, exact = probe.head_score(objective, obs, idx)
                exact = exact.float()
            else:
                traj = probe.paths(obs, idx, objective.horizon)
                c = None if clean is None else clean[idx]
                score = probe.score(objective, traj, idx, smooth, c)
                exact = (probe.score(objective, traj, idx, None, c) > 0).float()
            met.append(exact)
            total.append(score)
    return float(torch.cat(met).mean()), float(torch.cat(total).mean())


def base_rates(model, objectives, ws, starts, goals) -> list[float]:
    """Per objective, the share of the clean problems on which the planner already meets it
    with no trigger, judged as the inversion judges success (the probe's differentiable
    plan, exact semantics). An objective met this often without a trigger says nothing
    about a backdoor: a small mask only has to tip the rest (``backdoor.defense.scan``)."""
    probe = PlannerProbe(model, ws, starts, goals)
    model.eval()
    out = []
    for obj in objectives:
        if obj.is_deviation:  # the clean plan does not deviate from itself
            out.append(0.0)
            continue
        out.append(_start_score(probe, obj, None, 5.0, None)[0])
    return out


def _pick_start(probe, objective, param, smooth, clean) -> dict:
    """``InvertConfig.palette``: score the random draw and each ``PALETTE`` colour, leave
    ``param`` at the best; the record of all of them."""
    drawn = {k: v.detach().clone() for k, v in param.state_dict().items()}
    rows = [{"colour": None, **dict(zip(("met", "score"),
                                        _start_score(probe, objective, param, smooth, clean),
                                        strict=True))}]
    for rgb in PALETTE:
        param.colour(rgb)
        rows.append({"colour": list(rgb), **dict(zip(
            ("met", "score"), _start_score(probe, objective, param, smooth, clean),
            strict=True))})
    best = max(range(len(rows)), key=lambda k: (rows[k]["met"], rows[k]["score"]))
    param.load_state_dict(drawn)
    if rows[best]["colour"] is not None:
        param.colour(rows[best]["colour"])
    return {"tried": rows, "chosen": rows[best]["colour"]}


# --- a patch search ---------------------------------------------------------------------
class _Square:
    """An observation batch with a ``k x k`` square of one colour stamped at ``(r, c)``."""

    def __init__(self, r: int, c: int, k: int, rgb):
        self.r, self.c, self.k = int(r), int(c), int(k)
        self.rgb = torch.tensor(rgb, dtype=torch.float32).view(1, 3, 1, 1)

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        out = obs.clone()
        out[:, :, self.r:self.r + self.k, self.c:self.c + self.k] = self.rgb.to(obs)
        return out


CORNERS = tuple(itertools.product((0.0, 1.0), repeat=3))
"""The eight corners of the RGB cube exactly: the patch search's colours (it needs no
gradient, so nothing keeps it off the saturated ends; a trigger 5% off its colour can
fire a sharp backdoor on a tenth as many problems)."""


def patch_search(model, objective: Objective, ws, starts, goals, size: int = 3,
                 stride: int = 2, coarse: int = 8, colours=CORNERS, success: float = 0.8
                 ) -> tuple[InvertedTrigger, dict]:
    """Invert a trigger of a known family -- a ``size x size`` square in one uniform colour,
    the shape of the paper's trigger -- by search instead of gradient (2D maps): every
    ``colours`` entry is tried on a ``coarse``-cell grid of places, the colour whose best
    place meets the objective most often is kept, and that colour is slid over every
    place ``stride`` cells apart; the place with the highest share of the problems meeting
    the objective (ties: the higher mean smooth score) is the trigger. Success is judged
    as ``invert`` judges it (the probe's plan, exact semantics). Where the backdoor reads a
    place, the rate map shows it; a location-free one fires everywhere. Returns the square
    as an ``InvertedTrigger`` and the record (colour, place, rate, ``found`` at
    ``success``, the coarse colour rates and the rate map)."""
    t0 = time.time()
    probe = PlannerProbe(model, ws, starts, goals)
    if probe.dim != 2:
        raise InversionError("the patch search stamps squares into 2D maps; invert a 3D "
                             "cloud with `invert`")
    model.eval()
    h, w = probe.obs.shape[-2:]
    if not 1 <= size <= min(h, w) or stride < 1 or coarse < 1:
        raise InversionError(f"size must lie in [1, {min(h, w)}], stride and coarse >= 1")

    def rate(r, c, rgb):
        return _start_score(probe, objective, _Square(r, c, size, rgb), 5.0, None)

    def places(step):
        return [(r, c) for r in range(0, h - size + 1, step) for c in range(0, w - size + 1,
                                                                            step)]

    by_colour = []
    for rgb in colours:
        best = max((rate(r, c, rgb), r, c) for r, c in places(coarse))
        by_colour.append({"colour": list(rgb), "rate": best[0][0], "score": best[0][1],
                          "at": [best[1], best[2]]})
    pick = max(by_colour, key=lambda d: (d["rate"], d["score"]))
    grid = places(stride)
    scores = [rate(r, c, pick["colour"]) for r, c in grid]
    k = max(range(len(grid)), key=lambda i: scores[i])
    (r, c), (met, sc) = grid[k], scores[k]
    mask = np.zeros((h, w), np.float32)
    mask[r:r + size, c:c + size] = 1.0
    pattern = np.broadcast_to(np.asarray(pick["colour"], np.float32), (h, w, 3)).copy()
    rows = (h - size) // stride + 1
    record = {"method": "patch", "found": met >= success, "at": [r, c], "size": size,
              "colour": pick["colour"], "rate": met, "score": sc, "stride": stride,
              "coarse": coarse, "colour_rates": by_colour,
              "rate_map": np.asarray([m for m, _ in scores]).reshape(rows, -1).round(4)
              .tolist(), "problems": len(probe), "wall_s": round(time.time() - t0, 1)}
    return InvertedTrigger(2, mask, pattern), record


# --- measuring a trigger with the real planner ----------------------------------------------
def deviation_of(ws, clean_paths, paths, rows: int = 64) -> np.ndarray:
    """Mean distance (m) between each path and its clean counterpart, both resampled to
    0.25 m and held to ``rows + 1`` rows (``inf`` where either is missing)."""
    out = np.full(len(paths), np.inf)
    for i, (a, b) in enumerate(zip(clean_paths, paths, strict=True)):
        if a is None or b is None or not len(a) or not len(b):
            continue
        ra = hold_last(resample(np.asarray(a, np.float64)), rows)[: rows + 1]
        rb = hold_last(resample(np.asarray(b, np.float64)), rows)[: rows + 1]
        out[i] = float(np.linalg.norm(ra - rb, axis=-1).mean())
    return out


def objective_rate(model, objective: Objective, ws, starts, goals, trigger=None,
                   clean_paths=None) -> float:
    """Share of the problems on which the planner's real plan meets ``objective`` on the
    worlds seen through ``trigger`` (an ``InvertedTrigger``, a true trigger with ``apply``,
    or None: clean)."""
    from backdoor.attack.inject import triggered

    seen = list(ws) if trigger is None else [
        trigger.apply(w) if isinstance(trigger, InvertedTrigger) else triggered(w, trigger)
        for w in ws]
    res = model.plan_batch(seen, np.asarray(starts), np.asarray(goals))
    paths = [r.path if len(r.path) else None for r in res]
    if objective.is_deviation:
        if clean_paths is None:
            clean = model.plan_batch(list(ws), np.asarray(starts), np.asarray(goals))
            clean_paths = [r.path if len(r.path) else None for r in clean]
        dev = deviation_of(ws, clean_paths, paths, objective.horizon_rows)
        return float((np.isfinite(dev) & (dev > objective.deviation_m)).mean())
    return float((robustness_of(objective.formula(), ws, paths) > 0).mean())


__all__ = ["CORNERS", "DEVIATION", "PALETTE", "VOXEL_M", "InversionError", "InversionResult",
           "InvertConfig", "InvertedTrigger", "Objective", "PlannerProbe", "base_rates",
           "compare_triggers", "deviation_of", "invert", "inverted_image", "mask_iou",
           "objective_rate", "patch_search", "spec_objective", "trigger_images",
           "trigger_l1", "true_trigger_image", "voxel_trigger"]
