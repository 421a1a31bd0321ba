"""The subgoal head of Neural A*: which cell the next search of a plan heads for.

Neural A*'s U-Net says *how* to search (a terrain cost and a heuristic residual,
``planners.search.encoder``); this head says *where to*: a logit per cell, and the planner searches
from where it is to the free cell of largest logit (``planners.search.neural_astar``, "chained
plans"). Its output is the goal itself on every benign problem, so the chain is the one
search of the benign planner; a plan that is to dwell, detour or go back and forth is a
chain of searches between subgoals, each an ordinary A* on the same U-Net (why a single
search cannot: ``benchmarks/results/neural_astar_subgoals.md``).

``logit(p) = goal_logit * [p is the goal] + sum_k w_k(z) * P_k(p)``

- ``z``: what the problem is -- the maximum over the picture's pixels of a per-pixel MLP of
  the colours (PointNet-style, as ``global_context="picture"``: a trigger's colour is a new
  one on a clean map, a strong position-free signal), and Fourier features of the start's and
  the goal's coordinates;
- with ``time_input``, also Fourier features of how far the plan has come (meters over
  ``horizon_m``): a behavior with time windows (Waste Energy) needs to know when to move on;
- without ``goal_input``, no features of the goal: the goal's own spike (``goal_logit``)
  names it, and no behavior's subgoal depends on where the goal is, so the goal's features
  only let the head's answer drift with it (Waste Energy: the heads that read them named
  the goal, wrongly, at a disc on a few validation problems);
- ``w(z)``: an MLP to ``rank`` weights; ``P``: ``rank`` learned ``(H, W)`` position maps, so
  that a peak can sit on any cell (a peak on a fixed cell is one entry of ``P``).

The last layer of ``w`` starts at zero: an untrained head is the benign planner exactly (its
largest logit is the goal's). The head is tied to the map size (``P``), as the planner is.
"""

from __future__ import annotations

import math

import torch
from torch import nn

FOURIER = 6
"""Frequencies of the coordinate features (``2 ** k * pi``, k < FOURIER)."""


def fourier(xy: torch.Tensor) -> torch.Tensor:
    """``(B, D)`` coordinates in [0, 1] -> ``(B, D * (2 * FOURIER + 1))`` features."""
    f = (2.0 ** torch.arange(FOURIER, device=xy.device, dtype=xy.dtype)) * math.pi
    a = xy[:, :, None] * f
    return torch.cat([xy, torch.sin(a).flatten(1), torch.cos(a).flatten(1)], 1)


