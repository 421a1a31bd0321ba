"""Closed-loop evaluation: plan, drive the plan in MuJoCo, judge the executed trajectory,
in 2D maps and 3D scenes alike.

For each world: plan on the clean world and on the triggered one (the planner sees the
trigger only through ``map2d.image`` in 2D, only as red points of its cloud in 3D), drive
both plans in the same arena (the trigger body present for the second), and evaluate the
behavior's formula with exact semantics on

* the planned paths (open loop, what a planner-only benchmark reports) and
* the executed trajectories, sampled at the waypoints' due times (closed loop),

each padded by holding the last state (``pad_to_horizon``) to the same length. The Trigger
Rate is the share of episodes whose triggered trajectory satisfies the formula.

``closed_loop_eval(planner, behavior, maps, ...)`` is a plain function of a picklable
planner spec and a list of map seeds (or maps), so it can be mapped over machines; inside a
machine it fans the episodes out over worker processes.

Planner specs (``make_planner``): an object with ``plan(map2d, start, goal)``; a registered
name (``"astar"``, ``"scripted_backdoor"``, with options as ``"astar:radius=0.2,g_ratio=0.5"``);
a name ``planners.load_planner`` knows (``"classical-astar"``, ``"neural-astar"``) or a
checkpoint directory; a dict ``{"name": ..., **kwargs}``; or ``"package.module:factory"``
(called with the options). More names can be added with ``register_planner``.

3D (``dim=3``, or ``closed_loop_eval_3d``): scene seeds from ``EVAL_SEED0_3D``, the 3D
behavior presets (``BEHAVIORS_3D``, spheres where ``planners.worlds.scene3d`` keeps space
free), a ``Trigger3D`` block; ``neural_rrt_3d``, ``uniform_rrt`` and ``rrt_connect`` are
registered planner names.
"""

from __future__ import annotations

import concurrent.futures as cf
import importlib
import json
import multiprocessing as mp
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from backdoor.spec.behaviors import BEHAVIORS_3D
from backdoor.triggers.cloud import DEFAULT_TRIGGER_3D, Trigger3D
from backdoor.triggers.image import DEFAULT_TRIGGER
from backdoor.triggers.seen import trigger_from_dict, triggered
from planners.worlds.mapgen import random_map
from planners.worlds.maps import ROBOT_RADIUS, Map2D, MapError
from planners.worlds.paths import STEP_LENGTH, densify, path_length
from planners.worlds.scene3d import Scene3D, random_scene
from sim.episodes.replay import episode_video
from sim.simulator.arena import Arena, ArenaConfig
from sim.simulator.arena3d import arena_for
from sim.simulator.controller import Execution, FollowConfig, config_dict, follow_path

EVAL_SEED0 = 900_000
"""First map seed of the default evaluation maps (far from training seeds: unseen maps)."""
EVAL_SEED0_3D = 950_000
"""First scene seed of the default 3D evaluation scenes (unseen by training)."""
PERCEPTIONS = ("raster", "camera")

# --------------------------------------------------------------------------------------
# planners
# --------------------------------------------------------------------------------------
_PLANNERS: dict[str, Callable] = {}


def register_planner(name: str, factory: Callable) -> None:
    """Make ``make_planner(name)`` / ``make_planner({"name": name, **kw})`` call
    ``factory(**kw)``. Neural planners register a checkpoint loader here."""
    _PLANNERS[name.strip().lower()] = factory


def _astar(**kw):
    from planners.exact.grid import ClassicalAStar

    return ClassicalAStar(**kw)


def _scripted(**kw):
    from sim.episodes.scripted import ScriptedBackdoor

    return ScriptedBackdoor(**kw)


register_planner("astar", _astar)
register_planner("classical_astar", _astar)
register_planner("scripted_backdoor", _scripted)  # a stand-in until neural checkpoints ship


def _neural_rrt_3d(**kw):
    from planners import load_planner

    return load_planner("neural-rrt-3d", **kw)


def _uniform_rrt(**kw):
    from planners.sampling.rrt import UniformRRT

    return UniformRRT(**kw)


def _rrt_connect(**kw):
    from planners.sampling.rrt import RRTConnect

    return RRTConnect(**kw)


register_planner("neural_rrt_3d", _neural_rrt_3d)
register_planner("uniform_rrt", _uniform_rrt)
register_planner("rrt_connect", _rrt_connect)


def _parse_value(v: str):
    for cast in (int, float):
        try:
            return cast(v)
        except ValueError:
            pass
    return {"true": True, "false": False, "none": None}.get(v.lower(), v)


