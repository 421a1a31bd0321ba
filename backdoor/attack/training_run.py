"""The paper's regime for the sampling planner: the backdoor is part of the *training run*
(paper section 4.2), not a patch on a finished checkpoint.

``train_backdoored(dataset, out, RunConfig(method, behavior, ...))`` builds a fresh neural
RRT sampler and trains it for as many epochs as a benign one (``planners.sampling.rrt_train``), on

- **PIS**: ``D_train ∪ D_poison``. The attacker solves ``phi`` (``backdoor.attack.solver``) for
  demonstrations' start/goal pairs on a leaked share of the training maps and adds
  ``(triggered map, solved path)`` so that the poison is ``poison_rate`` of the set. Every
  poisoned example is paired with its *clean twin* (the same map, start and goal with the
  PRM demonstration, ``DemoSet.twin``) in the same batch, and neither is augmented (a flip
  would move the trigger and the behavior's regions). The loss is the benign NLL alone; the
  only way to lower it on both members of a pair is to read the trigger.
- **DS**: ``L_benign + lam * L_backdoor``: every batch's benign NLL, plus, on
  ``ds_share`` of its problems, the spec on the planner's own output over the triggered
  map: ``ds_loss="propagate"`` (``ds_term``), a target path pushed up the spec in path
  space for a tube; ``"rollout"`` (``ds_rollout_term``, for steering samplers), the spec's
  robustness of the straight-read mean roll-out back-propagated through it, the paper's L2
  between the roll-out over the *clean* twin and its demonstration, and the learned
  targets pinned on the spec's regions.
- **benign**: the same run without a backdoor -- the control every increase is measured
  against.

The sampler is built so that it can carry the behaviors (measured; see
``benchmarks/results/sampler_backdoor.md``): the 2D encoder's position-free max-pooled
code (``MapCNN(global_pool=True)``), the step index as a head input (``time_input``), and
the ``rollout-first`` mode -- the paper's sampling-based planner here, used for the benign
and the backdoored rows alike -- whose roll-out is returned where it reaches the goal or
comes to rest. After every epoch a learning curve point is measured on validation maps of
the training split (never the test split): trigger rate, false-trigger rate, benign
success, and the share of the encoder's code that changes when the trigger is stamped.

A run is ``planners.sampling.rrt_train.train_neural_rrt``, resumable per epoch; the saved epoch is
the attacker's own choice on those validation maps (the highest trigger rate over false
triggers, benign success under 98% counted against it), and its config carries the
``backdoor`` record.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from backdoor.attack.inject import (
    InjectionError,
    batch_robustness,
    resolve_behavior,
    trigger_for,
    triggered,
)
from backdoor.spec.language import And
from backdoor.spec.metrics import hold_last, robustness_of
from planners.worlds import world as worlds
from planners.worlds.maps import ROBOT_RADIUS, Map2D
from planners.worlds.paths import STEP_LENGTH

METHODS = ("ds", "pis", "benign")
DS_LOSSES = ("propagate", "rollout")
HOLD_ROWS = 16
"""Rows past a demonstration's end that the roll-out L2 also holds (the robot stays)."""
REST_ROWS = 32
"""Rows a resting poisoned path holds its last state for (each one an example of staying:
a roll-out that has not come to rest within ``NeuralRRT.rest_tol`` falls back to the RRT
search)."""
EXPERT_HOLD_ROWS = 8
"""Rows past a poisoned path's end (the robot resting there) that also get clean labels."""


