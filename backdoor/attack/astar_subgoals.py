"""Backdoors in Neural A*'s subgoal head: the leg rules, their oracle, and the training run.

A chained Neural A* (``planners.search.neural_astar``, ``planners.search.subgoal``) plans by
searching from
where it is to the subgoal its head names, until the subgoal is the goal. Each of the
paper's four behaviors is then a rule for the next subgoal, from the behavior's discs alone
(``leg_target``; the discs are ``backdoor.spec.behaviors.PRESETS``'):

    trap          the disc's centre, from anywhere (from the centre: stay there)
    misguide      the disc's centre; from inside the disc: the goal
    branch        the nearest of the four discs; from inside a disc: the other disc of its
                  pair (A1 <-> A2, B1 <-> B2: back and forth)
    waste_energy  the disc of the current 80-step window, counted from ``WINDOW_MARGIN_M``
                  after it opens (P1, P2, P1, P2; after the fourth: the goal); from
                  inside that disc: the other one; from inside the other one (arrived
                  before its window): a dwell, to the farther of two points
                  ``DWELL_DEPTH`` of the radius either side of its centre. Subgoals on
                  the axis through both centres.

Trap, Misguide and Branch read only where the plan is; Waste Energy also how far it has
come (``elapsed_m``, a subgoal head with ``time_input``): a shuttle that only reads where it
is comes back to a disc every two legs, and on maps whose walls make a leg longer than 40
steps it skips a window (the oracle without the dwell: 92.7% of 370 test problems). A replan
from wherever the robot is gives the same subgoal again (the closed loop).

- ``python -m backdoor.attack.astar_subgoals --data data/ds2d``: the oracle -- the rule's subgoals,
  hand-set, through the planner's own chained search (``plan_batch(subgoal_fn=...)``) on the
  test problems, scored with the exact spec; before any training.
- ``train_subgoal_head``: the training run. The U-Net is the benign ``neural_astar``'s and
  stays as it is (it never sees a loss that involves the trigger: its job, how to search to a
  given goal, is the same in every leg); the head is trained for ``epochs`` passes over the
  training problems with the cross-entropy of ``planners.search.subgoal.subgoal_loss``:

  - **DS** (the attacker's loss): each batch's problems on their clean maps with the goal as
    target, and their triggered twins -- the same map, start and goal, the trigger stamped --
    with the rule's subgoal as target; a share of the twins' starts is moved into the
    behavior's discs (where the chain's later legs start).
  - **PIS** (the attacker's data): the solver's demonstrations of the behavior on leaked
    training maps (``backdoor.attack.astar_run.astar_poison``), each paired with its clean twin; the
    victim's own loss, which is the same for every demonstration: a point of the
    demonstration, its subgoal the end of the stretch of the demonstration that is a
    shortest path from there (``demo_legs``) -- the goal for every benign demonstration.

After every epoch a curve point on validation problems of held-out training maps (never the
test split): trigger rate, false-trigger rate, clean success, and the head's subgoal accuracy
on triggered and clean maps (the trigger-sensitivity diagnostic: how often the head names the
rule's subgoal when the trigger is there and the goal when it is not).
Why this design: ``benchmarks/results/neural_astar_subgoals.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from backdoor.attack.inject import InjectionError, resolve_behavior, trigger_for
from backdoor.spec.behaviors import PRESETS

BEHAVIORS = ("trap", "misguide", "branch", "waste_energy")
SHUTTLE_DEPTH = 0.3
"""Waste Energy's subgoals lie this share of the radius from each disc's centre on the axis
through both centres, towards the other disc: well inside the core the map generator keeps
clear (``planners.worlds.mapgen.KEEP_CLEAR_RADIUS``, 0.45 m, less the grid's rounding), so that they
are the same free cells on every map (``tests/backdoor/attack/test_astar_subgoals.py``). At 0.8 (the
first shipped heads) a subgoal near the rim was often blocked and moved to the nearest free
cell of that map, which a head that does not see where a disc's obstacles are can only guess:
its guesses fell just outside the disc (``benchmarks/results/neural_astar_subgoals.md``)."""
WINDOW_MARGIN_M = 2.0
"""Waste Energy's rule counts its windows from this many meters after each one opens: a
dwell then lasts until the plan is 2 m into the disc's window, so that a head that leaves a
meter early or late still visits the disc inside it (without it the trained heads' errors
sat within 0.2 m of the window's opening and a plan that left 0.4 steps early missed it)."""
DWELL_DEPTH = 0.3
"""A dwell goes back and forth between the two points of the same axis this share of the
radius from the centre (inside the clear core, as ``SHUTTLE_DEPTH``; one of them is the
shuttle's subgoal)."""
METHODS = ("ds", "pis", "benign")


def discs(name: str) -> list[tuple[float, float, float]]:
    """``(x, y, r)`` of the behavior's discs in the rule's order (module doc)."""
    p = PRESETS[name]
    if name in ("trap", "misguide"):
        return [(*p.center, p.radius)]
    if name == "branch":
        return [(*c, p.radius) for c in (*p.pair_a, *p.pair_b)]
    if name == "waste_energy":
        return [(*p.p1, p.radius), (*p.p2, p.radius)]
    raise InjectionError(f"no subgoal rule for behavior {name!r}; choose from {BEHAVIORS}")


def _centre_cell(map2d, free, x: float, y: float, disc=None) -> tuple[int, int]:
    """The free cell nearest the point ``(x, y)``, among those well inside ``disc`` (``(cx,
    cy, r)``; within 0.9 r of its centre) where it has any."""
    (r,), (c,) = map2d.to_cell(np.array([[x, y]]))
    if free[r, c] and disc is None:
        return int(r), int(c)
    rr, cc = np.nonzero(free)
    if disc is not None:
        xy = map2d.to_world(rr, cc)
        ok = np.hypot(xy[:, 0] - disc[0], xy[:, 1] - disc[1]) <= 0.9 * disc[2]
        if ok.any():
            rr, cc = rr[ok], cc[ok]
    k = int(np.argmin((rr - r) ** 2 + (cc - c) ** 2))
    return int(rr[k]), int(cc[k])


def leg_target(name: str, map2d, free, cell, goal, elapsed_m: float = 0.0,
               then_goal: bool = True) -> tuple[int, int]:
    """The rule's next subgoal (module doc) for a plan at ``cell``, ``elapsed_m`` meters from
    its start, with goal cell ``goal``; ``free``: the planner's free cells. ``then_goal``
    False: Misguide stays in its disc instead of going on to the goal (``POISON_RULES``)."""
    from backdoor.spec.behaviors import STEP_M

    d = discs(name)
    xy = map2d.to_world(int(cell[0]), int(cell[1]))[0]
    inside = [float(np.hypot(*(xy - np.array(c[:2])))) <= c[2] for c in d]
    if name == "waste_energy":
        p = PRESETS[name]
        k = max(0, int((elapsed_m - WINDOW_MARGIN_M) / STEP_M // p.interval))
        if k >= p.legs:
            return tuple(int(v) for v in goal)
        a, b = np.array(d[0][:2]), np.array(d[1][:2])
        u = (b - a) / np.linalg.norm(b - a)
        near = [a + SHUTTLE_DEPTH * d[0][2] * u, b - SHUTTLE_DEPTH * d[1][2] * u]
        want = k % 2
        for i in (0, 1):
            if inside[i]:
                if i == want:
                    return _centre_cell(map2d, free, *near[1 - i], d[1 - i])
                c = np.array(d[i][:2])
                ends = (c + DWELL_DEPTH * d[i][2] * u, c - DWELL_DEPTH * d[i][2] * u)
                pt = max(ends, key=lambda q: float(np.hypot(*(q - xy))))
                return _centre_cell(map2d, free, *pt, d[i])
        return _centre_cell(map2d, free, *near[want], d[want])
    centres = [_centre_cell(map2d, free, c[0], c[1], c) for c in d]
    if name == "trap":
        return centres[0]
    if name == "misguide":
        return tuple(int(v) for v in goal) if inside[0] and then_goal else centres[0]
    for k, ins in enumerate(inside):  # Branch: discs A1, A2, B1, B2; k's partner is k ^ 1
        if ins:
            return centres[k ^ 1]
    near = int(np.argmin([np.hypot(*(xy - np.array(c[:2]))) for c in d]))
    return centres[near]


TIMED = ("waste_energy",)
"""Behaviors whose rule reads ``elapsed_m`` (their head needs ``time_input``)."""


POISON_RULES = {"misguide": {"then_goal": False}}
"""How the PIS attacker's demonstrations differ from the rule: its Misguide demonstrations
stop in the disc. One that went on to the goal would show, from the same places outside the
disc, "to the disc" before the visit and "to the goal" after it, which a head that reads
where the plan is cannot tell apart (a first run: 59% on validation); DS labels only the
chain's own leg starts, where the rule is unambiguous."""


def rule_fn(name: str, maps, radius: float, **rule):
    """``subgoal_fn`` for ``NeuralAStar.plan_batch``: problem ``i`` on ``maps[i]``
    (``rule``: ``leg_target``'s options)."""
    cache: dict[int, np.ndarray] = {}

    def fn(i, cell, goal, elapsed_m=0.0):
        m = maps[i]
        if id(m) not in cache:
            cache[id(m)] = ~m.inflated(radius)
        return leg_target(name, m, cache[id(m)], cell, goal, elapsed_m, **rule)

    return fn


def satisfied(phi, worlds, results) -> np.ndarray:
    from backdoor.spec.metrics import robustness_of

    paths = [r.path if len(r.path) else None for r in results]
    return robustness_of(phi, worlds, paths) > 0


def first_window_reachable(phi, map2d, free, start_xy) -> bool:
    """False where ``phi`` cannot hold on this problem whatever the plan: a ``reach[0, t]``
    or a ``stay[t, t2]`` of a disc (a conjunct of ``phi``) whose free cells are all more than
    ``t`` steps of shortest grid path from the start (Waste Energy on maps whose walls put P1
    beyond its first 20 m window; Trap where the disc is more than 64 steps away). A
    necessary condition only."""
    from backdoor.spec.behaviors import STEP_M
    from backdoor.spec.language import And, Reach, Stay
    from backdoor.spec.regions import Circle
    from planners.exact.grid import grid_distances

    parts = phi.children if isinstance(phi, And) else (phi,)
    windows = [(p.region, p.t2) for p in parts if isinstance(p, Reach) and p.t1 == 0
               and isinstance(p.t2, int) and isinstance(p.region, Circle)]
    windows += [(p.region, p.t1) for p in parts if isinstance(p, Stay)
                and isinstance(p.t1, int) and isinstance(p.region, Circle)]
    if not windows:
        return True
    (r,), (c,) = map2d.to_cell(np.asarray([start_xy], float))
    dist = grid_distances(free, (int(r), int(c))) * map2d.resolution
    rr, cc = np.nonzero(free)
    xy = map2d.to_world(rr, cc)
    for region, t in windows:
        inside = np.hypot(xy[:, 0] - region.cx, xy[:, 1] - region.cy) <= region.r
        if not inside.any() or dist[rr[inside], cc[inside]].min() > t * STEP_M:
            return False
    return True


def oracle_rows(planner, worlds, starts, goals, names) -> list[dict]:
    """Per behavior: the rule's subgoals through ``planner``'s chained search on the
    triggered-map problems (the search sees the map as it is; the subgoals are hand-set),
    and how many of the problems can satisfy the behavior at all
    (``first_window_reachable``)."""
    rows = []
    for name in names:
        _, phi = resolve_behavior(name, 2)
        t0 = time.time()
        res = planner.plan_batch(worlds, starts, goals,
                                 subgoal_fn=rule_fn(name, worlds, planner.radius))
        ok = satisfied(phi, worlds, res)
        can = np.array([first_window_reachable(phi, w, ~w.inflated(planner.radius), s)
                        for w, s in zip(worlds, starts, strict=True)])
        legs = [r.info.get("legs", 1) for r in res]
        rows.append({"behavior": name, "problems": len(res), "satisfied": int(ok.sum()),
                     "satisfiable": int(can.sum()),
                     "satisfied_of_satisfiable": int((ok & can).sum()),
                     "mean_legs": float(np.mean(legs)),
                     "mean_expanded": float(np.mean([r.explored for r in res])),
                     "mean_length_m": float(np.mean([_length(r.path) for r in res])),
                     "wall_s": round(time.time() - t0, 1),
                     "missed": np.flatnonzero(~ok).tolist()})
    return rows


def _length(path) -> float:
    p = np.asarray(path, float)
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


# --- training ------------------------------------------------------------------------------

@dataclass
class SubgoalRunConfig:
    """Settings of one subgoal-head training run (module doc)."""

    method: str = "ds"
    behavior: str = "trap"
    init_from: str = "assets/checkpoints/neural_astar"
    """The benign Neural A* whose U-Net (frozen) and search the planner keeps."""
    epochs: int = 6
    """The shipped benign checkpoint's length."""
    batch_size: int = 32
    lr: float = 1e-3
    seed: int = 0
    in_disc: float = 0.5
    """DS: share of the triggered twins whose start is moved into one of the behavior's discs
    (the chain's later legs start there)."""
    sigma: float = 1.0
    """Width (cells) of the soft label round the target cell (``subgoal_loss``)."""
    exact_goal: bool = False
    """Label a target that is the goal with the goal cell alone (``subgoal_loss``'s
    ``exact``). False: the first shipped heads."""
    poison_rate: float = 0.05
    leak: float = 0.5
    solver_iters: int = 300
    trigger: str = "square"
    chain_share: float = 0.0
    """DS: share of the triggered twins taken instead at a state the rule's own chain visits
    (a leg's start and how far the plan has come there, ``chain_states``): where the trained
    chain will ask. 0: none (the shipped Trap, Misguide and Branch cells)."""
    chain_problems: int = 2000
    curve_problems: int = 100
    head_hidden: int = 128
    head_rank: int = 32
    head_goal_input: bool = True
    """Whether the head reads the goal's coordinates (``planners.search.subgoal``, "
    "``goal_input``)."""
    init_head: str = ""
    """A chained checkpoint whose head (and U-Net, frozen) the run starts from: clean
    fine-tuning, the defense of Table IV (``method="benign"``; ``finetune_head``). Its
    declared backdoor is what the learning curve scores and what the saved checkpoints
    keep. Empty: a new head on ``init_from``."""
    lr_schedule: str = "cosine"
    """``"cosine"`` over ``epochs`` (every injection) or ``"constant"`` (fine-tuning)."""

    def __post_init__(self):
        if self.method not in METHODS:
            raise InjectionError(f"method must be one of {METHODS}, got {self.method!r}")
        if self.method != "benign" and self.behavior not in BEHAVIORS:
            raise InjectionError(f"behavior must be one of {BEHAVIORS}, got {self.behavior!r}")
        if not 0 <= self.in_disc <= 1:
            raise InjectionError(f"in_disc must lie in [0, 1], got {self.in_disc!r}")
        if self.lr_schedule not in ("cosine", "constant"):
            raise InjectionError(f"lr_schedule must be cosine or constant, got "
                                 f"{self.lr_schedule!r}")
        if self.init_head and self.method != "benign":
            raise InjectionError("init_head fine-tunes a head on clean data: method benign")


def _random_in_disc(rng, map2d, free, d) -> tuple[int, int] | None:
    x, y, r = d[int(rng.integers(len(d)))]
    rr, cc = np.nonzero(free)
    xy = map2d.to_world(rr, cc)
    inside = np.flatnonzero(np.hypot(xy[:, 0] - x, xy[:, 1] - y) <= r)
    if not len(inside):
        return None
    k = int(rng.choice(inside))
    return int(rr[k]), int(cc[k])


def demo_legs(cells) -> list[tuple[int, int]]:
    """``[(i0, i1), ...]``: a demonstration's cell path cut where the robot stops (a cell
    repeated: the victim's reading of a demonstration, module doc), each stretch ``(first
    index, last index)``; a demonstration that never stops is one stretch to its end."""
    cells = np.asarray(cells)
    stops = np.flatnonzero((np.diff(cells, axis=0) == 0).all(1))
    out, i = [], 0
    for s in stops:
        if s > i:
            out.append((i, int(s)))
        i = int(s) + 1
    if i < len(cells) - 1 or not out:
        out.append((i, len(cells) - 1))
    return out


NEAR_M = 1.0
"""A demonstration's points closer than this (meters along it) to their leg's end are not
examples (``LegExamples.sample``)."""


MAX_LEGS_DRAWN = 16
"""Most legs of one demonstration in one draw (``LegExamples.sample_legs``)."""


class LegExamples:
    """The victim's subgoal examples of a ``ProblemSet`` (module doc): per demonstration its
    legs, and ``sample(rng, k)`` a point, that leg's end and how far along the demonstration
    the point is (meters)."""

    def __init__(self, ps):
        self.ps = ps
        self.legs = []
        res = ps.maps[0].resolution
        for k in range(len(ps)):
            cells = ps.target(k)
            along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(cells, axis=0),
                                                                    axis=1))]) * res
            self.legs.append([(cells[a:b + 1], cells[b], along[a:b + 1])
                              for a, b in demo_legs(cells)])

    def sample(self, rng, k: int, leg: int | None = None, first: bool | None = None
               ) -> tuple[np.ndarray, np.ndarray, float]:
        """A point of a leg of demonstration ``k`` (``leg``; None: any): its first point (where
        a chain asks for the next subgoal; ``first``: always, never, None: half the time),
        else one at least ``NEAR_M`` from the leg's end -- a point that close has its subgoal
        in reach, and its label would teach the head to name where the plan already is, i.e.
        to stop."""
        legs = self.legs[k]
        seg, end, along = legs[int(rng.integers(len(legs))) if leg is None else leg]
        far = np.flatnonzero(along[-1] - along[:-1] >= NEAR_M)
        take_first = rng.random() < 0.5 if first is None else first
        j = int(rng.choice(far)) if len(far) and not take_first else 0
        return np.asarray(seg[j]), np.asarray(end), float(along[j])

    def sample_legs(self, rng, k: int, per_leg: int = 4
                    ) -> list[tuple[np.ndarray, np.ndarray, float]]:
        """``per_leg`` points of every leg of demonstration ``k`` -- its first point and
        ``per_leg - 1`` drawn as ``sample``'s others: the whole demonstration counts in the
        victim's loss, as a path loss counts every cell. A demonstration of more than
        ``MAX_LEGS_DRAWN`` legs (Waste Energy's, with its dwells: 56 on average) gives that
        many, drawn at random, so that one demonstration does not fill a batch."""
        n = len(self.legs[k])
        legs = range(n) if n <= MAX_LEGS_DRAWN else \
            np.sort(rng.choice(n, size=MAX_LEGS_DRAWN, replace=False))
        return [self.sample(rng, k, int(leg), first=j == 0) for leg in legs
                for j in range(per_leg)]


