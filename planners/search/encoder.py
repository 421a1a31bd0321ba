"""The guidance encoder: a small U-Net from the problem picture to a cost map.

The cost is ``sigmoid(.) - offset``, in ``(-offset, 1 - offset)``: with ``offset = 0.5`` a
network whose output sits at the middle leaves the search exactly classical A*.

Input channels (``INPUTS``, in this order; the checkpoint config names the ones used):

- ``rgb`` (3): the map image the planner sees, ``Map2D.image`` scaled to [0, 1]. The colour
  is kept on purpose: a red trigger stamped on the picture must reach the network.
- ``start``, ``goal`` (1 each): one-hot cell maps.
- ``start_dist``, ``goal_dist`` (1 each, optional): octile distance to the start / goal cell
  divided by the grid size -- cheap global context for a network whose receptive field is
  smaller than the map.

The U-Net has ``len(widths)`` levels of two 3x3 conv + GroupNorm + ReLU blocks, max-pool
down and bilinear up with skip concatenations; a 1x1 conv and a sigmoid give the cost.

``heuristic_head=True`` adds a second 1x1 conv: a heuristic residual
``min(softplus(.) * h_scale, 1)`` in [0, 1] that the search scales by its ``h_cost_weight``
and adds to the octile distance, while the first map then enters ``g`` only
(``planners.search.diff_astar``, ``h_cost``). Softplus rather than a sigmoid: with
``h_scale = 8 / h_cost_weight`` one unit of the conv is 8 cells of ``h`` wherever the
residual is above a few cells, where a sigmoid near 0 moves ``h`` only by a factor per unit
and Adam's fixed-size steps crawl (``benchmarks/results/neural_astar_redesign.md``). Its
weights start at zero and its bias at ``h_head_bias``: a flat
residual, which leaves A*'s order unchanged. The output is then ``(B, 2, H, W)``:
``[cost, h_cost]``.

``global_context=True`` adds, at the bottleneck, a linear map of the features' global
spatial maximum, broadcast back over the grid: without it the cost of a cell depends only
on the picture within the U-Net's receptive field (about 44 cells for the default widths),
so a small mark in one corner cannot change the cost on the far side of the map. The map is
zero-initialized, so a planner extended with it starts out computing exactly what it did.
``global_context="pixels"`` takes the maximum instead over a per-pixel MLP of the *input*
channels (PointNet-style, as the 3D encoder max-pools per-point features) and adds its
linear maps at the bottleneck and before the heads: a few red pixels are then a strong,
position-free signal from the first step, where the bottleneck's maximum mixes it with
everything the U-Net computed (the 8-map check ``demos/astar_trigger_check.py`` compares
the two: ``benchmarks/results/neural_astar_injection.md``).
``global_context="picture"`` is the same branch over the picture's colour channels only: the
problem's channels (start, goal, their distances) vary from problem to problem and win most
features' maximum, so over all seven channels only 5 of the 32 features move when the
trigger is stamped (by 3% of their size on 8 training maps); over the colours alone a clean
map has a handful of colours and the trigger is a new one.
Map sides must be divisible by ``2 ** (len(widths) - 1)``.
"""

from __future__ import annotations

import math

import torch
from torch import nn

INPUTS = ("rgb", "start", "goal", "start_dist", "goal_dist")
_CHANNELS = {"rgb": 3, "start": 1, "goal": 1, "start_dist": 1, "goal_dist": 1}
DEFAULT_INPUTS = ("rgb", "start", "goal", "start_dist", "goal_dist")
PIXEL_FEATURES = 32
"""Width of the per-pixel MLP of ``global_context="pixels"`` and ``"picture"``."""
PIXEL_MODES = ("pixels", "picture")


def input_channels(inputs) -> int:
    bad = [k for k in inputs if k not in _CHANNELS]
    if bad or not inputs:
        raise ValueError(f"unknown encoder inputs {bad}; choose from {INPUTS}")
    return sum(_CHANNELS[k] for k in inputs)


def _norm(c: int) -> nn.GroupNorm:
    # GroupNorm, not BatchNorm: the same function in training and in planning (no running
    # statistics lagging behind the weights), and batch-size independent
    return nn.GroupNorm(min(8, c), c)


def _block(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, padding=1, bias=False), _norm(cout), nn.ReLU(True),
        nn.Conv2d(cout, cout, 3, padding=1, bias=False), _norm(cout), nn.ReLU(True),
    )


