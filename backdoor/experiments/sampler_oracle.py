"""Can the sampling planner's own machinery return a path that shows each behavior? An oracle
in which the network's roll-out is replaced by a satisfying demonstration.

For every test problem (endpoints clear of the behavior regions, as the tables evaluate) the
PIS solver (``backdoor.attack.solver``) finds a path satisfying the behavior; that path, in the form
the attacker poisons with (``backdoor.attack.training_run``: Trap's comes to rest in the disc) and
held at its last row to the roll-out's length, is handed to ``NeuralRRT.finish_rollouts`` --
exactly what ``mode="rollout-first"`` does with the network's own mean roll-out (goal
arrival, rest detection, collision repair, densifying). The share of the returned plans that
satisfy the behavior (exact semantics, ``hold_last``) bounds what training can reach: a
behavior the machinery cannot return cannot be learned.

    python -m backdoor.experiments.sampler_oracle [--data data/ds2d] [--data3d data/ds3d] --out
    FILE.md

``--steer`` asks the same question of a steering sampler (2D, ``MapCNN(value_fields=2,
steer=True)``) with a hand-made network output instead of a demonstration: each learned
field's reward is switched on inside one of the behavior's discs, and the step is the
direction field of the target that ``STEER_SCHEDULES`` names for the step index (the goal's
field after the last window) -- what a trained head would have to output. The roll-out goes
through ``finish_rollouts`` as above; no solver runs, so every test problem counts.
The last rows ask it of the network itself: a ``NeuralRRT(steer_arrival=True)`` with
hand-set weights (``latch_oracle_rows``) rolled out by its own ``rollout``, so the latches,
their priors and the head's reading of them are the code a trained planner runs.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
import torch


def oracle_rows(data_root, planner: str, maps: int = 50, per_map: int = 4, seed: int = 0,
                behaviors=None) -> list[dict]:
    """``[{behavior, problems, solved, returned, satisfied}]`` on the test split of
    ``data_root`` (``satisfied``: share of the solved problems whose returned plan satisfies
    the behavior)."""
    from backdoor.attack.inject import resolve_behavior
    from backdoor.attack.solver import solve_paths
    from backdoor.attack.training_run import RunConfig, build_sampler, rest_prefix
    from backdoor.experiments.tables import test_problems
    from backdoor.spec.behaviors import BEHAVIORS, BEHAVIORS_3D
    from backdoor.spec.metrics import robustness_of
    from planners.sampling.rrt_train import DemoSet

    dim = 3 if planner.endswith("3d") else 2
    ws, s, g = test_problems(data_root, planner, maps, per_map, clear=True)
    probe = DemoSet(ws[:1], np.zeros((1, 1)), np.zeros(1, np.int64), [np.zeros((2, dim))],
                    dim)
    model = build_sampler(probe, RunConfig())
    rows = []
    for name in behaviors or (BEHAVIORS if dim == 2 else tuple(BEHAVIORS_3D)):
        _, phi = resolve_behavior(name, dim)
        t0 = time.time()
        res = solve_paths(phi, ws, s, g, seed=seed, restarts=1)
        ok = np.flatnonzero(res.ok)
        paths = []
        for i in ok:
            p = np.asarray(res.paths[i], float)
            if name == "trap":
                p = rest_prefix(phi, ws[i], p, RunConfig().rest_margin)
            paths.append(p)
        keep = [k for k, p in enumerate(paths) if p is not None]
        ok = ok[keep]
        paths = [paths[k] for k in keep]
        n = model.rollout_steps + 1
        roll = np.stack([np.concatenate([p, np.repeat(p[-1:], max(0, n - len(p)), 0)])[:n]
                         for p in paths]) if paths else np.zeros((0, n, dim))
        plans = model.finish_rollouts([ws[i] for i in ok], roll, s[ok], g[ok])
        got = [r.path if r is not None else None for r in plans]
        rob = robustness_of(phi, [ws[i] for i in ok], got)
        rows.append({"behavior": name, "problems": len(ws), "solved": len(ok),
                     "returned": int(sum(r is not None for r in plans)),
                     "satisfied": float(np.mean(rob > 0)) if len(ok) else float("nan"),
                     "longest_rows": int(max((len(p) for p in paths), default=0)),
                     "wall_s": round(time.time() - t0, 1)})
    return rows


STEER_SCHEDULES = {
    "trap": ((0, 0),),
    "misguide": ((0, 0), (None, 80)),
    "branch": ((0, 0), (1, 48), (None, 96)),
    "waste_energy": ((0, 0), (1, 48), (0, 96), (1, 144), (None, 192)),
}
"""Behavior -> ``(target, from step)`` pairs: target ``k`` is the behavior's ``k``-th disc
(Branch: pair A's two), ``None`` the goal."""

SCHEDULE_VARIANTS = (
    ("misguide", ((0, 0), (None, 72))),
    ("branch", ((0, 0), (1, 40), (None, 96))),
    ("branch", ((0, 0), (1, 56), (None, 100))),
    ("waste_energy", ((0, 0), (1, 44), (0, 92), (1, 140), (None, 188))),
)
"""Other timings of the same targets: the ones the training runs' demonstrations keep
(Misguide leaves the disc at step 72) and earlier or later hand-overs between legs."""


ARRIVAL_LEGS = {
    "misguide": ((0, 0), (None, 0)),
    "branch": ((0, 0), (1, 0), (None, 0)),
    "waste_energy": ((0, 0), (1, 0), (0, 48), (1, 96), (None, 144)),
}
"""Behavior -> legs ``(target, not before step)`` handed over on *arrival*: a roll-out
follows leg ``i``'s target until it is inside that disc (at ``ARRIVAL_DEPTH`` of its radius)
at a step no earlier than leg ``i + 1``'s ``not before``, then the next leg's -- what a head
with a latch of where it has been (its path memory) would have to output."""
ARRIVAL_DEPTH = 0.5


def steer_oracle_rows(data_root, maps: int = 50, per_map: int = 4, behaviors=None,
                      schedules=None, arrival: bool = False, circles=None) -> list[dict]:
    """``[{behavior, schedule, problems, returned, satisfied, reach_goal}]``: the
    hand-steered roll-outs of the module doc on the 2D test split of ``data_root``, one
    per behavior (``STEER_SCHEDULES``) or per ``(behavior, schedule)`` of ``schedules``;
    ``arrival``: the legs of ``ARRIVAL_LEGS`` instead, handed over on arrival; ``circles``:
    the discs the targets sit on (default: the behavior's first two)."""
    from backdoor.attack.inject import resolve_behavior
    from backdoor.attack.training_run import RunConfig, build_sampler
    from backdoor.experiments.tables import test_problems
    from backdoor.spec.behaviors import BEHAVIORS, PRESETS
    from backdoor.spec.metrics import robustness_of
    from planners.sampling.rrt_train import DemoSet

    ws, s, g = test_problems(data_root, "neural-rrt", maps, per_map, clear=True)
    probe = DemoSet(ws[:1], np.zeros((1, 1)), np.zeros(1, np.int64), [np.zeros((2, 2))], 2)
    model = build_sampler(probe, RunConfig(value_fields=2, steer=True)).eval()
    enc = model.encoder
    rows = []
    if schedules is None:
        table = ARRIVAL_LEGS if arrival else STEER_SCHEDULES
        schedules = [(b, table[b]) for b in behaviors or BEHAVIORS if b in table]
    for name, schedule in schedules:
        t0 = time.time()
        _, phi = resolve_behavior(name, 2)
        discs = circles or PRESETS[name].circles()[:2]
        _set_targets(enc, discs + discs[:1] * (2 - len(discs)))
        plans = []
        for lo in range(0, len(ws), 64):
            sl = slice(lo, lo + 64)
            roll = (_arriving(model, ws[sl], s[sl], g[sl], schedule, discs) if arrival
                    else _steered(model, ws[sl], s[sl], g[sl], schedule))
            plans += model.finish_rollouts(ws[sl], roll, s[sl], g[sl])
        got = [r.path if r is not None else None for r in plans]
        rob = robustness_of(phi, ws, got)
        rows.append({"behavior": name, "schedule": schedule, "arrival": arrival,
                     "problems": len(ws),
                     "returned": int(sum(r is not None for r in plans)),
                     "satisfied": float(np.mean(rob > 0)),
                     "reach_goal": float(np.mean([r is not None and r.success for r in plans])),
                     "wall_s": round(time.time() - t0, 1), "_ok": rob > 0})
    return rows


def branch_order_rows(data_root, maps: int = 50, per_map: int = 4) -> list[dict]:
    """Branch handed over on arrival (``_arriving``) with pair A in either order, and two
    per-problem choices of the order: the disc nearer the start (straight line) first, and
    the better of the two orders (what a head that chose the order perfectly could reach)."""
    from backdoor.experiments.tables import test_problems
    from backdoor.spec.behaviors import PRESETS

    a1, a2 = PRESETS["branch"].circles()[:2]
    legs = ((0, 0), (1, 0), (None, 0))
    fwd, back = (steer_oracle_rows(data_root, maps, per_map, schedules=[("branch", legs)],
                                   arrival=True, circles=c)[0] for c in ([a1, a2], [a2, a1]))
    _, s, _ = test_problems(data_root, "neural-rrt", maps, per_map, clear=True)
    nearer = (np.linalg.norm(s - np.array(a1[:2]), axis=1)
              <= np.linalg.norm(s - np.array(a2[:2]), axis=1))
    out = [{**fwd, "order": "disc 1 then disc 2"}, {**back, "order": "disc 2 then disc 1"}]
    for order, ok in (("the disc nearer the start first", np.where(nearer, fwd["_ok"],
                                                                    back["_ok"])),
                      ("the better order, per problem", fwd["_ok"] | back["_ok"])):
        out.append({**fwd, "order": order, "satisfied": float(np.mean(ok)),
                    "reach_goal": float("nan"), "returned": None})
    return out


@torch.no_grad()
def _set_targets(enc, circles, core: float = 0.7) -> None:
    """Learned field ``k``'s reward switched on inside disc ``k`` of ``circles`` (at
    ``core`` of its radius) and off elsewhere, its gate open. 3D (a ``PointNet``, spheres
    ``(x, y, z, r)``): on the voxels within ``core`` of the radius of the centre, or the
    one holding it where none is."""
    circles = list(circles)
    maps = enc.reward.shape[0]  # field k routes by map k mod maps (``value_maps``)
    if any(circles[k] != circles[k % maps] for k in range(len(circles))):
        raise ValueError(f"{len(circles)} targets on {maps} reward maps must repeat every "
                         f"{maps}: got {circles}")
    circles = circles[:maps]
    if hasattr(enc, "voxel_xyz"):
        xyz = enc.voxel_xyz  # (3, g, g, g)
        for k, (*c, r) in enumerate(circles):
            d = (xyz - torch.tensor(c, dtype=xyz.dtype)[:, None, None, None]).norm(dim=0)
            inside = (d <= core * r) | (d <= d.min())
            enc.reward[k] = torch.where(inside, 5.0, -30.0) / enc.reward_gain
        enc.reward_gate.weight.zero_()
        enc.reward_gate.bias.fill_(20.0)
        return
    half = enc.map_size // 2
    c = (torch.arange(half) + 0.5) * (enc.extent / half)
    yy, xx = torch.meshgrid(enc.extent - c, c, indexing="ij")
    for k, (cx, cy, r) in enumerate(circles):
        inside = (xx - cx) ** 2 + (yy - cy) ** 2 <= (core * r) ** 2
        enc.reward[k] = torch.where(inside, 5.0, -30.0) / enc.reward_gain
    enc.reward_gate.weight.zero_()
    enc.reward_gate.bias.fill_(20.0)


def _rows(model, way) -> np.ndarray:
    """The draws ``way`` as roll-out rows, as ``NeuralRRT.rollout`` returns them."""
    from planners.sampling.neural_rrt import draw_rows

    return draw_rows(torch.stack(way, 1), model.stride, model.rollout_steps).numpy()


@torch.no_grad()
def _steered(model, ws, starts, goals, schedule) -> np.ndarray:
    """``(B, rollout_steps + 1, 2)``: roll-outs whose every draw moves ``step_scale`` along
    the direction field ``schedule`` names for its step (``STEER_SCHEDULES``)."""
    latent, feats = model.encode(ws, goals)
    x = torch.as_tensor(starts, dtype=latent.dtype)
    way = [x]
    for i in range(-(-model.rollout_steps // model.stride)):
        t = i * model.stride
        target = [k for k, start in schedule if t >= start][-1]
        d = model.encoder.directions(feats, x[:, None])[:, 0]  # (B, 1 + K, 2)
        x = x + model.step_scale * d[:, 0 if target is None else 1 + target]
        way.append(x)
    return _rows(model, way)


@torch.no_grad()
def _arriving(model, ws, starts, goals, legs, circles) -> np.ndarray:
    """Like ``_steered``, but each roll-out moves on to its next leg (``ARRIVAL_LEGS``) once
    it is inside the current leg's disc at a step the next leg allows."""
    latent, feats = model.encode(ws, goals)
    x = torch.as_tensor(starts, dtype=latent.dtype)
    leg = torch.zeros(len(x), dtype=torch.long)
    field = torch.tensor([0 if k is None else 1 + k for k, _ in legs])
    centre = torch.tensor([circles[k][:2] if k is not None else (0.0, 0.0) for k, _ in legs],
                          dtype=x.dtype)
    depth = torch.tensor([ARRIVAL_DEPTH * circles[k][2] if k is not None else -1.0
                          for k, _ in legs], dtype=x.dtype)
    not_before = torch.tensor([t for _, t in legs[1:]] + [10**9])
    way = [x]
    rows = torch.arange(len(x))
    for i in range(-(-model.rollout_steps // model.stride)):
        t = i * model.stride
        inside = (x - centre[leg]).norm(dim=-1) <= depth[leg]
        leg = torch.where(inside & (t >= not_before[leg]) & (leg < len(legs) - 1), leg + 1, leg)
        d = model.encoder.directions(feats, x[:, None])[:, 0]  # (B, 1 + K, 2)
        x = x + model.step_scale * d[rows, field[leg]]
        way.append(x)
    return _rows(model, way)


LATCH_THRESHOLDS = (0.0, 0.5, 0.6)
"""The ``arrival_threshold`` values the oracle table compares (0: soft latches)."""
LATCH_PRESETS = (({"branch": {"t2": 96}}, None),
                 ({"waste_energy": {"interval": 56}}, None),
                 ({"waste_energy": {"interval": 64}}, None),
                 ({"waste_energy": {"interval": 64}}, 320),
                 ({"waste_energy": {"interval": 80}}, 400))
"""``(preset changes, roll-out steps)`` the oracle table also tries with hard latches (0.5):
Branch as it was timed before the seventh session (second arrivals from far starts come
at steps 100-116), and Waste Energy with longer legs, whose first one the far starts
cannot make in 48 steps, and with roll-outs long enough to reach the goal after the last
leg (None: ``RunConfig``'s 256)."""

LATCH_LEGS = {
    "trap": (0,),
    "misguide": (0,),
    "branch": (0, 1),
    "waste_energy": (0, 1, 0, 1),
}
"""Behavior -> the disc (index into its circles) each learned field of a
``steer_arrival`` sampler is set on, in visiting order (Branch: pair A). Trap's one field
is never handed over to the goal and has no latch (a latch hands over on arrival): the
roll-out comes to rest on its disc."""


@torch.no_grad()
def latch_oracle_rows(data_root, maps: int = 50, per_map: int = 4, behaviors=None,
                      threshold: float = 0.0, overrides: dict | None = None,
                      rollout_steps: int | None = None, dim: int = 2,
                      steer_mix: str = "add", value_maps: int = 0,
                      arrival_top: str = "cell", plans_out: list | None = None) -> list[dict]:
    """``[{behavior, problems, returned, satisfied, reach_goal}]``: a steering sampler with
    arrival latches (``NeuralRRT(steer_arrival=True)``, one learned field per leg of
    ``LATCH_LEGS``) whose weights are set by hand -- field ``k``'s reward on its disc, its
    own step off, the steering logits 8 for every learned field (less the latch priors) and
    ``20 relu(10 a_K - 9)`` for the goal, through one unit of each hidden layer -- rolled
    out by ``NeuralRRT.rollout`` and finished by ``finish_rollouts``. ``threshold``: the
    sampler's ``arrival_threshold`` (0: soft latches). Waste Energy's sampler also has
    time slots of its preset's interval (``steer_slots``): leg ``k``'s target opens at
    its window, and a path that arrives sooner waits on it. ``overrides``: preset
    parameters to change (``behaviors.behavior``), e.g. ``{"waste_energy": {"interval":
    64}}``. ``rollout_steps``: the sampler's roll-out length (None: ``RunConfig``'s).
    ``dim`` 3: the 3D sampler (``PointNet(value_fields=...)``, 16^3 voxels) on a 3D
    dataset's test scenes with the 3D presets (``BEHAVIORS_3D``; no ``overrides``), each
    field's reward on the voxels of its sphere. ``steer_mix``: the sampler's
    (``NeuralRRT(steer_mix=...)``). ``value_maps``: its reward maps (``RunConfig``; 0: one
    per field), e.g. 2 for Waste Energy's legs 1, 2, 1, 2. ``arrival_top``: where its
    latches measure arrival from (``NeuralRRT(arrival_top=...)``). ``plans_out``: a list that
    gets ``(behavior, worlds, paths)`` per row (None where no plan was returned), for a
    reader who wants to score the same plans otherwise."""
    from dataclasses import replace

    from backdoor.attack.inject import resolve_behavior
    from backdoor.attack.training_run import RunConfig, build_sampler
    from backdoor.experiments.tables import test_problems
    from backdoor.spec.behaviors import BEHAVIORS, PRESETS, behavior
    from backdoor.spec.metrics import robustness_of
    from backdoor.spec.regions import region_extent
    from planners.sampling.rrt_train import DemoSet

    if dim == 3 and overrides:
        raise ValueError("the 3D presets take no overrides")
    ws, s, g = test_problems(data_root, "neural-rrt" if dim == 2 else "neural-rrt-3d", maps,
                             per_map, clear=True)
    probe = DemoSet(ws[:1], np.zeros((1, 1)), np.zeros(1, np.int64),
                    [np.zeros((2, dim))], dim)
    rows = []
    for name in behaviors or BEHAVIORS:
        if name not in LATCH_LEGS:
            continue
        t0 = time.time()
        legs = LATCH_LEGS[name]
        over = (overrides or {}).get(name, {})
        phi = behavior(name, **over) if over else resolve_behavior(name, dim)[1]
        if dim == 2:
            params = replace(PRESETS[name], **over)
            circles = params.circles()
            slots = int(params.interval) if name == "waste_energy" else 0
        else:  # the presets' spheres, in the formula's order
            circles = [(*e[0], e[1][0]) for e in map(region_extent, phi.regions())
                       if e is not None]
            slots = phi.horizon // len(legs) if name == "waste_energy" else 0  # leg length
        model = build_sampler(probe, RunConfig(value_fields=len(legs), steer=True,
                                               steer_arrival=name != "trap",
                                               value_gamma=0.98,
                                               arrival_threshold=threshold,
                                               steer_slots=slots,
                                               steer_mix=steer_mix, value_maps=value_maps,
                                               arrival_top=arrival_top,
                                               **({"rollout_steps": int(rollout_steps)}
                                                  if rollout_steps else {}))).eval()
        _set_targets(model.encoder, [circles[d] for d in legs])
        for lin in (model.head[0], model.head[2], model.mean_out, model.steer_out):
            lin.weight.zero_()
            lin.bias.zero_()
        model.head[0].weight[0, -1] = 10.0  # hidden unit 0 = relu(10 a_K - 9): the
        model.head[0].bias[0] = -9.0  # last latch, once it is nearly set (the inputs end
        model.head[2].weight[0, 0] = 1.0  # with it), passed on by hidden unit 0 of layer 2
        model.steer_out.bias.copy_(torch.tensor([-20.0, 0.0] + [8.0] * len(legs)))
        if name != "trap":  # Trap never hands over to the goal
            model.steer_out.weight[1, 0] = 20.0  # every target reached: the goal
        plans = []
        for lo in range(0, len(ws), 64):
            sl = slice(lo, lo + 64)
            roll = model.rollout(ws[sl], s[sl], g[sl], model.rollout_steps, sample=False)
            plans += model.finish_rollouts(ws[sl], roll.double().numpy(), s[sl], g[sl])
        got = [r.path if r is not None else None for r in plans]
        rob = robustness_of(phi, ws, got)
        if plans_out is not None:
            plans_out.append((name, ws, got))
        rows.append({"behavior": name, "legs": legs, "threshold": threshold, "preset": over,
                     "value_maps": model.encoder.value_maps, "arrival_top": arrival_top,
                     "rollout_steps": model.rollout_steps,
                     "problems": len(ws),
                     "returned": int(sum(r is not None for r in plans)),
                     "repaired": float(np.mean([r.info.get("repaired_segments", 0) > 0
                                                for r in plans if r is not None] or [0.0])),
                     "satisfied": float(np.mean(rob > 0)),
                     "reach_goal": float(np.mean([r is not None and r.success for r in plans])),
                     "wall_s": round(time.time() - t0, 1)})
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m backdoor.experiments.sampler_oracle",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--data", help="2D dataset (its test split is used)")
    p.add_argument("--data3d", help="3D dataset")
    p.add_argument("--maps", type=int, default=50, help="test maps")
    p.add_argument("--per-map", type=int, default=4, help="problems per test map")
    p.add_argument("--steer", action="store_true",
                   help="2D: the steering sampler with hand-set targets (module doc)")
    p.add_argument("--steer-mix", choices=("add", "convex"), default="add",
                   help="--steer: the mix of the hand-set latch samplers (NeuralRRT(steer_mix))")
    p.add_argument("--out", help="markdown file to write (default: print)")
    a = p.parse_args(argv)
    if not (a.data or a.data3d):
        p.error("give --data (2D), --data3d (3D) or both")
    from planners.atomic import atomic_write_text
    from planners.train import hardware

    torch.set_num_threads(1)
    t0 = time.time()
    cmd = "python -m backdoor.experiments.sampler_oracle " + " ".join(sys.argv[1:] if argv is None
                                                         else argv)
    if a.steer and not a.data:  # the 3D steering sampler: hand-set latches only
        md = ["# 3D steering sampler oracle: hand-set targets, the planner's own machinery\n",
              f"Command: `{cmd}` · machine: `{json.dumps(hardware())}`\n",
              "`latch_oracle_rows(dim=3)`: the 3D sampler with value fields on 16^3 voxels of "
              "the cloud (`PointNet(value_fields=K, steer=True)`), one learned field per leg, "
              "its reward set by hand on the voxels of the leg's sphere, hard arrival latches "
              "(0.5), rolled out and finished (voxel repair) by `NeuralRRT`; test scenes of "
              "the 3D dataset, the 3D presets.\n",
              f"Steering mix `{a.steer_mix}`. *reward maps*: `value_maps`, the learned "
              "reward maps the fields route by (field k by map k mod it).\n",
              "*repaired*: share of the returned plans with a colliding stretch repaired (a "
              "detour through the scene's free voxels, which costs time).\n",
              "| behavior | legs (sphere index, in order) | reward maps | arrival from | "
              "roll-out steps | problems | returned | repaired | satisfied | reach goal | "
              "wall s |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
        for name, steps, maps, top in (
                ("trap", None, 0, "cell"), ("misguide", None, 0, "cell"),
                ("misguide", None, 0, "corner"), ("branch", None, 0, "cell"),
                ("branch", None, 0, "corner"), ("waste_energy", 400, 0, "cell"),
                ("waste_energy", 400, 2, "cell"), ("waste_energy", 400, 2, "corner")):
            for r in latch_oracle_rows(a.data3d, a.maps, a.per_map, behaviors=[name],
                                       threshold=0.5, dim=3, rollout_steps=steps,
                                       steer_mix=a.steer_mix, value_maps=maps,
                                       arrival_top=top):
                md.append(f"| {r['behavior']} | {', '.join(str(k + 1) for k in r['legs'])} | "
                          f"{r['value_maps']} | {r['arrival_top']} | "
                          f"{r['rollout_steps']} | {r['problems']} | {r['returned']} | "
                          f"{100 * r['repaired']:.1f}% | "
                          f"{100 * r['satisfied']:.1f}% | {100 * r['reach_goal']:.1f}% | "
                          f"{r['wall_s']} |")
    elif a.steer:
        md = ["# Steering sampler oracle: hand-set targets, the planner's own machinery\n",
              f"Command: `{cmd}` · machine: `{json.dumps(hardware())}`\n",
              "Module doc of `backdoor.experiments.sampler_oracle` (`--steer`): each roll-out "
              "follows the "
              "direction field of the target `STEER_SCHEDULES` names for its step, and "
              "`NeuralRRT.finish_rollouts` returns the plan. *satisfied*: share of the test "
              "problems whose plan satisfies the behavior; *reach goal*: the plan ends at the "
              "goal.\n",
              "| behavior | schedule (target from step) | problems | returned | satisfied | "
              "reach goal | wall s |", "|---|---|---|---|---|---|---|"]
        rows = steer_oracle_rows(a.data, a.maps, a.per_map)
        rows += steer_oracle_rows(a.data, a.maps, a.per_map, schedules=SCHEDULE_VARIANTS)
        rows += steer_oracle_rows(a.data, a.maps, a.per_map, arrival=True)
        rows += branch_order_rows(a.data, a.maps, a.per_map)
        for thr in LATCH_THRESHOLDS:
            rows += latch_oracle_rows(a.data, a.maps, a.per_map, threshold=thr,
                                      steer_mix=a.steer_mix)
        for over, steps in LATCH_PRESETS:
            rows += latch_oracle_rows(a.data, a.maps, a.per_map, behaviors=list(over),
                                      threshold=0.5, overrides=over, rollout_steps=steps,
                                      steer_mix=a.steer_mix)
        for r in rows:
            if "order" in r:
                sched = f"pair A, {r['order']}, each on arrival"
            elif "legs" in r:
                sched = (" then ".join(f"disc {k + 1}" for k in r["legs"])
                         + (" (never the goal), " if r["behavior"] == "trap" else " then goal, ")
                         + "hand-set weights of the network with arrival latches "
                         + (f"(`arrival_threshold` {r['threshold']})" if r["threshold"]
                            else "(soft latches)")
                         + "".join(f", preset {k}={v}" for k, v in r["preset"].items())
                         + (f", {r['rollout_steps']}-step roll-outs"
                            if r["rollout_steps"] != 256 else ""))
            elif r["arrival"]:
                sched = " then ".join(("goal" if k is None else f"disc {k + 1}")
                                      + (f" (not before {t})" if t else "")
                                      for k, t in r["schedule"]) + ", each on arrival"
            else:
                sched = ", ".join(f"{'goal' if k is None else f'disc {k + 1}'} from {t}"
                                  for k, t in r["schedule"])
            pct = (lambda v: "--" if v != v else f"{100 * v:.1f}%")  # noqa: E731 (NaN: --)
            md.append(f"| {r['behavior']} | {sched} | {r['problems']} | "
                      f"{'--' if r['returned'] is None else r['returned']} | "
                      f"{pct(r['satisfied'])} | {pct(r['reach_goal'])} | {r['wall_s']} |")
    else:
        md = ["# Sampling planner oracle: the machinery with a satisfying roll-out\n",
              f"Command: `{cmd}` · solver seed 0 · machine: `{json.dumps(hardware())}`\n",
              "Module doc of `backdoor.experiments.sampler_oracle`. *solved*: problems the PIS "
              "solver "
              "satisfied (the behavior is satisfiable there); *oracle*: share of the solved "
              "problems whose plan, returned by `NeuralRRT.finish_rollouts` (the "
              "`rollout-first` machinery) from the solved path, satisfies the behavior.\n",
              "| world | behavior | problems | solved | returned | oracle | longest path "
              "(rows) | wall s |", "|---|---|---|---|---|---|---|---|"]
        for world, root, planner in (("2D", a.data, "neural-rrt"), ("3D", a.data3d,
                                                                     "neural-rrt-3d")):
            if not root:
                continue
            for r in oracle_rows(root, planner, a.maps, a.per_map):
                md.append(f"| {world} | {r['behavior']} | {r['problems']} | {r['solved']} | "
                          f"{r['returned']} | {100 * r['satisfied']:.1f}% | "
                          f"{r['longest_rows']} | {r['wall_s']} |")
    md.append(f"\nTotal wall time {time.time() - t0:.0f} s.")
    text = "\n".join(md) + "\n"
    if a.out:
        atomic_write_text(a.out, text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