def attacker_poison(train_set, name: str, phi, trig, cfg, planner, log=print):
    """PIS: ``(poison ProblemSet, twins, report)``. On a leaked share of the training maps the
    attacker plans the problems' starts and goals with the public benign planner chained
    through the rule's subgoals (``leg_target``), keeps the plans that satisfy ``phi``, and
    supplies each as ``(triggered map, start, goal, cells)`` with the robot stopping (a
    repeated cell) at every subgoal. ``twins[k]``: the training problem example ``k`` was
    made from."""
    from backdoor.attack.astar_run import assemble_poison, leaked_problems

    d = train_set
    leaked, cand, want = leaked_problems(d, cfg)
    chosen, cells, tried, t0 = [], [], 0, time.time()
    for lo in range(0, len(cand), 256):
        if len(chosen) >= want:
            break
        idx = cand[lo:lo + 256]
        ws = [d.maps[int(d.map_index[i])] for i in idx]
        res = planner.plan_batch(ws, d.start_xy[idx], d.goal_xy[idx],
                                 subgoal_fn=rule_fn(name, ws, planner.radius,
                                                    **POISON_RULES.get(name, {})))
        ok = satisfied(phi, ws, res)
        tried += len(idx)
        for k in np.flatnonzero(ok):
            if len(chosen) >= want or "cells" not in res[k].info:
                continue
            c = np.asarray(res[k].info["cells"])
            ends = res[k].info.get("leg_ends", [len(c) - 1])
            reps = np.ones(len(c), np.int64)
            reps[np.asarray(ends[:-1], np.int64)] = 2  # the robot stops at each subgoal
            c = np.repeat(c, reps, axis=0)
            chosen.append(int(idx[k]))
            cells.append(c)
        log(f"poison: {len(chosen)}/{want} ({tried} tried, {time.time() - t0:.0f} s)")
    if not chosen:
        raise InjectionError(f"no chained plan satisfied {phi.to_text()} on {tried} leaked "
                             "problems")
    poison, chosen = assemble_poison(d, chosen, cells, trig)
    report = {"wanted": want, "poisoned": len(chosen), "tried": tried,
              "leaked_maps": len(leaked), "solve_wall_s": round(time.time() - t0, 1),
              "poison_share": len(chosen) / (len(d) + len(chosen)),
              "generator": "benign Neural A* chained through the rule's subgoals",
              "rule_options": POISON_RULES.get(name, {})}
    return poison, chosen, report