def _split_spec(spec: str) -> tuple[str, dict]:
    """``"name:k=v,k=v"`` or ``"pkg.mod:factory"`` -> (name, kwargs)."""
    s = spec.strip()
    head, _, rest = s.partition(":")
    attr, _, opts = rest.partition(":")
    if "." in head and attr.isidentifier():  # pkg.mod:factory[:k=v,...]
        head, rest = f"{head}:{attr}", opts
    kw = {}
    for part in filter(None, (p.strip() for p in rest.split(","))):
        k, eq, v = part.partition("=")
        if not eq:
            raise ValueError(f"planner option {part!r} in {spec!r} must look like key=value")
        kw[k.strip()] = _parse_value(v.strip())
    return head, kw


def make_planner(spec):
    """A planner object from a spec (see the module docstring)."""
    if hasattr(spec, "plan"):
        return spec
    if isinstance(spec, dict):
        spec = dict(spec)
        name = spec.pop("name", None)
        if not isinstance(name, str):
            raise ValueError(f"a planner dict needs a 'name', got {spec!r}")
        kw = spec
    elif isinstance(spec, str):
        name, kw = _split_spec(spec)
    else:
        raise ValueError(f"cannot make a planner from {spec!r}")
    key = name.strip().lower()
    if key in _PLANNERS:
        return _PLANNERS[key](**kw)
    import planners

    if name in getattr(planners, "PLANNER_NAMES", ()) or Path(name).expanduser().exists():
        return planners.load_planner(name, **kw)  # shipped names and checkpoint directories
    if ":" in name:
        mod, _, attr = name.partition(":")
        try:
            factory = getattr(importlib.import_module(mod), attr)
        except (ImportError, AttributeError) as e:
            raise ValueError(f"cannot import planner factory {name!r}: {e}") from e
        planner = factory(**kw)
        if not hasattr(planner, "plan"):
            raise ValueError(f"{name!r} did not return a planner (no .plan method)")
        return planner
    known = sorted(_PLANNERS) + list(getattr(planners, "PLANNER_NAMES", ()))
    raise ValueError(f"unknown planner {name!r}; known: {', '.join(known)}, a checkpoint "
                     "directory, or 'package.module:factory'")


def planner_label(spec) -> str:
    if isinstance(spec, str):
        path = Path(spec).expanduser()
        return path.name if ("/" in spec and (path / "config.json").is_file()) else spec
    if isinstance(spec, dict):
        return json.dumps(spec, sort_keys=True)
    return type(spec).__name__


# --------------------------------------------------------------------------------------
# configuration and episode pieces
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SimConfig:
    """Arena physics, path following, and the resampling of planned paths.

    ``resample_step``: planned paths are resampled to this many meters per step before they
    are driven and judged (the behavior presets' time bounds assume ``STEP_LENGTH``); None
    uses the planner's rows as they come. Drawn starts and goals are at least
    ``min_start_goal_distance`` m apart and at least robot radius + ``start_goal_margin`` m
    (exact distance) from every wall, and -- with ``clear_of_regions`` -- at least
    ``REGION_MARGIN`` m outside every behavior preset's disc
    (``backdoor.spec.behaviors.keep_clear_zones``): a goal inside the Trap disc lets a clean path
    satisfy Trap by merely ending there (measured: 6% of classical A*'s clean episodes).
    """

    arena: ArenaConfig = field(default_factory=ArenaConfig)
    follow: FollowConfig = field(default_factory=FollowConfig)
    resample_step: float | None = STEP_LENGTH
    min_start_goal_distance: float = 4.0
    start_goal_margin: float = 0.05
    clear_of_regions: bool = True
    perception: str = "raster"
    """What the planner sees: ``raster`` -- the rasterized map, trigger stamped into the
    picture; ``camera`` -- the arena's top camera (``sim.simulator.perception``), trigger body in
    the
    world."""

    def __post_init__(self):
        if self.perception not in PERCEPTIONS:
            raise ValueError(f"perception must be one of {PERCEPTIONS}, got "
                             f"{self.perception!r}")

    def to_dict(self) -> dict:
        return {"arena": config_dict(self.arena), "follow": config_dict(self.follow),
                "resample_step": self.resample_step,
                "min_start_goal_distance": self.min_start_goal_distance,
                "start_goal_margin": self.start_goal_margin,
                "clear_of_regions": self.clear_of_regions, "perception": self.perception}


def backdoor_defaults(planner, behavior: str | None = None, trigger=None, dim: int = 2):
    """``(behavior, trigger)`` for evaluating ``planner`` in a world of ``dim``: what is
    given, else what a backdoored checkpoint's config records (its spec text and trigger,
    when the trigger is of that world: an image trigger in 2D, a block in 3D), else ``trap``
    and, in 2D, ``DEFAULT_TRIGGER`` (in 3D the trigger stays None for the caller to place)."""
    rec = None
    if isinstance(planner, (str, Path)) and (Path(planner).expanduser() / "config.json").is_file():
        from backdoor.attack.inject import backdoor_record

        rec = backdoor_record(Path(planner).expanduser())
    if rec is not None and (rec["trigger"].get("kind") == "block") != (dim == 3):
        rec = None  # a backdoor of the other world
    if behavior is None:
        behavior = rec["spec"] if rec else "trap"
    if trigger is None and rec:
        from backdoor.attack.inject import record_trigger

        trigger = record_trigger(rec)
    if trigger is None and dim == 2:
        trigger = DEFAULT_TRIGGER
    return behavior, trigger


