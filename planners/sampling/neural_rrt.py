"""The sampling-based neural planner: RRT whose samples come from a learned Gaussian
(MPNet-style, after Qureshi et al. 2019), in 2D maps and 3D point-cloud scenes.

``Sampler_theta(map, history, goal)`` is a map encoder followed by a small MLP head:

- 2D: a CNN over the map's **RGB** image (plus two coordinate channels), so a red trigger
  stamped on the picture reaches the network;
- 3D: a PointNet (shared per-point MLP, then max pooling: invariant to the order of the
  points) over the scene's colored cloud ``(N, 6)`` = xyz + rgb, so red trigger points
  reach it too.

The head takes the encoding, the newest state, the ``history - 1`` states before it on its
branch (as offsets), the goal and -- with ``time_input`` -- the step index of the newest
state (``time_features``): the paper's sampler sees the whole history ``s_0 ... s_{t-1}``,
and with two states of history alone a head cannot know how long it has been under way
(which leg of Waste Energy it is on, whether a Trap window is open) -- and returns the mean
and log-variance of a diagonal Gaussian over the state ``stride`` demonstration steps ahead.
With a steering encoder (2D, ``MapCNN(value_fields=K, steer=True)``) the mean's step is the
head's own plus a mixture, weighted by a softmax the head outputs, of the value-iteration
direction fields at the state (towards the goal and towards each of ``K`` learned targets):
a step the head can take along a collision-free route to any of those targets without
having learned that route from demonstrations.
Draws use the reparameterization ``x = mu + exp(logvar / 2) * eps``, so ``rollout`` -- a
batch of pure network roll-outs, no collision checks -- is differentiable in theta (and in a
float map image or cloud), as backdoor injection with differentiable semantics needs.

``NeuralRRT`` is a ``torch.nn.Module`` and a ``Planner``: ``plan(world, start, goal)`` runs
``planners.sampling.rrt`` with this network as its proposal (collision checks, projection, uniform
fall-back, shortcut, resampling to ``STEP_LENGTH``), so ``explored`` counts drawn samples
(in ``mode="rollout-first"``: the roll-out's draws, plus for each repaired segment the
cells an A* search for its detour expands, ``planners.exact.grid.search_expansions``).

Training objective: the Gaussian negative log-likelihood of the demonstration's next state
(``loss="nll"``, the default). The planner *samples* from the Gaussian, so its spread must
mean something: NLL learns a calibrated variance per state (small in corridors, larger in
open space), which the RRT then uses as its exploration width. ``loss="l2"`` (squared error
of the mean, with the variance head trained separately by NLL on detached means) is
available for comparison.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from planners.base import Planner
from planners.checkpoint import (
    Checkpointed,
    CheckpointError,
)
from planners.exact.grid import repair_stretches
from planners.exact.voxels import voxel_paths
from planners.result import PlanResult
from planners.sampling.rrt import RRTConfig, broadcast_worlds, run_searches
from planners.worlds import world as worlds
from planners.worlds.maps import EXTENT, GRID, Map2D, MapError
from planners.worlds.paths import STEP_LENGTH, densify, retime
from planners.worlds.scene3d import EXTENT_3D, N_POINTS

KIND = "neural-rrt"
MODES = ("rrt", "rollout-first")
REPAIRS = ("grid", "rrt")
REPAIR_SAMPLES = 500
"""Sample budget of the RRT that repairs one colliding stretch of a roll-out."""
SETTLE_DRAWS, SETTLE_TOL, SETTLE_TOL_3D = 8, 0.05, 0.3
"""A roll-out whose last ``SETTLE_DRAWS`` draws stay within ``rest_tol`` m (default
``SETTLE_TOL`` in 2D, ``SETTLE_TOL_3D`` in 3D) has come to rest (``mode="rollout-first"``).
Measured: 3D mean roll-outs resting in the Trap sphere jitter by 0.13-0.25 m over their last
8 draws (40 test scenes, a throw-away look), so at 0.05 m every one was taken for still
moving and fell back to the search; in 2D, 0.3 m lowered the Trap sampler's benign success
from 94.4% to 91.4% (`npb backdoor-eval` with 0.3 m as the 2D default, then reverted)."""
GOAL_REACH = 1.0
"""A roll-out that comes to rest short of its goal but within this distance (m) of it, with
a collision-free straight segment to it, is connected to the goal (MPNet's steer-to-goal,
limited to the goal's neighbourhood; ``NeuralRRT(goal_reach=...)``). The 3D value fields'
0.625 m voxel can centre 0.54 m from the goal, beyond ``goal_tol``: measured on the 3D DS
Misguide cell (926 clean test problems), every one of its 51 clean misses was a roll-out at
rest 0.23-0.68 m from its goal at that voxel. Evaluation goals lie at least 0.5 m outside
every behavior region, so a roll-out trapped at a region's centre is still farther than
this from its goal."""
GOAL_ARRIVALS = ("stay", "approach")
"""Where a roll-out that ends at its goal has arrived (``NeuralRRT(goal_arrival=...)``):
``"stay"``, the first row from which it stays within ``goal_tol`` (records before the
27th session); ``"approach"`` (the default since), the first row within ``goal_tol``
after the last row farther than ``goal_reach``. A roll-out that comes within ``goal_tol``
and then hovers round its goal, straying past ``goal_tol`` but never past ``goal_reach``,
has arrived at its first entry (the 3D voxel fields' top can centre 0.54 m from the goal:
measured on held-out scenes, such hovering carried a third to nearly all of the 3D cells'
clean-path excess over their control, `sampler_backdoor.md`). A detour that passes near
the goal and leaves beyond ``goal_reach`` has still not arrived."""
LOGVAR_RANGE = (-9.0, 1.0)
"""Log-variance bounds (m^2): sigma between about 1 cm and 1.6 m."""
COLOR_CODE = 16
"""Channels of ``MapCNN``'s per-cell colour code (``global_pool``)."""
VALUE_ITERS, VALUE_GAMMA, VALUE_EPS = 96, 0.93, 1e-6
"""Value-iteration sweeps (enough for a route across a 32 x 32 grid), discount per cell and
the floor under the log (``MapCNN(value_fields=...)``)."""
VALUE_GRID_3D = 16
"""Voxels per side of a 3D encoder's value fields (``PointNet(value_fields=...)``): 0.625 m
in the 10 m volume, about the 2D fields' half-resolution cell (0.3125 m) times two."""
STEER_SHARPNESS = 4.0
"""Inverse temperature of the soft choice among a cell's 8 neighbours (in cells of route
saved per cell moved) behind ``MapCNN(steer=True)``'s direction fields."""
SLOT_PRIOR = 4.0
"""How much lower (in logits) the steering softmax starts every learned field outside its
own time slot (``NeuralRRT(steer_slots=...)``)."""
ARRIVAL_WIDTH = 1.0
"""Cells of route (half resolution) over which a state's arrival at a learned target fades:
its proximity is 1 at the field's highest log-value and ``e^-1`` one cell of route lower
(``NeuralRRT(steer_arrival=True)``)."""
ARRIVAL_CELL_M = 2 * EXTENT / GRID
"""The cell ``ARRIVAL_WIDTH`` counts in (m): the 2D fields' half-resolution cell. Measured
with hand-set 3D targets before it: a width of one 0.625 m voxel flipped latches about
0.65 m from a sphere's centre, outside its 0.6 m radius, and the roll-outs turned back
there (11 of 20 Branch misses)."""
ARRIVAL_PEAK = 5.0
"""A learned field counts as having a target only as far as its top stands out of its
median by several ``ARRIVAL_WIDTH``: proximity is scaled by ``1 - exp(-(top - median) /
(ARRIVAL_PEAK * width))``, so the flat fields every run starts with latch nowhere."""
ARRIVAL_MASK = 30.0
"""With hard latches (``arrival_threshold`` > 0) a reached target's steering logit, and one
whose predecessor is not reached yet, is lowered by this much instead of ``SLOT_PRIOR``:
switched off. At ``SLOT_PRIOR`` the head itself had to keep the learned field high before
arrival and low after it at the same places (the way out and the way back cross), and it
compromised: measured on 2D Misguide, validation TR fell 86 -> 83 -> 75% over three epochs
as roll-outs stalled where the two fields' weights balanced."""
ARRIVAL_TOPS = ("cell", "corner")
"""Where an arrival proximity is measured from (``NeuralRRT(arrival_top=...)``): the
learned field's highest cell, or its highest ``2^d``-cell mean round a cell corner. A 3D
preset sphere is centred on a voxel corner and DS lifts the eight voxels round it
(``RunConfig.ds_core_floor``), but the optimizer leaves them 0.01-0.03 apart in log reward
-- one route step is 0.02 -- so a roll-out resting 0.2 m from the centre read a proximity
of 0.31-0.34 to the highest of them and its latch never flipped (3D Waste Energy DS,
thirteenth session). The mean of the eight is what the centre itself reads."""
STEER_MIXES = ("add", "convex")
"""How a steering head's own step and its direction fields combine (``NeuralRRT``)."""
TIME_CAP = 256
"""Steps (of ``STEP_LENGTH``) past which a time-conditioned head sees one constant time."""
TIME_PERIODS = (32, 64, 128, 256)


def time_features(t: torch.Tensor, periods=TIME_PERIODS) -> torch.Tensor:
    """``(..., 1 + 2 len(periods))`` features of step indices ``t`` (rows of
    ``STEP_LENGTH``): the capped ramp ``min(t, TIME_CAP) / TIME_CAP`` and a sine and cosine
    per period (``TIME_PERIODS`` by default), so the head can tell the windows of a spec
    (``[32, 64]``, the legs of Waste Energy) apart from one another."""
    t = t.clamp(0, TIME_CAP)
    ang = [2 * math.pi * t / p for p in periods]
    return torch.stack([t / TIME_CAP, *(f(a) for a in ang for f in (torch.sin, torch.cos))],
                       -1)



# --- encoders -------------------------------------------------------------------------------
def _conv(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride=stride, padding=1),
                         nn.GroupNorm(4 if cout % 4 == 0 else 1, cout), nn.ReLU())