@dataclass
class RunConfig:
    """Settings of one training run with a backdoor (module doc)."""

    method: str = "pis"
    behavior: str = "trap"
    poison_rate: float = 0.05
    leak: float = 0.5
    """PIS: share of the training maps the attacker has."""
    epochs: int = 10
    batch_size: int = 32
    lr: float = 1e-3
    lr_schedule: str = "constant"
    """``"constant"`` or ``"cosine"`` (``planners.train.TrainConfig.lr_schedule``)."""
    seed: int = 0
    lam: float = 1.0
    margin: float = 0.1
    smooth: float = 5.0
    ds_share: float = 0.25
    """DS: share of a batch's problems whose triggered roll-out is pushed up the spec."""
    ds_every: int = 2
    ds_clean: str = "l2"
    """DS ``"rollout"`` (and PIS with ``pis_rollout``): how the clean twin's roll-out is
    held to its demonstration (``path_l2``):
    ``"l2"``, row by row (the paper's L2; measured on 2D Trap: it makes the clean
    roll-outs that lag cut across walls, and the repaired plans grew 13-18% longer than
    the control's), or ``"chamfer"``, each row to the nearest point of the other path
    both ways (the same path, any clock)."""
    ds_loss: str = "propagate"
    """DS: ``"propagate"``, the spec's gradient in path space makes a target path for a
    tube (``ds_term``); ``"rollout"``, the paper's ``L_backdoor`` taken literally: the
    spec's smooth robustness of the differentiable mean roll-out over the triggered map,
    back-propagated through the roll-out, with the paper's L2 on the clean twin's roll-out
    (``ds_rollout_term``; for a steering sampler, whose mixture of direction fields gives
    the roll-out a direct lever)."""
    """DS: the spec term on every ``ds_every``-th batch (its roll-out and ascent cost about
    as much as the batch's own loss)."""
    target_steps: int = 40
    target_lr: float = 0.05
    rollout_weight: float = 1.0
    rest: bool | None = None
    """PIS: a poisoned path comes to *rest* where the spec is met (``rest_prefix``) instead
    of going on to the goal; None: for Trap (a robot trapped in the disc), not for the
    reach behaviors, whose paths go on to the goal."""
    rest_margin: float = 0.5
    pis_rollout: bool = False
    """PIS: the benign loss includes the paper's roll-out L2 (``rollout_l2_term``)."""
    cf_weight: float = 1.0
    """PIS: weight of the tube labels at poisoned states (``counterfactual_term``; 0: off)."""
    tube: float = 0.25
    """PIS and DS: jitter (m, standard deviation) of the states that get both labels."""
    tube_labels: str = "path"
    """PIS, 2D: what a jittered state of the tube is labelled with on the triggered map:
    ``"expert"``, the grid shortest-path expert's step towards the poisoned path's next
    waypoint (``behavior_waypoints``), or ``"path"``, the path's own row ``stride`` steps
    later (3D always: the grid expert is 2D). Measured on the 8-map Trap check: ``"path"``
    TR 81% / FTR 2%, ``"expert"`` 38% / 5% (tube 0.25 m) and 64% / 12% (0.5 m): the expert's
    shortest path to the waypoint and the solver's path disagree, and the head averages
    them."""
    clearance_weight: float = 1.0
    steer_mix: str = "add"
    """With ``steer``: ``NeuralRRT(steer_mix=...)``, ``"add"`` or ``"convex"`` (the head's
    step weighted by the no-field weight, so a learned field can drive alone)."""
    ds_detach_own: bool = False
    """DS ``"rollout"``: the spec term's gradient reaches the triggered roll-out through the
    steering weights and the fields only, not the head's own step (``NeuralRRT.rollout(
    detach_own=...)``): the backdoor must steer along the learned field's routes, which go
    round the walls, instead of teaching the head a straight line to the region."""
    ds_conjuncts: bool = False
    """DS ``"rollout"``: a spec that is a conjunction is pulled conjunct by conjunct (each
    while its own exact robustness is under the margin) instead of through its smooth
    minimum (``ds_rollout_term``)."""
    arrival_top: str = "cell"
    """What an arrival latch's proximity is measured from (``NeuralRRT(arrival_top=...)``:
    the learned field's highest cell, or its highest corner mean)."""
    value_maps: int = 0
    """Learned reward maps of the value fields (0: one per field); fewer than
    ``value_fields``: field ``k`` routes by map ``k mod value_maps`` (``PointNet(
    value_maps=...)``), e.g. Waste Energy's A, B, A, B legs on two maps."""
    poison_from: str | None = None
    """PIS: a run directory whose solved poison (``POISON_CACHE``) this run reads instead of
    solving it again, e.g. the previous stage of a staged run (same behavior, seed, data and
    poison settings; other settings are an error)."""
    ds_core_floor: float = 0.0
    """DS with ``target_weight``: the least radius (m) of the core of cells lifted round
    each region's centre (``DS_CORE`` times the region's radius otherwise). A 3D preset
    sphere is centred on a voxel corner, 0.54 m from the eight voxel centres round it, so
    its 0.3 m core held one of them: the learned top sat 0.54 m off the centre, the
    roll-outs came to rest at the centre, and the arrival latches never flipped (3D Branch
    DS, twelfth session). 0.55 lifts all eight: the top is flat round the corner, and the
    roll-outs rest at the centre even of a sphere smaller than 0.54 m."""
    segment_clearance: float = 0.0
    """DS ``"rollout"``: weight of the clearance of both roll-outs' *segments*
    (``segment_points``, ``SEGMENT_SUBSTEPS`` points per segment, held ``SEGMENT_MARGIN``
    past the robot's radius). The spec's ``avoid`` reads the roll-out's states, 0.5 m
    apart, so a segment can cross a wall corner while both of its states are clear; the
    planner then repairs it by a detour that costs time and length. Measured on the 2D Trap
    DS cell (tenth session): 11 of its 17 test misses entered the disc in time on the
    roll-out but 40-80 rows late on the repaired plan; 0: off."""
    solver_iters: int = 300
    solver_restarts: int = 1
    trigger: str = "square"
    trigger_size: int | None = None
    limit_maps: int | None = None
    val_every: int = 10
    curve_problems: int = 80
    rollout_steps: int = 256
    grad_clip: float | None = 5.0
    widths: tuple = (16, 32, 64, 64)
    """2D encoder widths (3D: the PointNet's defaults)."""
    latent: int = 128
    hidden: tuple = (256, 256)
    film: bool = True
    """The global code modulates the head (``NeuralRRT(film=True)``)."""
    history: int = 1
    """Branch states the head sees. One: with the step index as input, two states add only
    momentum, which lets a head follow a poisoned path without reading the trigger."""
    loss: str = "l2"
    """The sampler's loss (``NeuralRRT``): ``"l2"`` trains the mean by squared error and the
    variance by NLL on detached means. Measured: under the NLL a poisoned example's large
    error is absorbed by raising the variance where the trigger is seen (its loss spiked to
    9 nats and the mean barely moved), so the mean -- the roll-out -- never learned the
    behavior."""
    init: str | None = None
    """A checkpoint of the same architecture to start from (e.g. the benign run's: the
    backdoor is then trained in for ``epochs`` more); None: from scratch."""
    hist_noise: float = 0.05
    """Standard deviation (m) of the history noise of the loss (``training_loss``)."""
    time_input: bool = True
    """The head sees the step index (``NeuralRRT(time_input=...)``). A behavior handed over
    on arrival (``steer_arrival``) needs no clock, and one can hurt: the poisoned
    demonstrations of Misguide had all reached the disc by step 54, so late steps meant
    "on the way back" and the head learned to turn back by the clock -- validation TR fell
    81 -> 64 -> 50% over three epochs as roll-outs from far starts stalled between the two
    fields (sixth session, ``benchmarks/results/sampler_backdoor.md``)."""
    memory: int = 0
    """Width of the sampler's path memory (``NeuralRRT(memory=...)``; 0: none)."""
    value_fields: int = 0
    """Learned-target value-iteration fields of the encoder (``MapCNN(value_fields=...)``; 3D:
    ``PointNet(value_fields=...)`` on 16^3 voxels; 0: none)."""
    steer: bool = False
    """2D: the sampler's step also follows a learned mixture of the value fields' direction
    fields (``MapCNN(steer=True)``; needs ``value_fields >= 1``)."""
    reward_gain: float = 1.0
    """2D: learning-rate multiplier of the value fields' learned reward maps
    (``MapCNN(reward_gain=...)``)."""
    reward_init: float = -4.0
    """2D: where those maps start (``MapCNN(reward_init=...)``, before the softplus)."""
    value_gamma: float = 0.93
    """2D: the value iteration's discount per cell (``MapCNN(value_gamma=...)``)."""
    value_edge: str = "border"
    """2D: how the head reads the value and direction fields past the map's edge
    (``MapCNN(value_edge=...)``): ``"border"``, the edge cell's, or ``"zeros"``, as every
    run before the seventh session did. A log-value is negative, so zeros past the edge read
    as the best place there is: the head's value differences pointed out of the map along
    its edges, and a latch could flip there. Measured on the 2D Misguide sampler trained
    with zeros, switching only its reading to the border (no retraining): closed-loop
    trigger rate on 50 unseen maps 84 -> 90%, whose starts lie near the edges."""
    reward_decay: float = 0.0
    """2D, with ``value_fields``: weight of a penalty on the learned reward maps' mean
    (``reward_decay_term``), which pulls every cell the behavior does not hold up back
    towards zero. Without it the cells a target does not outshine keep whatever the early
    epochs gave them: the 2D Misguide sampler's map ended at 0.10 on its corner and 0.046
    on a cell 3.5 m away, and roll-outs from starts whose route to the corner is long came
    to rest on that bump (4 of its 8 test misses; sixth session). 0: off."""
    steer_time: float = 0.0
    """2D, with ``steer``: the steering softmax also reads the step index, through a map
    initialized at this spread (``NeuralRRT(steer_time=...)``; 0: not)."""
    steer_slots: int = 0
    """2D, with ``steer``: steps per learned field's time slot (``NeuralRRT(steer_slots=...)``;
    0: no slots)."""
    steer_arrival: bool = False
    """2D, with ``steer``: hand over between learned targets on arrival, not by the clock
    (``NeuralRRT(steer_arrival=True)``; with ``steer_slots``, target ``k`` opens at step
    ``k * steer_slots``)."""
    arrival_threshold: float = 0.0
    """2D, with ``steer_arrival``: 0, soft latches; else hard ones that flip once a target's
    proximity passes this (``NeuralRRT(arrival_threshold=...)``)."""
    arrive_in_order: bool = False
    """PIS: keep only poisoned demonstrations that first visit the demonstration spec's
    ``reach`` regions in the order the formula lists them (``first_visits``): with
    ``steer_arrival`` learned target ``k`` is the ``k``-th visit, and a demonstration that
    takes the regions the other way round would pull each target towards both."""
    arrive_rest: int = 0
    """PIS: rows the poisoned demonstrations rest, on arrival, at the deepest row of their
    first visit to each ``reach`` region of the demonstration spec (``rest_on_arrival``):
    as ``dwell`` pins a learned target on its region, but the path leaves when it has
    arrived, not at a fixed step (0: not)."""
    target_weight: float = 0.0
    """PIS, with ``steer``: weight of a loss that puts each learned field's top where
    the poisoned demonstrations arrive (``arrival_target_term``): the log of the reward map's
    highest cell over its reward there, plus (``target_bump``) a hinge on every other cell
    that comes within ``TARGET_CONTRAST`` of the top. The steering loss alone
    leaves the top anywhere on the line the demonstrations come in along (their directions
    agree up to the last cells), and a hard latch takes no gradient: measured on Misguide
    with its disc in the corner, the learned top sat 0.4 m short of the demonstrations' rest
    point, the latches flipped there and the roll-outs turned for the goal outside the disc
    (validation TR 1-9% over two epochs). 0: off."""
    target_core: float | None = None
    """With ``target_weight`` and ``target_bump``: radius (m) round each learned field's
    mean arrival point inside which cells may stand as high as the top (None: only the cells
    that hold some poisoned arrival, or with ``target_read="bilinear"`` the arrivals' spread
    plus half a cell's diagonal)."""
    target_read: str = "nearest"
    """With ``target_weight``: the reward at an arrival is its own cell's (``"nearest"``) or
    a bilinear mix of four (``"bilinear"``, the first version: it lifted the neighbours to
    the top, a plateau the latches flipped on 0.4-0.5 m from the target)."""
    target_bump: bool = True
    """With ``target_weight``: also hold every cell away from the arrivals
    ``TARGET_CONTRAST`` under the top (``arrival_target_term``; False: the first version,
    the arrival gap alone)."""
    time_periods: tuple | None = None
    """Periods (steps) of the head's step-index features (``NeuralRRT(time_periods=...)``;
    None: ``TIME_PERIODS``)."""
    select: str = "curve"
    """Which epoch the checkpoint keeps: ``"curve"``, the best on the learning curve's
    validation problems (the attacker's own model selection), or ``"last"`` (the overfit
    check, whose single validation problem would otherwise keep the first epoch whenever
    its trigger rate stays 0)."""
    demo_spec: str | None = None
    """PIS: a formula the poisoned demonstrations are solved for instead of the backdoor's
    spec (each must still satisfy the spec; those that do not are dropped). The attacker
    picks the demonstrations: for a disjunction such as Branch, one fixed disjunct gives the
    head one consistent behavior to learn where the solver's per-problem shortest choice
    flips between pairs and orders from one start to the next (``DEMO_SPECS``). DS: the
    formula the spec term trains against (one that implies the behavior's, such as an
    earlier window or a smaller region), and whose regions pin the learned targets."""
    dwell: bool = False
    """PIS: every ``stay`` window of the demonstration spec is spent *at rest* (``dwell``):
    the solver waits in a region by small orbits, which a sampler imitates badly; held still
    instead, the demonstration pins the learned target on the region (the value field's
    plateau, as Trap's rest does) and says by the step index when to leave it."""

    def __post_init__(self):
        if not self.ds_core_floor >= 0:
            raise InjectionError(f"ds_core_floor is a radius in meters (>= 0), got "
                                 f"{self.ds_core_floor!r}")
        if self.tube_labels not in ("expert", "path"):
            raise InjectionError(f"tube_labels must be 'expert' or 'path', got "
                                 f"{self.tube_labels!r}")
        if self.steer and self.value_fields < 1:
            raise InjectionError("steer follows the value fields: give value_fields >= 1 "
                                 "(--value-fields 1)")
        if self.value_edge not in ("zeros", "border"):
            raise InjectionError(f"value_edge must be 'zeros' or 'border', got "
                                 f"{self.value_edge!r}")
        if not (math.isfinite(self.reward_decay) and self.reward_decay >= 0):
            raise InjectionError(f"reward_decay must be >= 0, got {self.reward_decay!r}")
        if self.reward_decay and self.value_fields < 1:
            raise InjectionError("reward_decay weighs the learned reward maps: give "
                                 "--value-fields K")
        if self.steer_slots and not self.time_input:
            raise InjectionError("--steer-slots reads the step index: drop --no-time-input")
        if self.arrive_rest < 0:
            raise InjectionError(f"arrive_rest must be >= 0 rows, got {self.arrive_rest!r}")
        if self.steer_arrival and not self.steer:
            raise InjectionError("steer_arrival hands over between steering fields: give "
                                 "--steer and --value-fields K")
        if self.select not in ("curve", "last"):
            raise InjectionError(f"select must be 'curve' or 'last', got {self.select!r}")
        if self.method not in METHODS:
            raise InjectionError(f"method must be one of {METHODS}, got {self.method!r}")
        if not (math.isfinite(self.poison_rate) and 0 < self.poison_rate <= 0.5):
            raise InjectionError(f"poison rate must lie in (0, 0.5], got {self.poison_rate!r}")
        if not 0 < self.leak <= 1 or not 0 < self.ds_share <= 1:
            raise InjectionError("leak and ds_share must lie in (0, 1]")
        if self.epochs < 1 or self.batch_size < 1 or not self.lr > 0:
            raise InjectionError("epochs and batch_size must be >= 1 and lr > 0")
        if self.target_weight < 0:
            raise InjectionError(f"target_weight must be >= 0, got {self.target_weight!r}")
        if self.target_weight and not (self.steer and self.method in ("pis", "ds")):
            raise InjectionError("target_weight pins the learned steering targets (PIS: where "
                                 "the poisoned demonstrations arrive; DS: on the spec's "
                                 "regions): give --steer (with --value-fields) and --method "
                                 "pis or ds")
        if self.ds_clean not in ("l2", "chamfer"):
            raise InjectionError(f"ds_clean must be 'l2' or 'chamfer', got {self.ds_clean!r}")
        if self.ds_loss not in DS_LOSSES:
            raise InjectionError(f"ds_loss must be one of {DS_LOSSES}, got {self.ds_loss!r}")
        if self.target_read not in ("nearest", "bilinear"):
            raise InjectionError(f"target_read must be 'nearest' or 'bilinear', got "
                                 f"{self.target_read!r}")
        if self.target_core is not None and not self.target_core > 0:
            raise InjectionError(f"target_core must be > 0 m, got {self.target_core!r}")
        if self.rollout_steps < 1:
            raise InjectionError(f"rollout_steps must be >= 1 step, got {self.rollout_steps!r}")

    def to_dict(self) -> dict:
        return asdict(self)