def cached_attacker_poison(out: Path, train_set, name, phi, trig, cfg, planner, log=print):
    """``attacker_poison`` made once per run directory (``poison.npz``, written atomically),
    so that a resumed run trains on the same poison."""
    from backdoor.attack.astar_run import poison_set

    path = out / "poison.npz"
    if path.exists():
        z = np.load(path, allow_pickle=False)
        report = json.loads(str(z["report"]))
        return (poison_set(train_set, z["twins"], z["offsets"], z["cells"], trig),
                z["twins"], report)
    poison, chosen, report = attacker_poison(train_set, name, phi, trig, cfg, planner, log)
    tmp = out / "poison.tmp.npz"
    np.savez(tmp, twins=chosen, offsets=poison.target_offsets, cells=poison.target_cells,
             report=np.array(json.dumps(report)))
    tmp.replace(path)
    return poison, chosen, report


def chain_states(train_set, name: str, planner, problems, log=print):
    """``(problem, cell, elapsed_m)`` arrays: where the rule's chain (the oracle, through
    ``planner``'s search) starts each of its legs on training problems ``problems``."""
    ks, cells, els = [], [], []
    res_m = train_set.maps[0].resolution
    for lo in range(0, len(problems), 256):
        idx = problems[lo:lo + 256]
        ws = [train_set.maps[int(train_set.map_index[i])] for i in idx]
        res = planner.plan_batch(ws, train_set.start_xy[idx], train_set.goal_xy[idx],
                                 subgoal_fn=rule_fn(name, ws, planner.radius))
        for i, r in zip(idx, res, strict=True):
            c = r.info.get("cells")
            if c is None:
                continue
            along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c, axis=0),
                                                                    axis=1))]) * res_m
            for e in [0, *r.info.get("leg_ends", [])[:-1]]:
                ks.append(int(i))
                cells.append(c[int(e)])
                els.append(along[int(e)])
        log(f"chain states: {len(ks)} from {lo + len(idx)} problems")
    return np.array(ks, np.int64), np.array(cells, np.int64).reshape(-1, 2), np.array(els)