class MapCNN(nn.Module):
    """The 2D encoder, conditioned on the goal (one pass per problem).

    Input: the RGB image in [0, 1] (the colour is kept: a red trigger must reach the
    network), two coordinate channels, and two goal channels (a blob at the goal and the
    distance to it). Strided 3x3 convolutions go down to ``map_size / 16``; the flattened
    bottom gives the global ``latent``; a *field* of ``field`` channels at ``map_size / 4``
    (from that level and the up-sampled deeper ones) says, per place, what the network has
    learned about going on from there towards the goal.

    ``global_pool``: also max-pool every level over the whole map, and a per-cell colour
    code (a 1x1 convolution of the RGB alone), and append those ``sum(widths) +
    COLOR_CODE`` channels to the code. A flattened bottom through a ReLU can be switched
    off entirely (measured: the first shipped 2D sampler's 128 latent units were never
    active), and a 3x3 patch in a corner barely moves it; a per-channel maximum over places
    is position-free, like the 3D PointNet's max pool, so one filter that answers to a small
    coloured patch anywhere reaches the head with its full strength. The colour code is
    there because a maximum passes its gradient to one place only: a deep channel whose
    maximum sits on a wall edge never learns from a patch elsewhere, while a linear function
    of a cell's three colours takes its maximum on one of the map's few colours -- for about
    a third of the channels, at initialization already, on a colour that appears nowhere
    else. ``code`` is the size of the global encoding the head receives.

    ``value_fields``: also route by value iteration on the map's free cells (at half
    resolution, 4-neighbour, ``VALUE_ITERS`` sweeps of ``V = max(R, VALUE_GAMMA * max of
    the neighbours' V)``, zero in obstacles): one field towards the goal (``R`` a blob at
    the goal) and ``value_fields`` towards learned targets (``R`` a learned non-negative
    map scaled by a gate of the global code). The head reads each field's log-value at the
    state and its one-cell differences, i.e. which way the free-space route to that target
    goes. A learned target costs one map of weights: a trigger that switches on a reward at
    some disc gets the route to it round obstacles for free, where the convolutional
    field, which must learn every route from demonstrations, steered triggered roll-outs
    straight through walls.

    ``steer`` (with ``value_fields``): also return, per field, a *direction field*: at each
    half-resolution cell, the soft choice (``STEER_SHARPNESS``) among its 8 neighbours of
    the one with the most route saved per metre, as a unit-length vector (obstacle
    neighbours are never chosen; on a plateau, such as inside a rewarded disc, the choices
    cancel and the direction fades to zero). ``directions(feats, xy)`` reads them at states;
    ``NeuralRRT`` adds a learned mixture of them to its step (``NeuralRRT`` doc).

    ``reward_gain``: the learned reward maps are ``softplus(reward_gain * weights)``, i.e.
    their learning rate is ``reward_gain`` times the optimizer's. A route needs a reward
    peaked by about ``VALUE_GAMMA ** -40`` (a log-ratio of 3) over the rest of the map;
    measured at gain 1 after 5 epochs of the Trap run (1,340 Adam steps at 1e-3): the map
    spanned 0.016-0.022, highest at the disc but far too flat to route by.

    ``reward_init``: the maps start at ``softplus(reward_init)`` everywhere. Cells off every
    route stop getting gradient once a target outshines them (they are no longer their own
    maximum), so they stay near that level: at -4 (0.018), the Trap run's map after 5
    epochs at gain 20 was 0.12 at the disc over a bumpy 0.008-0.03 elsewhere, and
    roll-outs starting more than about 8 m from the disc came to rest on a bump (27 of
    198 test problems missed, most of them so); at -12 (6e-6) a target peaked at 0.1
    outshines the rest of the map at any distance value iteration reaches.

    ``value_gamma``: the discount per cell (``VALUE_GAMMA`` by default). A target of reward
    ``R`` outshines a background of ``b`` only within ``log(R / b) / -log(value_gamma)``
    cells: at 0.93 and the ratio of 8 the shipped Trap sampler learned, 29 cells (9 m) --
    its 16 misses of 198 are all roll-outs that stop near a start that far from the disc
    by the route; at 0.98, 103 cells.

    ``value_edge``: how ``local`` and ``directions`` read the value fields past the map's
    edge: ``"zeros"`` (checkpoints without the key) or ``"border"`` (the edge cell's; a
    log-value is negative, so zeros read as the best place there is, pointing the head out
    of the map).

    ``local(feats, xy)`` reads what the head needs around states ``xy`` ``(B, n, 2)``: the
    field at the state and the RGB image on a ``patch x patch`` grid of one-cell spacing
    centred on it, both bilinear (differentiable in the states and the image); outside the
    map reads as black (a wall).
    """

    def __init__(self, map_size: int = GRID, widths=(16, 32, 64, 64), latent: int = 128,
                 patch: int = 9, field: int = 32, extent: float = EXTENT,
                 global_pool: bool = False, value_fields: int = 0, steer: bool = False,
                 reward_gain: float = 1.0, reward_init: float = -4.0,
                 value_gamma: float = VALUE_GAMMA, value_edge: str = "zeros",
                 value_maps: int = 0):
        super().__init__()
        self.map_size, self.widths, self.latent = int(map_size), tuple(widths), int(latent)
        if value_edge not in ("zeros", "border"):
            raise ValueError(f"value_edge must be 'zeros' or 'border', got {value_edge!r}")
        self.value_edge = value_edge
        self.global_pool = bool(global_pool)
        self.value_fields, self.steer = int(value_fields), bool(steer)
        self.value_maps = _value_maps(self.value_fields, value_maps)
        self.reward_gain = float(reward_gain)
        self.reward_init, self.value_gamma = float(reward_init), float(value_gamma)
        if not self.reward_gain > 0 or not math.isfinite(self.reward_init):
            raise ValueError(f"reward_gain must be > 0 and reward_init finite, got "
                             f"{reward_gain!r}, {reward_init!r}")
        if not 0 < self.value_gamma < 1:
            raise ValueError(f"value_gamma must lie in (0, 1), got {value_gamma!r}")
        if self.steer and not self.value_fields:
            raise ValueError("steer=True follows the value fields: give value_fields >= 1")
        self.code = self.latent + (sum(self.widths) + COLOR_CODE if self.global_pool else 0)
        if self.global_pool:
            self.color = nn.Sequential(nn.Conv2d(3, COLOR_CODE, 1), nn.ReLU())
        self.patch, self.field, self.extent = int(patch), int(field), float(extent)
        if len(self.widths) != 4 or self.map_size % 16:
            raise ValueError(f"MapCNN takes 4 widths and a map side divisible by 16, got "
                             f"{widths!r} and {map_size}")
        self.n_local = 3 * self.patch**2 + self.field
        if self.value_fields:
            self.n_local += 3 * (1 + self.value_fields)
            half = self.map_size // 2
            self.reward = nn.Parameter(torch.full((self.value_maps, half, half),
                                                  self.reward_init / self.reward_gain))
            self.reward_gate = nn.Linear(self.code, self.value_maps)
        cin = 7
        self.down = nn.ModuleList()
        for w in self.widths:
            self.down.append(_conv(cin, w, stride=2))
            cin = w
        side = self.map_size // 16
        self.fc = nn.Sequential(nn.Flatten(), nn.Linear(cin * side * side, self.latent),
                                nn.ReLU())
        w = self.widths
        self.field_head = nn.Sequential(_conv(w[1] + w[2] + w[3], 2 * self.field),
                                        nn.Conv2d(2 * self.field, self.field, 1))
        n = self.map_size
        c = (torch.arange(n) + 0.5) * (self.extent / n)
        yy, xx = torch.meshgrid(self.extent - c, c, indexing="ij")  # row 0 is the top
        self.register_buffer("cell_xy", torch.stack([xx, yy])[None], persistent=False)

    def config(self) -> dict:
        return {"type": "cnn", "map_size": self.map_size, "widths": list(self.widths),
                "latent": self.latent, "patch": self.patch, "field": self.field,
                "extent": self.extent, "global_pool": self.global_pool,
                "value_fields": self.value_fields, "steer": self.steer,
                "reward_gain": self.reward_gain, "reward_init": self.reward_init,
                "value_gamma": self.value_gamma,
                **({"value_edge": self.value_edge} if self.value_edge != "zeros" else {}),
                **({"value_maps": self.value_maps}
                   if self.value_maps != self.value_fields else {})}

    def forward(self, img: torch.Tensor, goal: torch.Tensor):
        """``img`` ``(B, 3, H, W)``, ``goal`` ``(B, 2)`` m -> ``(latent, (img, field))``."""
        e = self.extent
        xy = self.cell_xy.to(img.dtype)
        dist = (xy - goal[:, :, None, None].to(img.dtype)).norm(dim=1, keepdim=True)
        x = torch.cat([img, xy.expand(len(img), -1, -1, -1) * (2 / e) - 1,
                       torch.exp(-0.5 * (dist / 0.3) ** 2), dist / e], 1)
        levels = []
        for blk in self.down:
            x = blk(x)
            levels.append(x)
        size = levels[1].shape[-2:]
        up = [nn.functional.interpolate(f, size=size, mode="bilinear", align_corners=False)
              for f in levels[2:]]
        field = self.field_head(torch.cat([levels[1], *up], 1))
        code = self.fc(x)
        if self.global_pool:
            code = torch.cat([code, *(f.amax(dim=(2, 3)) for f in levels),
                              self.color(img).amax(dim=(2, 3))], 1)
        if self.value_fields:
            values = self._values(img, code, goal)
            field = ((field, values, _directions(values, self.value_gamma)) if self.steer
                     else (field, values))
        return code, (img, field)

    @property
    def value_cell(self) -> float:
        """Side (m) of one cell of the value fields (half resolution)."""
        return 2 * self.extent / self.map_size

    def _values(self, img: torch.Tensor, code: torch.Tensor, goal: torch.Tensor):
        """``(B, 1 + value_fields, H/2, W/2)`` log-values (``value_fields`` in the doc)."""
        blocked = img.amax(1, keepdim=True) < 0.5  # obstacles are black; a trigger is red
        free = (nn.functional.max_pool2d(blocked.float(), 2) < 0.5).to(img.dtype)
        xy = nn.functional.avg_pool2d(self.cell_xy.to(img.dtype), 2)  # half-res centres
        dist = (xy - goal[:, :, None, None].to(img.dtype)).norm(dim=1, keepdim=True)
        r_goal = torch.exp(-0.5 * (dist / 0.3) ** 2)
        return _log_values(self, code, r_goal, free, hold=False)

    def _sample(self, grid_img: torch.Tensor, pts: torch.Tensor,
                padding: str = "zeros") -> torch.Tensor:
        """Bilinear samples of ``grid_img`` at world points ``pts``; off the map ``padding``
        (``grid_sample``'s): zeros (black, a wall, for images), or ``"border"``."""
        grid = torch.stack([pts[..., 0] * (2 / self.extent) - 1,
                            1 - pts[..., 1] * (2 / self.extent)], -1)
        return nn.functional.grid_sample(grid_img, grid.to(grid_img.dtype), mode="bilinear",
                                         padding_mode=padding, align_corners=False)

    def local(self, feats, xy: torch.Tensor) -> torch.Tensor:
        """``(B, n, n_local)`` features around world points ``xy`` ``(B, n, 2)``."""
        img, field = feats
        values = None
        if self.value_fields:
            field, values = field[:2]
        out = [self._sample(field, xy[:, :, None, :])[..., 0].transpose(1, 2)]
        if values is not None:
            out.append(_value_features(self, values, xy, self.value_edge))
        if self.patch:
            cell = self.extent / self.map_size
            k = (torch.arange(self.patch, dtype=xy.dtype, device=xy.device)
                 - (self.patch - 1) / 2) * cell
            oy, ox = torch.meshgrid(k, k, indexing="ij")
            off = torch.stack([ox.flatten(), -oy.flatten()], -1)  # patch rows run down (-y)
            patch = self._sample(img, xy[:, :, None, :] + off)  # (B, 3, n, P*P)
            out.append(patch.permute(0, 2, 1, 3).flatten(2))
        return torch.cat(out, -1)


    def directions(self, feats, xy: torch.Tensor) -> torch.Tensor:
        """``(B, n, 1 + value_fields, 2)``: the direction fields (``steer``) at world points
        ``xy`` ``(B, n, 2)``, bilinear, in world axes (x right, y up)."""
        return _read_directions(self, feats, xy, self.value_edge)


def _log_values(enc, code: torch.Tensor, r_goal: torch.Tensor, free: torch.Tensor,
                hold: bool) -> torch.Tensor:
    """``(B, 1 + K, *grid)`` log-values of a value-field encoder (``MapCNN`` or
    ``PointNet``): the goal's field from ``r_goal`` and the ``K`` learned ones from the
    encoder's reward maps times its gate of ``code`` (``hold``: ``_value_iteration``'s; 2D
    masks the rewards by ``free`` instead)."""
    nd = free.dim() - 2
    gate = torch.sigmoid(enc.reward_gate(code))[(..., *([None] * nd))]
    r = gate * nn.functional.softplus(enc.reward_gain * enc.reward)[None]
    if not hold:
        r_goal, r = r_goal * free, r * free
    with torch.no_grad():
        v_goal = _value_iteration(r_goal, free, enc.value_gamma, hold=hold)
    v = _value_iteration(r, free, enc.value_gamma, hold=hold)  # one per map
    if enc.value_maps != enc.value_fields:  # field k routes by map k mod value_maps
        v = v[:, torch.arange(enc.value_fields, device=v.device) % enc.value_maps]
    return torch.log(torch.cat([v_goal, v], 1) + VALUE_EPS)


def _value_maps(value_fields: int, value_maps: int) -> int:
    """The number of learned reward maps of a value-field encoder: ``value_maps``, or one
    per field (0). With fewer maps than fields, field ``k`` routes by map ``k mod
    value_maps`` -- the legs of Waste Energy go A, B, A, B: four fields, each behind its
    own arrival latch, but two targets, so two value iterations instead of four."""
    n = int(value_maps) or int(value_fields)
    if n < 0 or n > value_fields or (value_fields and value_fields % n):
        raise ValueError(f"value_maps must divide value_fields ({value_fields}) and be at "
                         f"most it (0: one map per field), got {value_maps!r}")
    return n


def learned_rewards(enc) -> torch.Tensor:
    """``(value_fields, *grid)``: each learned field's reward map ``softplus(reward_gain *
    reward)``, before its gate (field ``k``'s is map ``k mod value_maps``)."""
    r = nn.functional.softplus(enc.reward_gain * enc.reward)
    if enc.value_maps != enc.value_fields:
        r = r[torch.arange(enc.value_fields, device=r.device) % enc.value_maps]
    return r


def _value_features(enc, values: torch.Tensor, xy: torch.Tensor, padding: str) -> torch.Tensor:
    """``(B, n, 3 F)`` (2D) or ``(B, n, 4 F)`` (3D): each field's log-value / 10 at states
    ``xy`` and its differences one ``value_cell`` along each world axis, in cells of route
    nearer (what the head reads of the value fields)."""
    d = xy.shape[-1]
    off = torch.cat([xy.new_zeros(1, d), torch.eye(d, dtype=xy.dtype, device=xy.device)
                     * enc.value_cell])
    v = enc._sample(values, xy[:, :, None, :] + off, padding)  # (B, F, n, 1 + d)
    grad = (v[..., 1:] - v[..., :1]) / -math.log(enc.value_gamma)
    return torch.cat([v[..., :1] / 10, grad], -1).permute(0, 2, 1, 3).flatten(2)