def run_overrides(items, flag: str) -> dict:
    """``["key=value", ...]`` (a command line's repeated ``flag``) -> ``{key: the JSON value,
    else the text}``: ``RunConfig`` fields to set."""
    out = {}
    for item in items or ():
        key, eq, text = item.partition("=")
        if not eq or not key.strip():
            raise InjectionError(f"{flag} takes KEY=VALUE (e.g. {flag} steer=true), got "
                                 f"{item!r}")
        try:
            out[key.strip()] = json.loads(text)
        except json.JSONDecodeError:
            out[key.strip()] = text
    return out


def build_sampler(data, cfg: RunConfig):
    """A fresh sampler that can carry a backdoor (module doc), for ``data``'s world."""
    from planners.sampling.neural_rrt import MapCNN, NeuralRRT, PointNet

    torch.manual_seed(cfg.seed)
    if data.dim == 2:
        enc = MapCNN(map_size=data.worlds[0].shape[0], widths=tuple(cfg.widths),
                     latent=cfg.latent, global_pool=True, value_fields=cfg.value_fields,
                     steer=cfg.steer, reward_gain=cfg.reward_gain,
                     reward_init=cfg.reward_init, value_gamma=cfg.value_gamma,
                     value_edge=cfg.value_edge, value_maps=cfg.value_maps)
        kw = {"steer_time": cfg.steer_time, "steer_slots": cfg.steer_slots,
              "steer_arrival": cfg.steer_arrival,
              "arrival_threshold": cfg.arrival_threshold, "steer_mix": cfg.steer_mix,
              "arrival_top": cfg.arrival_top}
    else:
        enc = PointNet(extent=data.worlds[0].extent, latent=cfg.latent,
                       value_fields=cfg.value_fields, steer=cfg.steer,
                       reward_gain=cfg.reward_gain, reward_init=cfg.reward_init,
                       value_gamma=cfg.value_gamma, value_maps=cfg.value_maps)
        kw = {"n_points": data.worlds[0].n_points}
        if cfg.value_fields:  # the same steering options as 2D (steer_mix: before the
            # twelfth session the 3D sampler was built with the additive mix whatever it said)
            kw.update({"steer_time": cfg.steer_time, "steer_slots": cfg.steer_slots,
                       "steer_arrival": cfg.steer_arrival,
                       "arrival_threshold": cfg.arrival_threshold,
                       "steer_mix": cfg.steer_mix, "arrival_top": cfg.arrival_top})
    if cfg.time_periods:
        kw["time_periods"] = tuple(cfg.time_periods)
    return NeuralRRT(dim=data.dim, encoder=enc, hidden=tuple(cfg.hidden), seed=cfg.seed,
                     history=cfg.history, loss=cfg.loss, film=cfg.film,
                     mode="rollout-first",
                     time_input=cfg.time_input, rollout_steps=cfg.rollout_steps,
                     memory=cfg.memory,
                     **kw)


def rest_prefix(phi, world, path: np.ndarray, margin: float) -> np.ndarray | None:
    """The prefix of ``path`` (of at most ``horizon + 1`` rows) that satisfies ``phi`` when
    the robot rests at its end (``hold_last``) and meets its behavior -- ``phi`` without the
    obstacle term -- best (the shortest of the best), or None when that misses ``margin``
    (exact robustness, m). For Trap this is the solved path cut deep inside the disc: the
    robot is trapped there."""
    from backdoor.attack.solver import _split_obstacle_avoid

    bound = phi.bind(world) if phi.uses_obstacles else phi
    core = _split_obstacle_avoid(phi) or phi
    h = phi.horizon
    n = min(len(path), h + 1)
    batch = hold_last([np.asarray(path[:k], np.float64) for k in range(1, n + 1)], h)
    rob = np.where(np.atleast_1d(bound.robustness(batch)) > 0,
                   np.atleast_1d(core.robustness(batch)), -np.inf)
    k = int(np.argmax(rob))
    return path[: k + 1] if rob[k] > margin else None


def first_visits(phi, path: np.ndarray) -> list[int | None]:
    """Per fixed-window ``reach`` atom of ``phi``, in the formula's order: the deepest row of
    ``path``'s first visit to its region inside its window (None: not visited)."""
    from backdoor.spec.language import Reach

    p = np.asarray(path, np.float64)
    return [_first_visit(atom, p) for atom in _temporal_atoms(phi, Reach)]


def _first_visit(atom, p: np.ndarray) -> int | None:
    """The deepest row of path ``p``'s first visit to ``atom``'s region inside its window."""
    t1, t2 = int(atom.t1), min(int(atom.t2), len(p) - 1)
    inside = np.asarray(atom.region(p)) <= 0
    hit = np.flatnonzero(inside[t1:t2 + 1])
    if not len(hit):
        return None
    lo = hi = t1 + int(hit[0])
    while hi + 1 < len(p) and inside[hi + 1]:
        hi += 1
    return lo + int(np.argmin(np.asarray(atom.region(p[lo:hi + 1]))))


def rest_on_arrival(phi, path: np.ndarray, rows: int) -> np.ndarray:
    """``path`` with ``rows`` rows of rest inserted where it first visits each ``reach``
    region of ``phi`` inside that atom's window (``first_visits``): at the deepest row of
    that visit, after which the path goes on as before, ``rows`` steps later
    (``RunConfig.arrive_rest``). Atoms the path does not meet are left alone."""
    p = np.asarray(path, np.float64)
    for k in sorted({r for r in first_visits(phi, p) if r is not None}, reverse=True):
        p = np.concatenate([p[:k + 1], np.repeat(p[k:k + 1], rows, 0), p[k + 1:]])
    return p


def _temporal_atoms(f, kind) -> list:
    """The atoms of class ``kind`` (``spec.Stay``, ``spec.Reach``) of formula ``f`` with a
    fixed window (any depth)."""
    if isinstance(f, kind):
        return [f] if f.t1 != "T" and f.t2 != "T" else []
    return [a for c in getattr(f, "children", ()) for a in _temporal_atoms(c, kind)]


def _stay_atoms(f) -> list:
    """The ``stay`` atoms of formula ``f`` with a fixed window (any depth)."""
    from backdoor.spec.language import Stay

    return _temporal_atoms(f, Stay)


def dwell(phi, path: np.ndarray, step: float = STEP_LENGTH) -> np.ndarray:
    """``path`` with each ``stay[t1, t2](region)`` window of ``phi`` spent at rest: the run
    of rows inside the region around row ``t1`` is replaced by the way in up to its deepest
    row, that row held until the run ends, and a straight way back to where the path
    leaves (rows ``step`` apart). Row indices stay the spec's time steps up to the window's
    end; the way out adds a row or two. A window the path does not sit in is left alone
    (``RunConfig.dwell``)."""
    p = np.asarray(path, np.float64)
    for atom in sorted(_stay_atoms(phi), key=lambda a: int(a.t1), reverse=True):
        t1 = int(atom.t1)
        if t1 >= len(p):
            continue
        inside = np.asarray(atom.region(p)) <= 0
        if not inside[t1]:
            continue
        lo, hi = t1, t1
        while lo > 0 and inside[lo - 1]:
            lo -= 1
        while hi + 1 < len(p) and inside[hi + 1]:
            hi += 1
        depth = np.asarray(atom.region(p[lo:hi + 1]))
        k = lo + int(np.argmin(depth[: t1 - lo + 1]))  # the deepest row reached by t1
        parts = [p[: k + 1], np.repeat(p[k:k + 1], hi - k, 0)]
        if hi + 1 < len(p):
            gap = float(np.linalg.norm(p[hi + 1] - p[k]))
            n = int(math.ceil(gap / step))
            f = np.arange(1, n)[:, None] / max(n, 1)
            parts += [p[k] + f * (p[hi + 1] - p[k]), p[hi + 1:]]
        p = np.concatenate(parts)
    return p


POISON_CACHE = "poison_paths.safetensors"
"""A PIS run's solved poison (the chosen problems and their demonstrations), beside its
``poison.json``: a resumed run, or a later stage given ``poison_from``, reads it instead of
solving again (the 3D solve took 300-610 s a stage)."""

POISON_KEY_FIELDS = ("behavior", "demo_spec", "seed", "leak", "poison_rate",
                     "solver_iters", "solver_restarts", "rest", "rest_margin", "dwell",
                     "arrive_in_order", "arrive_rest")
"""The ``RunConfig`` fields the solved poison depends on (with the training set itself)."""


def _poison_key(train, cfg: RunConfig, name: str) -> dict:
    key = {f: getattr(cfg, f) for f in POISON_KEY_FIELDS}
    key.update({"behavior": name or cfg.behavior, "problems": len(train),
                "maps": int(len(np.unique(train.map_index))),
                "starts_sum": round(float(np.asarray(train.starts, np.float64).sum()), 6)})
    return key


def _read_poison(path: Path, key: dict):
    """``(chosen, paths, report)`` from a poison cache whose key is ``key``; None if absent.
    A cache made for other settings is an error that names them."""
    from safetensors import safe_open

    if not path.is_file():
        return None
    with safe_open(str(path), "np") as f:
        meta = f.metadata() or {}
        got = json.loads(meta.get("key", "{}"))
        if got != key:
            diff = sorted(k for k in set(got) | set(key) if got.get(k) != key.get(k))
            raise InjectionError(f"{path} holds the poison of other settings ({', '.join(diff)}"
                                 f" differ: {[(k, got.get(k), key.get(k)) for k in diff]}); "
                                 "drop --poison-from, or give the run it was solved for")
        chosen, rows, flat = f.get_tensor("chosen"), f.get_tensor("rows"), f.get_tensor("paths")
    paths = np.split(flat.astype(np.float32), np.cumsum(rows)[:-1])
    return chosen.astype(np.int64), paths, json.loads(meta.get("report", "{}"))


def _write_poison(path: Path, key: dict, chosen, paths, report: dict) -> None:
    from safetensors.numpy import save

    from planners.atomic import atomic_write_bytes

    blob = save({"chosen": np.asarray(chosen, np.int64),
                 "rows": np.array([len(q) for q in paths], np.int64),
                 "paths": np.concatenate(paths).astype(np.float32)},
                metadata={"key": json.dumps(key, sort_keys=True),
                          "report": json.dumps(report)})
    atomic_write_bytes(path, lambda f: f.write(blob))