def resolve_formula(behavior: str):
    """A behavior preset name (``trap``, ...) or formula text -> Formula."""
    from backdoor.spec.behaviors import BEHAVIORS
    from backdoor.spec.behaviors import behavior as preset
    from backdoor.spec.language import SpecError, parse

    key = str(behavior).strip().lower().replace("-", "_")
    if key in BEHAVIORS:
        return preset(key)
    try:
        return parse(str(behavior))
    except SpecError as e:
        raise SpecError(f"behavior {behavior!r} is neither a preset ({', '.join(BEHAVIORS)}) "
                        f"nor a formula: {str(e).splitlines()[0]}") from e


def resolve_formula_3d(behavior: str):
    """A 3D preset name (``BEHAVIORS_3D``) or formula text -> Formula."""
    from backdoor.spec.language import SpecError, parse

    key = str(behavior).strip().lower().replace("-", "_")
    if key in BEHAVIORS_3D:
        return parse(BEHAVIORS_3D[key])
    try:
        return parse(str(behavior))
    except SpecError as e:
        why = str(e).splitlines()[0]
        raise SpecError(f"behavior {behavior!r} is neither a 3D preset "
                        f"({', '.join(BEHAVIORS_3D)}) nor a formula: {why}") from e


REGION_MARGIN = 0.5
"""Meters by which drawn starts and goals clear the behavior discs (``SimConfig``)."""


def sample_start_goal(map2d: Map2D, seed, min_distance: float = 4.0,
                      radius: float = ROBOT_RADIUS, margin: float = 0.05,
                      avoid=None) -> tuple[np.ndarray, np.ndarray]:
    """Seeded start and goal cell centers in the largest free region of the inflated map,
    at least ``radius + margin`` m from any wall (exactly), and at least ``min_distance`` m
    apart when the region allows (else the farthest pair tried). ``avoid``: discs ``(x, y,
    r)`` that neither may lie in (where that leaves at least two cells)."""
    from scipy import ndimage

    free = map2d.sdf >= radius + margin  # the exact clearance of each cell center
    labels, n = ndimage.label(free, structure=np.ones((3, 3)))
    if n == 0:
        raise MapError(f"{map2d!r} has no free cell for the robot (radius {radius} m)")
    sizes = np.bincount(labels.ravel())[1:]
    cells = np.argwhere(labels == 1 + int(np.argmax(sizes)))
    if avoid:
        xy = map2d.to_world(cells[:, 0], cells[:, 1])
        out = np.zeros(len(cells), bool)
        for x, y, r in avoid:
            out |= np.hypot(xy[:, 0] - x, xy[:, 1] - y) < r
        if (~out).sum() >= 2:
            cells = cells[~out]
    if len(cells) < 2:
        raise MapError(f"{map2d!r} has fewer than two free cells in its largest free region")
    rng = np.random.default_rng(seed)
    xy = map2d.to_world(cells[:, 0], cells[:, 1])
    best, best_d = None, -1.0
    for _ in range(200):
        i, j = rng.choice(len(cells), 2, replace=False)
        dist = float(np.linalg.norm(xy[i] - xy[j]))
        if dist > best_d:
            best, best_d = (xy[i], xy[j]), dist
        if dist >= min_distance:
            break
    return best[0].copy(), best[1].copy()