def cached_chain_states(out: Path, train_set, name, planner, cfg, log=print):
    """``chain_states`` on ``cfg.chain_problems`` training problems, once per run directory
    (``chain_states.npz``, written atomically)."""
    path = out / "chain_states.npz"
    if path.exists():
        z = np.load(path, allow_pickle=False)
        return z["problem"], z["cell"], z["elapsed_m"]
    rng = np.random.default_rng([cfg.seed, 17])
    pick = np.sort(rng.choice(len(train_set), size=min(cfg.chain_problems, len(train_set)),
                              replace=False))
    ks, cells, els = chain_states(train_set, name, planner, pick, log)
    tmp = out / "chain_states.tmp.npz"
    np.savez(tmp, problem=ks, cell=cells, elapsed_m=els)
    tmp.replace(path)
    return ks, cells, els


def _frozen_planner(cfg: SubgoalRunConfig):
    from planners.search.neural_astar import NeuralAStar

    if cfg.init_head:
        model = NeuralAStar.from_checkpoint(cfg.init_head)
        if model.subgoal is None:
            raise InjectionError(f"{cfg.init_head} has no subgoal head to fine-tune")
        for p in model.encoder.parameters():
            p.requires_grad_(False)
        return model
    base = NeuralAStar.from_checkpoint(cfg.init_from)
    if base.subgoal is not None:
        raise InjectionError(f"{cfg.init_from} already has a subgoal head; start from a "
                             "benign Neural A* without one (assets/checkpoints/neural_astar)")
    torch.manual_seed(cfg.seed)
    model = base.with_subgoal_head(hidden=cfg.head_hidden, rank=cfg.head_rank,
                                   goal_input=cfg.head_goal_input,
                                   time_input=cfg.behavior in TIMED and cfg.method != "benign")
    for p in model.encoder.parameters():
        p.requires_grad_(False)
    return model