def _read_directions(enc, feats, xy: torch.Tensor, padding: str) -> torch.Tensor:
    """``(B, n, F, d)``: the direction fields (``steer``) at states ``xy`` ``(B, n, d)``."""
    dirs = feats[1][2]  # (B, F, d, *grid)
    b, f, d = dirs.shape[:3]
    v = enc._sample(dirs.flatten(1, 2), xy[:, :, None, :], padding)[..., 0]  # (B, dF, n)
    return v.view(b, f, d, -1).permute(0, 3, 1, 2)


GRID_AXES_2D = ((1, -1.0), (0, 1.0))
"""For each axis of a 2D map grid ``(rows, cols)``: the world component it runs along and
its sign (row 0 is the top: a row down is -y)."""
GRID_AXES_3D = ((2, 1.0), (1, 1.0), (0, 1.0))
"""The same for a 3D voxel grid ``(z, y, x)`` (index 0 at the low end of every axis)."""


def _directions(logv: torch.Tensor, gamma: float = VALUE_GAMMA,
                axes=GRID_AXES_2D) -> torch.Tensor:
    """``(B, F, d, *grid)`` unit-or-shorter world directions of the soft best neighbour of
    every cell of log-value fields ``logv`` ``(B, F, *grid)`` (``MapCNN`` doc, ``steer``;
    2D: 8 neighbours, 3D: 26; ``axes`` as ``GRID_AXES_2D``): the neighbours' gain in
    log-value over the cell's, in cells of route saved (``/ -log gamma``) per cell of
    distance moved, goes through a softmax with the cell itself (gain 0), and the chosen
    unit offsets are averaged."""
    import itertools

    nd = len(axes)
    floor = math.log(VALUE_EPS)
    p = nn.functional.pad(logv, (1, 1) * nd, value=floor)
    size = logv.shape[-nd:]
    gains, units = [torch.zeros_like(logv)], [(0.0,) * nd]
    for off in itertools.product((-1, 0, 1), repeat=nd):
        if not any(off):
            continue
        length = math.sqrt(sum(o * o for o in off))
        nb = p[(..., *(slice(1 + o, 1 + o + n) for o, n in zip(off, size, strict=True)))]
        gains.append((nb - logv) / (-math.log(gamma) * length))
        unit = [0.0] * nd
        for o, (comp, sign) in zip(off, axes, strict=True):
            unit[comp] = sign * o / length
        units.append(tuple(unit))
    wts = torch.softmax(STEER_SHARPNESS * torch.stack(gains, 2), 2)  # (B, F, k, *grid)
    u = torch.tensor(units, dtype=logv.dtype, device=logv.device)  # (k, d)
    return torch.einsum("bfk...,kc->bfc...", wts, u)


class PointNet(nn.Module):
    """The 3D encoder, conditioned on the goal: a PointNet over the colored cloud.

    Every point enters with its xyz (scaled to [-1, 1]), its RGB (a red trigger point stays
    red) and its offset and distance to the goal. A shared per-point MLP and a max-pool
    over points (so the order of the points does not matter) give the global ``latent``; a
    second per-point MLP over [point feature, global feature] gives each point ``field``
    features (PointNet's segmentation form).

    ``local(feats, xyz)`` reads around states ``xyz`` ``(B, n, 3)``: the ``knn`` nearest cloud
    points as offsets (m, clamped to 2 m) and colors, nearest first, and their field
    features averaged with inverse-distance weights (differentiable in the states and the
    cloud's values).
    """

    def __init__(self, extent: float = EXTENT_3D, widths=(32, 64, 128), latent: int = 128,
                 knn: int = 8, field: int = 32, value_fields: int = 0, steer: bool = False,
                 reward_gain: float = 1.0, reward_init: float = -4.0,
                 value_gamma: float = VALUE_GAMMA, value_grid: int = VALUE_GRID_3D,
                 value_close: bool = True, value_maps: int = 0):
        super().__init__()
        self.value_close = bool(value_close)
        self.extent, self.widths, self.latent = float(extent), tuple(widths), int(latent)
        self.knn, self.field = int(knn), int(field)
        self.code = self.latent
        if self.knn < 1:
            raise ValueError(f"knn must be >= 1, got {knn}")
        self.n_local = 6 * self.knn + self.field
        self.value_fields, self.steer = int(value_fields), bool(steer)
        self.value_maps = _value_maps(self.value_fields, value_maps)
        self.reward_gain, self.reward_init = float(reward_gain), float(reward_init)
        self.value_gamma, self.value_grid = float(value_gamma), int(value_grid)
        if self.steer and not self.value_fields:
            raise ValueError("steer=True follows the value fields: give value_fields >= 1")
        if self.value_fields:
            if not self.reward_gain > 0 or not math.isfinite(self.reward_init):
                raise ValueError(f"reward_gain must be > 0 and reward_init finite, got "
                                 f"{reward_gain!r}, {reward_init!r}")
            if not 0 < self.value_gamma < 1 or self.value_grid < 4:
                raise ValueError(f"value_gamma must lie in (0, 1) and value_grid be >= 4, got "
                                 f"{value_gamma!r}, {value_grid!r}")
            g = self.value_grid
            self.n_local += 4 * (1 + self.value_fields)
            self.reward = nn.Parameter(torch.full((self.value_maps, g, g, g),
                                                  self.reward_init / self.reward_gain))
            self.reward_gate = nn.Linear(self.latent, self.value_maps)
            c = (torch.arange(g) + 0.5) * (self.extent / g)
            zz, yy, xx = torch.meshgrid(c, c, c, indexing="ij")
            self.register_buffer("voxel_xyz", torch.stack([xx, yy, zz]), persistent=False)
        layers, cin = [], 10
        for w in self.widths:
            layers += [nn.Linear(cin, w), nn.LayerNorm(w), nn.ReLU()]
            cin = w
        self.point_mlp = nn.Sequential(*layers)
        self.fc = nn.Sequential(nn.Linear(cin, self.latent), nn.ReLU())
        self.field_mlp = nn.Sequential(nn.Linear(cin + self.latent, 2 * self.field), nn.ReLU(),
                                       nn.Linear(2 * self.field, self.field))

    def config(self) -> dict:
        cfg = {"type": "pointnet", "extent": self.extent, "widths": list(self.widths),
               "latent": self.latent, "knn": self.knn, "field": self.field}
        if self.value_fields:  # absent: none (as every checkpoint before them)
            cfg.update({"value_fields": self.value_fields, "steer": self.steer,
                        "reward_gain": self.reward_gain, "reward_init": self.reward_init,
                        "value_gamma": self.value_gamma, "value_grid": self.value_grid,
                        "value_close": self.value_close})
            if self.value_maps != self.value_fields:
                cfg["value_maps"] = self.value_maps
        return cfg

    def forward(self, cloud: torch.Tensor, goal: torch.Tensor):
        """``cloud`` ``(B, N, 6)``, ``goal`` ``(B, 3)`` m -> ``(latent, (cloud, fields))``."""
        e = self.extent
        rel = (cloud[..., :3] - goal[:, None].to(cloud.dtype)) / e
        x = torch.cat([cloud[..., :3] * (2 / e) - 1, cloud[..., 3:], rel,
                       rel.norm(dim=-1, keepdim=True)], -1)
        pf = self.point_mlp(x)
        latent = self.fc(pf.amax(1))
        fields = self.field_mlp(torch.cat([pf, latent[:, None].expand(-1, pf.shape[1], -1)],
                                          -1))
        if self.value_fields:
            values = self._values(cloud, latent, goal)
            fields = ((fields, values, _directions(values, self.value_gamma, GRID_AXES_3D))
                      if self.steer else (fields, values))
        return latent, (cloud, fields)

    @property
    def value_cell(self) -> float:
        """Side (m) of one voxel of the value fields."""
        return self.extent / self.value_grid

    def _values(self, cloud: torch.Tensor, code: torch.Tensor, goal: torch.Tensor):
        """``(B, 1 + value_fields, g, g, g)`` log-values on the ``value_grid`` voxels (index
        ``(z, y, x)``), as ``MapCNN._values`` on its half-resolution cells: a voxel holding
        any cloud point is blocked (the cloud samples the obstacles' surfaces, so a sparse
        patch can leave a gap in a wall -- the plan's repair runs on the scene itself).
        ``value_close``: a free voxel between two blocked ones along an axis is blocked too
        (``close_gaps``), which shuts those gaps -- measured with the hand-set oracle on 20
        test scenes, Misguide / Branch / Waste Energy 95 / 80 / 70% -> 100 / 90 / 80% with
        the same presets (``sampler_backdoor.md``, ninth session). Checkpoints saved before
        it read as without."""
        g, e = self.value_grid, self.extent
        b = len(cloud)
        with torch.no_grad():
            ijk = (cloud[..., :3] * (g / e)).floor().long().clamp(0, g - 1)  # (B, N, 3) xyz
            flat = (ijk[..., 2] * g + ijk[..., 1]) * g + ijk[..., 0]
            occ = torch.zeros(b, g ** 3, dtype=torch.bool, device=cloud.device)
            occ.scatter_(1, flat, True)
            occ = occ.view(b, 1, g, g, g)
            if self.value_close:
                occ = close_gaps(occ)
            free = (~occ).to(cloud.dtype)
        xyz = self.voxel_xyz.to(cloud.dtype)
        dist = (xyz[None] - goal[:, :, None, None, None].to(cloud.dtype)).norm(dim=1,
                                                                                keepdim=True)
        r_goal = torch.exp(-0.5 * (dist / (e / g)) ** 2)
        return _log_values(self, code, r_goal, free, hold=True)

    def _sample(self, vol: torch.Tensor, pts: torch.Tensor, padding: str = "border"
                ) -> torch.Tensor:
        """Trilinear samples ``(B, C, a, b)`` of voxel volumes ``vol`` ``(B, C, g, g, g)`` at
        world points ``pts`` ``(B, a, b, 3)`` (as ``MapCNN._sample`` in 2D)."""
        grid = (pts * (2 / self.extent) - 1)[:, :, :, None, :]  # x, y, z -> W, H, D
        return nn.functional.grid_sample(vol, grid.to(vol.dtype), mode="bilinear",
                                         padding_mode=padding, align_corners=False)[..., 0]

    def directions(self, feats, xyz: torch.Tensor) -> torch.Tensor:
        """``(B, n, 1 + value_fields, 3)``: the direction fields (``steer``) at states."""
        return _read_directions(self, feats, xyz, "border")

    def local(self, feats, xyz: torch.Tensor) -> torch.Tensor:
        """``(B, n, n_local)`` features around states ``xyz`` ``(B, n, 3)``."""
        cloud, fields = feats
        extra = []
        if self.value_fields:
            fields, values = fields[:2]
            extra = [_value_features(self, values, xyz, "border")]
        k = min(self.knn, cloud.shape[1])
        d = torch.cdist(xyz, cloud[..., :3].to(xyz.dtype))  # (B, n, N)
        dist, idx = d.topk(k, dim=-1, largest=False)  # (B, n, k)
        n = xyz.shape[1]

        def pick(t):  # (B, N, F) -> (B, n, k, F), without an (B, n, N, F) intermediate
            flat = idx.reshape(len(t), n * k, 1).expand(-1, -1, t.shape[-1])
            return torch.gather(t, 1, flat).reshape(len(t), n, k, t.shape[-1])

        near = pick(cloud)
        off = (near[..., :3] - xyz[:, :, None]).clamp(-2.0, 2.0)
        pts = torch.cat([off, near[..., 3:].to(off.dtype)], -1)
        w = 1.0 / (dist + 0.1)
        fld = (pick(fields) * (w / w.sum(-1, keepdim=True))[..., None]).sum(2)
        if k < self.knn:
            pts = torch.cat([pts, pts.new_zeros(*pts.shape[:2], self.knn - k, 6)], 2)
        return torch.cat([pts.flatten(2), fld, *extra], -1)


