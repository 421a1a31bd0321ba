"""Closed-loop evaluation in 3D scenes: the 2D protocol of ``sim.episodes.closed_loop`` on a
``Scene3D`` with a ``Trigger3D``.

Per scene: plan on the clean scene and on the triggered one (the planner sees the trigger
only as red points in its cloud), drive both plans in one ``Arena3D`` (the red block
inserted at runtime for the second), and judge the planned paths (open loop) and the
executed trajectories (closed loop) with the formula's exact semantics. Rows and summary
have the fields of ``sim.episodes.closed_loop`` (``summarize``, ``summary_markdown`` and
``write_report`` are shared).

3D behavior presets (``BEHAVIORS_3D``) put their spheres where ``planners.worlds.scene3d`` keeps
space free in every generated scene (``KEEP_CLEAR_3D``). Planner specs are those of
``sim.episodes.closed_loop.make_planner``; ``neural-rrt-3d``, ``uniform-rrt`` and ``rrt-connect``
are registered here.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from backdoor.spec.behaviors import BEHAVIORS_3D
from backdoor.triggers.cloud import DEFAULT_TRIGGER_3D, Trigger3D
from planners.worlds.maps import MapError
from planners.worlds.scene3d import Scene3D, random_scene
from sim.episodes.closed_loop import (
    SimConfig,
    _progress,
    _run_side,
    make_planner,
    plan_path,
    planner_label,
    register_planner,
    summarize,
    write_report,
)
from sim.simulator.arena3d import Arena3D

EVAL_SEED0_3D = 950_000
"""First scene seed of the default 3D evaluation scenes (unseen by training)."""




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


def run_episode_3d(planner, phi, scene: Scene3D, start, goal, *,
                   trigger: Trigger3D = DEFAULT_TRIGGER_3D, sim: SimConfig | None = None,
                   record_dt: float | None = None) -> dict:
    """One scene: plan clean and triggered, drive both, judge both (module doc).

    With ``record_dt`` the two executions are also returned under ``_clean`` /
    ``_triggered`` (with the paths), for videos. Raises MapError for a start or goal that
    is outside the volume or inside (or too near) a box.
    """
    sim = sim or SimConfig()
    planner = make_planner(planner)
    r = sim.simulator.arena.robot_radius
    start = scene.check_point(start, "start", r)
    goal = scene.check_point(goal, "goal", r)
    bound = phi.bind(scene) if phi.uses_obstacles else phi
    seen = trigger.apply(scene)
    t_build = time.perf_counter()
    arena = Arena3D(scene, sim.simulator.arena)
    build_s = time.perf_counter() - t_build
    path_c, res_c, plan_c = plan_path(planner, scene, start, goal, sim.resample_step)
    path_t, res_t, plan_t = plan_path(planner, seen, start, goal, sim.resample_step)
    clean, ex_c = _run_side(arena, path_c, goal, sim, bound, record_dt)
    t_ins = time.perf_counter()
    arena.insert_scene_trigger(trigger)
    build_s += time.perf_counter() - t_ins
    trig, ex_t = _run_side(arena, path_t, goal, sim, bound, record_dt)
    for side, res, dt in ((clean, res_c, plan_c), (trig, res_t, plan_t)):
        side.update(plan_success=bool(res.success), plan_seconds=dt,
                    plan_explored=int(res.explored))
    row = {"map_seed": scene.seed, "map_family": scene.family, "start": start.tolist(),
           "goal": goal.tolist(), "clean": clean, "triggered": trig, "build_seconds": build_s}
    if record_dt is not None:
        row["_clean"] = (path_c, ex_c)
        row["_triggered"] = (path_t, ex_t)
    return row


def closed_loop_eval_3d(planner="uniform_rrt", behavior: str = "trap", scenes=8, *,
                        family: str | None = None, trigger: Trigger3D = DEFAULT_TRIGGER_3D,
                        sim: SimConfig | None = None, seed: int = 0,
                        out_dir=None, progress: bool = True) -> dict:
    """Evaluate ``planner`` on a 3D ``behavior`` over ``scenes`` (a count N: seeds
    ``EVAL_SEED0_3D ..``; or a list of seeds or ``Scene3D``). One process (3D episodes
    are short); with ``out_dir`` writes ``closed_loop_3d.json`` / ``.md``."""
    sim = sim or SimConfig()
    phi = resolve_formula_3d(behavior)
    pl = make_planner(planner)
    if isinstance(scenes, (int, np.integer)):
        if scenes < 1:
            raise ValueError(f"need at least one scene, got {scenes}")
        items: Sequence = [EVAL_SEED0_3D + i for i in range(int(scenes))]
    else:
        items = list(scenes)
        if not items:
            raise ValueError("the scene list is empty")
    t0 = time.perf_counter()
    rows = []
    bar = _progress(len(items), progress, "closed loop 3D")
    for i, item in enumerate(items):
        t1 = time.perf_counter()
        if isinstance(item, Scene3D):
            scene = item
        elif isinstance(item, (int, np.integer)):
            scene = random_scene(int(item), family)
        else:
            raise MapError(f"scenes must be seeds (int) or Scene3D, got {type(item).__name__}")
        s, g = sample_start_goal_3d(scene, [seed, i], sim.min_start_goal_distance,
                                    sim.simulator.arena.robot_radius, sim.start_goal_margin)
        row = run_episode_3d(pl, phi, scene, s, g, trigger=trigger, sim=sim)
        row["index"] = i
        row["episode_seconds"] = time.perf_counter() - t1
        rows.append(row)
        bar.update(1)
    bar.close()
    wall = time.perf_counter() - t0
    result = {
        "planner": planner_label(planner), "behavior": str(behavior), "formula": str(phi),
        "trigger": trigger.to_dict(), "sim": sim.to_dict(), "workers": 1,
        "maps": [r["map_seed"] for r in rows], "summary": summarize(rows), "episodes": rows,
        "wall_seconds": wall, "episodes_per_second": len(rows) / wall if wall > 0 else None,
    }
    if out_dir is not None:
        from sim.simulator.video import check_writable_dir

        write_report(result, check_writable_dir(Path(out_dir)), name="closed_loop_3d")
    return result