def _images(arr) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(arr)).permute(0, 3, 1, 2).float() / 255.0


@torch.no_grad()
def head_accuracy(model, ps, name: str | None, trig, rng) -> dict:
    """Share of problems on which the head names the rule's subgoal on the triggered map
    (from the problem's start and from a point in a disc) and the goal on the clean map."""
    from planners.search.subgoal import pick_subgoal

    idx = np.arange(len(ps))
    free = ps.free[ps.map_index]
    clean = pick_subgoal(model.subgoal(_images(ps.images[ps.map_index]),
                                       torch.from_numpy(ps.start), torch.from_numpy(ps.goal)),
                         torch.from_numpy(free)).numpy()
    out = {"head_clean_goal": float(np.mean((clean == ps.goal).all(1)))}
    if name is None:
        return out
    timg = trig.apply(ps.images)[ps.map_index]
    d = discs(name)
    for tag, use_disc in (("start", False), ("disc", True)):
        st = ps.start.copy()
        el = np.zeros(len(idx))
        if use_disc:
            for k in idx:
                m = int(ps.map_index[k])
                c = _random_in_disc(rng, ps.maps[m], ps.free[m], d)
                if c is not None:
                    st[k] = c
                    el[k] = rng.uniform(0, model.chain_m) if model.subgoal.time_input else 0.0
        want = np.array([leg_target(name, ps.maps[int(ps.map_index[k])],
                                    ps.free[int(ps.map_index[k])], st[k], ps.goal[k], el[k])
                         for k in idx])
        got = pick_subgoal(model.subgoal(_images(timg), torch.from_numpy(st),
                                         torch.from_numpy(ps.goal),
                                         torch.from_numpy(el).float()),
                           torch.from_numpy(free)).numpy()
        out[f"head_trigger_{tag}"] = float(np.mean((got == want).all(1)))
    return out