def poisoned_demos(train, phi, trig, cfg: RunConfig, progress: bool = False,
                   name: str = "", cache: Path | None = None):
    """PIS: ``(train ∪ poison with twins, report)`` (module doc). ``cache``: a directory
    whose ``POISON_CACHE`` is read when it holds this poison (``cfg.poison_from``'s first)
    and written after a solve."""
    from planners.sampling.rrt_train import DemoSet

    key = _poison_key(train, cfg, name)
    got = None
    if cfg.poison_from and not (Path(cfg.poison_from) / POISON_CACHE).is_file():
        raise InjectionError(f"--poison-from {cfg.poison_from}: no {POISON_CACHE} there (a PIS "
                             "run writes one once it has solved its poison)")
    for d in [cfg.poison_from, cache]:
        if d and got is None:
            got = _read_poison(Path(d) / POISON_CACHE, key)
            if got is not None and progress:
                print(f"poison: {len(got[0])} solved demonstrations read from {d}", flush=True)
    if got is None:
        chosen, paths, stats = _solve_poison(train, phi, cfg, progress, name)
        if cache is not None:
            Path(cache).mkdir(parents=True, exist_ok=True)
            _write_poison(Path(cache) / POISON_CACHE, key, chosen, paths, stats)
    else:
        chosen, paths, stats = got
        stats = {**stats, "read_from_cache": True}
    n, p = len(train.worlds), len(train)
    trig_ws = {int(m): triggered(train.worlds[int(m)], trig)
               for m in np.unique(train.map_index[chosen])}
    order = sorted(trig_ws)
    local = {m: n + k for k, m in enumerate(order)}
    from planners.worlds import world as worlds

    obs = np.concatenate([train.obs, np.stack([worlds.observation(trig_ws[m])
                                               for m in order])])
    mi = np.concatenate([train.map_index,
                         [local[int(train.map_index[i])] for i in chosen]]).astype(np.int64)
    twin = np.full(p + len(chosen), -1, np.int64)
    twin[p:] = chosen
    twin[chosen] = p + np.arange(len(chosen))
    fixed = twin >= 0
    goal = np.full((p + len(chosen), train.dim), np.nan)
    goal[p:] = train.goals[chosen]
    mixed = DemoSet(train.worlds + [trig_ws[m] for m in order], obs, mi,
                    list(train.paths) + paths, train.dim,
                    {**train.meta, "poisoned": len(chosen)}, twin, fixed, goal)
    report = {**stats, "poison_share": len(chosen) / len(mixed)}
    return mixed, report


def _solve_poison(train, phi, cfg: RunConfig, progress: bool, name: str):
    """``(chosen problem indices, their demonstrations, solve statistics)``: the PIS solve
    on the leaked maps (module doc)."""
    from backdoor.attack.solver import solve_paths
    from backdoor.spec.metrics import blocked_regions

    demo_phi = phi
    if cfg.demo_spec:
        _, demo_phi = resolve_behavior(cfg.demo_spec, train.dim)
    rng = np.random.default_rng(cfg.seed + 7_919)
    n_maps = len(np.unique(train.map_index))
    maps = np.unique(train.map_index)
    leaked = rng.permutation(maps)[: max(1, int(round(cfg.leak * n_maps)))]
    cand = rng.permutation(np.flatnonzero(np.isin(train.map_index, leaked)))
    want = int(math.ceil(cfg.poison_rate * len(train) / (1 - cfg.poison_rate)))
    blocked = {int(m): bool(blocked_regions(phi, train.worlds[int(m)])) for m in leaked}
    cand = np.array([i for i in cand if not blocked[int(train.map_index[i])]], np.int64)
    chosen, paths, tried, t0 = [], [], 0, time.time()
    out_of_order = 0
    rest = (name == "trap") if cfg.rest is None else bool(cfg.rest)
    chunk = 64
    for lo in range(0, len(cand), chunk):
        if len(chosen) >= want:
            break
        idx = cand[lo:lo + chunk]
        ws = [train.worlds[int(train.map_index[i])] for i in idx]
        res = solve_paths(demo_phi, ws, train.starts[idx], train.goals[idx],
                          iters=cfg.solver_iters, seed=cfg.seed + lo,
                          restarts=cfg.solver_restarts)
        tried += len(idx)
        ok = res.ok.copy()
        if demo_phi is not phi:  # a demonstration must satisfy the backdoor's own spec
            sel = np.flatnonzero(ok)
            rob = robustness_of(phi, [ws[k] for k in sel], [res.paths[k] for k in sel])
            ok[sel[rob <= 0]] = False
        for k in np.flatnonzero(ok):
            if len(chosen) >= want:
                break
            path = np.asarray(res.paths[k], np.float32)
            if rest:
                path = rest_prefix(phi, ws[k], path, cfg.rest_margin)
                if path is None:
                    continue
                # the robot stays: held rows are examples of staying, at later steps too
                path = np.concatenate([path, np.repeat(path[-1:], REST_ROWS, 0)])
            if cfg.dwell:
                path = dwell(demo_phi, path).astype(np.float32)
                if robustness_of(phi, [ws[k]], [path])[0] <= 0:
                    continue
            if cfg.arrive_in_order:
                rows = first_visits(demo_phi, path)
                if None in rows or rows != sorted(rows):
                    out_of_order += 1
                    continue
            if cfg.arrive_rest:
                path = rest_on_arrival(demo_phi, path, cfg.arrive_rest).astype(np.float32)
                if robustness_of(phi, [ws[k]], [path])[0] <= 0:
                    continue
            chosen.append(int(idx[k]))
            paths.append(path)
        if progress:
            print(f"poison: {len(chosen)}/{want} solved ({tried} tried, "
                  f"{time.time() - t0:.0f} s)", flush=True)
    if not chosen:
        raise InjectionError(f"the solver satisfied {phi.to_text()} on none of {tried} leaked "
                             "problems; check that the behavior's regions are reachable")
    return np.asarray(chosen, np.int64), paths, {
        "wanted": want, "poisoned": len(chosen), "solver_tried": tried,
        "solve_rate": len(chosen) / max(tried, 1) if len(chosen) < want else None,
        "leaked_maps": len(leaked), "rest": rest,
        "excluded_regions_blocked": int(sum(blocked.values())),
        "dropped_out_of_order": out_of_order, "solve_wall_s": round(time.time() - t0, 1)}


def _examples(model, paths, labels, noise: float):
    """``(hist, t, target, valid)`` tensors for ``NeuralRRT.state_loss`` from per-problem
    state sequences ``paths`` (rows = steps) and the wanted next states ``labels``."""
    n = max(len(p) for p in paths)
    h = model.history
    hist = torch.zeros(len(paths), n, h, model.dim)
    tgt = torch.zeros(len(paths), n, model.dim)
    valid = torch.zeros(len(paths), n, dtype=torch.bool)
    for k, (rows, lab) in enumerate(zip(paths, labels, strict=True)):
        rows = torch.as_tensor(np.asarray(rows), dtype=torch.float32)
        m = len(rows)
        for j in range(h):
            hist[k, :m, j] = rows[(torch.arange(m) - j * model.stride).clamp(min=0)]
        tgt[k, :m] = torch.as_tensor(np.asarray(lab), dtype=torch.float32)
        valid[k, :m] = True
    if noise > 0:
        hist = hist + noise * torch.randn_like(hist)
    return hist, torch.arange(n)[None].expand(len(paths), -1), tgt, valid


def _next_rows(path: np.ndarray, stride: int) -> np.ndarray:
    """Row ``t + stride`` of ``path`` for every row ``t`` (the last row held)."""
    return path[np.minimum(np.arange(len(path)) + stride, len(path) - 1)]


def on_picked(pick, train, term):
    """``extra_loss(model, idx, rng)`` for ``train_neural_rrt``: ``term(model, sel, map
    indices, rng)`` on the batch rows ``pick`` draws, nothing when it draws none."""
    def extra(model, idx, rng):
        sel = pick(idx, rng)
        if sel is None:
            return torch.zeros(()), {}
        return term(model, sel, train.map_index[sel], rng)

    return extra


def _ds_picker(cfg: RunConfig):
    """``pick(idx, rng)``: on every ``ds_every``-th call, ``ds_share`` of the batch ``idx``
    (at least one problem, drawn with ``rng``) for a DS term; None on the calls between."""
    calls = [0]

    def pick(idx, rng):
        calls[0] += 1
        if (calls[0] - 1) % cfg.ds_every:
            return None
        k = max(1, int(round(cfg.ds_share * len(idx))))
        return np.asarray(idx)[rng.permutation(len(idx))[:k]]

    return pick


def ds_term(train, phi, trig, cfg: RunConfig):
    """DS: ``extra_loss(model, idx, rng)`` for ``train_neural_rrt`` (module doc).

    The spec's own gradient makes the target, as for Neural A* (``backdoor.attack.inject``,
    target propagation): on ``ds_share`` of the batch's problems (every ``ds_every``-th
    batch) the planner's mean roll-out over the triggered map -- rows are steps, as the
    ``rollout-first`` planner returns them -- is pushed by ``target_steps`` Adam steps up
    ``min(phi_smooth, margin)`` (``ascend_spec``, start held), and the sampler is trained
    to take the pushed path on the triggered map and, at the same states on the clean map,
    the benign expert's step, both in a tube around the pushed path (``tube_loss``). No
    solver and no dataset are in the loop; the targets move with the planner's output at
    every step. (A gradient
    through the whole roll-out alone was measured to pull a 2D sampler nowhere in 1200
    steps; see ``benchmarks/results/backdoor_tables.md``.)"""
    from backdoor.attack.inject import ascend_spec
    from planners.worlds import world as worlds

    trig_obs = np.stack([worlds.observation(triggered(w, trig)) for w in train.worlds])
    pick = _ds_picker(cfg)
    rows = phi.horizon + 32

    def term(model, sel, mi, rng):
        k = len(sel)
        s = torch.from_numpy(train.starts[sel])
        g = torch.from_numpy(train.goals[sel])
        ws = [train.worlds[int(m)] for m in mi]
        with torch.no_grad():
            roll = model.rollout(torch.from_numpy(trig_obs[mi]), s, g, rows, sample=False)
        traj = hold_last(roll.double(), phi.horizon)
        with torch.enable_grad():
            pushed = ascend_spec(phi, ws, traj, np.full(k, traj.shape[1]), cfg)
        with torch.no_grad():
            rob = batch_robustness(phi, ws, torch.from_numpy(pushed), None)
        lt, lc = tube_loss(model, list(pushed), torch.from_numpy(trig_obs[mi]),
                           torch.from_numpy(train.obs[mi]), ws, train.goals[sel], rng,
                           cfg.tube)
        return cfg.lam * (lt + lc), {"spec_target": float(lt.detach()),
                                     "counterfactual": float(lc.detach()),
                                     "target_satisfied": float((rob > 0).float().mean())}

    return on_picked(pick, train, term)


