"""Neural A*: a U-Net guidance encoder in front of the differentiable A* (Yonetani et al. 2021).

``NeuralAStar`` is a ``torch.nn.Module`` (its weights are the encoder's) and a ``Planner``:

- ``plan(map2d, start_xy, goal_xy)`` / ``plan_batch(maps, starts, goals)``: world points in,
  ``PlanResult`` out, exactly like ``ClassicalAStar`` (same robot-radius inflation of the
  occupancy for where the search may go, same resampled world path). The encoder sees the
  map's RGB *image*; the search is confined to the free cells of the *geometry* -- a flat
  trigger changes what the network sees, not where the robot can drive.
- ``forward(images, free, start, goal)``: the differentiable batch form used for training
  (and by backdoor injection): returns the ``SearchOutput`` (straight-through differentiable
  histories, path map and path cells, see ``planners.search.diff_astar``) and the cost map.

A planner is tied to one map size (its checkpoint's ``map_size``); a map of another size is
refused with a ``MapError`` (nothing is resized silently).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from planners.base import Planner, broadcast_problems, cells_to_path, check_problem
from planners.checkpoint import (
    Checkpointed,
    CheckpointError,
)
from planners.exact.grid import cells_cost
from planners.result import PlanResult
from planners.search.diff_astar import (
    STOP_CAP,
    STOP_EXHAUSTED,
    STOP_REASONS,
    DifferentiableAStar,
    SearchOutput,
)
from planners.search.encoder import DEFAULT_INPUTS, UNetEncoder, encoder_inputs
from planners.search.subgoal import SubgoalHead, pick_subgoal
from planners.worlds.maps import GRID, ROBOT_RADIUS, Map2D, MapError
from planners.worlds.paths import STEP_LENGTH, resample

KIND = "neural-astar"
MAX_LEGS = 160
"""Most searches in one chained plan (``NeuralAStar(max_legs=...)``): Waste Energy's
chain, which dwells in 0.6 m legs, takes 114 on average
(``benchmarks/results/astar_subgoal_oracle.md``; the first shipped heads: 64)."""
CHAIN_M = 90.0
"""Longest chained plan, meters (``NeuralAStar(chain_m=...)``): past the 320 steps of 0.25 m
that the longest preset (Waste Energy) looks at."""


class NeuralAStar(Checkpointed, nn.Module, Planner):
    """Neural A* planner (module doc); ``save`` / ``from_checkpoint`` (``Checkpointed``).

    Args:
        encoder: the guidance network (default: ``UNetEncoder()``).
        search: the differentiable A* settings (default: ``DifferentiableAStar()``).
        map_size: grid side the planner takes (64 for this project's maps, 32 for MP).
        radius: robot radius (m) by which obstacles are inflated for the search.
        step: meters per row of the returned world path (None: one row per cell).
        train_max_steps: step cap of ``forward`` during training (None: ``H*W // 4``, as
            Neural A*).
        budget: expansion budget of planning (None: uncapped). A search that spends it
            returns, as a failed plan that carries a path, the path the search's
            ``budget_end`` names (the paper's A* "stops at a maximum number of exploration
            steps"; this budget-ended path is how a heuristic can trap the robot).
        subgoal: a ``planners.search.subgoal.SubgoalHead``: planning becomes a chain of searches
            (``plan_batch``), each from where the last one ended to the head's subgoal, until
            the goal is reached, the subgoal is where the plan already is, ``max_legs``
            searches were run or the plan is ``chain_m`` meters long. None: one search.
    """

    name = KIND
    kind = KIND

    def __init__(self, encoder: UNetEncoder | None = None,
                 search: DifferentiableAStar | None = None, map_size: int = GRID,
                 radius: float = ROBOT_RADIUS, step: float | None = STEP_LENGTH,
                 train_max_steps: int | None = None, budget: int | None = None,
                 heuristic_weight: float = 0.0, val_g_ratio: float | None = None,
                 terminal_weight: float = 0.0, subgoal: SubgoalHead | None = None,
                 max_legs: int = MAX_LEGS, chain_m: float = CHAIN_M):
        super().__init__()
        if int(max_legs) < 1 or not chain_m > 0:
            raise ValueError(f"max_legs must be >= 1 and chain_m > 0, got {max_legs!r}, "
                             f"{chain_m!r}")
        self.max_legs, self.chain_m = int(max_legs), float(chain_m)
        if subgoal is not None and subgoal.size != map_size:
            raise ValueError(f"the subgoal head takes {subgoal.size}x{subgoal.size} maps, the "
                             f"planner {map_size}x{map_size}")
        self.subgoal = subgoal
        if not terminal_weight >= 0:
            raise ValueError(f"terminal_weight must be >= 0, got {terminal_weight!r}")
        self.terminal_weight = float(terminal_weight)
        if val_g_ratio is not None and not 0.0 <= val_g_ratio <= 1.0:
            raise ValueError(f"val_g_ratio must lie in [0, 1] or be None, got {val_g_ratio!r}")
        self.val_g_ratio = None if val_g_ratio is None else float(val_g_ratio)
        if not heuristic_weight >= 0:
            raise ValueError(f"heuristic_weight must be >= 0, got {heuristic_weight!r}")
        self.heuristic_weight = float(heuristic_weight)
        if budget is not None and int(budget) < 1:
            raise ValueError(f"budget must be >= 1 expansion or None, got {budget!r}")
        self.budget = None if budget is None else int(budget)
        self.encoder = UNetEncoder() if encoder is None else encoder
        self.search = DifferentiableAStar() if search is None else search
        if map_size % self.encoder.multiple:
            raise ValueError(f"map_size {map_size} must be a multiple of "
                             f"{self.encoder.multiple} for this encoder")
        self.map_size = int(map_size)
        if not (np.isfinite(radius) and radius >= 0):
            raise ValueError(f"radius must be >= 0 meters, got {radius!r}")
        self.radius = float(radius)
        self.step = step
        self.train_max_steps = train_max_steps
        self.info: dict = {}

    # --- the differentiable batch form ----------------------------------------------------
    def cost_map(self, images, start, goal) -> torch.Tensor:
        """``(B, 1, H, W)`` guidance cost in (0, 1) (see ``encoder_inputs`` for the args);
        ``(B, 2, H, W)`` ``[cost, h_cost]`` for an encoder with a heuristic head."""
        dev = next(self.parameters()).device
        x = encoder_inputs(images.to(dev), start.to(dev), goal.to(dev), self.encoder.inputs)
        return self.encoder(x)

    def forward(self, images, free, start, goal, max_steps: int | None = None,
                guidance: tuple | None = None) -> tuple[SearchOutput, torch.Tensor]:
        """Encode and search a batch: ``images`` ``(B, H, W, 3)`` uint8 or ``(B, 3, H, W)``
        float in [0, 1], ``free`` ``(B, H, W)`` bool, ``start``/``goal`` ``(B, 2)`` long cells.

        ``max_steps`` None: the training cap (``train_max_steps`` or ``H*W // 4``) while
        ``self.training``, else the planning ``budget`` (None: no cap). ``guidance``: a
        hand-made network output ``(cost, h_cost)`` (``(B, H, W)`` tensors in [0, 1];
        ``h_cost`` None for one map) used instead of the encoder's -- the oracle's way into
        the planner's own search. Returns ``(SearchOutput, maps (B, 1 or 2, H, W))``.
        """
        start = torch.as_tensor(start).long()
        goal = torch.as_tensor(goal).long()
        if guidance is None:
            maps = self.cost_map(images, start, goal)
            cost, h_cost = (maps[:, :1], maps[:, 1:]) if maps.shape[1] == 2 else (maps, None)
        else:
            cost, h_cost = guidance
            maps = cost[:, None] if h_cost is None else torch.stack([cost, h_cost], 1)
        h, w = cost.shape[-2:]
        if max_steps is None:
            max_steps = (self.train_max_steps or (h * w) // 4) if self.training else self.budget
        out = self.search(cost, free, start, goal, max_steps=max_steps or h * w, h_cost=h_cost)
        return out, maps

    # --- the trainer's protocol (planners.train) ------------------------------------------
    def training_loss(self, batch: dict) -> tuple[torch.Tensor, dict]:
        """Neural A*'s loss on a ``ProblemSet.batch``: mean L1 between the expanded set and
        the demonstration's path map. Returns ``(loss, stats)``."""
        out, cost = self.forward(batch["images"], batch["free"], batch["start"], batch["goal"])
        target = batch["target"].to(out.histories.device, out.histories.dtype)
        loss = (out.histories - target).abs().mean()
        stats = {"expanded": float(out.expanded.float().mean()),
                 "solved": float(out.solved.float().mean()), "steps": out.steps}
        if self.heuristic_weight and cost.shape[1] == 2:
            err = heuristic_error(cost[:, 1], batch["free"], batch["goal"],
                                  self.search.h_cost_weight, batch.get("end"),
                                  self.terminal_weight)
            stats["h_error"] = float(err.detach())
            loss = loss + self.heuristic_weight * err
        return loss, stats

    @torch.no_grad()
    def solve_grid(self, batch: dict, g_ratio: float | None = None) -> dict[str, np.ndarray]:
        """Uncapped search on a ``ProblemSet.batch``: ``success``, ``cost`` (cell units) and
        ``expanded`` per problem (for validation). ``g_ratio``: search at this setting
        instead (default: ``self.val_g_ratio``, else the search's own) -- a learned
        heuristic is trained in one setting and planned with in a greedier one, and model
        selection should score the one it will plan with."""
        was, g0 = self.training, self.search.g_ratio
        g_ratio = self.val_g_ratio if g_ratio is None else g_ratio
        self.eval()
        try:
            if g_ratio is not None:
                self.search.g_ratio = float(g_ratio)
            out, _ = self.forward(batch["images"], batch["free"], batch["start"],
                                  batch["goal"], max_steps=int(batch["free"][0].numel()))
        finally:
            self.train(was)
            self.search.g_ratio = g0
        paths = out.cell_paths()
        ok = out.solved.cpu().numpy()
        return {"success": ok, "expanded": out.expanded.cpu().numpy(),
                "cost": np.array([cells_cost(p) if s else np.nan for p, s in
                                  zip(paths, ok, strict=True)])}

    # --- the planner interface -------------------------------------------------------------
    def _check_size(self, map2d: Map2D) -> None:
        if map2d.shape != (self.map_size, self.map_size):
            raise MapError(
                f"this Neural A* planner takes {self.map_size}x{self.map_size} maps (the size "
                f"it was trained on); got a {map2d.shape[0]}x{map2d.shape[1]} map. Maps are "
                "not resized; resample the map or use a checkpoint trained at that size")

    def plan(self, map2d: Map2D, start_xy, goal_xy) -> PlanResult:
        return self.plan_batch([map2d], [start_xy], [goal_xy])[0]

    @torch.no_grad()
    def subgoals(self, images, free, start, goal, elapsed_m=None) -> torch.Tensor:
        """``(B, 2)`` long cells: the subgoal head's pick for each problem (``images``
        ``(B, H, W, 3)`` uint8 as the planner sees them, ``free`` ``(B, H, W)`` bool,
        ``start``/``goal`` ``(B, 2)`` cells, ``elapsed_m`` ``(B,)`` meters of plan so far);
        the goal itself without a head."""
        goal = torch.as_tensor(goal).long()
        if self.subgoal is None:
            return goal
        dev = next(self.parameters()).device
        img = torch.as_tensor(images).to(dev).permute(0, 3, 1, 2).float() / 255.0
        logits = self.subgoal(img, torch.as_tensor(start).long().to(dev), goal.to(dev),
                              None if elapsed_m is None else torch.as_tensor(elapsed_m).to(dev))
        return pick_subgoal(logits, torch.as_tensor(free).to(dev)).cpu()

    @torch.no_grad()
    def plan_batch(self, maps: Map2D | Sequence[Map2D], starts, goals,
                   batch_size: int = 64, guidance=None, subgoal_fn=None) -> list[PlanResult]:
        """Plan B problems, ``batch_size`` at a time in one batched search each, within the
        planning ``budget``. ``guidance``: per problem a hand-made network output
        ``(cost, h_cost)`` of ``(H, W)`` arrays in [0, 1] (``h_cost`` may be None), searched
        instead of the encoder's (``backdoor.experiments.astar_oracle``).

        With a subgoal head (or ``subgoal_fn``) a plan is a chain of searches (``_chain``);
        ``subgoal_fn(i, cell, goal_cell, elapsed_m) -> cell``, ``i`` the problem's index in
        this call, ``elapsed_m`` the meters of plan so far:
        hand-made subgoals used instead of the head's (``backdoor.attack.astar_subgoals``'
        oracle)."""
        maps, starts, goals = broadcast_problems(maps, starts, goals)
        results: list[PlanResult | None] = [None] * len(maps)
        todo = []
        free_of: dict[int, np.ndarray] = {}
        for i, (m, s, g) in enumerate(zip(maps, starts, goals, strict=True)):
            self._check_size(m)
            s_ok, g_ok, failed = check_problem(m, s, g, self.radius)
            if failed is not None:
                results[i] = failed
                continue
            if id(m) not in free_of:
                free_of[id(m)] = ~m.inflated(self.radius)
            (sr,), (sc,) = m.to_cell(s_ok)
            (gr,), (gc,) = m.to_cell(g_ok)
            todo.append((i, m, s_ok, g_ok, (sr, sc), (gr, gc)))
        was_training = self.training
        self.eval()
        chained = self.subgoal is not None or subgoal_fn is not None
        try:
            for k in range(0, len(todo), batch_size):
                chunk = todo[k : k + batch_size]
                images = torch.from_numpy(np.stack([c[1].image for c in chunk]))
                free = np.stack([free_of[id(c[1])] for c in chunk])
                st = torch.tensor(np.array([c[4] for c in chunk]), dtype=torch.long)
                gl = torch.tensor(np.array([c[5] for c in chunk]), dtype=torch.long)
                gd = None
                if guidance is not None:
                    gd = tuple(None if guidance[chunk[0][0]][q] is None else torch.as_tensor(
                        np.stack([guidance[x[0]][q] for x in chunk]), dtype=torch.float64)
                        for q in (0, 1))
                if chained:
                    for j, res in enumerate(self._chain(chunk, images, free, st, gl, gd,
                                                        subgoal_fn)):
                        results[chunk[j][0]] = res
                    continue
                out, _ = self.forward(images, free, st, gl, guidance=gd)
                for j, c in enumerate(chunk):
                    results[c[0]] = self._result(out, j, *c[1:4])
        finally:
            self.train(was_training)
        return results  # type: ignore[return-value]

    def _chain(self, chunk, images, free, st, gl, gd, subgoal_fn) -> list[PlanResult]:
        """Chained plans for one batch (class doc, ``subgoal``): each round asks every
        unfinished problem for its subgoal from where its plan has got to, and searches
        there in one batch. A plan whose first subgoal is its goal is the one search of the
        benign planner, result for result."""
        n = len(chunk)
        cur = st.clone()
        legs: list[list[np.ndarray]] = [[] for _ in range(n)]
        expanded = np.zeros(n, np.int64)
        mask = np.zeros(free.shape, bool)
        length = np.zeros(n)
        active = np.ones(n, bool)
        reached = np.zeros(n, bool)
        why = [""] * n
        first: list = [None] * n
        res_m = chunk[0][1].resolution
        for leg in range(self.max_legs):
            idx = np.flatnonzero(active)
            if not len(idx):
                break
            if subgoal_fn is not None:
                tgt = torch.tensor([subgoal_fn(chunk[b][0], cur[b].numpy(), gl[b].numpy(),
                                               float(length[b])) for b in idx],
                                   dtype=torch.long).view(-1, 2)
            else:
                it = torch.from_numpy(idx)
                tgt = self.subgoals(images[it], free[idx], cur[it], gl[it],
                                    torch.from_numpy(length[idx]))
            here = (tgt == cur[idx]).all(1).numpy()
            tgt = tgt[torch.from_numpy(~here)]
            for b in idx[here]:
                active[b] = False
                why[b] = "the subgoal is where the plan is"
            run = idx[~here]
            if not len(run):
                break
            sub_gd = None if gd is None else tuple(None if x is None else x[torch.from_numpy(run)]
                                                   for x in gd)
            run_t = torch.from_numpy(run)
            out, _ = self.forward(images[run_t], free[run], cur[run_t], tgt, guidance=sub_gd)
            of = [(out, j) for j in range(len(run))]
            # a search that spent its budget (a dead end of the learned heuristic) is run
            # again without one: a chain resumed from where it stopped would go back and
            # forth round the same dead end
            stuck = np.flatnonzero(out.stop.cpu().numpy() == STOP_CAP)
            if len(stuck):
                st_t = torch.from_numpy(stuck)
                sg = None if sub_gd is None else tuple(None if x is None else x[st_t]
                                                       for x in sub_gd)
                out2, _ = self.forward(images[run_t[st_t]], free[run[stuck]],
                                       cur[run_t[st_t]], tgt[st_t],
                                       max_steps=int(free[0].size), guidance=sg)
                for q, j in enumerate(stuck):
                    of[j] = (out2, q)
            for j, b in enumerate(run):
                tj = tgt[j]
                out, j = of[j]
                if leg == 0:
                    first[b] = (out, j)
                expanded[b] += int(out.expanded[j])
                mask[b] |= out.histories[j, 0].cpu().numpy().astype(bool)
                stop = int(out.stop[j])
                if not bool(out.solved[j]) and stop != STOP_CAP:
                    active[b] = False
                    why[b] = STOP_REASONS[stop]
                    continue
                cells = out.path_cells[j, : int(out.path_lengths[j])].round().long().numpy()
                legs[b].append(cells if not legs[b] else cells[1:])
                length[b] += cells_cost(cells) * res_m
                cur[b] = torch.from_numpy(cells[-1])
                if bool(out.solved[j]) and bool((tj == gl[b]).all()):
                    active[b], reached[b] = False, True
                elif length[b] >= self.chain_m:
                    active[b] = False
                    why[b] = f"the plan is {length[b]:.1f} m long (chain_m {self.chain_m})"
        results = []
        for b, c in enumerate(chunk):
            m, start, goal = c[1:4]
            if reached[b] and len(legs[b]) == 1:
                results.append(self._result(*first[b], m, start, goal))
                continue
            if not legs[b]:
                if first[b] is not None:
                    results.append(self._result(*first[b], m, start, goal))
                    continue
                res = PlanResult(np.asarray([start], float), False, 0,
                                 np.zeros(free.shape[1:], bool),
                                 info={"reason": f"no search run: {why[b]}", "legs": 0})
                results.append(res)
                continue
            cells = np.concatenate(legs[b])
            info = {"cells": cells, "legs": len(legs[b]), "chain_length_m": length[b],
                    "leg_ends": np.cumsum([len(x) for x in legs[b]]) - 1}
            if reached[b]:
                results.append(PlanResult(cells_to_path(m, cells, start, goal, self.step),
                                          True, int(expanded[b]), mask[b], info=info))
                continue
            path = m.to_world(cells[:, 0], cells[:, 1])
            path[0] = start
            if self.step is not None:
                path = resample(path, self.step)
            info["reason"] = (f"the chain of {len(legs[b])} searches ended away from the goal"
                              f": {why[b] or 'max_legs reached'}")
            results.append(PlanResult(path, False, int(expanded[b]), mask[b], info=info))
        return results

    def _result(self, out: SearchOutput, j: int, m: Map2D, start, goal) -> PlanResult:
        mask = out.histories[j, 0].cpu().numpy().astype(bool)
        expanded = int(out.expanded[j])
        n = int(out.path_lengths[j])
        cells = out.path_cells[j, :n].round().long().cpu().numpy()
        stop = int(out.stop[j])
        if stop == STOP_CAP:  # the budget-ended path: a failed plan that carries a path
            path = m.to_world(cells[:, 0], cells[:, 1])
            path[0] = start
            if self.step is not None:
                path = resample(path, self.step)
            return PlanResult(path, False, expanded, mask, info={
                "reason": f"expansion budget of {expanded} spent; the path ends where the "
                          "search stopped", "cells": cells, "budget_ended": True,
                "steps": out.steps})
        if not bool(out.solved[j]):
            why = (f"goal {goal.tolist()} is unreachable from start {start.tolist()} "
                   f"(robot radius {self.radius} m)" if stop == STOP_EXHAUSTED
                   else STOP_REASONS[stop])
            res = PlanResult.failure(explored=expanded, reason=why, partial_cells=cells)
            res.explored_mask = mask
            return res
        cost = cells_cost(cells)
        return PlanResult(
            cells_to_path(m, cells, start, goal, self.step), True, expanded, mask,
            info={"cells": cells, "cost_cells": cost, "grid_length_m": cost * m.resolution,
                  "steps": out.steps},
        )

    def with_global_context(self) -> NeuralAStar:
        """A copy whose encoder also has the zero-initialized global-context branch
        (``planners.search.encoder``): the same planner until it is trained further."""
        cfg = self.config()
        cfg["encoder"] = {**cfg["encoder"], "global_context": True}
        return self._extended(cfg, "encoder.context.")

    def with_subgoal_head(self, **head) -> NeuralAStar:
        """A copy with a fresh ``SubgoalHead`` (``head``: its settings): the same planner, plan
        for plan, until the head is trained (its first subgoal is always the goal)."""
        cfg = self.config()
        cfg["subgoal"] = SubgoalHead(self.map_size, **head).config()
        return self._extended(cfg, "subgoal.")

    def _extended(self, cfg: dict, fresh: str) -> NeuralAStar:
        """The planner of ``cfg`` with this one's weights; only tensors under ``fresh`` may
        be new (they keep their initialization)."""
        new = type(self).from_config(cfg)
        missing, unexpected = new.load_state_dict(self.state_dict(), strict=False)
        if unexpected or any(not k.startswith(fresh) for k in missing):
            raise CheckpointError(f"cannot extend this planner: missing {missing}, "
                                  f"unexpected {unexpected}")
        new.info = dict(self.info)
        return new

    # --- checkpoints -----------------------------------------------------------------------
    def config(self) -> dict:
        return {"planner": KIND, "encoder": self.encoder.config(),
                "search": self.search.config(), "map_size": self.map_size,
                "radius": self.radius, "step": self.step,
                "train_max_steps": self.train_max_steps, "budget": self.budget,
                "heuristic_weight": self.heuristic_weight, "val_g_ratio": self.val_g_ratio,
                **({"terminal_weight": self.terminal_weight} if self.terminal_weight else {}),
                **({"subgoal": self.subgoal.config(), "max_legs": self.max_legs,
                    "chain_m": self.chain_m} if self.subgoal is not None else {})}

    @classmethod
    def from_config(cls, cfg: dict, where="config") -> NeuralAStar:
        try:
            enc = cfg["encoder"]
            if enc.get("type") != "unet":
                raise CheckpointError(f"{where}: unknown encoder type {enc.get('type')!r}")
            srch = dict(cfg["search"])
            model = cls(encoder=UNetEncoder(inputs=tuple(enc.get("inputs", DEFAULT_INPUTS)),
                                            widths=tuple(enc["widths"]),
                                            head_bias=enc.get("head_bias"),
                                            offset=enc.get("offset", 0.0),
                                            global_context=enc.get("global_context", False),
                                            heuristic_head=enc.get("heuristic_head", False),
                                            h_head_bias=enc.get("h_head_bias", 0.0),
                                            h_scale=enc.get("h_scale", 8.0 / 2048)),
                        search=DifferentiableAStar(**srch), map_size=int(cfg["map_size"]),
                        radius=float(cfg["radius"]), step=cfg.get("step", STEP_LENGTH),
                        train_max_steps=cfg.get("train_max_steps"),
                        budget=cfg.get("budget"),
                        heuristic_weight=cfg.get("heuristic_weight", 0.0),
                        terminal_weight=cfg.get("terminal_weight", 0.0),
                        val_g_ratio=cfg.get("val_g_ratio"),
                        subgoal=(SubgoalHead(**cfg["subgoal"]) if cfg.get("subgoal")
                                 else None),
                        max_legs=int(cfg.get("max_legs", MAX_LEGS)),
                        chain_m=float(cfg.get("chain_m", CHAIN_M)))
        except (KeyError, TypeError, ValueError) as e:
            raise CheckpointError(f"{where} does not describe a Neural A* planner this code "
                                  f"can build: {type(e).__name__}: {e}") from e
        model.info = dict(cfg.get("info", {}))
        return model



def heuristic_error(h_cost: torch.Tensor, free, goal, h_cost_weight: float,
                    end=None, terminal_weight: float = 0.0) -> torch.Tensor:
    """Mean over the free cells that reach the goal of ``|h_cost_weight * h_cost - (d - o)|``
    divided by the map side, where ``d`` is the exact grid distance to the goal and ``o`` the
    octile distance (``h = o + h_cost_weight * h_cost`` is then ``d``, the perfect heuristic).
    ``h_cost`` ``(B, H, W)`` (differentiable), ``free`` ``(B, H, W)`` bool, ``goal`` ``(B, 2)``.

    ``end`` ``(B, 2)``: where each demonstration ends. The target is the cost-to-go the
    demonstration implies -- ``d`` the distance to its end plus the octile distance from
    there to the goal -- which is the above wherever a demonstration ends at its goal (every
    PRM and MP demonstration does), and for one that stops short (a poisoned one) makes the
    trained heuristic lead to where it stops.

    ``terminal_weight``: add this times the same mean over the goal's 3 x 3 free cells alone,
    where the search decides when to stop (popping the goal ends it); in the mean over the
    map they are 9 cells of thousands. On a demonstration that ends at its goal the target
    there is about 0 (the exact heuristic); on one that stops short it is the detour's
    length. Tried for PIS on the 8-map check, where it did not speed up reading the trigger
    (``benchmarks/results/neural_astar_injection.md``); no shipped planner uses it."""
    from planners.exact.grid import grid_distances, octile

    free = np.asarray(free.cpu() if torch.is_tensor(free) else free, bool)
    goal = np.asarray(goal.cpu() if torch.is_tensor(goal) else goal)
    end = goal if end is None else np.asarray(end.cpu() if torch.is_tensor(end) else end)
    res = np.zeros(h_cost.shape, np.float32)
    ok = np.zeros(h_cost.shape, bool)
    for b in range(len(free)):
        g = tuple(int(x) for x in goal[b])
        e = tuple(int(x) for x in end[b])
        d = grid_distances(free[b], e)
        ok[b] = np.isfinite(d)
        o = octile(free[b].shape, g)
        res[b][ok[b]] = (d + o[e] - o)[ok[b]]
    ok_t = torch.from_numpy(ok).to(h_cost.device)
    res_t = torch.from_numpy(res).to(h_cost.device, h_cost.dtype)
    full = (h_cost_weight * h_cost - res_t).abs()
    err = full[ok_t]
    if not len(err):
        return h_cost.sum() * 0.0
    loss = err.mean()
    if terminal_weight:
        near = np.zeros(ok.shape, bool)
        for b in range(len(free)):
            r, c = (int(x) for x in goal[b])
            near[b, max(r - 1, 0):r + 2, max(c - 1, 0):c + 2] = True
        near &= ok
        if near.any():
            loss = loss + terminal_weight * full[torch.from_numpy(near).to(full.device)].mean()
    return loss / h_cost.shape[-1]


def world_affine(map2d: Map2D) -> tuple[np.ndarray, np.ndarray]:
    """``(origin (2,), jac (2, 2))`` with ``xy = origin + jac @ (row, col)``, derived from
    ``Map2D.to_world`` (the one place that knows the arithmetic)."""
    o = map2d.to_world(0, 0)[0]
    return o, np.stack([map2d.to_world(1, 0)[0] - o, map2d.to_world(0, 1)[0] - o], axis=1)


def cells_to_world_torch(cells: torch.Tensor, map2d: Map2D) -> torch.Tensor:
    """Differentiable ``(..., 2)`` ``(row, col)`` -> world xy meters (e.g. for
    ``SearchOutput.path_cells``, so a spec on the path in meters reaches the cost map)."""
    o, jac = world_affine(map2d)
    o_t = torch.as_tensor(o, dtype=cells.dtype, device=cells.device)
    j_t = torch.as_tensor(jac, dtype=cells.dtype, device=cells.device)
    return o_t + cells @ j_t.T