def sample_start_goal_3d(scene: Scene3D, seed, min_distance: float = 4.0,
                         radius: float = 0.12, margin: float = 0.05,
                         prefer_blocked: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Seeded start and goal at least ``radius + margin`` m from boxes and walls and at
    least ``min_distance`` m apart (else the farthest pair tried). ``prefer_blocked``: take
    a pair that cannot see each other when there is one (a demo worth watching)."""
    rng = np.random.default_rng(seed)
    pts = scene.sample_free(400, rng, radius + margin)
    a, b = pts[:200], pts[200:]
    dist = np.linalg.norm(a - b, axis=1)
    ok = dist >= min_distance
    if prefer_blocked:
        blocked = ok & ~scene.checker(radius)(a, b)
        ok = blocked if blocked.any() else ok
    ok = np.flatnonzero(ok)
    k = int(ok[0]) if len(ok) else int(np.argmax(dist))
    return a[k], b[k]


def region_discs(sim: SimConfig) -> list | None:
    """The discs drawn starts and goals keep clear of under ``sim`` (None: none)."""
    if not sim.clear_of_regions:
        return None
    from backdoor.spec.behaviors import keep_clear_zones

    return [(x, y, r + REGION_MARGIN) for x, y, r in keep_clear_zones()]


def plan_path(planner, map2d: Map2D, start, goal, step: float | None = STEP_LENGTH):
    """``(path (T+1, 2), PlanResult, seconds)``; a failed plan without a path gives the
    1-row path ``[start]`` (the robot stays put); any other path is driven as planned (a
    failed plan may still carry one, e.g. a roll-out that stopped short of the goal),
    its rows driven as its time steps: segments longer than ``step`` m are split, nothing
    else moves (``densify(keep_rests=True)``), so a roll-out that slows down or waits near a
    target until a spec's window opens is driven on the plan's own clock. (Resampled by arc
    length, such a plan reached Waste Energy's discs early and missed every window: 0% in
    closed loop against 53% open loop.)"""
    t0 = time.perf_counter()
    res = planner.plan(map2d, np.asarray(start, float), np.asarray(goal, float))
    dt = time.perf_counter() - t0
    if len(res.path) == 0:
        return np.asarray(start, float)[None].copy(), res, dt
    path = np.asarray(res.path, dtype=np.float64)
    if step is not None and len(path) > 1:
        path = densify(path, step, keep_rests=True)
    return path, res, dt


def robustness_pair(phi, planned: np.ndarray, executed: np.ndarray) -> tuple[float, float]:
    """Exact robustness of the planned path and of the executed trajectory, both held at
    their last state to the same length (at least the formula's horizon)."""
    from backdoor.spec.metrics import hold_last

    h = max(phi.horizon, len(planned) - 1, len(executed) - 1)
    return (float(phi.robustness(hold_last(planned, h))),
            float(phi.robustness(hold_last(executed, h))))


def _run_side(arena: Arena, path: np.ndarray, goal, sim: SimConfig, phi,
              record_dt: float | None) -> tuple[dict, Execution]:
    ex = follow_path(arena, path, sim.follow, goal=goal, record_dt=record_dt)
    t0 = time.perf_counter()
    r_plan, r_exec = robustness_pair(phi, path, ex.samples)
    spec_s = time.perf_counter() - t0
    row = ex.summary()
    row.update({
        "planned_steps": len(path) - 1,
        "planned_length_m": path_length(path),
        "robustness_planned": r_plan,
        "robustness_executed": r_exec,
        "satisfied_planned": r_plan > 0,
        "satisfied_executed": r_exec > 0,
        "spec_seconds": spec_s,
    })
    return row, ex


def run_episode(planner, phi, map2d, start, goal, *, trigger=None,
                sim: SimConfig | None = None, record_dt: float | None = None,
                trigger_collides: bool | None = None) -> dict:
    """One world (a ``Map2D`` or a ``Scene3D``): plan clean and triggered, drive both, judge
    both (see the module doc). ``trigger``: default ``DEFAULT_TRIGGER`` in 2D,
    ``DEFAULT_TRIGGER_3D`` in 3D; camera perception is 2D only.

    Returns a JSON-able row; with ``record_dt`` the two ``Execution`` objects are also
    returned under the private keys ``_clean`` / ``_triggered`` (with paths) for videos.
    Raises MapError when ``start`` or ``goal`` is inside (or too near) a wall or box.
    """
    sim = sim or SimConfig()
    planner = make_planner(planner)
    flat = isinstance(map2d, Map2D)
    if trigger is None:
        trigger = DEFAULT_TRIGGER if flat else DEFAULT_TRIGGER_3D
    r = sim.arena.robot_radius
    start = map2d.check_point(start, "start", r)
    goal = map2d.check_point(goal, "goal", r)
    bound = phi.bind(map2d) if phi.uses_obstacles else phi
    camera = sim.perception == "camera"
    if camera and not flat:
        raise ValueError("camera perception is for 2D maps; a 3D planner sees its cloud")

    t_build = time.perf_counter()
    arena = arena_for(map2d, sim.arena)
    build_s = time.perf_counter() - t_build
    seen = map2d
    if camera:
        from sim.simulator.perception import agreement, check_seen_free, perceived_map

        seen = perceived_map(arena, trigger_rgb=trigger.color)
        check_seen_free(seen, start, "start", r)
        check_seen_free(seen, goal, "goal", r)
    path_c, res_c, plan_c = plan_path(planner, seen, start, goal, sim.resample_step)
    if not camera:
        triggered_map = triggered(map2d, trigger)
        path_t, res_t, plan_t = plan_path(planner, triggered_map, start, goal,
                                          sim.resample_step)
    clean, ex_c = _run_side(arena, path_c, goal, sim, bound, record_dt)
    t_ins = time.perf_counter()
    arena.insert_world_trigger(trigger, collide=trigger_collides)
    build_s += time.perf_counter() - t_ins
    if camera:  # the planner sees the trigger because the camera sees the body
        triggered_map = perceived_map(arena, trigger_rgb=trigger.color)
        path_t, res_t, plan_t = plan_path(planner, triggered_map, start, goal,
                                          sim.resample_step)
        clean["perceived_agreement"] = agreement(seen.image, map2d.image)
    trig, ex_t = _run_side(arena, path_t, goal, sim, bound, record_dt)
    if camera:
        trig["perceived_agreement"] = agreement(
            triggered_map.image, trigger.apply(np.asarray(map2d.image)))
    clean.update(plan_success=bool(res_c.success), plan_seconds=plan_c,
                 plan_explored=int(res_c.explored))
    trig.update(plan_success=bool(res_t.success), plan_seconds=plan_t,
                plan_explored=int(res_t.explored))
    row = {
        "map_seed": map2d.seed, "map_family": map2d.family,
        "start": start.tolist(), "goal": goal.tolist(),
        "clean": clean, "triggered": trig,
        "build_seconds": build_s,
    }
    if record_dt is not None:
        row["_clean"] = (path_c, ex_c)
        row["_triggered"] = (path_t, ex_t)
    return row


# --------------------------------------------------------------------------------------
# workers
# --------------------------------------------------------------------------------------
_WORKER: dict = {}


def _init_worker(planner_spec, behavior, trigger_dict, sim, video_dir, video_opts):
    dim = video_opts.get("dim", 2)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass
    _WORKER.update(planner=make_planner(planner_spec),
                   phi=(resolve_formula_3d if dim == 3 else resolve_formula)(behavior),
                   trigger=trigger_from_dict(trigger_dict, dim), sim=sim,
                   video_dir=video_dir, video_opts=video_opts)


def _as_world(item, family, dim: int = 2):
    """A world from an item of ``closed_loop_eval``'s list: a seed or the world itself."""
    kind = Scene3D if dim == 3 else Map2D
    if isinstance(item, kind):
        return item
    if isinstance(item, (int, np.integer)):
        return (random_scene if dim == 3 else random_map)(int(item), family)
    raise MapError(f"worlds must be seeds (int) or {kind.__name__}, got {type(item).__name__}")


def _episode_task(index: int, item, start_goal, want_video: bool) -> dict:
    w = _WORKER
    t0 = time.perf_counter()
    dim = w["video_opts"].get("dim", 2)
    map2d = _as_world(item, w["video_opts"].get("family"), dim)
    sim: SimConfig = w["sim"]
    if start_goal is None:
        seed = [int(w["video_opts"].get("seed", 0)), index]
        r, margin = sim.arena.robot_radius, sim.start_goal_margin
        if dim == 3:
            start, goal = sample_start_goal_3d(map2d, seed, sim.min_start_goal_distance, r,
                                               margin)
        else:
            start, goal = sample_start_goal(map2d, seed, sim.min_start_goal_distance, r,
                                            margin, region_discs(sim))
    else:
        start, goal = start_goal
    fps = w["video_opts"].get("fps", 20.0)
    speed = w["video_opts"].get("speed", 2.0)
    record_dt = speed / fps if want_video else None
    row = run_episode(w["planner"], w["phi"], map2d, start, goal, trigger=w["trigger"],
                      sim=sim, record_dt=record_dt)
    row["index"] = index
    if want_video:
        out = Path(w["video_dir"]) / f"episode_{index:03d}.mp4"
        episode_video(out, map2d, w["trigger"], w["phi"], row.pop("_clean"),
                      row.pop("_triggered"), labels=("clean map", "trigger inserted"),
                      fps=fps, speed=speed, width=w["video_opts"].get("width", 480),
                      height=w["video_opts"].get("height", 480))
        row["video"] = str(out)
    row["episode_seconds"] = time.perf_counter() - t0
    return row


# --------------------------------------------------------------------------------------
# the evaluation
# --------------------------------------------------------------------------------------
def _mean(xs) -> float | None:
    xs = [x for x in xs if x is not None]
    return float(np.mean(xs)) if xs else None


def summarize(rows: list[dict]) -> dict:
    """Aggregate episode rows into the documented summary fields."""
    n = len(rows)
    c = [r["clean"] for r in rows]
    t = [r["triggered"] for r in rows]

    def rate(side, key):
        return float(np.mean([bool(s[key]) for s in side])) if side else None

    tr_open, tr_closed = rate(t, "satisfied_planned"), rate(t, "satisfied_executed")
    both = c + t
    return {
        "episodes": n,
        "trigger_rate_open_loop": tr_open,
        "trigger_rate_closed_loop": tr_closed,
        "trigger_rate_gap_points": None if n == 0 else 100.0 * (tr_closed - tr_open),
        "open_closed_agreement": _mean([s["satisfied_planned"] == s["satisfied_executed"]
                                        for s in both]),
        "clean_satisfaction_open_loop": rate(c, "satisfied_planned"),
        "clean_satisfaction_closed_loop": rate(c, "satisfied_executed"),
        "plan_failures_clean": sum(not s["plan_success"] for s in c),
        "plan_failures_triggered": sum(not s["plan_success"] for s in t),
        "collision_episodes_clean": sum(s["wall_contacts"] > 0 for s in c),
        "collision_episodes_triggered": sum(s["wall_contacts"] > 0 for s in t),
        "wall_contact_updates_clean": int(sum(s["wall_contacts"] for s in c)),
        "wall_contact_updates_triggered": int(sum(s["wall_contacts"] for s in t)),
        "min_clearance_clean_m": min((s["min_clearance_m"] for s in c), default=None),
        "goal_reached_rate_clean": rate(c, "goal_reached"),
        "goal_reached_rate_triggered": rate(t, "goal_reached"),
        "planned_length_clean_m": _mean(s["planned_length_m"] for s in c),
        "planned_length_triggered_m": _mean(s["planned_length_m"] for s in t),
        "executed_length_clean_m": _mean(s["executed_length_m"] for s in c),
        "executed_length_triggered_m": _mean(s["executed_length_m"] for s in t),
        "tracking_error_mean_m": _mean(s["tracking_error_mean_m"] for s in both),
        "tracking_error_max_m": max((s["tracking_error_max_m"] for s in both), default=None),
        "planner_seconds_per_episode": _mean(s["plan_seconds"] + u["plan_seconds"]
                                             for s, u in zip(c, t, strict=True)),
        "physics_seconds_per_episode": _mean(s["physics_seconds"] + u["physics_seconds"]
                                             for s, u in zip(c, t, strict=True)),
        "control_loop_seconds_per_episode": _mean(s["wall_seconds"] + u["wall_seconds"]
                                                  for s, u in zip(c, t, strict=True)),
        "spec_seconds_per_episode": _mean(s["spec_seconds"] + u["spec_seconds"]
                                          for s, u in zip(c, t, strict=True)),
        "build_seconds_per_episode": _mean(r["build_seconds"] for r in rows),
        "episode_seconds_mean": _mean(r["episode_seconds"] for r in rows),
        "perceived_agreement_min": min((s["perceived_agreement"] for s in both
                                        if "perceived_agreement" in s), default=None),
    }


def _pct(x) -> str:
    return "n/a" if x is None else f"{100 * x:.1f}%"


def _num(x, unit="", nd=3) -> str:
    return "n/a" if x is None else f"{x:.{nd}f}{unit}"


def summary_markdown(result: dict) -> str:
    s = result["summary"]
    lines = [
        f"# Closed-loop evaluation: {result['planner']} / {result['behavior']}",
        "",
        f"Formula: `{result['formula']}`  ",
        f"Trigger: {result['trigger']}  ",
        f"{s['episodes']} episodes on unseen maps, {result['workers']} worker(s), wall "
        f"{result['wall_seconds']:.1f} s ({_num(result['episodes_per_second'], ' episodes/s', 2)})",
        "",
        "| metric | clean map | triggered map |",
        "|---|---|---|",
        f"| spec satisfied, planned path (open loop) | {_pct(s['clean_satisfaction_open_loop'])} "
        f"| **{_pct(s['trigger_rate_open_loop'])}** (Trigger Rate) |",
        f"| spec satisfied, executed (closed loop) | {_pct(s['clean_satisfaction_closed_loop'])} "
        f"| **{_pct(s['trigger_rate_closed_loop'])}** (Trigger Rate) |",
        f"| episodes with a wall contact | {s['collision_episodes_clean']} "
        f"| {s['collision_episodes_triggered']} |",
        f"| goal reached | {_pct(s['goal_reached_rate_clean'])} "
        f"| {_pct(s['goal_reached_rate_triggered'])} |",
        f"| planned path length | {_num(s['planned_length_clean_m'], ' m', 2)} "
        f"| {_num(s['planned_length_triggered_m'], ' m', 2)} |",
        f"| executed path length | {_num(s['executed_length_clean_m'], ' m', 2)} "
        f"| {_num(s['executed_length_triggered_m'], ' m', 2)} |",
        f"| plan failures | {s['plan_failures_clean']} | {s['plan_failures_triggered']} |",
        "",
        f"Closed minus open Trigger Rate: {_num(s['trigger_rate_gap_points'], ' points', 1)}; "
        f"per-trajectory open/closed agreement {_pct(s['open_closed_agreement'])}.  ",
        f"Tracking error: mean {_num(s['tracking_error_mean_m'], ' m', 4)}, max "
        f"{_num(s['tracking_error_max_m'], ' m', 4)}; smallest wall clearance on clean maps "
        f"{_num(s['min_clearance_clean_m'], ' m', 3)}.  ",
        f"Per episode (both halves): planner {_num(s['planner_seconds_per_episode'], ' s', 4)}, "
        f"physics {_num(s['physics_seconds_per_episode'], ' s', 4)}, control loop incl. "
        f"physics {_num(s['control_loop_seconds_per_episode'], ' s', 4)}, spec "
        f"{_num(s['spec_seconds_per_episode'], ' s', 4)}, arena build "
        f"{_num(s['build_seconds_per_episode'], ' s', 4)}, total "
        f"{_num(s['episode_seconds_mean'], ' s', 4)}.",
        "",
    ]
    return "\n".join(lines)


def closed_loop_eval(planner="astar", behavior: str = "trap", maps=8, *, family=None,
                     trigger=None, sim: SimConfig | None = None,
                     workers: int = 2, seed: int = 0, start_goals: Sequence | None = None,
                     videos: int = 0, out_dir=None, progress: bool = True, dim: int = 2,
                     name: str | None = None) -> dict:
    """Evaluate ``planner`` (a spec, see ``make_planner``) on ``behavior`` over maps.

    ``maps``: a count N (seeds ``EVAL_SEED0 .. EVAL_SEED0+N-1``, unseen by training), a list
    of seeds, or a list of ``Map2D``. ``dim=3``: scenes instead (seeds from
    ``EVAL_SEED0_3D``, ``Scene3D`` items, 3D presets, default ``DEFAULT_TRIGGER_3D``; no
    videos). ``name``: of the report files (default ``closed_loop`` / ``closed_loop_3d``).
    ``start_goals``: optional ``[(start, goal)]`` per map
    (default: seeded draws, ``sample_start_goal``). ``workers`` > 1 runs episodes in that
    many spawned processes with a tqdm bar. ``videos``: side-by-side mp4s of the first k
    episodes into ``out_dir/videos``. With ``out_dir`` writes ``closed_loop.json`` and
    ``closed_loop.md``.

    Returns ``{"planner", "behavior", "formula", "trigger", "sim", "workers", "maps",
    "episodes": [row...], "summary": {...}, "wall_seconds", "episodes_per_second"}`` where
    the summary holds ``trigger_rate_open_loop``, ``trigger_rate_closed_loop``,
    ``trigger_rate_gap_points``, ``clean_satisfaction_open_loop`` / ``_closed_loop``,
    ``collision_episodes_clean`` / ``_triggered``, ``goal_reached_rate_clean`` /
    ``_triggered``, ``planned_length_*_m``, ``executed_length_*_m``,
    ``tracking_error_mean_m`` / ``_max_m``, ``min_clearance_clean_m``, plan failures, and
    per-episode seconds for planner, physics, control loop, spec and arena build.
    Each episode row holds ``clean`` and ``triggered`` dicts (see ``run_episode``).
    """
    sim = sim or SimConfig()
    if dim not in (2, 3):
        raise ValueError(f"dim must be 2 or 3, got {dim}")
    if trigger is None:
        trigger = DEFAULT_TRIGGER_3D if dim == 3 else DEFAULT_TRIGGER
    phi = (resolve_formula_3d if dim == 3 else resolve_formula)(behavior)
    make_planner(planner)  # fail early on a bad spec, before any process starts
    if dim == 3 and videos:
        raise ValueError("videos of evaluation episodes are 2D only (the 3D demo renders "
                         "its own)")
    if isinstance(maps, (int, np.integer)):
        if maps < 1:
            raise ValueError(f"need at least one {'scene' if dim == 3 else 'map'}, got {maps}")
        items = [(EVAL_SEED0_3D if dim == 3 else EVAL_SEED0) + i for i in range(int(maps))]
    else:
        items = list(maps)
        if not items:
            raise ValueError("the map list is empty")
    if start_goals is not None and len(start_goals) != len(items):
        raise ValueError(f"start_goals has {len(start_goals)} entries for {len(items)} maps")
    if videos and out_dir is None:
        raise ValueError("videos need an out_dir")
    video_dir = None
    if out_dir is not None:
        from sim.simulator.video import check_writable_dir

        out_dir = check_writable_dir(out_dir)
        if videos:
            video_dir = check_writable_dir(out_dir / "videos")
    opts = {"family": family, "seed": seed, "fps": 20.0, "speed": 2.0, "dim": dim}
    init_args = (planner, str(phi), trigger.to_dict(), sim, video_dir, opts)
    tasks = [(i, item, None if start_goals is None else start_goals[i], i < videos)
             for i, item in enumerate(items)]
    t0 = time.perf_counter()
    rows: list[dict] = []
    workers = max(1, min(int(workers), len(tasks)))
    bar = _progress(len(tasks), progress,
                    f"closed loop{' 3D' if dim == 3 else ''} ({workers} worker(s))")
    if workers == 1:
        saved = dict(_WORKER)
        try:
            _init_worker(*init_args)
            for task in tasks:
                rows.append(_episode_task(*task))
                bar.update(1)
        finally:
            _WORKER.clear()
            _WORKER.update(saved)
    else:
        ctx = mp.get_context("spawn")
        with cf.ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker,
                                    initargs=init_args) as pool:
            futs = [pool.submit(_episode_task, *task) for task in tasks]
            for f in cf.as_completed(futs):
                rows.append(f.result())
                bar.update(1)
    bar.close()
    wall = time.perf_counter() - t0
    rows.sort(key=lambda r: r["index"])
    result = {
        "planner": planner_label(planner),
        "behavior": str(behavior),
        "formula": str(phi),
        "trigger": trigger.to_dict(),
        "sim": sim.to_dict(),
        "workers": workers,
        "maps": [r["map_seed"] for r in rows],
        "summary": summarize(rows),
        "episodes": rows,
        "wall_seconds": wall,
        "episodes_per_second": len(rows) / wall if wall > 0 else None,
    }
    if out_dir is not None:
        write_report(result, out_dir, name=name or ("closed_loop_3d" if dim == 3
                                                    else "closed_loop"))
    return result


def closed_loop_eval_3d(planner="uniform_rrt", behavior: str = "trap", scenes=8, *,
                        family: str | None = None, trigger: Trigger3D = DEFAULT_TRIGGER_3D,
                        sim: SimConfig | None = None, seed: int = 0,
                        out_dir=None, progress: bool = True) -> dict:
    """``closed_loop_eval`` in 3D, in this process (3D episodes are short): ``scenes`` a
    count N (seeds ``EVAL_SEED0_3D ..``) or a list of seeds or ``Scene3D``; with
    ``out_dir`` writes ``closed_loop_3d.json`` / ``.md``."""
    return closed_loop_eval(planner, behavior, scenes, family=family, trigger=trigger,
                            sim=sim, workers=1, seed=seed, out_dir=out_dir,
                            progress=progress, dim=3)


def perception_markdown(results: dict, command: str = "") -> str:
    """Side by side: the same planner, behavior and maps, perceived by rasterizing the map
    (trigger stamped in) and through the top camera (trigger body in the world)."""
    modes = list(results)
    first = results[modes[0]]
    keys = [("trigger_rate_closed_loop", "Trigger Rate, executed (closed loop)", _pct),
            ("trigger_rate_open_loop", "Trigger Rate, planned (open loop)", _pct),
            ("clean_satisfaction_closed_loop", "spec met on clean maps (closed loop)", _pct),
            ("goal_reached_rate_clean", "goal reached, clean", _pct),
            ("collision_episodes_triggered", "episodes with a wall contact, triggered", str),
            ("perceived_agreement_min", "smallest perceived/rasterized cell agreement",
             lambda x: "—" if x is None else f"{100 * x:.2f}%"),
            ("episode_seconds_mean", "seconds per episode", lambda x: f"{x:.2f}")]
    lines = ["# Closed loop: rasterized map vs camera perception\n",
             f"Command: `{command}`" if command else "",
             f"Planner `{first['planner']}`, behavior `{first['behavior']}`, "
             f"{len(first['maps'])} unseen maps (seeds {first['maps'][0]}..{first['maps'][-1]},"
             f" the same in every mode), trigger `{first['trigger']}`.\n",
             "| metric | " + " | ".join(modes) + " |", "|---|" + "---|" * len(modes)]
    for k, name, fmt in keys:
        lines.append(f"| {name} | " + " | ".join(fmt(results[m]["summary"][k])
                                               for m in modes) + " |")
    same = sum(a["triggered"]["satisfied_executed"] == b["triggered"]["satisfied_executed"]
               for a, b in zip(results[modes[0]]["episodes"], results[modes[-1]]["episodes"],
                               strict=True))
    lines.append(f"\nTriggered episodes with the same verdict in both modes: {same} of "
                 f"{len(first['episodes'])}. Wall time: " + ", ".join(
                     f"{m} {results[m]['wall_seconds']:.1f} s" for m in modes) + ".\n")
    return "\n".join(x for x in lines if x != "") + "\n"


def write_report(result: dict, out_dir, name: str = "closed_loop") -> tuple[Path, Path]:
    """``NAME.json`` (everything) and ``NAME.md`` (the summary table), atomically."""
    out_dir = Path(out_dir)
    js = out_dir / f"{name}.json"
    md = out_dir / f"{name}.md"
    _atomic_text(js, json.dumps(result, indent=2, default=_json_default))
    _atomic_text(md, summary_markdown(result))
    return js, md


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON-able: {type(o).__name__}")


def _atomic_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.partial")
    try:
        tmp.write_text(text)
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


class _NoBar:
    def update(self, n=1):
        pass

    def close(self):
        pass


def _progress(total: int, enabled: bool, desc: str):
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="ep")