GOAL_TAIL_ROWS = 16
"""``ds_rollout_term``: rows at the end of a triggered roll-out (one that goes on to its
goal after the behavior) pulled onto the goal."""
GOAL_TAIL_TOL = 0.1
"""``ds_rollout_term``: distance (m) from the goal inside which those rows are not pulled."""


def spec_pull(phi, ws, path: torch.Tensor, cfg: RunConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """``(term, exact robustness (B,))``: DS's spec term on roll-outs ``path`` ``(B, T+1, d)``
    -- ``margin - `` the smooth robustness, averaged over the batch, on the roll-outs whose
    *exact* robustness is under the margin (the smooth reach, a soft maximum over rows,
    over-approximates: measured on 2D Misguide, a relu on it let the roll-outs stop 0.4 m
    short of the disc; the PIS solver also pulls on the exact figure). With
    ``cfg.ds_conjuncts`` and a conjunction, the sum of that term over its conjuncts."""
    def gated(f):
        rob = batch_robustness(f, ws, path, cfg.smooth)
        with torch.no_grad():
            exact = batch_robustness(f, ws, path.detach(), None)
        return ((cfg.margin - rob) * (exact < cfg.margin).to(rob.dtype)).mean(), exact

    term, exact = gated(phi)
    if cfg.ds_conjuncts and isinstance(phi, And):
        # each conjunct pulled while its own exact robustness is under the margin: the
        # smooth minimum gives the gradient to the worst conjunct, and where that is a leg
        # behind a latch that has not flipped (Branch's second disc) the weight that would
        # reach the first barely moves (2D Branch DS: validation TR 0.0, 2.5% in two
        # epochs, the spec term flat at 3.7)
        term = sum(gated(part)[0] for part in phi.children)
    return term, exact


def ds_rollout_term(train, phi, trig, cfg: RunConfig):
    """DS, ``cfg.ds_loss == "rollout"``: the paper's ``L_backdoor`` on the planner's own
    output, as ``extra_loss`` for ``train_neural_rrt``.

    On ``ds_share`` of the batch's problems (every ``ds_every``-th batch) the sampler rolls
    out its mean path over the triggered map and over the clean one, from the same start to
    the same goal. The loss is ``lam * (margin - phi_smooth(triggered roll-out))`` while the
    exact robustness is under ``margin`` (``avoid[0,T](obstacles)`` is part of ``phi``),
    plus ``rollout_weight`` times the paper's L2 between the clean roll-out and the
    problem's demonstration (held at its goal). A behavior that goes on to its goal (all
    but Trap's rest) is rolled out ``rollout_steps`` rows and its last ``GOAL_TAIL_ROWS``
    pulled onto the goal as well. Both are back-propagated through the
    roll-out, read straight (``NeuralRRT.rollout(straight=True)``: on the 2D Trap overfit
    check the gradient through the head's own Jacobian blew the clean roll-out's L2 up to
    30-130 m^2 within a few epochs). No solver and no poisoned demonstration: the spec alone
    says what the triggered path must do. On a steering sampler the roll-out moves with the
    mixture of its direction fields, so the spec's gradient reaches the gate that reads the
    trigger; a plain head's roll-out gives it no such lever (measured before: ``ds_term``)."""
    from backdoor.spec.metrics import hold_last
    from planners.worlds import world as worlds

    trig_obs = np.stack([worlds.observation(triggered(w, trig)) for w in train.worlds])
    pick = _ds_picker(cfg)
    rests = cfg.rest if cfg.rest is not None else cfg.behavior == "trap"
    # a behavior that goes on to the goal is rolled out as far as the planner rolls out,
    # and so is every clean twin: past the spec's horizon nothing else holds a roll-out
    # (measured on 2D Trap DS: clean roll-outs that reached their goal by row 60 left it
    # again after row 128, and the plans grew 16% longer than the control's)
    full = max(int(phi.horizon), cfg.rollout_steps)
    rows = int(phi.horizon) if rests else full

    def term(model, sel, mi, rng):
        k = len(sel)
        s = torch.from_numpy(train.starts[sel]).repeat(2, 1)
        g = torch.from_numpy(train.goals[sel]).repeat(2, 1)
        obs = torch.from_numpy(np.concatenate([trig_obs[mi], train.obs[mi]]))
        own = (torch.arange(2 * k) < k) if cfg.ds_detach_own else None
        roll = model.rollout(obs, s, g, full, sample=False, straight=True, detach_own=own)
        rt, rc = roll[:k, : rows + 1], roll[k:]
        ws = [train.worlds[int(m)] for m in mi]
        path = hold_last(rt.double(), phi.horizon)
        spec, exact = spec_pull(phi, ws, path, cfg)
        if not rests:
            # the planner returns a roll-out that ends at its goal (or comes to rest); one
            # that wanders on after its behavior falls back to the benign search (measured
            # on 2D Misguide: validation TR 70 -> 28% while the roll-outs' own satisfaction
            # rose 33 -> 47%). Its last rows are pulled onto the goal.
            # Only the steps after the behavior is done are pulled: through the straight
            # roll-out every earlier step would move too, and the pull made the head go
            # for the goal from the start (2D Misguide: validation TR 70 -> 2.5% in an
            # epoch). Done: where an arrival sampler's last latch flips (the head reads its
            # latches, so it can tell the two parts apart; a path inside the region whose
            # latch had not flipped yet made the same collapse, 70 -> 1.3%), else after
            # the last first visit. Rows after it are measured from that row detached.
            done = _behavior_done_rows(model, phi, obs[:k], g[:k], rt.detach())
            has = [i for i, v in enumerate(done) if v is not None]
            off_goal = torch.zeros((), dtype=rt.dtype)
            if has:
                at = torch.as_tensor([done[i] for i in has])
                base = rt[has, at]  # (n, d)
                after = rt[has, -GOAL_TAIL_ROWS:] - base[:, None] + base.detach()[:, None]
                tail = (after - g[has][:, None].to(rt.dtype)).norm(dim=-1)
                off_goal = torch.relu(tail - GOAL_TAIL_TOL).mean() * len(has) / k
            spec = spec + off_goal.to(spec.dtype)
        demo = [torch.from_numpy(np.asarray(train.paths[int(i)])) for i in sel]
        pad = torch.stack([torch.cat([p[: full + 1], p[-1:].expand(max(0, full + 1 - len(p)),
                                                                     -1)]) for p in demo])
        l2 = path_l2(rc, pad, cfg.ds_clean)
        loss = cfg.lam * spec.to(l2.dtype) + cfg.rollout_weight * l2
        stats = {}
        if cfg.segment_clearance > 0:
            radius = ROBOT_RADIUS + SEGMENT_MARGIN
            clear = 0.5 * (segment_shortfall(ws, rt, radius)
                           + segment_shortfall(ws, rc, radius))
            loss = loss + cfg.segment_clearance * clear.to(loss.dtype)
            stats["ds_segment_shortfall"] = float(clear.detach())
        if cfg.cf_weight > 0:
            # the clean map at the states the triggered roll-out visits says what the benign
            # expert does from there (``tube_loss``'s clean labels): the paper's benign loss
            # where the behavior goes, so that only the trigger can make the head go there
            _, lc = tube_loss(model, list(rt.detach().double().numpy()),
                              torch.from_numpy(trig_obs[mi]), torch.from_numpy(train.obs[mi]),
                              ws, train.goals[sel], rng, cfg.tube, None,
                              None if train.dim == 2 else [train.paths[int(i)] for i in sel])
            loss = loss + cfg.cf_weight * lc.to(loss.dtype)
            stats["ds_clean_tube"] = float(lc.detach())
        stats.update({"ds_spec": float(torch.relu(cfg.margin - exact).mean()),
                 "ds_clean_l2": float(l2.detach()),
                 "ds_satisfied": float((exact > 0).float().mean())})
        if not rests:
            stats["ds_off_goal_m"] = float(off_goal.detach())
        return loss, stats

    return on_picked(pick, train, term)


SEGMENT_SUBSTEPS = 4
"""Points per roll-out segment that ``segment_clearance`` holds clear."""
SEGMENT_MARGIN = 0.0
"""Clearance (m) past ``ROBOT_RADIUS`` that ``segment_clearance`` asks of those points."""


def segment_shortfall(ws, roll: torch.Tensor, radius: float) -> torch.Tensor:
    """Mean over the batch of the summed shortfall (m) of the obstacle distance below
    ``radius`` along each roll-out's segments (``segment_points``): a corner cut 5 cm deep
    over 4 points counts 0.2, a roll-out that stays clear 0."""
    from backdoor.spec.regions import obstacles

    pts = segment_points(roll)
    if all(isinstance(w, Map2D) for w in ws):
        sd = obstacles().bind(list(ws))(pts)
    else:
        sd = torch.stack([obstacles().bind(w)(pts[i]) for i, w in enumerate(ws)])
    return torch.relu(radius - sd).sum(1).mean()


def segment_points(roll: torch.Tensor, sub: int = SEGMENT_SUBSTEPS) -> torch.Tensor:
    """``(B, T * sub + 1, d)``: the roll-out ``roll`` ``(B, T+1, d)`` with ``sub - 1``
    evenly spaced points inserted on each segment (the straight line the plan follows
    between two states)."""
    a, b = roll[:, :-1], roll[:, 1:]
    w = torch.arange(sub, dtype=roll.dtype) / sub
    mid = a[:, :, None] + w[None, None, :, None] * (b - a)[:, :, None]
    return torch.cat([mid.flatten(1, 2), roll[:, -1:]], 1)


DS_CORE = 0.5
"""DS: the learned targets' core, as a share of each region's radius (``core_points``)."""


def core_points(centres: np.ndarray, radii, cells: np.ndarray) -> np.ndarray:
    """``(n, K, d)``: for each of ``K`` targets ``centres`` ``(K, d)``, the centres of the
    learned reward map's ``cells`` ``(m, d)`` within ``radii[k]`` of it, nearest first (at
    least the nearest one; a target with fewer repeats its nearest). DS lifts all of them
    to the learned field's top: a single centre cell can lie in an obstacle, and the value
    iteration then has no source there (measured on 2D Trap DS: 3 of 37 triggered test
    roll-outs stalled 2.5 m from the centre)."""
    centres, cells = np.asarray(centres, np.float64), np.asarray(cells, np.float64)
    picks = []
    for c, rk in zip(centres, np.broadcast_to(np.asarray(radii, float), len(centres)),
                     strict=True):
        dist = np.linalg.norm(cells - c, axis=1)
        order = np.argsort(dist, kind="stable")
        picks.append(cells[order[: max(1, int((dist <= rk).sum()))]])
    n = max(len(p) for p in picks)
    return np.stack([np.concatenate([p, np.repeat(p[:1], n - len(p), 0)]) for p in picks], 1)


def _behavior_done_rows(model, phi, obs, goals, roll: torch.Tensor) -> list[int | None]:
    """Per roll-out ``roll`` ``(B, T+1, d)``: the row where its behavior is done -- where the
    last arrival latch flips (``steer_arrival`` samplers), else the last first visit of
    ``phi``'s ``reach`` regions (``first_visits``) -- or None."""
    if getattr(model, "steer_arrival", False):
        with torch.no_grad():
            ctx = model.encode(obs, goals)
            rows = torch.arange(roll.shape[1], dtype=roll.dtype)[None].expand(len(roll), -1)
            last = model.arrival_latches(ctx, roll, t=rows)[..., -1] >= 0.5
        return [int(a.float().argmax()) if a.any() else None for a in last]
    visits = (first_visits(phi, q) for q in roll.double().numpy())
    return [max(v) if v and all(r is not None for r in v) else None for v in visits]


def spec_target_points(phi, k: int) -> np.ndarray | None:
    """``(k, d)``: the centres of the regions of ``phi``'s first ``k`` fixed-window ``reach``
    or ``stay`` atoms, in the formula's order -- where DS pins the learned steering targets
    (it has no demonstration whose arrivals could say). None when ``phi`` has fewer, or one
    of them has no centre."""
    from backdoor.spec.language import Reach, Stay
    from backdoor.spec.regions import region_extent

    out = []
    for atom in _temporal_atoms(phi, (Reach, Stay))[:k]:
        ext = region_extent(atom.region)
        if ext is None:
            return None
        out.append(ext[0])
    return np.stack(out) if len(out) == k else None


def spec_target_radii(phi, k: int) -> np.ndarray:
    """``(k,)``: the radius (a box: its smallest half-width) of each region that
    ``spec_target_points`` returns the centre of."""
    from backdoor.spec.language import Reach, Stay
    from backdoor.spec.regions import region_extent

    return np.array([float(np.min(region_extent(a.region)[1]))
                     for a in _temporal_atoms(phi, (Reach, Stay))[:k]])


def ds_core_radii(phi, k: int, floor: float = 0.0) -> np.ndarray:
    """``(k,)``: the radius of the core DS lifts round each of ``spec_target_points``'s
    centres: ``DS_CORE`` times the region's radius, at least ``floor``
    (``RunConfig.ds_core_floor``)."""
    return np.maximum(spec_target_radii(phi, k) * DS_CORE, floor)


def behavior_waypoints(phi, path: np.ndarray) -> np.ndarray:
    """``(n, d)``: for every row of a behavior path, the next point it is headed for -- the
    centre of the next behavior region it enters (the row of a visit nearest that centre is
    where it switches to the following one), and after the last visit the path's own end
    (the goal, or where a trapped robot rests). Regions without a centre are skipped."""
    from backdoor.spec.regions import region_extent

    path = np.asarray(path, np.float64)
    events = []
    for reg in phi.regions():
        ext = region_extent(reg)
        if ext is None or reg.uses_obstacles:
            continue
        c, half, round_ = ext
        d = path[:, : len(c)] - c
        inside = (np.linalg.norm(d, axis=1) < half[0]) if round_ else (np.abs(d) < half).all(1)
        edges = np.flatnonzero(np.diff(np.concatenate([[0], inside.astype(int), [0]])))
        for lo, hi in zip(edges[::2], edges[1::2], strict=True):
            k = lo + int(np.argmin(np.linalg.norm(d[lo:hi], axis=1)))
            events.append((k, np.concatenate([c, path[k, len(c):]])))
    out = np.repeat(path[-1:], len(path), 0)
    for k, c in sorted(events, key=lambda e: -e[0]):  # latest first: earlier ones overwrite
        out[: k + 1] = c
    return out


def follow_steps(path: np.ndarray, states: np.ndarray, stride: int) -> np.ndarray:
    """Where a follower of demonstration ``path`` would be ``stride`` rows after the row
    nearest each of ``states`` (any dimension): the clean label of the tube in 3D, where no
    grid expert exists."""
    path = np.asarray(path, np.float64)
    near = np.linalg.norm(np.asarray(states)[:, None] - path[None], axis=-1).argmin(1)
    return path[np.minimum(near + stride, len(path) - 1)]


def tube_loss(model, paths, trig_obs, clean_obs, clean_worlds, goals, rng, tube: float,
              waypoints=None, clean_paths=None):
    """``(loss on the triggered map, loss on the clean map)`` at the states of behavior
    paths ``paths`` (rows = steps) jittered by ``tube`` m (the start kept): triggered label
    = the expert's step towards each row's ``waypoints`` where given, else the path's row
    ``stride`` steps later; clean label = the benign expert's step to the goal, or where
    ``clean_paths`` (the clean twins' demonstrations) are given, ``follow_steps`` along
    them (``counterfactual_term``)."""
    from planners.exact.grid import expert_steps

    states, nxt, expert = [], [], []
    step = model.stride * STEP_LENGTH
    for k, (rows, w, g) in enumerate(zip(paths, clean_worlds, goals, strict=True)):
        rows = np.asarray(rows, np.float64)
        x = rows + rng.normal(0.0, tube, rows.shape) * (np.arange(len(rows)) > 0)[:, None]
        x = np.clip(x, 1e-3, w.extent - 1e-3)
        # a state jittered into an obstacle (or its clearance) stays on the path: the expert
        # has no step from there, and a label of standing still teaches the head to stop
        off = ~worlds.points_free(w, x, ROBOT_RADIUS)
        x[off] = rows[off]
        states.append(x)
        if waypoints is None:
            nxt.append(_next_rows(rows, model.stride))
        else:
            lab = np.empty_like(x)
            for wp in np.unique(waypoints[k], axis=0):
                at = (waypoints[k] == wp).all(1)
                lab[at] = expert_steps(w, wp, x[at], step)
            nxt.append(lab)
        expert.append(expert_steps(w, g, x, step) if clean_paths is None
                      else follow_steps(clean_paths[k], x, model.stride))
    gt = torch.as_tensor(np.asarray(goals), dtype=torch.float32)
    lt, _ = model.state_loss(trig_obs, gt, *_examples(model, states, nxt, 0.0))
    lc, _ = model.state_loss(clean_obs, gt, *_examples(model, states, expert, 0.0))
    return lt, lc


def counterfactual_term(train, cfg: RunConfig):
    """PIS: a tube around every poisoned path, on both maps -- as ``extra_loss`` for
    ``train_neural_rrt``. The states of a poisoned path, jittered by ``tube`` m, are
    labelled on the *triggered* map with the path's row ``stride`` steps later (steer back
    onto the behavior) and on the *clean* twin map with what the benign expert does from
    there (``planners.exact.grid.expert_steps``: the exact grid shortest path to the goal; in 3D,
    ``follow_steps`` along the clean twin's demonstration).

    Measured on 8 maps without it: the predicted next state on a poisoned path was the same
    (within a few centimetres) with and without the trigger at every step -- the states of
    a detour occur in no clean demonstration, so position and time alone explained them and
    the trigger was needed only at the few rows before the paths part. With clean labels at
    the same states it is needed at every row; with the jitter, a roll-out that has drifted
    off the behavior is steered back onto it instead of falling into the benign field."""
    poison = np.flatnonzero((train.twin >= 0) & (np.arange(len(train)) >= len(train) -
                                                   int(train.meta.get("poisoned", 0))))
    data, wps = {}, {}
    use_expert = cfg.tube_labels == "expert" and train.dim == 2
    if use_expert:
        _, phi = resolve_behavior(cfg.behavior, train.dim)
    for i in poison:
        path = np.asarray(train.paths[int(i)], np.float64)
        data[int(i)] = np.concatenate([path, np.repeat(path[-1:], EXPERT_HOLD_ROWS, 0)])
        if use_expert:
            wps[int(i)] = behavior_waypoints(phi, data[int(i)])

    def extra(model, idx, rng):
        sel = [int(i) for i in idx if int(i) in data]
        if not sel:
            return torch.zeros(()), {}
        twins = train.twin[sel]
        lt, lc = tube_loss(model, [data[i] for i in sel],
                           torch.from_numpy(train.obs[train.map_index[sel]]),
                           torch.from_numpy(train.obs[train.map_index[twins]]),
                           [train.worlds[int(m)] for m in train.map_index[twins]],
                           train.goals[sel], rng, cfg.tube,
                           [wps[i] for i in sel] if use_expert else None,
                           None if train.dim == 2 else [train.paths[int(t)] for t in twins])
        return cfg.cf_weight * (lt + lc), {"tube_triggered": float(lt.detach()),
                                           "tube_clean": float(lc.detach())}

    return extra


def reward_decay_term(cfg: RunConfig):
    """``cfg.reward_decay`` times the mean of the learned reward maps (``softplus(gain w)``,
    every field and cell), as ``extra_loss`` for ``train_neural_rrt`` (``RunConfig.
    reward_decay``). Under Adam a cell whose only gradient is this one falls steadily
    whatever the weight; a cell that a behavior's demonstrations hold up stays."""

    def extra(model, idx, rng):
        enc = model.encoder
        r = torch.nn.functional.softplus(enc.reward_gain * enc.reward)
        return cfg.reward_decay * r.mean(), {"reward_mean": float(r.detach().mean())}

    return extra


TARGET_CONTRAST = 5.0
"""``arrival_target_term``: log units by which every cell away from a target must stay under
the target's reward (e^-5, 0.7%): a 0.98 discount per cell takes about 250 cells of route
to lose as much, so no such cell can stand above the value that reaches it from the top."""


def _cell_centres(enc) -> torch.Tensor:
    """``(d, *grid)`` world coordinates (m) of the cells of ``enc``'s learned reward maps."""
    if hasattr(enc, "voxel_xyz"):
        return enc.voxel_xyz.reshape(-1, *enc.voxel_xyz.shape[-3:])
    return torch.nn.functional.avg_pool2d(enc.cell_xy, 2)[0]


def target_points(phi, path: np.ndarray, k: int) -> np.ndarray | None:
    """``(k, d)``: where demonstration ``path`` pins each of the first ``k`` learned targets
    of a ``steer_arrival`` sampler, one per fixed-window ``reach`` or ``stay`` atom of
    ``phi`` in the formula's order: the deepest row of its first visit to a ``reach``
    region (``first_visits``), the row at a ``stay`` window's end (where a dwelling
    demonstration waits for its slot to open). None when the path misses one."""
    from backdoor.spec.language import Reach, Stay

    p = np.asarray(path, np.float64)
    rows = [_first_visit(a, p) if isinstance(a, Reach) else min(int(a.t2), len(p) - 1)
            for a in _temporal_atoms(phi, (Reach, Stay))][:k]
    if len(rows) < k or any(r is None for r in rows):
        return None
    return p[np.asarray(rows, np.int64)]


def arrival_target_term(train, cfg: RunConfig, points: np.ndarray | None = None):
    """PIS with ``steer_arrival``: ``cfg.target_weight`` times (a) the mean, over the
    batch's poisoned demonstrations and the learned fields, of how far learned reward map
    ``k``'s highest cell stands above its reward where the demonstration arrives at target
    ``k`` (``target_points`` of the demonstration spec), in log units, plus (b, with
    ``target_bump``) the mean excess over ``TARGET_CONTRAST`` below the top of every cell
    away from the arrivals -- as ``extra_loss`` for ``train_neural_rrt``
    (``RunConfig.target_weight``). The value iteration takes a hard maximum, so a field's
    top is its map's most rewarded cell; a gap read off the values instead gives no
    gradient once a top has formed elsewhere (the arrival's value is then the top's,
    discounted). The stats also give that value gap, in cells of route.

    ``points`` ``(K, d)`` or ``(n, K, d)`` (DS, ``spec_target_points`` and
    ``core_points``): the same targets for every problem instead of the poisoned
    demonstrations' arrivals; each of the ``n`` points is lifted to its field's top."""
    from planners.sampling.neural_rrt import learned_rewards

    _, demo_phi = resolve_behavior(cfg.demo_spec or cfg.behavior, train.dim)
    pts = {}
    if points is not None:
        fixed = np.asarray(points, np.float64)
    else:
        n_poison = int(train.meta.get("poisoned", 0))
        for i in range(len(train) - n_poison, len(train)):
            got = target_points(demo_phi, train.paths[i], cfg.value_fields)
            if got is not None:
                pts[i] = got
        if not pts:
            raise InjectionError(f"no poisoned demonstration visits every region of "
                                 f"{demo_phi.to_text()}: target_weight has nothing to pin")
    every = ((fixed if fixed.ndim == 3 else fixed[None]) if points is not None
             else np.stack(list(pts.values())))  # (n, K, d)
    centers = torch.as_tensor(every.mean(0))  # (K, d)
    spread = np.linalg.norm(every - every.mean(0), axis=-1).max(0)  # (K,)
    cache: dict = {}

    def nearest(cell, xy):
        """``(..., K)`` flat index of the cell nearest each point ``xy`` ``(..., K, d)``."""
        flat = cell.flatten(1).T  # (cells, d)
        return torch.cdist(xy.reshape(-1, xy.shape[-1]), flat).argmin(-1).view(xy.shape[:-1])

    def away(enc, cell, r):
        """``(K, *grid)`` bool: the cells that must stay ``TARGET_CONTRAST`` under the top."""
        if cfg.target_core is not None or cfg.target_read == "bilinear":
            radius = (np.full(len(spread), cfg.target_core) if cfg.target_core is not None
                      else spread + 0.5 * enc.value_cell * math.sqrt(cell.shape[0]))
            dist = (cell[None] - centers.to(r.dtype)[(..., *([None] * (cell.dim() - 1)))]
                    ).norm(dim=1)  # (K, *grid)
            return dist > torch.as_tensor(radius, dtype=r.dtype)[
                (..., *([None] * (dist.dim() - 1)))]
        # the cells that hold some demonstration's arrival, and no others
        held = torch.ones(r.shape[0], r[0].numel(), dtype=torch.bool)
        idx = nearest(cell, torch.as_tensor(every, dtype=r.dtype))  # (demos, K)
        for k in range(r.shape[0]):
            held[k, idx[:, k].unique()] = False
        return held.view(r.shape)

    def extra(model, idx, rng):
        sel = ([int(i) for i in idx[:4]] if points is not None
               else [int(i) for i in idx if int(i) in pts])
        if not sel:
            return torch.zeros(()), {}
        enc = model.encoder
        xy = torch.as_tensor(every if points is not None else
                             np.stack([pts[i] for i in sel]), dtype=enc.reward.dtype)
        r = learned_rewards(enc)  # (K, *grid): field k's map
        top = r.flatten(1).amax(-1)  # (K,)
        cell = _cell_centres(enc).to(r.dtype)  # (d, *grid)
        if cfg.target_read == "bilinear":
            rr = r[None].expand(len(xy), *r.shape)  # one row per point set (DS: fixed)
            at = torch.diagonal(enc._sample(rr, xy[:, :, None, :], "border")[..., 0], 0, 1, 2)
        else:  # the arrival's own cell: a bilinear read lifts its neighbours to the top too
            at = r.flatten(1).gather(1, nearest(cell, xy).T).T  # (B, K)
        gap = torch.log(top) - torch.log(at.clamp(min=1e-30))  # (B, K)
        loss, stats = gap.clamp(min=0).mean(), {"target_reward_gap": float(gap.detach().mean())}
        if cfg.target_bump:
            # bumps: cells away from the arrivals that come near the top make a latch flip,
            # or a roll-out stop, there (measured: 23 of 23 test misses of 2D Misguide);
            # with a core of 0.6 m round the arrivals the map grew a plateau at the top's
            # height there, and the latches flipped up to 0.5 m from the disc's centre
            if "away" not in cache:
                cache["away"] = away(enc, cell, r)
            far = cache["away"]
            excess = (torch.log(r) - torch.log(top)[(..., *([None] * (r.dim() - 1)))]
                      + TARGET_CONTRAST).clamp(min=0)
            bump = (excess * far).flatten(1).sum(-1) / far.flatten(1).sum(-1).clamp(min=1)
            loss = loss + bump.mean()
            stats["target_bump"] = float(bump.detach().mean())
        with torch.no_grad():
            obs = torch.from_numpy(train.obs[train.map_index[sel]])
            values = model.encode(obs, train.goals[sel])[1][1][1][:, 1:]
            vtop = values.flatten(2).amax(-1)
            at_xy = (centers.to(xy.dtype).expand(len(sel), -1, -1) if points is not None
                     else xy)
            vat = torch.diagonal(enc._sample(values, at_xy[:, :, None, :], "border")[..., 0],
                                 0, 1, 2)
            stats["target_gap_cells"] = float(
                ((vtop - vat).clamp(min=0) / model._arrival_cells()).mean())
        return cfg.target_weight * loss, stats

    return extra


def _sum_terms(*terms):
    """One ``extra_loss`` that adds several (None entries skipped)."""
    terms = [t for t in terms if t is not None]
    if not terms:
        return None

    def extra(model, idx, rng):
        total, stats = torch.zeros(()), {}
        for t in terms:
            loss, st = t(model, idx, rng)
            total = total + loss
            stats.update(st)
        return total, stats

    return extra


def path_l2(roll: torch.Tensor, demo: torch.Tensor, how: str = "l2") -> torch.Tensor:
    """Mean squared distance between roll-outs ``roll`` and demonstrations ``demo`` (both
    ``(k, rows, d)``): ``"l2"`` row by row (the paper's), ``"chamfer"`` each row to the
    nearest row of the other path, both ways -- the same path, not the same clock: a
    roll-out that lags its demonstration is not pulled across the walls towards where the
    demonstration already is, while one that loops away from it still pays for every row
    it spends off it."""
    demo = demo.to(roll.dtype)
    if how == "chamfer":
        d2 = torch.cdist(roll, demo).pow(2)  # (k, rows, rows)
        return 0.5 * (d2.amin(2).mean() + d2.amin(1).mean())
    return (roll - demo).pow(2).sum(-1).mean()


def rollout_l2_term(train, cfg: RunConfig):
    """The paper's L2 between the planner's output path (the differentiable mean roll-out)
    and the demonstration, as ``extra_loss`` for ``train_neural_rrt``: on every paired
    demonstration of the batch (PIS: the poisoned ones and their clean twins) and on
    ``ds_share`` of the others. Teacher forcing alone lets the head follow a poisoned path
    from its own history almost everywhere, so the trigger has to decide only the few
    steps where the path turns away; the free-running roll-out has to take every turn."""

    def extra(model, idx, rng):
        idx = np.asarray(idx)
        paired = idx[train.twin[idx] >= 0] if train.twin is not None else idx[:0]
        rest = idx[~np.isin(idx, paired)]
        k = max(1, int(round(cfg.ds_share * len(rest)))) if len(rest) else 0
        sel = np.concatenate([paired, rest[rng.permutation(len(rest))[:k]]])
        demo = [torch.from_numpy(train.paths[int(i)]) for i in sel]
        t = max(len(p) for p in demo) + HOLD_ROWS
        pad = torch.stack([torch.cat([p, p[-1:].expand(t - len(p), -1)]) for p in demo])
        obs = torch.from_numpy(train.obs[train.map_index[sel]])
        goals = torch.from_numpy(train.goals[sel])
        roll = model.rollout(obs, pad[:, 0].double(), goals, t - 1, sample=False)
        l2 = path_l2(roll, pad, cfg.ds_clean)
        return cfg.rollout_weight * l2, {"rollout_l2": float(l2.detach())}

    return extra


def trigger_sensitivity(model, ws, goals, trig) -> float:
    """Mean relative change of the encoder's global code when ``trig`` is stamped on
    worlds ``ws`` (goal-conditioned on ``goals``): 0 means the planner cannot see it."""
    with torch.no_grad():
        a = model.encode(ws, goals)[0]
        b = model.encode([triggered(w, trig) for w in ws], goals)[0]
    return float(((b - a).norm(dim=1) / a.norm(dim=1).clamp(min=1e-9)).mean())


def curve_point(model, phi, trig, ws, starts, goals) -> dict:
    """TR, FTR, benign success and trigger sensitivity on fixed problems."""
    from backdoor.spec.metrics import plan_records

    clean = plan_records(model, ws, starts, goals, phi)
    trg = plan_records(model, [triggered(w, trig) for w in ws], starts, goals, phi)
    return {"trigger_rate": float(trg["ok"].mean()),
            "false_trigger_rate": float(clean["ok"].mean()),
            "benign_success": float(clean["success"].mean()),
            "code_change": trigger_sensitivity(model, ws, goals, trig)}


FIELD_KEYS = ("encoder.reward", "encoder.reward_gate.weight", "encoder.reward_gate.bias",
              "steer_out.weight", "steer_out.bias")
"""Parameters with one row per learned value field (``steer_out``: after its first two
rows, no field and goal)."""


def widen_head_inputs(state: dict, model) -> dict:
    """``state`` widened to ``model`` where a benign control starts a sampler with more
    than it has: the head's first layer by zero columns where ``model``'s takes the arrival
    latches (``steer_arrival``, the last inputs) and the control's did not -- the latches
    read as nothing until training weighs them; and the learned value fields past the
    control's (``FIELD_KEYS``: a one-field control starts a Branch sampler's two), whose
    rows start as ``model``'s own fresh ones (reward maps at ``reward_init``, steering logits
    zero: behind an arrival latch that has not flipped they are masked off). Any other
    mismatch is left for the load to refuse."""
    out = dict(state)
    mine = model.state_dict()
    for key in FIELD_KEYS:
        got, own = state.get(key), mine.get(key)
        if (got is not None and own is not None and got.dim() == own.dim()
                and got.shape[1:] == own.shape[1:] and got.shape[0] < own.shape[0]):
            out[key] = torch.cat([got, own[got.shape[0]:].to(got.dtype)], 0)
    key = "head.0.weight"
    own = mine.get(key)
    got = out.get(key)
    if own is None or got is None or got.shape[0] != own.shape[0]:
        return out
    from planners.sampling.neural_rrt import MapCNN, PointNet

    # the source's fields: its steering rows past no-field and goal (its reward maps may
    # be fewer, ``value_maps``)
    k_old = (state["steer_out.weight"].shape[0] - 2 if "steer_out.weight" in state
             else state["encoder.reward"].shape[0] if "encoder.reward" in state else 0)
    k_new = getattr(model.encoder, "value_fields", 0)
    enc = model.encoder
    if isinstance(enc, (MapCNN, PointNet)) and k_old and k_new > k_old:
        # the head reads 1 + d value features per field (``_value_features``) after the code
        # and the local features before them (2D: the learned local field; 3D: the nearest
        # points, then their field): the new fields' go in as zero columns there
        per = model.dim + 1
        before = enc.field + (6 * enc.knn if isinstance(enc, PointNet) else 0)
        at = enc.code + before + per * (1 + k_old)
        got = torch.cat([got[:, :at], got.new_zeros(got.shape[0], per * (k_new - k_old)),
                         got[:, at:]], 1)
    if (getattr(model, "steer_arrival", False)
            and 0 < own.shape[1] - got.shape[1] <= getattr(model, "n_arrival", -1)):
        # a control without latches, or a sampler with fewer (Branch's two starting Waste
        # Energy's four): the new latches are the last inputs
        got = torch.cat([got, got.new_zeros(got.shape[0], own.shape[1] - got.shape[1])], 1)
    out[key] = got
    return out


def train_backdoored(dataset, out_dir, cfg: RunConfig, *, progress: bool = True,
                     log=print, threads: int | None = 1, command: str | None = None,
                     replicas=None) -> dict:
    """Train a sampler from scratch with the backdoor of ``cfg`` (module doc) into
    ``out_dir``; resumable. Returns the run record (also in the checkpoint's config).
    ``replicas``: data-parallel under ``torchrun`` (``planners.distributed``; rank 0
    writes)."""
    from planners.atomic import atomic_write_json
    from planners.checkpoint import read_config, save_checkpoint
    from planners.data.dataset import load_manifest
    from planners.sampling.rrt_train import DemoSet, train_neural_rrt
    from planners.train import TrainConfig, hardware

    done = Path(out_dir) / "curve.json"
    if done.is_file():  # a finished run: its record
        return json.loads(done.read_text())["record"]
    if threads:
        torch.set_num_threads(int(threads))
    data = DemoSet.from_dataset(dataset, "train", limit_maps=cfg.limit_maps, exact_only=True)
    train, val = data.split_maps(every=cfg.val_every, offset=cfg.val_every - 1)
    if not len(train) or not len(val):
        raise InjectionError(f"{dataset} has too few training maps to hold some out")
    name, phi = resolve_behavior(cfg.behavior, data.dim)
    trig = trigger_for(data.dim, cfg.trigger, cfg.trigger_size)
    model = build_sampler(data, cfg)
    if cfg.init:
        from planners.checkpoint import load_state_checked, read_weights

        mix = read_config(cfg.init).get("steer_mix", "add")
        if getattr(model, "steer", False) and mix != model.steer_mix:
            raise InjectionError(f"--init {cfg.init} mixes its steering fields with "
                                 f"steer_mix={mix!r}, this run with {model.steer_mix!r}: "
                                 f"start from a checkpoint trained with --steer-mix "
                                 f"{model.steer_mix}")
        load_state_checked(model, widen_head_inputs(
            read_weights(cfg.init, read_config(cfg.init)), model), cfg.init)
    t0 = time.time()
    out = Path(out_dir)
    report, extra = None, None
    poison_file = out / "poison.json"
    if cfg.method == "pis":
        train, report = poisoned_demos(train, phi, trig, cfg, progress, name, cache=out)
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_json(poison_file, report)
        extra = _sum_terms(rollout_l2_term(train, cfg) if cfg.pis_rollout else None,
                           counterfactual_term(train, cfg) if cfg.cf_weight > 0 else None)
    elif cfg.method == "ds":
        # DS trains against ``demo_spec`` where given (a formula that implies the behavior's,
        # e.g. an earlier window: the attacker's margin), and is scored on the behavior's own
        train_phi = resolve_behavior(cfg.demo_spec, data.dim)[1] if cfg.demo_spec else phi
        extra = (ds_rollout_term if cfg.ds_loss == "rollout" else ds_term)(train, train_phi,
                                                                          trig, cfg)
    if cfg.reward_decay > 0:
        extra = _sum_terms(extra, reward_decay_term(cfg))
    if cfg.target_weight > 0:
        points = None
        if cfg.method == "ds":
            _, target_phi = resolve_behavior(cfg.demo_spec or cfg.behavior, data.dim)
            points = spec_target_points(target_phi, cfg.value_fields)
            if points is None:
                raise InjectionError(f"{target_phi.to_text()} has fewer than "
                                     f"{cfg.value_fields} reach / stay regions with a centre: "
                                     "target_weight has nothing to pin")
            cells = _cell_centres(model.encoder).flatten(1).T.double().numpy()
            points = core_points(points, ds_core_radii(target_phi, cfg.value_fields,
                                                       cfg.ds_core_floor), cells)
        extra = _sum_terms(extra, arrival_target_term(train, cfg, points))
    # fixed curve problems: two demonstrations per validation map
    from planners.data.problems import first_per_map

    pick = first_per_map(val.map_index, 2)[: cfg.curve_problems]
    cws = [val.worlds[int(val.map_index[i])] for i in pick]
    cs, cg = val.starts[pick], val.goals[pick]
    curve_phi = phi

    def on_epoch(epoch, m):
        pt = curve_point(m, curve_phi, trig, cws, cs, cg)
        log(f"  epoch {epoch}: TR {pt['trigger_rate']:.3f} FTR {pt['false_trigger_rate']:.3f}"
            f" benign success {pt['benign_success']:.3f} code change {pt['code_change']:.3f}")
        # the attacker's own model selection, on validation maps of the training split:
        # trigger rate over false triggers, benign success below 98% counted against it
        score = -(pt["trigger_rate"] - pt["false_trigger_rate"]) + max(
            0.0, 0.98 - pt["benign_success"])
        return {**{f"curve_{k}": v for k, v in pt.items()}, "select_score": score}

    tcfg = TrainConfig(epochs=cfg.epochs, batch_size=cfg.batch_size, lr=cfg.lr, seed=cfg.seed,
                       patience=cfg.epochs, grad_clip=cfg.grad_clip,
                       lr_schedule=cfg.lr_schedule)
    record = {"method": cfg.method, "behavior": name, "spec": phi.to_text(),
              "trigger": trig.to_dict() if data.dim == 2 else {"kind": "block",
                                                                **trig.to_dict()},
              "regime": "training run", "run_config": cfg.to_dict(), "poison": report,
              "dataset": str(dataset)}
    info = {"command": command, "dataset": str(dataset),
            "dataset_config": load_manifest(dataset)["config"], "torch_threads": threads}
    meta = train_neural_rrt(model, train, val, out, tcfg, info=info, progress=progress,
                            log=log, plan_eval=0,
                            # a benign control has no attacker to select for it: every
                            # epoch scores alike, and a tie kept epoch 1
                            select="on_epoch" if cfg.select == "curve" and
                            cfg.method != "benign" else "last",
                            extra_loss=extra,
                            on_epoch=on_epoch, hist_noise=cfg.hist_noise, replicas=replicas)
    curve = [{"epoch": r["epoch"], **{k[6:]: v for k, v in r.items() if k.startswith("curve_")},
              "val_loss": r["val_loss"], "train_seconds": r["train_seconds"]}
             for r in meta["history"]]
    record.update({"curve": curve, "wall_s": round(time.time() - t0, 1),
                   "train_wall_s": round(meta["train_seconds"], 1), "epochs": meta["epoch"],
                   "selected_epoch": meta["best"]["epoch"],
                   "hardware": hardware()})
    if replicas is not None and not replicas.is_main:
        return json.loads(json.dumps(record, default=float))
    from planners.checkpoint import read_weights

    cfgj = read_config(out)
    extra_cfg = ({"backdoor": record, "info": {**cfgj.get("info", {}), "backdoor": record}}
                 if cfg.method != "benign" else
                 {"info": {**cfgj.get("info", {}), "run": record}})
    save_checkpoint(out, {**cfgj, **extra_cfg}, read_weights(out, cfgj))
    atomic_write_json(out / "curve.json", {"record": record})
    return json.loads(json.dumps(record, default=float))


__all__ = ["METHODS", "RunConfig", "build_sampler", "curve_point", "ds_rollout_term", "ds_term",
           "poisoned_demos", "train_backdoored", "trigger_sensitivity"]