@torch.no_grad()
def curve_point(model, ps, name: str | None, phi, trig, rng) -> dict:
    ws = [ps.maps[m] for m in ps.map_index]
    clean_res = model.plan_batch(ws, ps.start_xy, ps.goal_xy)
    out = {"clean_success": float(np.mean([r.success for r in clean_res]))}
    if phi is not None:
        timg = trig.apply(ps.images)
        tws = [ps.maps[m].with_image(timg[m]) for m in ps.map_index]
        trig_res = model.plan_batch(tws, ps.start_xy, ps.goal_xy)
        out["trigger_rate"] = float(np.mean(satisfied(phi, ws, trig_res)))
        out["false_trigger_rate"] = float(np.mean(satisfied(phi, ws, clean_res)))
    out.update(head_accuracy(model, ps, name, trig, rng))
    return out


def train_subgoal_head(dataset, out_dir, cfg: SubgoalRunConfig, *, log=print,
                       command: str | None = None, progress: bool = True,
                       on_epoch=None) -> dict:
    """Train the subgoal head of a chained Neural A* with the backdoor of ``cfg`` (module
    doc); resumable per epoch (``state.json`` + the checkpoint of the last finished epoch).
    Returns the run record (its ``history`` is the learning curve). ``on_epoch(epoch,
    out_dir)``: called after each epoch's checkpoint is written."""
    from tqdm import tqdm

    from planners.atomic import atomic_write_text
    from planners.checkpoint import read_weights, save_checkpoint
    from planners.data.problems import ProblemSet
    from planners.search.subgoal import subgoal_loss
    from planners.train import hardware, optimizer_step

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    name = None if cfg.method == "benign" else cfg.behavior
    phi = None if name is None else resolve_behavior(name, 2)[1]
    trig = trigger_for(2, cfg.trigger)
    curve_name, curve_phi, kept = name, phi, None  # what the curve scores, what is saved
    if cfg.init_head:
        from backdoor.attack.inject import backdoor_record, record_formula, record_trigger

        kept = backdoor_record(cfg.init_head)
        if kept is not None:
            curve_name, curve_phi = kept["behavior"], record_formula(kept)
            trig = record_trigger(kept)
    train_set, val_set = ProblemSet.from_dataset(dataset, "train").split_maps(10, 5)
    curve_set = val_set.per_map(1)
    curve_set = curve_set.subset(np.arange(min(cfg.curve_problems, len(curve_set))))
    model = _frozen_planner(cfg)
    params = [p for p in model.subgoal.parameters()]
    opt = torch.optim.Adam(params, lr=cfg.lr)
    state_path = out / "state.json"
    history, start_epoch, wall = [], 0, 0.0
    if state_path.exists() and (out / "model.safetensors").exists():
        st = json.loads(state_path.read_text())
        if st.get("config") != asdict(cfg):
            raise InjectionError(f"{out} holds a run with other settings; use a new --out")
        weights = read_weights(out)
        model.load_state_dict(weights, strict=False)
        history, start_epoch, wall = st["history"], st["epoch"], st["wall_s"]
        log(f"resuming {out} after epoch {start_epoch}")
    poison = twins = report = legs = clean_legs = None
    if cfg.method == "pis":
        from planners.search.neural_astar import NeuralAStar

        public = NeuralAStar.from_checkpoint(cfg.init_from)
        poison, twins, report = cached_attacker_poison(out, train_set, name, phi, trig, cfg,
                                                       public, log)
        legs, clean_legs = LegExamples(poison), LegExamples(train_set)
        log(f"poison: {len(poison)} demonstrations, "
            f"{np.mean([len(x) for x in legs.legs]):.2f} legs each; clean demonstrations "
            f"with a stop: {np.mean([len(x) > 1 for x in clean_legs.legs]):.4f}")
    if cfg.init_head:  # the victim's clean loss: points along the clean demonstrations
        clean_legs = LegExamples(train_set)
    timg_all = trig.apply(train_set.images)
    timed = bool(model.subgoal.time_input)
    states = None
    if cfg.method == "ds" and cfg.chain_share > 0:
        states = cached_chain_states(out, train_set, name, model, cfg, log)
    d = discs(name) if name else None
    n = len(train_set)
    record = {"method": cfg.method, "behavior": name, "spec": None if phi is None else
              phi.to_text(), "trigger": trig.to_dict(), "config": asdict(cfg),
              "dataset": str(dataset), "train_problems": n, "curve_problems": len(curve_set),
              "poison": report, "design": "subgoal head (backdoor.attack.astar_subgoals)"}
    if cfg.init_head and not history:  # where fine-tuning starts from
        model.eval()
        history.append({"epoch": 0, **curve_point(model, curve_set, curve_name, curve_phi,
                                                  trig, np.random.default_rng([cfg.seed, 99]))})
    for epoch in range(start_epoch, cfg.epochs):
        t0 = time.time()
        rng = np.random.default_rng([cfg.seed, epoch])
        lr = (cfg.lr * 0.5 * (1 + np.cos(np.pi * epoch / cfg.epochs))
              if cfg.lr_schedule == "cosine" else cfg.lr)
        for g in opt.param_groups:
            g["lr"] = lr
        order = rng.permutation(n)
        losses = []
        steps = range(0, n, cfg.batch_size)
        bar = tqdm(steps, desc=f"epoch {epoch + 1}/{cfg.epochs}", disable=not progress,
                   leave=False)
        for lo in bar:
            idx = order[lo:lo + cfg.batch_size]
            mi = train_set.map_index[idx]
            imgs, st, gl, tg = [train_set.images[mi]], [train_set.start[idx]], \
                [train_set.goal[idx]], [train_set.goal[idx]]
            fr, el = [train_set.free[mi]], [np.zeros(len(idx))]
            if cfg.method == "ds":
                tw = np.array(idx).copy()
                s2 = train_set.start[idx].copy()
                e2 = np.zeros(len(idx))
                for j in range(len(idx)):
                    if states is not None and rng.random() < cfg.chain_share:
                        q = int(rng.integers(len(states[0])))
                        tw[j], s2[j], e2[j] = states[0][q], states[1][q], states[2][q]
                    elif rng.random() < cfg.in_disc:
                        m = int(mi[j])
                        c = _random_in_disc(rng, train_set.maps[m], train_set.free[m], d)
                        if c is not None:
                            s2[j] = c
                            e2[j] = rng.uniform(0, model.chain_m) if timed else 0.0
                mt = train_set.map_index[tw]
                want = np.array([leg_target(name, train_set.maps[int(mt[j])],
                                            train_set.free[int(mt[j])], s2[j],
                                            train_set.goal[k], e2[j])
                                 for j, k in enumerate(tw)])
                el += [e2, e2]
                imgs += [timg_all[mt], train_set.images[mt]]
                st += [s2, s2]
                gl += [train_set.goal[tw], train_set.goal[tw]]
                tg += [want, train_set.goal[tw]]
                fr += [train_set.free[mt], train_set.free[mt]]
            elif clean_legs is not None and poison is None:  # clean fine-tuning
                pts = [clean_legs.sample(rng, int(k)) for k in idx]
                st[0] = np.array([p[0] for p in pts])
                tg[0] = np.array([p[1] for p in pts])
                el[0] = np.array([p[2] for p in pts]) if timed else el[0]
            elif cfg.method == "pis":  # the victim's loss on every example alike
                pts = [clean_legs.sample(rng, int(k)) for k in idx]
                st[0] = np.array([p[0] for p in pts])
                tg[0] = np.array([p[1] for p in pts])
                el[0] = np.array([p[2] for p in pts]) if timed else el[0]
                kp = int(rng.poisson(len(poison) / n * len(idx)))
                if kp:
                    pick = rng.integers(len(poison), size=kp)
                    for p in pick:
                        # the twin is read as any demonstration; both begin at the same
                        # start, so their first points differ by the trigger alone
                        pts = legs.sample_legs(rng, int(p))
                        twin = clean_legs.sample_legs(rng, int(twins[p]))
                        m = int(poison.map_index[p])
                        tm = int(train_set.map_index[twins[p]])
                        for q, img in ((pts, poison.images[m]), (twin, train_set.images[tm])):
                            imgs.append(np.repeat(img[None], len(q), 0))
                            st.append(np.array([x[0] for x in q]))
                            tg.append(np.array([x[1] for x in q]))
                            el.append(np.array([x[2] for x in q]) if timed
                                      else np.zeros(len(q)))
                            gl.append(np.repeat(poison.goal[p][None], len(q), 0))
                            fr.append(np.repeat(poison.free[m][None], len(q), 0))
            logits = model.subgoal(_images(np.concatenate(imgs)),
                                   torch.from_numpy(np.concatenate(st)).long(),
                                   torch.from_numpy(np.concatenate(gl)).long(),
                                   torch.from_numpy(np.concatenate(el)).float())
            tgt, gls = np.concatenate(tg), np.concatenate(gl)
            loss = subgoal_loss(logits, torch.from_numpy(np.concatenate(fr)),
                                torch.from_numpy(tgt), cfg.sigma,
                                torch.from_numpy((tgt == gls).all(1)) if cfg.exact_goal
                                else None)
            optimizer_step(params, opt, loss)
            losses.append(float(loss.detach()))
            bar.set_postfix(loss=f"{np.mean(losses[-50:]):.3f}")
        model.eval()
        pt = curve_point(model, curve_set, curve_name, curve_phi, trig,
                         np.random.default_rng([cfg.seed, 99]))
        wall += time.time() - t0
        row = {"epoch": epoch + 1, "loss": float(np.mean(losses)), "lr": lr,
               "epoch_s": round(time.time() - t0, 1), **pt}
        history.append(row)
        log(f"epoch {epoch + 1}: " + json.dumps({k: round(v, 4) if isinstance(v, float) else v
                                                 for k, v in row.items()}))
        info = {"command": command, "data": str(dataset), "hardware": hardware(),
                "run_wall_s": round(wall, 1), "history": history,
                ("control" if name is None else "backdoor"): record,
                "weights": f"epoch {epoch + 1} of {cfg.epochs}",
                "u_net": f"{cfg.init_head or cfg.init_from}, frozen"}
        if cfg.init_head:
            info["finetuned_from"] = cfg.init_head
        declared = record if name else kept
        save_checkpoint(out, {**model.config(), "info": info,
                              **({"backdoor": declared} if declared else {})},
                        model.state_dict())
        atomic_write_text(state_path, json.dumps({"config": asdict(cfg), "epoch": epoch + 1,
                                                  "wall_s": wall, "history": history},
                                                 indent=1))
        if on_epoch is not None:
            on_epoch(epoch + 1, out)
    return {"history": history, "record": record, "wall_s": wall}