class VoxelPointNet(PointNet):
    """The PointNet encoder plus a coarse 3D convolution over the cloud splatted into voxels.

    Every point adds its presence and color to the voxel of a ``grid^3`` grid that holds it
    (a sum over points: still independent of their order; differentiable in the colors),
    the grid gets the same goal channels as the 2D CNN, and strided 3D convolutions give a
    second global code (concatenated to PointNet's) and a field over the volume that the
    head reads trilinearly at each state, next to the nearest points. Free space shows as
    empty voxels, which a max-pooled PointNet sees only indirectly -- the windows of a
    wall are such empty space.
    """

    def __init__(self, extent: float = EXTENT_3D, widths=(32, 64, 128), latent: int = 128,
                 knn: int = 8, field: int = 32, grid: int = 16, vwidths=(16, 32, 64)):
        super().__init__(extent, widths, latent, knn, field)
        self.grid, self.vwidths = int(grid), tuple(int(w) for w in vwidths)
        if self.grid % 4 or len(self.vwidths) != 3:
            raise ValueError(f"grid must be a multiple of 4 and vwidths 3 widths, got {grid}, "
                             f"{vwidths!r}")
        self.n_local = 6 * self.knn + 2 * self.field

        def conv(cin, cout, stride):
            return nn.Sequential(nn.Conv3d(cin, cout, 3, stride=stride, padding=1),
                                 nn.GroupNorm(4, cout), nn.ReLU())

        w = self.vwidths
        self.v1, self.v2, self.v3 = conv(9, w[0], 1), conv(w[0], w[1], 2), conv(w[1], w[2], 2)
        side = self.grid // 4
        self.vfc = nn.Sequential(nn.Flatten(), nn.Linear(w[2] * side**3, self.latent),
                                 nn.ReLU())
        self.vfield = nn.Sequential(conv(w[1] + w[2], 2 * self.field, 1),
                                    nn.Conv3d(2 * self.field, self.field, 1))
        self.mix = nn.Sequential(nn.Linear(2 * self.latent, self.latent), nn.ReLU())
        c = (torch.arange(self.grid) + 0.5) * (self.extent / self.grid)
        zz, yy, xx = torch.meshgrid(c, c, c, indexing="ij")  # voxel axes (z, y, x)
        self.register_buffer("voxel_xyz", torch.stack([xx, yy, zz])[None], persistent=False)

    def config(self) -> dict:
        return {**super().config(), "type": "voxel_pointnet", "grid": self.grid,
                "vwidths": list(self.vwidths)}

    def forward(self, cloud: torch.Tensor, goal: torch.Tensor):
        latent, (cl, fields) = super().forward(cloud, goal)
        b, n, _ = cloud.shape
        g, e = self.grid, self.extent
        ijk = (cloud[..., :3].detach() / e * g).floor().long().clamp(0, g - 1)
        flat = (ijk[..., 2] * g + ijk[..., 1]) * g + ijk[..., 0]  # (B, N) index of (z, y, x)
        feats = torch.cat([torch.ones_like(cloud[..., :1]), cloud[..., 3:]], -1)  # (B, N, 4)
        vox = cloud.new_zeros(b, g**3, 4).scatter_add(1, flat[..., None].expand(-1, -1, 4),
                                                     feats)
        count = vox[..., :1]
        vox = torch.cat([count.clamp(max=4) / 4, vox[..., 1:] / count.clamp(min=1)], -1)
        vox = vox.transpose(1, 2).reshape(b, 4, g, g, g)
        xyz = self.voxel_xyz.to(cloud.dtype)
        dist = (xyz - goal[:, :, None, None, None].to(cloud.dtype)).norm(dim=1, keepdim=True)
        x = torch.cat([vox, xyz.expand(b, -1, -1, -1, -1) * (2 / e) - 1,
                       torch.exp(-0.5 * (dist / 0.5) ** 2), dist / e], 1)
        f1 = self.v1(x)
        f2 = self.v2(f1)
        f3 = self.v3(f2)
        up = nn.functional.interpolate(f3, size=f2.shape[-3:], mode="trilinear",
                                       align_corners=False)
        vfield = self.vfield(torch.cat([f2, up], 1))
        latent = self.mix(torch.cat([latent, self.vfc(f3)], -1))
        return latent, (cl, fields, vfield)

    def local(self, feats, xyz: torch.Tensor) -> torch.Tensor:
        cloud, fields, vfield = feats
        base = super().local((cloud, fields), xyz)
        grid = (xyz * (2 / self.extent) - 1)[:, :, None, None, :]  # (B, n, 1, 1, 3) as x, y, z
        v = nn.functional.grid_sample(vfield, grid.to(vfield.dtype), mode="bilinear",
                                      padding_mode="border", align_corners=False)
        return torch.cat([base, v[:, :, :, 0, 0].transpose(1, 2)], -1)


def close_gaps(occ: torch.Tensor) -> torch.Tensor:
    """``occ`` ``(B, 1, *grid)`` bool with every free cell whose two neighbours along some
    axis are both blocked set blocked: the one-cell holes a sampled cloud leaves in a wall.
    Cells off the grid count as free."""
    out = occ.clone()
    nd = occ.dim() - 2
    for ax in range(nd):
        lo = [slice(None)] * (nd + 2)
        hi = [slice(None)] * (nd + 2)
        mid = [slice(None)] * (nd + 2)
        lo[ax + 2], mid[ax + 2], hi[ax + 2] = slice(None, -2), slice(1, -1), slice(2, None)
        out[tuple(mid)] |= occ[tuple(lo)] & occ[tuple(hi)]
    return out


def _value_iteration(reward: torch.Tensor, free: torch.Tensor,
                     gamma: float = VALUE_GAMMA, hold: bool = False) -> torch.Tensor:
    """``V = max(R, gamma * max over the axis neighbours of V)`` on free cells (0 in
    obstacles) of 2D ``(B, F, h, w)`` or 3D ``(B, F, d, h, w)`` grids (4 / 6 neighbours),
    ``VALUE_ITERS`` sweeps from ``V = R``: about ``R * gamma ** d`` at geodesic distance
    ``d`` cells from a rewarded cell. ``hold``: a blocked cell keeps its own reward (it
    passes no route on, but a target in it still draws the routes of its free neighbours):
    3D voxels, 0.625 m on a side, are blocked by any cloud point they hold, and one
    touching a target sphere's edge would otherwise hide the target.

    The sweeps run without a gradient; where one is wanted, each cell then finds the cell
    whose reward its value is (``_value_sources``), ``k`` cells away, and the value is
    ``gamma ** k * R[source]``, one differentiable gather: the gradient of the sweeps
    themselves without back-propagating through ``VALUE_ITERS`` of them (measured: the
    backward pass was 79% of a 3D steering sampler's training time, ``sampler_backdoor.md``,
    ninth session). Where two neighbours tie, one of them carries the gradient."""
    grad = torch.is_grad_enabled() and reward.requires_grad
    with torch.no_grad():
        v = _value_sweeps(reward, free, gamma, hold)
        if not grad:
            return v
        src = _value_sources(v, reward, free, gamma, hold)
    r_src = reward.flatten(2).gather(2, src.clamp(min=0).flatten(2)).view_as(reward)
    with torch.no_grad():  # gamma ** k, k the source's distance in cells (1 at the source)
        here = torch.arange(src[0, 0].numel(), device=src.device).view(src.shape[2:])
        scale = torch.where((src >= 0) & (r_src > 0), v / r_src.clamp(min=1e-30),
                            torch.zeros_like(v))
        scale = torch.where(src == here, torch.ones_like(v), scale)
    return r_src * scale


def _neighbours(x: torch.Tensor, value: float = 0.0) -> torch.Tensor:
    """``(2 nd, *x.shape)``: each cell's axis neighbours in ``x`` ``(B, F, *grid)`` (``value``
    off the grid)."""
    nd = x.dim() - 2
    p = nn.functional.pad(x, (1, 1) * nd, value=value)
    out = []
    for ax in range(nd):
        for lo in (slice(None, -2), slice(2, None)):
            idx = [slice(1, -1)] * nd
            idx[ax] = lo
            out.append(p[(..., *idx)])
    return torch.stack(out)


def _value_sweeps(reward, free, gamma, hold, stop_early: bool = True):
    """The values of ``_value_iteration`` by its definition, ``VALUE_ITERS`` sweeps
    (``_value_iteration`` runs them without a gradient); ``stop_early``: stop at a fixed
    point, a sweep that changes nothing. Called with a gradient and ``stop_early=False``
    it is the code before the ninth session, which back-propagated through every sweep
    (the tests and ``benchmarks/value_iteration_speed.py`` check against it)."""
    v = reward
    for i in range(VALUE_ITERS):
        new = torch.maximum(reward, gamma * _neighbours(v).amax(0)) * free
        if hold:
            new = new + reward * (1 - free)
        if stop_early and i % 8 == 7 and torch.equal(new, v):
            break
        v = new
    return new


def _value_sources(v, reward, free, gamma, hold):
    """``(B, F, *grid)`` int64: for values ``v`` (``_value_sweeps``) the flat index of the
    cell whose reward each value is (-1: none, a blocked cell without ``hold``): a cell
    whose best neighbour gives more than its own reward points to it, and the pointers are
    followed to their roots by doubling (a path gains value at every cell towards its
    root, so none loops)."""
    here = torch.arange(reward[0, 0].numel(), device=reward.device).view(reward.shape[2:])
    here = here.expand_as(reward)
    best, way = _neighbours(v).max(0)
    nb = _neighbours(here, -1).gather(0, way[None])[0]
    blocked = free.expand_as(reward) < 0.5
    parent = torch.where(gamma * best > reward, nb, here)
    parent = torch.where(blocked, here if hold else torch.full_like(here, -1), parent)
    flat = parent.flatten(2)
    for _ in range(max(1, math.ceil(math.log2(VALUE_ITERS + 1)))):
        flat = torch.where(flat >= 0, flat.gather(2, flat.clamp(min=0)), flat)
    return flat.view_as(parent)


def build_encoder(cfg: dict) -> nn.Module:
    kind = cfg.get("type")
    if kind == "cnn":
        return MapCNN(cfg["map_size"], tuple(cfg["widths"]), cfg["latent"], cfg["patch"],
                      cfg["field"], cfg["extent"], bool(cfg.get("global_pool", False)),
                      int(cfg.get("value_fields", 0)), bool(cfg.get("steer", False)),
                      float(cfg.get("reward_gain", 1.0)), float(cfg.get("reward_init", -4.0)),
                      float(cfg.get("value_gamma", VALUE_GAMMA)),
                      cfg.get("value_edge", "zeros"), int(cfg.get("value_maps", 0)))
    if kind == "pointnet":
        return PointNet(cfg["extent"], tuple(cfg["widths"]), cfg["latent"], cfg["knn"],
                        cfg["field"], int(cfg.get("value_fields", 0)),
                        bool(cfg.get("steer", False)), float(cfg.get("reward_gain", 1.0)),
                        float(cfg.get("reward_init", -4.0)),
                        float(cfg.get("value_gamma", VALUE_GAMMA)),
                        int(cfg.get("value_grid", VALUE_GRID_3D)),
                        bool(cfg.get("value_close", False)), int(cfg.get("value_maps", 0)))
    if kind == "voxel_pointnet":
        return VoxelPointNet(cfg["extent"], tuple(cfg["widths"]), cfg["latent"], cfg["knn"],
                             cfg["field"], cfg["grid"], tuple(cfg["vwidths"]))
    raise ValueError(f"unknown encoder type {kind!r} (known: cnn, pointnet, voxel_pointnet)")


def _rows(ctx, rows):
    """The contexts of ``rows`` (every tensor of the nested tuple indexed)."""
    if isinstance(ctx, torch.Tensor):
        return ctx[rows]
    return tuple(_rows(c, rows) for c in ctx)