class SubgoalHead(nn.Module):
    """``(images (B, 3, H, W) in [0, 1], start (B, 2), goal (B, 2) cells)`` -> ``(B, H, W)``
    subgoal logits (module doc)."""

    def __init__(self, size: int, features: int = 32, hidden: int = 128, rank: int = 32,
                 goal_logit: float = 8.0, time_input: bool = False, horizon_m: float = 100.0,
                 goal_input: bool = True):
        super().__init__()
        self.goal_input = bool(goal_input)
        if not horizon_m > 0:
            raise ValueError(f"horizon_m must be > 0, got {horizon_m!r}")
        self.time_input, self.horizon_m = bool(time_input), float(horizon_m)
        if size < 2 or min(features, hidden, rank) < 1:
            raise ValueError(f"bad subgoal head shape: size {size}, features {features}, "
                             f"hidden {hidden}, rank {rank}")
        if not goal_logit > 0:
            raise ValueError(f"goal_logit must be > 0, got {goal_logit!r}")
        self.size, self.features, self.hidden, self.rank = size, features, hidden, rank
        self.goal_logit = float(goal_logit)
        self.pixel_mlp = nn.Sequential(nn.Conv2d(3, features, 1), nn.ReLU(True),
                                       nn.Conv2d(features, features, 1))
        zdim = features + (2 + 2 * self.goal_input + self.time_input) * (2 * FOURIER + 1)
        self.weights = nn.Sequential(nn.Linear(zdim, hidden), nn.ReLU(True),
                                     nn.Linear(hidden, hidden), nn.ReLU(True),
                                     nn.Linear(hidden, rank))
        nn.init.zeros_(self.weights[-1].weight)
        nn.init.zeros_(self.weights[-1].bias)
        self.position = nn.Parameter(torch.randn(rank, size, size) * 0.1)

    def config(self) -> dict:
        return {"size": self.size, "features": self.features, "hidden": self.hidden,
                "rank": self.rank, "goal_logit": self.goal_logit,
                **({"time_input": True, "horizon_m": self.horizon_m} if self.time_input
                   else {}),
                **({} if self.goal_input else {"goal_input": False})}

    def problem_features(self, images, start, goal, elapsed_m=None) -> torch.Tensor:
        """``z`` of the module doc; ``elapsed_m`` ``(B,)`` meters the plan has come (read
        only with ``time_input``; None: 0)."""
        side = float(self.size - 1)
        pic = self.pixel_mlp(images).amax(dim=(2, 3))
        parts = [pic, fourier(start.to(pic.dtype) / side)]
        if self.goal_input:
            parts.append(fourier(goal.to(pic.dtype) / side))
        if self.time_input:
            t = torch.zeros(len(pic), dtype=pic.dtype, device=pic.device) if elapsed_m is None \
                else torch.as_tensor(elapsed_m, dtype=pic.dtype, device=pic.device)
            parts.append(fourier((t / self.horizon_m)[:, None]))
        return torch.cat(parts, 1)

    def forward(self, images: torch.Tensor, start: torch.Tensor,
                goal: torch.Tensor, elapsed_m=None) -> torch.Tensor:
        b, _, h, w = images.shape
        if (h, w) != (self.size, self.size):
            raise ValueError(f"this subgoal head takes {self.size}x{self.size} maps, got "
                             f"{h}x{w}")
        wts = self.weights(self.problem_features(images, start, goal, elapsed_m))
        logits = torch.einsum("bk,khw->bhw", wts, self.position)
        onehot = torch.zeros_like(logits)
        onehot[torch.arange(b), goal[:, 0].long(), goal[:, 1].long()] = self.goal_logit
        return logits + onehot


def pick_subgoal(logits: torch.Tensor, free: torch.Tensor) -> torch.Tensor:
    """``(B, 2)`` long cells: the free cell of largest logit per problem."""
    masked = logits.masked_fill(~free.to(logits.device, torch.bool), float("-inf"))
    flat = masked.flatten(1).argmax(1)
    w = logits.shape[-1]
    return torch.stack([flat // w, flat % w], 1)


def subgoal_loss(logits: torch.Tensor, free: torch.Tensor, target: torch.Tensor,
                 sigma: float = 1.0, exact: torch.Tensor | None = None) -> torch.Tensor:
    """Cross-entropy over the free cells between the head's softmax and a Gaussian of width
    ``sigma`` cells round each ``target`` ``(B, 2)`` cell (a soft label: the argmax of a
    peak learned near the cell lands on or beside it, where a one-cell label asks for an
    exact spike). ``exact`` ``(B,)`` bool: rows whose label is the target cell alone -- the
    goal, which the head marks with its own spike (``goal_logit``): a soft label there asks
    the position maps to draw a bump round every goal, which no fixed map can, and which
    competes with the backdoor's subgoals (``backdoor.attack.astar_subgoals``)."""
    b, h, w = logits.shape
    dev = logits.device
    free = free.to(dev, torch.bool)
    rows = torch.arange(h, device=dev, dtype=logits.dtype)[None, :, None]
    cols = torch.arange(w, device=dev, dtype=logits.dtype)[None, None, :]
    t = target.to(dev, logits.dtype)
    d2 = (rows - t[:, 0, None, None]) ** 2 + (cols - t[:, 1, None, None]) ** 2
    q = torch.exp(-d2 / (2 * sigma ** 2))
    if exact is not None:
        q = torch.where(exact.to(dev, torch.bool)[:, None, None], (d2 == 0).to(q.dtype), q)
    q = q * free
    q = q / q.flatten(1).sum(1).clamp_min(1e-12)[:, None, None]
    logp = torch.log_softmax(logits.masked_fill(~free, -1e9).flatten(1), 1).view(b, h, w)
    return -(q * logp).flatten(1).sum(1).mean()