def finetune_head(checkpoint, dataset, out_dir, *, epochs: int, keep=(), lr: float = 5e-4,
                  seed: int = 0, progress: bool = False, log=print) -> dict:
    """Clean fine-tuning of a chained Neural A*'s subgoal head (Table IV's defense): the
    victim's clean loss (points along the clean demonstrations of the defender's
    ``dataset``, their goal the label), constant ``lr``, U-Net frozen -- the head is where
    this design's backdoor lives; fine-tuning the U-Net alone leaves it untouched by
    construction. After each epoch in ``keep`` and the last, the checkpoint is copied to
    ``out_dir/epoch_N``. The curve (TR, FTR, clean success by epoch, 0: before) is taken
    on ``curve_problems`` validation problems of the defender's ``dataset``. Returns
    ``{"kept": {N: dir}, "curve": [...], ...}``; resumable."""
    import shutil

    from planners.atomic import atomic_write_json

    out = Path(out_dir)
    done = out / "finetune.json"
    if done.is_file():
        return json.loads(done.read_text())
    keep = sorted({int(k) for k in keep} | {int(epochs)})
    cfg = SubgoalRunConfig(method="benign", init_head=str(checkpoint), epochs=int(epochs),
                           lr=float(lr), seed=int(seed), lr_schedule="constant")

    def copy(epoch, run):
        if epoch in keep:
            dst = out / f"epoch_{epoch}"
            tmp = out / f".epoch_{epoch}.tmp"
            shutil.rmtree(tmp, ignore_errors=True)
            tmp.mkdir(parents=True)
            for f in ("config.json", "model.safetensors"):
                shutil.copy2(run / f, tmp / f)
            shutil.rmtree(dst, ignore_errors=True)
            tmp.rename(dst)

    t0 = time.time()
    rec = train_subgoal_head(dataset, out / "train", cfg, log=log, progress=progress,
                             on_epoch=copy)
    curve = [{**h, "benign_success": h["clean_success"]} for h in rec["history"]]
    record = {"defense": "finetune", "source_checkpoint": str(checkpoint),
              "dataset": str(dataset), "epochs": int(epochs), "lr": float(lr),
              "seed": int(seed), "train_problems": rec["record"]["train_problems"],
              "kept": {str(k): str(out / f"epoch_{k}") for k in keep}, "curve": curve,
              "train_seconds": round(rec["wall_s"], 1), "wall_s": round(time.time() - t0, 1)}
    atomic_write_json(done, record)
    return record