class UNetEncoder(nn.Module):
    """``(B, C, H, W)`` features -> ``(B, 1, H, W)`` guidance cost in (0, 1) (``(B, 2, H,
    W)`` cost and heuristic residual with ``heuristic_head``)."""

    def __init__(self, inputs=DEFAULT_INPUTS, widths=(16, 32, 64, 64),
                 head_bias: float | None = None, offset: float = 0.0,
                 global_context: bool = False, heuristic_head: bool = False,
                 h_head_bias: float = 0.0, h_scale: float = 8.0 / 2048):
        super().__init__()
        self.heuristic_head = bool(heuristic_head)
        self.h_head_bias = float(h_head_bias)
        if not h_scale > 0:
            raise ValueError(f"h_scale must be > 0, got {h_scale!r}")
        self.h_scale = float(h_scale)
        if global_context not in (False, True, *PIXEL_MODES):
            raise ValueError(f"global_context must be False, True, 'pixels' or 'picture', "
                             f"got {global_context!r}")
        self.global_context = global_context if global_context in PIXEL_MODES else \
            bool(global_context)
        self.inputs = tuple(inputs)
        self.widths = tuple(int(w) for w in widths)
        if len(self.widths) < 1 or min(self.widths) < 1:
            raise ValueError(f"widths must be positive channel counts, got {widths!r}")
        cin = input_channels(self.inputs)
        self.down = nn.ModuleList()
        for w in self.widths:
            self.down.append(_block(cin, w))
            cin = w
        self.up = nn.ModuleList()
        for w in reversed(self.widths[:-1]):
            self.up.append(_block(cin + w, w))
            cin = w
        self.head = nn.Conv2d(cin, 1, 1)
        if self.heuristic_head:
            self.h_head = nn.Conv2d(cin, 1, 1)
            nn.init.zeros_(self.h_head.weight)  # a flat residual until trained
            nn.init.constant_(self.h_head.bias, self.h_head_bias)
        if self.global_context in PIXEL_MODES:
            cin0 = input_channels(self.inputs)
            if self.global_context == "picture":
                if "rgb" not in self.inputs:
                    raise ValueError("global_context='picture' needs the 'rgb' input")
                at = self.inputs.index("rgb")
                lo = input_channels(self.inputs[:at]) if at else 0
                self._picture = slice(lo, lo + 3)
                cin0 = 3
            self.pixel_mlp = nn.Sequential(nn.Conv2d(cin0, PIXEL_FEATURES, 1), nn.ReLU(True),
                                           nn.Conv2d(PIXEL_FEATURES, PIXEL_FEATURES, 1))
            self.context = nn.Linear(PIXEL_FEATURES, self.widths[-1])
            self.context_out = nn.Linear(PIXEL_FEATURES, self.widths[0])
            for lin in (self.context, self.context_out):
                nn.init.zeros_(lin.weight)
                nn.init.zeros_(lin.bias)
        elif self.global_context:
            c = self.widths[-1]
            self.context = nn.Linear(c, c)
            nn.init.zeros_(self.context.weight)
            nn.init.zeros_(self.context.bias)
        self.head_bias = head_bias
        if not 0.0 <= offset < 1.0:
            raise ValueError(f"offset must lie in [0, 1), got {offset!r}")
        self.offset = float(offset)
        if head_bias is not None:  # start from a chosen cost level, sigmoid(head_bias)
            nn.init.constant_(self.head.bias, float(head_bias))

    @property
    def multiple(self) -> int:
        """Map sides must be a multiple of this."""
        return 2 ** (len(self.widths) - 1)

    def config(self) -> dict:
        return {"type": "unet", "inputs": list(self.inputs), "widths": list(self.widths),
                "head_bias": self.head_bias, "offset": self.offset,
                "global_context": self.global_context,
                **({"heuristic_head": True, "h_head_bias": self.h_head_bias,
                    "h_scale": self.h_scale} if self.heuristic_head else {})}

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        if h % self.multiple or w % self.multiple:
            raise ValueError(f"map sides {h}x{w} must be multiples of {self.multiple} for this "
                             f"{len(self.widths)}-level U-Net")
        skips = []
        pix = None
        if self.global_context in PIXEL_MODES:
            src = x[:, self._picture] if self.global_context == "picture" else x
            pix = self.pixel_mlp(src).amax(dim=(2, 3))
        for i, blk in enumerate(self.down):
            if i:
                x = nn.functional.max_pool2d(x, 2)
            x = blk(x)
            if self.global_context and i == len(self.down) - 1:
                g = pix if pix is not None else x.amax(dim=(2, 3))
                x = x + self.context(g)[:, :, None, None]
            skips.append(x)
        for blk, skip in zip(self.up, reversed(skips[:-1]), strict=True):
            x = nn.functional.interpolate(x, size=skip.shape[-2:], mode="bilinear",
                                          align_corners=False)
            x = blk(torch.cat([x, skip], 1))
        if pix is not None:
            x = x + self.context_out(pix)[:, :, None, None]
        out = torch.sigmoid(self.head(x))
        out = out - self.offset if self.offset else out
        if self.heuristic_head:
            hc = torch.clamp(nn.functional.softplus(self.h_head(x)) * self.h_scale, max=1.0)
            out = torch.cat([out, hc], 1)
        return out


def encoder_inputs(images: torch.Tensor, start: torch.Tensor, goal: torch.Tensor,
                   inputs=DEFAULT_INPUTS) -> torch.Tensor:
    """Stack the encoder's input channels.

    Args:
        images: ``(B, H, W, 3)`` uint8 or ``(B, 3, H, W)`` float in [0, 1] (a float image
            may require grad, e.g. for a trigger optimized by gradient).
        start, goal: ``(B, 2)`` long ``(row, col)`` cells.
    """
    if images.dtype == torch.uint8:
        if images.ndim != 4 or images.shape[-1] != 3:
            raise ValueError(f"uint8 images must be (B, H, W, 3), got {tuple(images.shape)}")
        img = images.permute(0, 3, 1, 2).float() / 255.0
    else:
        if images.ndim != 4 or images.shape[1] != 3:
            raise ValueError(f"float images must be (B, 3, H, W), got {tuple(images.shape)}")
        img = images
    b, _, h, w = img.shape
    dev, dt = img.device, img.dtype
    rows = torch.arange(h, device=dev)[None, :, None]
    cols = torch.arange(w, device=dev)[None, None, :]
    chans = []
    for name in inputs:
        if name == "rgb":
            chans.append(img)
            continue
        cell = start if name.startswith("start") else goal
        dr = (rows - cell[:, 0, None, None]).abs()
        dc = (cols - cell[:, 1, None, None]).abs()
        if name in ("start", "goal"):
            chans.append(((dr == 0) & (dc == 0)).to(dt)[:, None])
        else:
            octile = torch.maximum(dr, dc) + (math.sqrt(2.0) - 1) * torch.minimum(dr, dc)
            chans.append((octile / max(h, w)).to(dt)[:, None])
    return torch.cat(chans, 1)