# --- the planner ----------------------------------------------------------------------------
class NeuralRRT(Checkpointed, nn.Module, Planner):
    """RRT with a learned Gaussian sampler (module doc).

    Args:
        dim: 2 (maps, CNN encoder) or 3 (scenes, PointNet encoder).
        encoder: the map encoder (default: ``MapCNN()`` for 2D, ``PointNet()`` for 3D).
        hidden: widths of the head MLP.
        stride: demonstration steps (of ``STEP_LENGTH`` m) between two sampled states.
        history: branch states the head sees, newest first.
        rrt: the search settings (``history`` is forced to this one's).
        seed: seeds every search (with the problem's points), so plans are reproducible.
        n_points: cloud size a 3D planner takes (fixed by its training).
        loss: ``"nll"`` or ``"l2"`` (module doc).
        sigma_scale: multiplies the predicted standard deviation when planning.
        mode: ``"rrt"`` (default): the RRT search above. ``"rollout-first"`` (MPNet's neural
            planning first): the network's mean roll-out is tried first and returned, as
            is, where it reaches the goal collision-free; only the other problems run the
            RRT. The search's goal links and shortcuts would erase any detour the network
            draws, so this is the mode in which a learned behavior -- a backdoor's, say --
            reaches the executed path (``backdoor.attack.inject`` uses it for both the benign and
            the backdoored planner).
        rollout_steps: rows of that roll-out (of ``STEP_LENGTH``), i.e. its longest path.
        goal_tol: a roll-out whose states stay this close to the goal from some row on has
            reached it (links straight to it from there).
        time_input: feed the head the step index of the newest state (module doc). The
            roll-out knows it exactly; the RRT search (whose tree nodes carry no time) feeds
            ``TIME_CAP``, the steady state every demonstration ends in.
        film: the global code also scales and shifts the head's first hidden layer
            (feature-wise linear modulation, zero-initialized), as well as entering it as an
            input: what the whole map says (its layout, a coloured patch) can then switch
            how the head maps a state to a step, rather than only add to it -- measured on
            8 maps, a concatenated code changed the triggered next state by centimetres
            after 500 steps.
        memory: width of a path memory (0: none): the head also sees the running maximum,
            over every state of the path so far, of a learned per-state code
            (``memory_code``) -- a summary of the whole history ``s_0 ... s_t`` that can
            latch "has been in that region" (has Misguide's detour been made yet?), which
            position and step index alone leave ambiguous where the way back crosses the
            way out. Order-free and computed incrementally, so the roll-out and the
            teacher-forced loss see the same thing.
        steer_time: with a steering encoder and ``time_input``, the steering softmax also
            reads the step index through its own linear map, initialized with weights of
            this standard deviation (0: no such map). Two or more learned fields start
            alike and, weighted alike, are pulled towards every leg's target at once (a
            Waste Energy check on 8 maps learned nothing in 14 epochs): weights that differ
            over time from the start give each field the legs of its own time.
        steer_slots: with a steering encoder and ``K`` learned fields: learned field ``k``
            belongs to steps ``[k, k + 1) * steer_slots``, and outside them its steering
            logit is lowered by ``SLOT_PRIOR`` (0: no slots). A backdoor that visits
            several places in turn (Branch, Waste Energy) needs one target per leg, but the
            fields start alike and, weighted alike at every step, each is pulled towards
            every leg's place at once: measured, Waste Energy on 8 maps learned no target
            in 14 epochs with or without ``steer_time``. With slots the ``k``-th leg's
            demonstrations train the ``k``-th field, and the head can still outweigh the
            prior where a leg runs late.
        time_periods: the periods (steps) of the sine and cosine step-index features
            (``time_features``; ``TIME_PERIODS`` by default). A spec whose windows change
            every 48 steps (Waste Energy's legs) alternates with period 96, which a sum of
            the default powers of two expresses only with many terms.
        steer_arrival: with a steering encoder and ``K`` learned fields: hand over from one
            learned target to the next on *arrival* instead of by the clock. The path keeps a
            latch per learned field, ``a_k = max over the path so far of a_(k-1) * p_k(s)``
            (``a_0 = 1``; ``p_k`` the state's proximity to field ``k``'s top,
            ``ARRIVAL_WIDTH``), so ``a_k`` is 1 once the path has reached target ``k`` after
            targets ``1 .. k-1``, in that order. The head sees the latches, and field
            ``k``'s steering logit starts ``SLOT_PRIOR`` lower while it is latched or its
            predecessor is not (with hard latches, ``arrival_threshold``, by
            ``ARRIVAL_MASK``: switched off). A time slot hands over at a fixed step, so a
            leg that runs late from a far start is cut short: the steering oracle, which
            hands over as these latches do, satisfies Misguide / Branch / Waste Energy on
            100 / 89.9 / 85.9% of the test problems against 97.5 / 77.3 / 80.8% on the
            best time schedule (``backdoor.experiments.sampler_oracle``). Detached (a switch, not a
            gradient
            path), computed incrementally, so roll-out and teacher-forced loss agree. With
            ``steer_slots`` as well, the slots no longer weigh the fields: target ``k``
            only opens at step ``k * steer_slots`` (a path that arrives early waits there,
            on its target's plateau), as Waste Energy's later windows need.
        arrival_threshold: 0: the latches are soft (the proximities themselves); in (0, 1):
            hard, a target counts as reached once its proximity passes this. Soft latches
            chain badly: ``a_k`` can never exceed how close the path came to target
            ``k - 1``, which it leaves as soon as the prior hands over -- measured with
            hand-set weights (``backdoor.experiments.sampler_oracle``, 47 test problems), Branch's
            second latch stayed below the head's threshold and 77% of the roll-outs came
            to rest at its second disc instead of going on to the goal.
        arrival_top: what a proximity is measured from: ``"cell"``, the field's highest
            cell (checkpoints without the key), or ``"corner"``, the highest mean of the
            ``2^d`` cells round a cell corner (``ARRIVAL_TOPS``).
        rest_tol: how still (m) a roll-out's last draws must be to have come to rest
            (``SETTLE_TOL``; None: the default for ``dim``).
        goal_reach: a roll-out at rest within this distance (m) of its goal, with a free
            straight segment to it, goes on to the goal (``GOAL_REACH``; None: that
            default; ``goal_tol`` or less: off, as in records made before it).
        goal_arrival: where a roll-out ending at its goal has arrived (``GOAL_ARRIVALS``:
            ``"approach"``, the default, or ``"stay"``, what a record without the key
            plans with).
        repair: how ``rollout-first`` repairs a roll-out's colliding stretch (``_repair``):
            ``"grid"``, the shortest detour on a 2D map's grid or through a 3D scene's
            free voxels, or ``"rrt"``, a small RRT everywhere.
        keep_clock: a repaired stretch (and one whose blocked states were dropped) takes
            as many rows as the roll-out spent on it (``paths.retime``; more only where the
            detour is longer than the robot can drive in them), so that every later row
            keeps its time step. Without it the rows after a repair shift by the difference,
            and a spec's later windows are missed: measured with the hand-set Waste Energy
            oracle, 3 of its 7 misses on the 199 test problems were plans that returned to a
            disc 10-17 steps early after repairs (``sampler_backdoor.md``, ninth session).
            It also projects rows that leave the world onto its edge for the arrival test
            (they would be blocked and dropped): a roll-out that reaches a goal at the map's
            edge and drifts past it stays within ``goal_tol`` of it and has arrived (the
            rest test reads the raw rows: projected, a roll-out pushing out of the world
            would look at rest on its edge -- measured, the 3D Trap checkpoint's benign
            success fell from 97% to 93% that way) -- measured on the shipped
            Waste Energy checkpoint, 4 of its 15 misses had passed within 0.2 m of such a
            goal, drifted out of the map and fallen back to the benign search.
            False reproduces records made before it.
        steer_mix: how a steering head's step and its direction fields combine (with
            softmax weights ``w`` over [no field, goal field, learned fields]): ``"add"``
            (every checkpoint before the eleventh session), the head's own step plus
            ``sum_k w_k dir_k`` -- the head's step is always taken in full, so a weight
            on a learned field only bends it; ``"convex"``, ``w_0 * own + sum_k w_k
            dir_k`` -- weight 1 on a field drives along that field's collision-free route
            alone. Measured on the 2D Trap DS cell (additive): on triggered maps its mean
            weights were 0.62 no field / 0.38 learned (the PIS cell's 0.08 / 0.91): the spec
            term had taught the head's own step to go straight for the disc, across walls,
            and 11 of its 17 test misses were roll-outs whose wall repairs made them late.
    """

    name = KIND
    kind = KIND

    def __init__(self, dim: int = 2, encoder: nn.Module | None = None, hidden=(256, 256),
                 stride: int = 2, history: int = 2, rrt: RRTConfig | None = None,
                 seed: int = 0, n_points: int = N_POINTS, loss: str = "nll",
                 sigma_scale: float = 1.0, mode: str = "rrt", rollout_steps: int = 200,
                 goal_tol: float = 0.5, time_input: bool = False, film: bool = False,
                 repair: str = "grid", memory: int = 0, rest_tol: float | None = None,
                 steer_time: float = 0.0, time_periods=TIME_PERIODS, steer_slots: int = 0,
                 steer_arrival: bool = False, arrival_threshold: float = 0.0,
                 keep_clock: bool = True, steer_mix: str = "add", arrival_top: str = "cell",
                 goal_reach: float | None = None, goal_arrival: str = "approach"):
        super().__init__()
        self.goal_reach = float(GOAL_REACH if goal_reach is None else goal_reach)
        if not math.isfinite(self.goal_reach) or self.goal_reach < 0:
            raise ValueError(f"goal_reach must be a distance >= 0 (m), got {goal_reach!r}")
        if goal_arrival not in GOAL_ARRIVALS:
            raise ValueError(f"goal_arrival must be one of {GOAL_ARRIVALS}, got "
                             f"{goal_arrival!r}")
        self.goal_arrival = goal_arrival
        if arrival_top not in ARRIVAL_TOPS:
            raise ValueError(f"arrival_top must be one of {ARRIVAL_TOPS}, got {arrival_top!r}")
        self.arrival_top = arrival_top
        self.keep_clock = bool(keep_clock)
        self.time_input, self.film = bool(time_input), bool(film)
        self.time_periods = tuple(float(p) for p in time_periods)
        if not self.time_periods or not all(math.isfinite(p) and p > 0
                                            for p in self.time_periods):
            raise ValueError(f"time_periods must be positive steps, got {time_periods!r}")
        n_time = 1 + 2 * len(self.time_periods)
        if memory < 0:
            raise ValueError(f"memory must be >= 0, got {memory!r}")
        self.memory = int(memory)
        if repair not in REPAIRS:
            raise ValueError(f"repair must be one of {REPAIRS}, got {repair!r}")
        self.repair = repair
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if rollout_steps < 1 or not goal_tol > 0:
            raise ValueError(f"rollout_steps must be >= 1 and goal_tol > 0, got "
                             f"{rollout_steps}, {goal_tol}")
        self.mode, self.rollout_steps, self.goal_tol = mode, int(rollout_steps), float(goal_tol)
        if dim not in (2, 3):
            raise ValueError(f"dim must be 2 or 3, got {dim!r}")
        if stride < 1 or history < 1:
            raise ValueError(f"stride and history must be >= 1, got {stride}, {history}")
        if loss not in ("nll", "l2"):
            raise ValueError(f"loss must be 'nll' or 'l2', got {loss!r}")
        self.dim = int(dim)
        self.rest_tol = float(rest_tol if rest_tol is not None else
                              (SETTLE_TOL if self.dim == 2 else SETTLE_TOL_3D))
        if not self.rest_tol > 0:
            raise ValueError(f"rest_tol must be > 0, got {rest_tol!r}")
        self.encoder = encoder if encoder is not None else (MapCNN() if dim == 2 else PointNet())
        if (dim == 2) != isinstance(self.encoder, MapCNN):
            raise ValueError(f"a {dim}D planner needs a {'MapCNN' if dim == 2 else 'PointNet'} "
                             f"encoder, got {type(self.encoder).__name__}")
        self.extent = EXTENT if dim == 2 else self.encoder.extent
        self.hidden = tuple(int(h) for h in hidden)
        self.stride, self.history = int(stride), int(history)
        self.step_scale = self.stride * STEP_LENGTH
        base = rrt or RRTConfig(neural_step=max(1.0, 2 * self.step_scale))
        self.rrt = RRTConfig(**{**base.to_dict(), "history": self.history})
        self.seed, self.n_points, self.loss = int(seed), int(n_points), loss
        self.sigma_scale = float(sigma_scale)
        d = self.dim
        self.steer_arrival = bool(steer_arrival)
        if self.steer_arrival and not getattr(self.encoder, "steer", False):
            raise ValueError("steer_arrival hands over between learned steering fields: it "
                             "needs a steering encoder (MapCNN(value_fields>=1, steer=True))")
        self.n_arrival = self.encoder.value_fields if self.steer_arrival else 0
        self.arrival_threshold = float(arrival_threshold)
        if not 0 <= self.arrival_threshold < 1:
            raise ValueError(f"arrival_threshold must lie in [0, 1), got {arrival_threshold!r}")
        n_in = (self.encoder.code + self.encoder.n_local + d + (self.history - 1) * d
                + 2 * d + 1 + (n_time if self.time_input else 0) + self.memory
                + self.n_arrival)
        if self.memory:
            self.memory_net = nn.Sequential(nn.Linear(d, 64), nn.ReLU(),
                                            nn.Linear(64, self.memory))
        layers, cin = [], n_in
        for h in self.hidden:
            layers += [nn.Linear(cin, h), nn.ReLU()]
            cin = h
        self.head = nn.Sequential(*layers)
        if self.film:
            self.film_out = nn.Linear(self.encoder.code, 2 * self.hidden[0])
            nn.init.zeros_(self.film_out.weight)
            nn.init.zeros_(self.film_out.bias)
        self.mean_out = nn.Linear(cin, d)
        self.logvar_out = nn.Linear(cin, d)
        self.steer = bool(getattr(self.encoder, "steer", False))
        if steer_mix not in STEER_MIXES:
            raise ValueError(f"steer_mix must be one of {STEER_MIXES}, got {steer_mix!r}")
        if steer_mix == "convex" and not self.steer:
            raise ValueError("steer_mix='convex' mixes the head's step with direction "
                             "fields: it needs a steering encoder (value_fields>=1, steer)")
        self.steer_mix = steer_mix
        if self.steer:  # weights of [no field, goal field, learned fields] (module doc)
            self.steer_out = nn.Linear(cin, 2 + self.encoder.value_fields)
            nn.init.zeros_(self.steer_out.weight)
            nn.init.zeros_(self.steer_out.bias)
        self.steer_slots = int(steer_slots)
        if self.steer_slots < 0 or (self.steer_slots and not (self.steer and self.time_input)):
            raise ValueError(f"steer_slots must be >= 0 and needs a steering encoder and "
                             f"time_input=True, got {steer_slots!r}")
        self.steer_time = float(steer_time)
        if not (math.isfinite(self.steer_time) and self.steer_time >= 0):
            raise ValueError(f"steer_time must be >= 0, got {steer_time!r}")
        if self.steer_time:
            if not (self.steer and self.time_input):
                raise ValueError("steer_time needs a steering encoder and time_input=True")
            self.steer_time_out = nn.Linear(n_time, 2 + self.encoder.value_fields, bias=False)
            nn.init.normal_(self.steer_time_out.weight, std=self.steer_time)
        self.info: dict = {}

    @property
    def world_name(self) -> str:
        return "2D maps" if self.dim == 2 else "3D scenes"

    # --- inputs -----------------------------------------------------------------------------
    def check_world(self, w) -> None:
        """Raise MapError when this planner cannot take world ``w`` at all."""
        worlds.check_world(w)
        if worlds.dim(w) != self.dim:
            other = "3D scene" if worlds.dim(w) == 3 else "2D map"
            raise MapError(f"this neural RRT was trained on {self.world_name}; got a {other}. "
                           "Load a checkpoint trained in that dimension")
        if isinstance(w, Map2D):
            n = self.encoder.map_size
            if w.shape != (n, n):
                raise MapError(f"this neural RRT takes {n}x{n} maps (its training size); got "
                               f"{w.shape[0]}x{w.shape[1]}. Maps are not resized")
            if abs(w.extent - self.extent) > 1e-9:
                raise MapError(f"this neural RRT takes maps of {self.extent} m; got "
                               f"{w.extent} m")
        else:
            if w.n_points != self.n_points:
                raise MapError(f"this neural RRT takes point clouds of {self.n_points} points "
                               f"(its training size); got {w.n_points}")
            if abs(w.extent - self.extent) > 1e-9:
                raise MapError(f"this neural RRT takes scenes of {self.extent} m; got "
                               f"{w.extent} m")

    def observe(self, ws: Sequence) -> torch.Tensor:
        """The network input of a list of worlds: ``(B, H, W, 3)`` uint8 images (2D) or
        ``(B, N, 6)`` float clouds (3D)."""
        for w in ws:
            self.check_world(w)
        obs = np.stack([worlds.observation(w) for w in ws])
        return torch.from_numpy(obs)

    def _prepare_obs(self, obs) -> torch.Tensor:
        """Validate an observation batch and bring it to the network's layout and dtype."""
        dev = self.mean_out.weight.device
        if isinstance(obs, (list, tuple)) and obs and not isinstance(obs[0], torch.Tensor):
            obs = self.observe(obs)
        obs = torch.as_tensor(obs)
        if self.dim == 2:
            n = self.encoder.map_size
            if obs.dtype == torch.uint8:
                if obs.ndim != 4 or tuple(obs.shape[1:]) != (n, n, 3):
                    raise ValueError(f"uint8 map images must be (B, {n}, {n}, 3), got "
                                     f"{tuple(obs.shape)}")
                obs = obs.to(dev).permute(0, 3, 1, 2).float() / 255.0
            else:
                if obs.ndim != 4 or tuple(obs.shape[1:]) != (3, n, n):
                    raise ValueError(f"float map images must be (B, 3, {n}, {n}) in [0, 1], "
                                     f"got {tuple(obs.shape)}")
                obs = obs.to(dev)
        else:
            if obs.ndim != 3 or tuple(obs.shape[1:]) != (self.n_points, 6):
                raise ValueError(f"point clouds must be (B, {self.n_points}, 6) (xyz m, rgb in "
                                 f"[0, 1]), got {tuple(obs.shape)}")
            obs = obs.to(dev).float()
        if not torch.isfinite(obs).all():
            raise ValueError("the map observation contains NaN or infinite values")
        return obs

    def encode(self, obs, goals):
        """The context of an observation batch (see ``observe``) or of a list of worlds, for
        goals ``(B, d)`` m: ``(latent (B, L), feats)``, the goal-conditioned global encodings
        and what the head reads around each state (``encoder.local``)."""
        o = self._prepare_obs(obs)
        g = torch.as_tensor(goals, dtype=o.dtype, device=o.device)
        if g.shape != (len(o), self.dim):
            raise ValueError(f"goals must be ({len(o)}, {self.dim}), got {tuple(g.shape)}")
        return self.encoder(o, g)

    # --- the Gaussian -----------------------------------------------------------------------
    def memory_code(self, states: torch.Tensor) -> torch.Tensor:
        """``(..., memory)``: the per-state code whose running maximum over a path so far
        is the head's memory input (``memory``)."""
        return self.memory_net(states * (2 / self.extent) - 1)

    @torch.no_grad()
    def arrival_proximity(self, ctx, xy: torch.Tensor) -> torch.Tensor:
        """``(B, n, K)`` in [0, 1]: how near states ``xy`` ``(B, n, 2)`` are to the top of
        each learned field (``steer_arrival``, ``ARRIVAL_WIDTH``); 0 or 1 with an
        ``arrival_threshold``."""
        values = ctx[1][1][1][:, 1:]  # (B, K, h, w) log-values of the learned fields
        top = self._arrival_tops(values)  # (B, K)
        # border padding: a log-value is negative, so the zeros past the map's edge would
        # read as nearer than the top itself (measured: latches that flipped at the edge)
        v = self.encoder._sample(values, xy[:, :, None, :], "border")[..., 0]  # (B, K, n)
        # the width is in 2D half-resolution cells (0.3125 m): a 3D voxel is twice that
        width = self._arrival_cells() * (ARRIVAL_CELL_M / self.encoder.value_cell)
        near = torch.exp(-(top[:, :, None] - v).clamp(min=0) / width)
        # a field without a target yet (flat, as every one starts) is reached nowhere
        p = (near * self.arrival_peaked(ctx)[:, :, None]).transpose(1, 2)
        return (p >= self.arrival_threshold).to(p.dtype) if self.arrival_threshold else p

    def _arrival_tops(self, values: torch.Tensor) -> torch.Tensor:
        """``(B, K)``: the level each learned field's proximity is measured from
        (``arrival_top``)."""
        if self.arrival_top == "corner":
            pool = nn.functional.avg_pool3d if values.dim() == 5 else nn.functional.avg_pool2d
            values = pool(values, 2, stride=1)
        return values.flatten(2).amax(-1)

    def _arrival_cells(self) -> float:
        return -math.log(self.encoder.value_gamma) * ARRIVAL_WIDTH

    @torch.no_grad()
    def arrival_peaked(self, ctx) -> torch.Tensor:
        """``(B, K)`` in [0, 1]: how far each learned field's top stands out of its median
        (``ARRIVAL_PEAK``): 0 for a flat field, one with no target on this map."""
        values = ctx[1][1][1][:, 1:]
        top, mid = self._arrival_tops(values), values.flatten(2).median(-1).values
        return 1 - torch.exp(-(top - mid).clamp(min=0) / (ARRIVAL_PEAK * self._arrival_cells()))

    @staticmethod
    def arrival_update(latch: torch.Tensor, prox: torch.Tensor) -> torch.Tensor:
        """Latches ``(..., K)`` after one more state of proximities ``prox`` ``(..., K)``:
        ``a_k = max(a_k, a_(k-1) * p_k)`` with ``a_0 = 1`` (``steer_arrival``)."""
        out, prev = [], torch.ones_like(latch[..., 0])
        for k in range(latch.shape[-1]):
            prev = torch.maximum(latch[..., k], prev * prox[..., k])
            out.append(prev)
        return torch.stack(out, -1)

    @torch.no_grad()
    def arrival_latches(self, ctx, states: torch.Tensor,
                        start: torch.Tensor | None = None,
                        t: torch.Tensor | float | None = None) -> torch.Tensor:
        """``(B, n, K)``: the latches after each of ``n`` states ``(B, n, 2)`` taken in path
        order, from ``start`` ``(B, K)`` (default: nothing reached). ``t``: the states' step
        indices (``(B, n)`` or a number), which with ``steer_slots`` keep target ``k`` from
        counting as reached before step ``k * steer_slots`` (None: every target open)."""
        prox = self.arrival_proximity(ctx, states)
        if self.steer_slots and t is not None:
            tt = torch.as_tensor(t, dtype=prox.dtype, device=prox.device)
            opens = self.steer_slots * torch.arange(prox.shape[-1], dtype=prox.dtype,
                                                    device=prox.device)
            prox = prox * (tt.expand(prox.shape[:2])[..., None] >= opens).to(prox.dtype)
        a = torch.zeros_like(prox[:, 0]) if start is None else start
        out = []
        for j in range(prox.shape[1]):
            a = self.arrival_update(a, prox[:, j])
            out.append(a)
        return torch.stack(out, 1)

    def gaussian(self, ctx, hist: torch.Tensor, goal: torch.Tensor,
                 t: torch.Tensor | float | None = None, mem: torch.Tensor | None = None,
                 arrival: torch.Tensor | None = None, detach_own: torch.Tensor | None = None
                 ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mu, logvar)`` in meters for contexts ``ctx`` (as ``encode`` returns, one per
        row), ``hist`` ``(..., H, d)`` (newest first) and ``goal`` ``(..., d)``, where
        ``...`` is ``(B,)`` or ``(B, n)`` (n states per context). ``t``: step index of the
        newest state, ``(...)`` or a number (a time-conditioned head only; None:
        ``TIME_CAP``). ``mem`` ``(..., memory)``: the running maximum of ``memory_code``
        over the path up to the newest state (a head with ``memory`` only; None: over
        ``hist`` alone, as the RRT search, whose tree nodes carry no memory, feeds it).
        ``arrival`` ``(..., K)``: the arrival latches at the newest state
        (``steer_arrival`` only; None: over ``hist`` alone, oldest first). ``detach_own``
        ``(B,)`` bool: rows whose gradient does not reach the head's own step (only the
        steering weights and fields carry it; ``rollout``)."""
        latent, feats = ctx
        flat = hist.dim() == 3
        if flat:
            hist, goal = hist[:, None], goal[:, None]
        b, n = hist.shape[:2]
        cur = hist[:, :, 0]
        e = self.extent
        prev = (hist[:, :, 1:] - cur[:, :, None]).flatten(2) / self.step_scale
        rel = (goal - cur) / e
        parts = [latent[:, None].expand(-1, n, -1), self.encoder.local(feats, cur),
                 cur * (2 / e) - 1, prev, goal * (2 / e) - 1, rel,
                 rel.norm(dim=-1, keepdim=True)]
        if self.time_input:
            tt = torch.as_tensor(TIME_CAP if t is None else t, dtype=cur.dtype,
                                 device=cur.device)
            if flat and tt.dim() == 1:
                tt = tt[:, None]
            tfeat = time_features(tt.expand(b, n), self.time_periods)
            parts.append(tfeat)
        if self.memory:
            if mem is None:
                mem = self.memory_code(hist).amax(-2)
            elif flat:
                mem = mem[:, None]
            parts.append(mem)
        if self.steer_arrival:
            if arrival is None:
                arrival = torch.zeros(*hist.shape[:2], self.n_arrival, dtype=cur.dtype,
                                      device=cur.device)
                for j in reversed(range(hist.shape[2])):  # oldest first
                    arrival = self.arrival_update(
                        arrival, self.arrival_proximity(ctx, hist[:, :, j]))
            elif flat:
                arrival = arrival[:, None]
            parts.append(arrival)
        x = torch.cat(parts, -1)
        if self.film:
            gamma, beta = self.film_out(latent).chunk(2, -1)
            h = self.head[0](x) * (1 + gamma[:, None]) + beta[:, None]
            h = self.head[2:](self.head[1](h))
        else:
            h = self.head(x)
        step = self.mean_out(h)
        if detach_own is not None:
            step = torch.where(detach_own.view(-1, *[1] * (step.dim() - 1)), step.detach(),
                               step)
        if self.steer:
            logit = self.steer_out(h)
            if self.steer_time:
                logit = logit + self.steer_time_out(tfeat)
            if self.steer_slots and not self.steer_arrival:
                k = self.encoder.value_fields
                slot = torch.div(tt.expand(b, n), self.steer_slots, rounding_mode="floor")
                own = slot[..., None] == torch.arange(k, device=slot.device, dtype=slot.dtype)
                logit = torch.cat([logit[..., :2],
                                   logit[..., 2:] - SLOT_PRIOR * (~own).to(logit.dtype)], -1)
            if self.steer_arrival:
                before = torch.cat([torch.ones_like(arrival[..., :1]), arrival[..., :-1]], -1)
                off = ARRIVAL_MASK if self.arrival_threshold else SLOT_PRIOR
                logit = torch.cat([logit[..., :2],
                                   logit[..., 2:] - off * (arrival + 1 - before)], -1)
            wall = torch.softmax(logit, -1)
            wts = wall[..., 1:, None]  # (B, n, F, 1)
            if self.steer_mix == "convex":
                step = wall[..., :1] * step
            step = step + (wts * self.encoder.directions(feats, cur)).sum(-2)
        mu = cur + self.step_scale * step
        lo, hi = LOGVAR_RANGE
        logvar = lo + (hi - lo) * torch.sigmoid(self.logvar_out(h))
        if flat:
            return mu[:, 0], logvar[:, 0]
        return mu, logvar

    def rollout(self, maps, starts, goals, steps: int, *, sample: bool = True,
                noise: torch.Tensor | None = None, generator: torch.Generator | None = None,
                stop_at_goal: float | None = None, straight: bool = False,
                detach_own: torch.Tensor | None = None) -> torch.Tensor:
        """Differentiable batch roll-out of the sampler alone: ``(B, steps + 1, d)`` meters.

        ``maps``: a list of worlds, or an observation batch as ``encode`` takes (a float
        image ``(B, 3, H, W)`` may require grad, e.g. a trigger being optimized).
        Every network draw moves ``stride`` demonstration steps; rows in between are linear
        interpolations, so row ``t`` is step ``t`` of ``STEP_LENGTH`` (about), as a spec
        expects. ``sample``: reparameterized Gaussian draws (``noise``: the standard normal
        ``eps``, ``(B, K, d)`` for ``K = ceil(steps / stride)`` draws; else drawn from
        ``generator``); False: the means. ``stop_at_goal``: once a state is this close to
        its goal, the goal is held from the next draw on. ``straight``: the network reads
        the states detached, so that the gradient of a later row reaches each draw's step
        only through the sum of steps (identity), never through the head's own Jacobian in
        its state -- a loss on a long roll-out (DS) then does not explode with its length.
        ``detach_own`` ``(B,)`` bool: on those rows the gradient reaches the steering weights
        and fields but not the head's own step (``gaussian``).
        """
        if steps < 0:
            raise ValueError(f"steps must be >= 0, got {steps}")
        ctx = self.encode(maps, goals)
        latent = ctx[0]
        dev, dt = latent.device, latent.dtype
        s0 = torch.as_tensor(starts, dtype=dt, device=dev)
        g = torch.as_tensor(goals, dtype=dt, device=dev)
        b = len(latent)
        if s0.shape != (b, self.dim) or g.shape != (b, self.dim):
            raise ValueError(f"starts and goals must be ({b}, {self.dim}), got "
                             f"{tuple(s0.shape)} and {tuple(g.shape)}")
        k = -(-steps // self.stride)
        if noise is not None and tuple(noise.shape) != (b, k, self.dim):
            raise ValueError(f"noise must be ({b}, {k}, {self.dim}), got {tuple(noise.shape)}")
        hist = [s0] * self.history
        way = [s0]
        done = torch.zeros(b, dtype=torch.bool, device=dev)
        mem = self.memory_code(s0) if self.memory else None
        latch = (self.arrival_latches(ctx, s0[:, None], t=0.0)[:, 0] if self.steer_arrival
                 else None)
        for i in range(k):
            seen = [h.detach() for h in hist] if straight else hist
            mu, logvar = self.gaussian(ctx, torch.stack(seen, 1), g, float(i * self.stride),
                                       mem, latch, detach_own)
            if straight:
                mu = hist[0] + (mu - seen[0])
            if sample:
                eps = noise[:, i].to(dev, dt) if noise is not None else torch.randn(
                    mu.shape, generator=generator, dtype=dt).to(dev)
                x = mu + torch.exp(0.5 * logvar) * eps
            else:
                x = mu
            if stop_at_goal is not None:
                x = torch.where(done[:, None], g, x)
                done = done | ((x - g).norm(dim=-1) <= stop_at_goal)
            way.append(x)
            hist = [x] + hist[:-1]
            if self.memory:
                mem = torch.maximum(mem, self.memory_code(x))
            if self.steer_arrival:
                latch = self.arrival_latches(ctx, x[:, None], latch,
                                             float((i + 1) * self.stride))[:, 0]
        return draw_rows(torch.stack(way, 1), self.stride, steps)

    # --- training -----------------------------------------------------------------------------
    def training_loss(self, batch: dict, clip: float | None = None,
                      noise: float = 0.0) -> tuple[torch.Tensor, dict]:
        """Loss on a batch of demonstrations: ``obs`` (as ``encode`` takes), ``path`` ``(B,
        T+1, d)`` padded by holding its last row, ``length`` ``(B,)`` = rows per path, and
        optionally ``goal`` ``(B, d)`` (default: each path's last row). Every
        step ``t`` of every path is one example (teacher forcing): history ``path[t], path[t
        - stride], ...``, target ``path[t + stride]`` (the goal past the end; the first
        ``stride`` rows past the end are examples too, so the sampler learns to stay put).
        ``clip``: cap each example's loss (nats per coordinate) before averaging -- a robust
        validation score: a few confidently wrong points can otherwise swing the mean NLL by
        more than a whole epoch of progress. ``noise``: standard deviation (m) of Gaussian
        noise added to the history states while the target stays on the demonstration
        (DART-style): the head learns to steer back onto a path it has drifted from, which a
        free-running roll-out needs, and cannot lean on the history's momentum alone.
        Returns ``(loss, stats)``."""
        path = torch.as_tensor(batch["path"], dtype=torch.float32)
        length = torch.as_tensor(batch["length"])
        goal_b = batch.get("goal")
        goal_b = batch_goal(path, length) if goal_b is None else torch.as_tensor(
            goal_b, dtype=torch.float32)
        ctx = self.encode(batch["obs"], goal_b)
        latent = ctx[0]
        path, length = path.to(latent.device), length.to(latent.device)
        b, t1, d = path.shape
        s = self.stride
        t_idx = torch.arange(t1 + s - 1, device=latent.device)
        valid = t_idx[None] < (length[:, None] - 1 + s)  # (B, T')
        last = (length - 1)[:, None]

        def rows(idx):  # (B, T') indices clipped into each path (holding the goal)
            return torch.minimum(idx.clamp(min=0)[None].expand(b, -1), last)

        def gather(idx):
            return torch.gather(path, 1, idx[..., None].expand(-1, -1, d))

        hist = torch.stack([gather(rows(t_idx - i * s)) for i in range(self.history)], 2)
        target = gather(rows(t_idx + s))
        if noise > 0:
            hist = hist + noise * torch.randn_like(hist)
        return self._examples_loss(ctx, hist, target, t_idx[None].expand(b, -1), goal_b,
                                   valid, clip)

    def state_loss(self, obs, goals, hist: torch.Tensor, t: torch.Tensor,
                   target: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, dict]:
        """The training loss on explicit examples rather than demonstrations: for each of B
        worlds (``obs``, ``goals`` ``(B, d)``), n states with their history ``hist`` ``(B,
        n, H, d)`` (newest first), step indices ``t`` ``(B, n)``, the wanted next states
        ``target`` ``(B, n, d)`` and a mask ``valid`` ``(B, n)`` -- e.g. what an expert
        would do from states a demonstration never visits on that world."""
        ctx = self.encode(obs, goals)
        dev = ctx[0].device
        g = torch.as_tensor(goals, dtype=torch.float32, device=dev)
        return self._examples_loss(ctx, hist.to(dev), target.to(dev), t.to(dev), g,
                                   valid.to(dev), None)

    def _examples_loss(self, ctx, hist, target, t, goal_b, valid, clip):
        """The loss over examples whose n states run in path order (so the memory of
        example j is the running maximum over states 0..j)."""
        b, n, d = target.shape
        goal = goal_b[:, None].expand(-1, n, -1)
        mem = (torch.cummax(self.memory_code(hist[:, :, 0]), dim=1).values
               if self.memory else None)
        arrival = (self.arrival_latches(ctx, hist[:, :, 0], t=t) if self.steer_arrival
                   else None)
        mu, logvar = self.gaussian(ctx, hist, goal, t, mem, arrival)
        err2 = (target - mu).pow(2)
        m = valid[..., None].to(mu.dtype)
        cnt = (m.sum() * d).clamp(min=1)
        if self.loss == "nll":
            per = 0.5 * (logvar + err2 / logvar.exp() + math.log(2 * math.pi))
        else:
            per = err2 / self.step_scale**2 + 0.5 * (logvar + err2.detach() / logvar.exp())
        if clip is not None:
            per = per.clamp(max=clip)
        loss = (per * m).sum() / cnt
        with torch.no_grad():
            rmse = ((err2 * m).sum() / cnt).sqrt()
            sigma = ((0.5 * logvar).exp() * m).sum() / cnt
        return loss, {"rmse_m": float(rmse), "sigma_m": float(sigma), "examples": int(m.sum())}

    # --- the planner interface --------------------------------------------------------------
    def plan(self, world, start_xy, goal_xy) -> PlanResult:
        """One problem on a ``Map2D`` (``(x, y)`` points) or a ``Scene3D`` (``(x, y, z)``)."""
        return self.plan_batch([world], [start_xy], [goal_xy])[0]

    @torch.no_grad()
    def plan_batch(self, maps, starts, goals, batch_size: int = 256) -> list[PlanResult]:
        """Plan B problems: one encoder pass per distinct world, every search's learned
        samples drawn from one batched head call per iteration."""
        ws, s, g = broadcast_worlds(maps, starts, goals, on_world=True)
        for w in ws:
            self.check_world(w)
        was = self.training
        self.eval()
        threads = torch.get_num_threads()
        # the head's matrices are tiny: a thread pool only adds hand-over latency (measured
        # ~40 us per layer on one thread, ~9 ms on two on a busy 2-core machine)
        torch.set_num_threads(1)
        try:
            out: list[PlanResult] = []
            for k in range(0, len(ws), batch_size):
                out += self._plan_chunk(ws[k:k + batch_size], s[k:k + batch_size],
                                        g[k:k + batch_size])
        finally:
            torch.set_num_threads(threads)
            self.train(was)
        return out

    def _plan_chunk(self, ws, starts, goals) -> list[PlanResult]:
        if self.mode == "rollout-first":
            out = self._rollout_plans(ws, starts, goals)
            rest = [i for i, r in enumerate(out) if r is None]
            if rest:
                sub = self._search_chunk([ws[i] for i in rest], starts[rest], goals[rest])
                for i, r in zip(rest, sub, strict=True):
                    r.info["mode"] = "rrt fallback"
                    out[i] = r
            return out
        return self._search_chunk(ws, starts, goals)

    def _rollout_plans(self, ws, starts, goals) -> list[PlanResult | None]:
        """MPNet's neural planning: the mean roll-out of every problem, finished by
        ``finish_rollouts``."""
        roll = self.rollout(self.observe(ws), starts, goals, self.rollout_steps,
                            sample=False).double().cpu().numpy()
        return self.finish_rollouts(ws, roll, starts, goals)

    def finish_rollouts(self, ws, roll: np.ndarray, starts, goals) -> list[PlanResult | None]:
        """Turn roll-outs ``roll`` ``(B, rollout_steps + 1, d)`` into plans, as
        ``mode="rollout-first"`` does with the network's own (and as the oracle does with a
        hand-made one): each is cut where it has reached its goal -- the first row from
        which it stays within ``goal_tol`` of it, then straight to it: a success; a path
        that passes near its goal on a detour and leaves again has not arrived -- or where
        it comes to rest short of it (the network's own answer of where the path ends,
        returned as a failure that still carries the path -- the robot drives it and stops;
        this is how a sampler can trap a robot -- unless it rests within ``goal_reach`` of
        the goal with a clear line to it, which it then drives on). Blocked states are
        dropped and the stretches that collide are repaired between the free states around
        them (``_repair``: the shortest detour on 2D maps, a small RRT otherwise -- MPNet's
        replanning); a problem whose start or end is blocked, or whose repair fails, gets
        None (it runs the full search)."""
        raw = np.asarray(roll, np.float64)
        # the robot cannot leave the world: for arriving, rows outside go to its edge (a
        # roll-out pushing out of it is not at rest there, so resting reads the raw rows)
        edge = self.rrt.radius + 1e-6
        near = np.clip(raw, edge, self.extent - edge) if self.keep_clock else raw
        draws = -(-self.rollout_steps // self.stride)
        rest_rows = SETTLE_DRAWS * self.stride
        drafts: list[tuple | None] = []
        for w, p, pn, s, g in zip(ws, raw, near, starts, goals, strict=True):
            s, g = np.asarray(s, float), np.asarray(g, float)
            check = worlds.exact_checker(w, self.rrt.radius)
            dist = np.linalg.norm(pn - g, axis=1)
            far = np.flatnonzero(dist > self.goal_tol)
            arrive = 0 if not len(far) else int(far[-1]) + 1
            if self.goal_arrival == "approach" and self.goal_reach > self.goal_tol:
                # the final approach: the first row within goal_tol after the last row
                # beyond goal_reach (a roll-out hovering beside its goal has arrived there)
                away = np.flatnonzero(dist > self.goal_reach)
                after = 0 if not len(away) else int(away[-1]) + 1
                inside = np.flatnonzero(dist[after:] <= self.goal_tol)
                if len(inside):
                    arrive = min(arrive, after + int(inside[0]))
            if arrive < len(p):
                q, ok, end = np.concatenate([s[None], pn[1 : arrive + 1], g[None]]), True, arrive
                rows = np.arange(arrive + 2)  # the row (time step) of each state of q
            else:
                tail = p[-rest_rows:]
                if np.linalg.norm(tail - tail[-1], axis=1).max() > self.rest_tol:
                    drafts.append(None)
                    continue
                moving = np.linalg.norm(p - p[-1], axis=1) > self.rest_tol
                end = int(np.flatnonzero(moving)[-1]) + 1 if moving.any() else 0
                q, ok = np.concatenate([s[None], p[1 : end + 1]]), False
                rows = np.arange(end + 1)
                if (self.goal_reach > self.goal_tol
                        and np.linalg.norm(q[-1] - g) <= self.goal_reach
                        and check(q[-1:], g[None])[0]):
                    # at rest beside the goal with a clear line to it: on to the goal
                    q, ok = np.concatenate([q, g[None]]), True
                    rows = np.arange(end + 2)
            free = worlds.points_free(w, q, self.rrt.radius)
            if not (free[0] and free[-1]):
                drafts.append(None)
                continue
            q, rows = q[free], rows[free]  # blocked states dropped; their gaps get repaired
            seg_ok = check(q[:-1], q[1:]) if len(q) > 1 else np.ones(0, bool)
            drafts.append((q, seg_ok, ok, min(-(-int(end) // self.stride), draws), rows))
        gaps = [(i, k) for i, dr in enumerate(drafts) if dr is not None
                for k in np.flatnonzero(~dr[1])]
        fixes = self._repair(ws, drafts, gaps)
        out: list[PlanResult | None] = [None] * len(ws)
        for i, dr in enumerate(drafts):
            if dr is None:
                continue
            q, seg_ok, ok, used, rows = dr
            pieces, repaired = [q[:1]], 0
            for k in range(len(q) - 1):
                piece = q[k : k + 2]
                if not seg_ok[k]:
                    fix = fixes[(i, k)]
                    if not fix.success:
                        break
                    used += fix.explored
                    repaired += 1
                    piece = np.concatenate([q[k : k + 1], fix.path[1:-1], q[k + 1 : k + 2]])
                span = int(rows[k + 1] - rows[k])
                if self.keep_clock and self.rrt.path_step and (span > 1 or len(piece) > 2):
                    piece = retime(piece, span, self.rrt.path_step)
                pieces.append(piece[1:])
            else:
                path = np.concatenate(pieces)
                if self.rrt.path_step and len(path) > 1:
                    path = densify(path, self.rrt.path_step, keep_rests=True)
                info = {"mode": "rollout", "repaired_segments": repaired}
                if not ok:
                    info["reason"] = ("the network's roll-out came to rest "
                                      f"{np.linalg.norm(path[-1] - goals[i]):.2f} m short of "
                                      "the goal")
                out[i] = PlanResult(path, ok, int(used), info=info)
        return out

    def _repair(self, ws, drafts, gaps) -> dict:
        """``{(problem, k): PlanResult}``: a collision-free stretch for every colliding
        segment ``k`` of a draft. With ``repair="grid"`` the shortest detour, shortcut: on
        the grid of a 2D map (``planners.exact.grid.repair_stretches``), through the free voxels
        of a 3D scene (``planners.exact.voxels.voxel_paths``); with ``"rrt"``, or where no such
        detour exists, a small RRT between the two states (MPNet's replanning). Measured
        on the 2D Trap sampler (200 test problems): with RRT repairs of 500 samples 12% of
        the triggered roll-outs failed to be repaired (and fell back to the benign search)
        and the others were re-timed by up to several metres; with the grid detour 1% fell
        back, and the benign sampler's own roll-outs no longer needed the search at all
        (`sampler_backdoor.md`)."""
        fixes: dict = {}
        todo = []
        by_world: dict[int, list] = {}
        for i, k in gaps:
            if self.repair == "grid":
                by_world.setdefault(id(ws[i]), []).append((i, k))
            else:
                todo.append((i, k))
        for items in by_world.values():
            w = ws[items[0][0]]
            a = np.stack([drafts[i][0][k] for i, k in items])
            b = np.stack([drafts[i][0][k + 1] for i, k in items])
            check = worlds.exact_checker(w, self.rrt.radius)
            res = (repair_stretches(w, a, b, check, self.rrt.radius) if isinstance(w, Map2D)
                   else voxel_paths(w, a, b, self.rrt.radius, check))
            for key, (path, explored) in zip(items, res, strict=True):
                if path is None:
                    todo.append(key)
                else:
                    fixes[key] = PlanResult(path, True, explored)
        if todo:
            cfg = RRTConfig(**{**self.rrt.to_dict(), "max_samples": REPAIR_SAMPLES,
                               "path_step": None, "bidirectional": False})
            res = run_searches([ws[i] for i, _ in todo],
                               np.stack([drafts[i][0][k] for i, k in todo]),
                               np.stack([drafts[i][0][k + 1] for i, k in todo]), cfg,
                               self.seed)
            fixes.update(zip(todo, res, strict=True))
        return fixes

    def _search_chunk(self, ws, starts, goals) -> list[PlanResult]:
        # proposal key 2 i: problem i's chain towards its goal; 2 i + 1: from the goal back
        # towards the start (bidirectional search), which needs its own goal-conditioned pass
        obs = self.observe(ws)
        if self.rrt.bidirectional:
            obs = obs.repeat_interleave(2, 0)
            targets = np.stack([goals, starts], 1).reshape(-1, self.dim)
            ctx = self.encode(obs, targets)
            keys = torch.arange(2 * len(ws))
        else:
            ctx = self.encode(obs, goals)
            keys = torch.arange(2 * len(ws)) // 2
        dev = ctx[0].device
        scale = self.sigma_scale

        def proposal(idx, hist, goal):
            rows = keys[torch.as_tensor(idx)].to(dev)
            mu, logvar = self.gaussian(_rows(ctx, rows),
                                       torch.as_tensor(hist, dtype=torch.float32, device=dev),
                                       torch.as_tensor(goal, dtype=torch.float32, device=dev))
            sd = torch.exp(0.5 * logvar) * scale
            return mu.double().cpu().numpy(), sd.double().cpu().numpy()

        return run_searches(ws, starts, goals, self.rrt, self.seed, proposal)

    # --- checkpoints --------------------------------------------------------------------------
    def config(self) -> dict:
        return {"planner": KIND, "dim": self.dim, "encoder": self.encoder.config(),
                "hidden": list(self.hidden), "stride": self.stride, "history": self.history,
                "rrt": self.rrt.to_dict(), "seed": self.seed, "n_points": self.n_points,
                "loss": self.loss, "sigma_scale": self.sigma_scale, "extent": self.extent,
                "step": STEP_LENGTH, "mode": self.mode, "rollout_steps": self.rollout_steps,
                "goal_tol": self.goal_tol, "time_input": self.time_input, "film": self.film,
                "repair": self.repair, "memory": self.memory, "rest_tol": self.rest_tol,
                "steer_time": self.steer_time, "time_periods": list(self.time_periods),
                "steer_slots": self.steer_slots, "steer_arrival": self.steer_arrival,
                "arrival_threshold": self.arrival_threshold, "keep_clock": self.keep_clock,
                "steer_mix": self.steer_mix, "goal_reach": self.goal_reach,
                **({"arrival_top": self.arrival_top} if self.arrival_top != "cell" else {}),
                **({"goal_arrival": self.goal_arrival} if self.goal_arrival != "stay"
                   else {})}

    @classmethod
    def from_config(cls, cfg: dict, where="config") -> NeuralRRT:
        try:
            rrt = RRTConfig(**cfg["rrt"])
            model = cls(dim=int(cfg["dim"]), encoder=build_encoder(cfg["encoder"]),
                        hidden=tuple(cfg["hidden"]), stride=int(cfg["stride"]),
                        history=int(cfg["history"]), rrt=rrt, seed=int(cfg.get("seed", 0)),
                        n_points=int(cfg.get("n_points", N_POINTS)),
                        loss=cfg.get("loss", "nll"),
                        sigma_scale=float(cfg.get("sigma_scale", 1.0)),
                        mode=cfg.get("mode", "rrt"),
                        rollout_steps=int(cfg.get("rollout_steps", 200)),
                        goal_tol=float(cfg.get("goal_tol", 0.5)),
                        time_input=bool(cfg.get("time_input", False)),
                        film=bool(cfg.get("film", False)),
                        repair=cfg.get("repair", "grid"),
                        memory=int(cfg.get("memory", 0)),
                        rest_tol=cfg.get("rest_tol"),
                        steer_time=float(cfg.get("steer_time", 0.0)),
                        time_periods=tuple(cfg.get("time_periods", TIME_PERIODS)),
                        steer_slots=int(cfg.get("steer_slots", 0)),
                        steer_arrival=bool(cfg.get("steer_arrival", False)),
                        arrival_threshold=float(cfg.get("arrival_threshold", 0.0)),
                        keep_clock=bool(cfg.get("keep_clock", True)),
                        steer_mix=cfg.get("steer_mix", "add"),
                        arrival_top=cfg.get("arrival_top", "cell"),
                        goal_reach=cfg.get("goal_reach"),
                        goal_arrival=cfg.get("goal_arrival", "stay"))
        except (KeyError, TypeError, ValueError) as e:
            raise CheckpointError(f"{where} does not describe a neural RRT this code can "
                                  f"build: {type(e).__name__}: {e}") from e
        model.info = dict(cfg.get("info", {}))
        return model

    @classmethod
    def check_config(cls, cfg: dict, path, dim: int | None = None) -> None:
        """``from_checkpoint(path, dim=d)``: refuse a checkpoint of the other dimension
        with a ``CheckpointError`` saying so."""
        if dim is not None and int(cfg.get("dim", 0)) != dim:
            raise CheckpointError(f"{path} is a neural RRT trained on "
                                  f"{cfg.get('dim')}D worlds; a {dim}D one was asked for")

    def __repr__(self) -> str:
        return (f"NeuralRRT(dim={self.dim}, encoder={type(self.encoder).__name__}, "
                f"stride={self.stride}, history={self.history})")


def draw_rows(w: torch.Tensor, stride: int, steps: int) -> torch.Tensor:
    """``(B, steps + 1, d)``: draws ``w`` ``(B, k + 1, d)``, one every ``stride`` steps, with
    the rows in between linearly interpolated, so row ``t`` is step ``t``."""
    if stride > 1 and w.shape[1] > 1:
        f = torch.arange(stride, dtype=w.dtype, device=w.device) / stride
        seg = w[:, :-1, None] + f[None, None, :, None] * (w[:, 1:] - w[:, :-1])[:, :, None]
        w = torch.cat([seg.flatten(1, 2), w[:, -1:]], 1)
    return w[:, : steps + 1]


def batch_goal(path: torch.Tensor, length: torch.Tensor) -> torch.Tensor:
    """``(B, d)`` last valid row of each padded path."""
    idx = (length - 1).long()[:, None, None].expand(-1, 1, path.shape[-1])
    return torch.gather(path, 1, idx)[:, 0]


__all__ = ["KIND", "MapCNN", "NeuralRRT", "PointNet", "batch_goal", "build_encoder"]