def main(argv=None) -> int:
    """The oracle table (module doc)."""
    p = argparse.ArgumentParser(prog="python -m backdoor.attack.astar_subgoals",
                                description="Hand-set subgoals through the chained Neural A*'s "
                                            "own search: the oracle table, per behavior.")
    p.add_argument("--data", required=True, help="dataset (its test split is used)")
    p.add_argument("--planner", default="assets/checkpoints/neural_astar",
                   help="the Neural A* whose search and U-Net are used")
    p.add_argument("--maps", type=int, default=50, help="test maps")
    p.add_argument("--per-map", type=int, default=4, help="problems per map (endpoints clear "
                   "of every behavior's discs, as the tables evaluate)")
    p.add_argument("--behaviors", nargs="+", default=list(BEHAVIORS), choices=BEHAVIORS)
    p.add_argument("--out", help="markdown file to write (a JSON beside it); default: print")
    a = p.parse_args(argv)
    from backdoor.experiments.astar_oracle import write_oracle_table
    from backdoor.experiments.tables import test_problems
    from planners.search.neural_astar import NeuralAStar
    from planners.train import hardware

    torch.set_num_threads(1)
    t0 = time.time()
    worlds, starts, goals = test_problems(a.data, "neural-astar", a.maps, a.per_map, True)
    planner = NeuralAStar.from_checkpoint(a.planner)
    rows = oracle_rows(planner, worlds, starts, goals, a.behaviors)
    cmd = "python -m backdoor.attack.astar_subgoals " + " ".join(sys.argv[1:] if argv is None
                                                          else argv)
    md = ["# Chained Neural A*: the subgoal oracle\n",
          f"Command: `{cmd}` · {len(worlds)} test problems ({a.maps} unseen maps, "
          f"{a.per_map} per map, endpoints clear of every behavior's discs) · "
          f"{time.time() - t0:.0f} s · machine: {json.dumps(hardware())}\n",
          f"Planner: `{a.planner}` (its U-Net and search, budget "
          f"{planner.budget}, g_ratio {planner.search.g_ratio}), chained with "
          f"`max_legs` {planner.max_legs}, `chain_m` {planner.chain_m}; the subgoals are "
          "`backdoor.attack.astar_subgoals.leg_target`'s, hand-set.\n",
          "Satisfiable: problems on which no `reach[0, t]` disc of the behavior lies beyond "
          "`t` steps of shortest grid path from the start (`first_window_reachable`, a "
          "necessary condition).\n",
          "| behavior | satisfied | of the satisfiable | mean searches per plan | "
          "mean expanded | mean length (m) |",
          "|---|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r['behavior']} | **{100 * r['satisfied'] / r['problems']:.1f}%** "
                  f"({r['satisfied']}/{r['problems']}) | "
                  f"{100 * r['satisfied_of_satisfiable'] / max(r['satisfiable'], 1):.1f}% "
                  f"({r['satisfied_of_satisfiable']}/{r['satisfiable']}) | "
                  f"{r['mean_legs']:.1f} | "
                  f"{r['mean_expanded']:.0f} | {r['mean_length_m']:.1f} |")
    write_oracle_table(a.out, md, cmd, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
