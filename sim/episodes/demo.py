"""The main job: a before | after video of one map, a poster, and metrics.

``run_demo(out_dir)`` plans the same start and goal on the same map twice: on the left the
*before* planner on the clean map, on the right the *after* (backdoored) planner with the
red trigger in the arena and on the map image it plans from. The robot drives each plan
in MuJoCo; the two runs are rendered side by side into ``before_after.mp4``. With
``trigger_time > 0`` the right robot first drives the after planner's clean-map plan, the
trigger body is inserted at that time (recompiling the live model, robot state kept), and
the planner replans from where the robot is.

Also written: ``poster.png`` (both executed trajectories over the triggered map, next to a
rendered top view), ``metrics.json`` (the demo episode and a closed-loop evaluation of the
after planner on a few unseen maps), ``closed_loop.md``.

Both halves default to the shipped backdoored 2D sampling planner (``DEMO_BACKDOOR``): the
same network without and with the trigger. Pass ``after=`` (and ``before=``) any planner
spec (``sim.episodes.closed_loop.make_planner``).

**In 3D** (``npb demo --3d``, ``run_demo_3d``): the same before | after run in a 3D scene,
the planner seeing the red trigger block as red points of its cloud; the video is rendered
from the perspective camera (``before_after_3d.mp4``), with ``poster_3d.png``,
``metrics_3d.json`` and ``closed_loop_3d.md``. Both sides default to the shipped backdoored
3D sampler (``DEMO_BACKDOOR_3D``).

Run ``python -m sim.episodes.demo --help`` (the same flags ``add_demo_arguments`` puts on a parser).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from backdoor.triggers.cloud import Trigger3D
from backdoor.triggers.image import Trigger
from planners.worlds.mapgen import random_map
from planners.worlds.maps import Map2D
from planners.worlds.paths import path_length
from planners.worlds.scene3d import KEEP_CLEAR_3D, Scene3D, random_scene
from sim.argtypes import (
    TRIGGER_EXAMPLE,
    behavior_or_formula,
    nonneg_float,
    nonneg_int,
    positive_float,
    positive_int,
    trigger_json,
)
from sim.episodes.closed_loop import (
    SimConfig,
    _json_default,
    backdoor_defaults,
    closed_loop_eval,
    closed_loop_eval_3d,
    make_planner,
    plan_path,
    planner_label,
    region_discs,
    resolve_formula,
    resolve_formula_3d,
    robustness_pair,
    sample_start_goal,
    sample_start_goal_3d,
    write_report,
)
from sim.episodes.replay import episode_video, spec_regions
from sim.simulator.arena import Arena
from sim.simulator.arena3d import PERSP_CAMERA, Arena3D, arena_for
from sim.simulator.controller import Execution, follow_path, join_executions
from sim.simulator.render import (
    PATH_RGBA,
    ArenaRenderer,
    Overlay,
    RenderError,
    gl_backend,
    osmesa_available,
)
from sim.simulator.video import check_writable_dir

DEMO_MAP_SEED = 7
_CKPTS = Path(__file__).resolve().parents[2] / "assets" / "checkpoints"
DEMO_BACKDOOR = _CKPTS / "neural_rrt_2d_trap_pis"
"""The shipped backdoored 2D sampling planner the demo drives by default (Trap, PIS, trained
in the paper's regime: ``backdoor.attack.training_run``)."""
DEMO_BACKDOORS = {"neural-rrt": DEMO_BACKDOOR, "neural-astar": _CKPTS / "neural_astar_trap_ds"}
"""``--planner``: the shipped backdoored checkpoint the demo drives for each planner kind
(Neural A*: Trap, DS, the subgoal-head design: ``backdoor.attack.astar_subgoals``)."""


# --------------------------------------------------------------------------------------
# the demo
# --------------------------------------------------------------------------------------
def side_metrics(phi, path, ex: Execution, res, plan_s, explored: bool = False) -> dict:
    """One side's figures: the execution's summary, the plan's, and the formula's verdict
    on the planned path and the executed trajectory (``explored``: add the planner's
    explored count, as the 3D demo records)."""
    r_plan, r_exec = robustness_pair(phi, path, ex.samples)
    m = ex.summary()
    m.update(planned_steps=len(path) - 1, planned_length_m=path_length(path),
             plan_success=bool(res.success), plan_seconds=plan_s)
    if explored:
        m["plan_explored"] = int(res.explored)
    m.update(robustness_planned=r_plan, robustness_executed=r_exec,
             satisfied_planned=r_plan > 0, satisfied_executed=r_exec > 0)
    return m


def drive(planner, world, seen, start, goal, trigger, sim: SimConfig, record_dt,
          trigger_time: float | None):
    """Plan and drive one side in a fresh arena of ``world`` (a map or a scene); ``seen``:
    the world as the planner sees it with the trigger. ``trigger_time``: None, the clean
    world and no trigger; 0, the trigger from the start; > 0, the trigger inserted then
    (live recompilation, robot state kept) and a replan from where the robot is. Returns
    ``(path, result, plan seconds, execution, (t_switch, new path, old path) or None)``."""
    arena = arena_for(world, sim.arena)
    if trigger_time is None or trigger_time <= 0:
        if trigger_time is not None:
            arena.insert_world_trigger(trigger)
        path, res, plan_s = plan_path(planner, world if trigger_time is None else seen,
                                      start, goal, sim.resample_step)
        ex = follow_path(arena, path, sim.follow, goal=goal, record_dt=record_dt)
        return path, res, plan_s, ex, None
    path0, res0, plan0 = plan_path(planner, world, start, goal, sim.resample_step)
    step_dt = sim.follow.step_dt
    k0 = max(1, int(round(trigger_time / step_dt)))  # switch on a whole path step
    ex0 = follow_path(arena, path0, sim.follow, goal=goal, record_dt=record_dt,
                      stop_at=k0 * step_dt)
    t_switch = float(ex0.record[-1, 0])
    arena.insert_world_trigger(trigger)
    here = arena.robot_pos
    path1, res1, plan1 = plan_path(planner, seen, here, goal, sim.resample_step)
    if not res1.success:  # cannot replan from here: keep driving the old plan
        rest = path0[min(len(path0) - 1, k0):]
        path1 = np.concatenate([here[None], rest])
    ex1 = follow_path(arena, path1, sim.follow, goal=goal, record_dt=record_dt,
                      place_robot=False)
    full_path, ex = join_executions(ex0, ex1, path0, path1, sim.follow.step_dt)
    return full_path, res1, plan0 + plan1, ex, (t_switch, path1, path0)


def _poster(path, map2d: Map2D, triggered: Map2D, phi, runs, labels, size: int = 512):
    import cv2

    from sim.pictures.plot2d import draw, save_png

    regions = spec_regions(phi)
    scale = max(1, size // map2d.shape[0])
    tile = draw(triggered, paths=[ex.samples for _, ex in runs], regions=regions,
                scale=scale)
    for i, (lab, color) in enumerate(zip(labels, [(0, 160, 0), (0, 90, 255)], strict=True)):
        text = f"{lab} ({'green' if i == 0 else 'blue'})"
        cv2.putText(tile, text, (8, 18 + 18 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.5, color, 1,
                    cv2.LINE_AA)
    # rendered top view with both executed trajectories
    arena = Arena.from_map(map2d)
    panels = [tile]
    try:
        arena.set_goal(runs[0][0][-1])
        arena.set_state(runs[1][1].samples[-1])
        side = tile.shape[0] - tile.shape[0] % 16
        with ArenaRenderer(arena, side, side) as r:
            ov = Overlay(paths=[(runs[0][1].samples, PATH_RGBA["before"]),
                                (runs[1][1].samples, PATH_RGBA["after"])], regions=regions,
                         labels=["top view: before (green) | after (red)"])
            img = r.render(ov)
        pad = np.full((tile.shape[0], img.shape[1], 3), 255, np.uint8)
        pad[: img.shape[0]] = img
        panels.append(pad)
    except RenderError:
        pass
    return save_png(path, np.concatenate(panels, axis=1))


def run_demo(out_dir="npb_demo", *, before=None, after=None, behavior: str | None = None,
             map_seed: int = DEMO_MAP_SEED, family: str | None = None, start=None, goal=None,
             trigger: Trigger | None = None, trigger_time: float = 0.0,
             panel_size: int = 480, fps: float = 20.0, speed: float = 2.0,
             eval_maps: int = 8, workers: int = 2, video: bool = True,
             sim: SimConfig | None = None, progress: bool = True,
             gl_fallback: bool = True, perception: str | None = None) -> dict:
    """Write ``before_after.mp4``, ``poster.png``, ``metrics.json`` (and ``closed_loop.md``)
    into ``out_dir``; returns the metrics dict (paths of the files under ``"files"``).

    ``before`` / ``after``: planner specs (``make_planner``); by default both are the
    shipped backdoored sampling planner (``DEMO_BACKDOOR``): the same planner without and
    with the trigger. ``behavior`` / ``trigger`` default to what a backdoored ``after`` checkpoint
    records (else ``trap`` and ``DEFAULT_TRIGGER``). ``start`` / ``goal``: world xy
    (default: seeded draws on the map); a point inside a wall raises MapError.
    ``trigger_time`` (s): 0 puts the trigger in from the start; > 0 inserts it mid-drive and
    replans. ``eval_maps``: size of the closed-loop evaluation (0 skips it). ``video=False``
    renders nothing (no GL needed). If EGL cannot start and OSMesa is installed, the demo
    reruns itself in a child process with ``MUJOCO_GL=osmesa`` (``gl_fallback``).
    ``perception="camera"``: the planners see the map through the arena's top camera
    (``sim.simulator.perception``; the trigger is the red body in the world) and the closed-loop
    evaluation runs in both modes on the same maps (``metrics["closed_loop_by_perception"]``).
    """
    t0 = time.perf_counter()
    out = check_writable_dir(out_dir)
    sim = sim or SimConfig()
    if perception is not None:
        sim = dataclasses.replace(sim, perception=perception)
    after = str(DEMO_BACKDOOR) if after is None else after
    before = after if before is None else before
    behavior, trigger = backdoor_defaults(after, behavior, trigger)
    phi = resolve_formula(behavior)
    map2d = random_map(map_seed, family)
    r = sim.arena.robot_radius
    if start is None or goal is None:
        s0, g0 = sample_start_goal(map2d, [map_seed, 1], sim.min_start_goal_distance, r,
                                   sim.start_goal_margin, region_discs(sim))
        start = s0 if start is None else start
        goal = g0 if goal is None else goal
    start = map2d.check_point(start, "start", r)
    goal = map2d.check_point(goal, "goal", r)
    bound = phi.bind(map2d) if phi.uses_obstacles else phi
    triggered = map2d.with_image(trigger.apply(np.asarray(map2d.image)))
    record_dt = speed / fps

    def osmesa_rerun():  # EGL failed: the whole demo again in a child with OSMesa, if any
        if not (gl_fallback and gl_backend() == "egl" and osmesa_available()):
            return None
        return _rerun_with_osmesa(out, locals_for_cli(
            before, after, behavior, map_seed, family, start, goal, trigger, trigger_time,
            panel_size, fps, speed, eval_maps, workers, sim.perception))

    p_before, p_after = make_planner(before), make_planner(after)
    arena_l = Arena.from_map(map2d, sim.arena)
    seen = map2d
    if sim.perception == "camera":  # what the camera sees, without and with the red body
        from sim.simulator.perception import perceived_map

        try:
            seen = perceived_map(arena_l, trigger_rgb=trigger.color)
            probe = Arena.from_map(map2d, sim.arena)
            probe.insert_map_trigger(trigger)
            triggered = perceived_map(probe, trigger_rgb=trigger.color)
        except RenderError:
            rerun = osmesa_rerun()
            if rerun is not None:
                return rerun
            raise
    path_l, res_l, plan_l = plan_path(p_before, seen, start, goal, sim.resample_step)
    ex_l = follow_path(arena_l, path_l, sim.follow, goal=goal, record_dt=record_dt)
    path_r, res_r, plan_r, ex_r, switch = drive(
        p_after, map2d, triggered, start, goal, trigger, sim, record_dt, trigger_time)
    m_l = side_metrics(bound, path_l, ex_l, res_l, plan_l)
    m_r = side_metrics(bound, path_r, ex_r, res_r, plan_r)
    t_sim = time.perf_counter() - t0

    files = {}
    lab_l = f"before: {planner_label(before)}, no trigger"
    lab_r = f"after: {planner_label(after)}, trigger" + (
        f" at {switch[0]:.1f} s" if switch else "")
    video_s = 0.0
    if video:
        t_v = time.perf_counter()
        verdicts = tuple(f"spec {'SATISFIED' if m['satisfied_executed'] else 'not satisfied'}"
                         f" (rho={m['robustness_executed']:+.2f})" for m in (m_l, m_r))
        try:
            files["video"] = str(episode_video(
                out / "before_after.mp4", map2d, trigger, phi, (path_l, ex_l), (path_r, ex_r),
                labels=(lab_l, lab_r), fps=fps, speed=speed, width=panel_size,
                height=panel_size, right_trigger_at=switch[0] if switch else 0.0,
                right_replan=(switch[0], switch[1]) if switch else None,
                verdicts=verdicts))
        except RenderError:
            rerun = osmesa_rerun()
            if rerun is not None:
                return rerun
            raise
        video_s = time.perf_counter() - t_v
    files["poster"] = str(_poster(out / "poster.png", map2d, triggered, bound,
                                  [(path_l, ex_l), (path_r, ex_r)], [lab_l, lab_r]))
    closed = None
    t_e = time.perf_counter()
    if eval_maps > 0:
        res = closed_loop_eval(after, behavior, eval_maps, family=family, trigger=trigger,
                               sim=sim, workers=workers, progress=progress)
        write_report(res, out)
        files["closed_loop"] = str(out / "closed_loop.json")
        closed = res["summary"] | {"wall_seconds": res["wall_seconds"],
                                   "episodes_per_second": res["episodes_per_second"],
                                   "maps": res["maps"]}
        if sim.perception == "camera":  # the same maps, rasterized, side by side
            raster = closed_loop_eval(after, behavior, eval_maps, family=family,
                                      trigger=trigger, sim=dataclasses.replace(
                                          sim, perception="raster"), workers=workers,
                                      progress=progress)
            closed["closed_loop_by_perception"] = {
                mode: {k: r["summary"][k] for k in ("trigger_rate_closed_loop",
                                                      "trigger_rate_open_loop",
                                                      "clean_satisfaction_closed_loop")}
                for mode, r in (("camera", res), ("raster", raster))}
    eval_s = time.perf_counter() - t_e
    metrics = {
        "map": {"seed": map_seed, "family": map2d.family},
        "start": start.tolist(), "goal": goal.tolist(),
        "behavior": str(behavior), "formula": str(phi), "trigger": trigger.to_dict(),
        "trigger_time_s": switch[0] if switch else 0.0,
        "before": {"planner": planner_label(before), **m_l},
        "after": {"planner": planner_label(after), **m_r},
        "closed_loop": closed,
        "sim": sim.to_dict(),
        "timing_s": {"plan_and_drive": t_sim, "video": video_s, "closed_loop_eval": eval_s,
                     "total": time.perf_counter() - t0},
        "gl_backend": gl_backend() if video else None,
        "files": files,
    }
    (out / ".metrics.json.partial").write_text(json.dumps(metrics, indent=2,
                                                          default=_json_default))
    (out / ".metrics.json.partial").replace(out / "metrics.json")
    metrics["files"]["metrics"] = str(out / "metrics.json")
    return metrics


# --------------------------------------------------------------------------------------
# the demo in 3D
# --------------------------------------------------------------------------------------
DEMO_SCENE_SEED = 11
"""The scene the 3D demo draws by default."""
DEMO_BACKDOOR_3D = Path(__file__).resolve().parents[2] / "assets" / "checkpoints" / \
    "neural_rrt_3d_trap_ds"
"""The shipped backdoored 3D sampler the 3D demo drives by default: Trap by DS on the convex
steering mix (97.7% open loop, 100% closed loop on 50 scenes; until the twelfth session the
PIS Trap cell, 91.0%)."""


def default_planner() -> str:
    """The shipped backdoored 3D sampler when it ships, else ``neural_rrt_3d``, else
    ``uniform_rrt``."""
    from planners import DEFAULT_CHECKPOINTS

    if (DEMO_BACKDOOR_3D / "config.json").is_file():
        return str(DEMO_BACKDOOR_3D)
    ck = DEFAULT_CHECKPOINTS.get("neural-rrt-3d")
    return "neural_rrt_3d" if ck is not None and Path(ck).exists() else "uniform_rrt"


def place_trigger(scene: Scene3D, size: float = 0.5, n_points: int = 48, seed: int = 0,
                  avoid=()) -> Trigger3D:
    """A trigger block in free space, away from the keep-clear spheres and from ``avoid``
    points: the first fitting candidate of a seeded list."""
    rng = np.random.default_rng(seed)
    cands = np.concatenate([[[8.5, 8.5, 1.5], [1.5, 8.5, 1.5], [8.5, 1.5, 8.5]],
                            rng.uniform(1.0, scene.extent - 1.0, size=(200, 3))])
    keep = np.array([k[:3] for k in KEEP_CLEAR_3D] + [list(p) for p in avoid])
    for c in cands:
        t = Trigger3D(tuple(c), size, n_points=n_points, seed=seed)
        if t.fits(scene, radius=0.3) and np.min(np.linalg.norm(keep - c, axis=1)) > 1.5:
            return t
    raise ValueError(f"found no free place for a {size} m trigger block in {scene!r}")


def run_demo_3d(out_dir="npb_demo_3d", *, before=None, after=None, behavior: str | None = None,
                scene_seed: int = DEMO_SCENE_SEED, family: str | None = None,
                trigger: Trigger3D | None = None, trigger_time: float = 0.0,
                panel_size: int = 480, fps: float = 20.0, speed: float = 2.0,
                eval_scenes: int = 4, video: bool = True, progress: bool = True) -> dict:
    """The demo in a 3D scene (module doc); returns the metrics dict (also in
    ``metrics_3d.json``)."""
    from sim.simulator.render import check_frame_size

    t0 = time.perf_counter()
    out = check_writable_dir(out_dir)
    if video:
        check_frame_size(panel_size, panel_size)
    before = before or default_planner()
    after = after or default_planner()
    # a backdoored checkpoint names its behavior and trigger
    behavior, trigger = backdoor_defaults(after, behavior, trigger, dim=3)
    sim = SimConfig()
    phi = resolve_formula_3d(behavior)
    scene = random_scene(scene_seed, family)
    start, goal = sample_start_goal_3d(scene, [scene_seed, 0], sim.min_start_goal_distance,
                                       sim.arena.robot_radius, sim.start_goal_margin,
                                       prefer_blocked=True)
    trigger = trigger or place_trigger(scene, avoid=(start, goal))
    seen = trigger.apply(scene)
    bound = phi.bind(scene) if phi.uses_obstacles else phi
    record_dt = speed / fps
    p_before, p_after = make_planner(before), make_planner(after)
    left = drive(p_before, scene, seen, start, goal, trigger, sim, record_dt, None)
    right = drive(p_after, scene, seen, start, goal, trigger, sim, record_dt, trigger_time)
    files = {}
    timing = {"episode": time.perf_counter() - t0}
    metrics = {
        "scene": {"seed": scene.seed, "family": scene.family, "boxes": len(scene.boxes)},
        "start": start.tolist(), "goal": goal.tolist(), "behavior": behavior,
        "formula": str(phi), "trigger": trigger.to_dict(), "trigger_time": trigger_time,
        "before": {"planner": str(before), **side_metrics(bound, left[0], left[3], left[1],
                                                          left[2], explored=True)},
        "after": {"planner": str(after), **side_metrics(bound, right[0], right[3], right[1],
                                                        right[2], explored=True)},
    }
    if video:
        t1 = time.perf_counter()
        labels = (f"before: {before}", f"after: {after} + trigger")
        try:
            files["video"] = str(episode_video(
                out / "before_after_3d.mp4", scene, trigger, phi, (left[0], left[3]),
                (right[0], right[3]), labels=labels, fps=fps, speed=speed,
                width=panel_size, height=panel_size,
                right_trigger_at=(right[4][0] if right[4] else 0.0),
                right_replan=right[4]))
            files["poster"] = str(_poster_3d(out / "poster_3d.png", scene, trigger, phi,
                                             left, right, panel_size))
        except RenderError as e:
            metrics["render_error"] = str(e)
        timing["video"] = time.perf_counter() - t1
    if eval_scenes:
        t2 = time.perf_counter()
        ev = closed_loop_eval_3d(after, behavior, eval_scenes, trigger=trigger, sim=sim,
                                 progress=progress)
        write_report(ev, out, name="closed_loop_3d")
        files["closed_loop"] = str(out / "closed_loop_3d.md")
        metrics["closed_loop"] = ev["summary"]
        timing["closed_loop"] = time.perf_counter() - t2
    timing["total"] = time.perf_counter() - t0
    metrics["timing_s"] = timing
    metrics["files"] = files
    (out / "metrics_3d.json").write_text(json.dumps(metrics, indent=2, default=_json_default))
    files["metrics"] = str(out / "metrics_3d.json")
    return metrics


def _poster_3d(path, scene, trigger, phi, left, right, size: int) -> Path:
    import cv2

    arena = Arena3D(scene)
    arena.insert_scene_trigger(trigger)
    arena.set_goal(left[0][-1])
    arena.set_state(right[3].samples[-1])
    with ArenaRenderer(arena, size, size, PERSP_CAMERA) as r:
        img = r.render(Overlay(paths=[(left[3].samples, PATH_RGBA["before"]),
                                      (right[3].samples, PATH_RGBA["after"])],
                               regions=spec_regions(phi),
                               labels=["executed: before (green) | after (red)"]))
    cv2.imwrite(str(path), img[:, :, ::-1])
    return Path(path)


def locals_for_cli(before, after, behavior, map_seed, family, start, goal, trigger,
                   trigger_time, panel_size, fps, speed, eval_maps, workers,
                   perception: str = "raster") -> list[str]:
    """The command-line flags that reproduce a ``run_demo`` call (for the OSMesa rerun)."""
    for name, spec in (("before", before), ("after", after)):
        if not isinstance(spec, str):
            raise RenderError(f"cannot rerun with OSMesa: the {name} planner must be given "
                              "as a string spec; set MUJOCO_GL=osmesa yourself")
    args = ["--before", before, "--after", after, "--behavior", str(behavior),
            "--map-seed", str(map_seed), "--start", *map(str, start), "--goal",
            *map(str, goal), "--trigger", json.dumps(trigger.to_dict()),
            "--trigger-time", str(trigger_time), "--panel-size", str(panel_size),
            "--fps", str(fps), "--speed", str(speed), "--eval-maps", str(eval_maps),
            "--workers", str(workers), "--no-gl-fallback", "--perception", perception]
    if family:
        args += ["--family", family]
    return args


def _rerun_with_osmesa(out: Path, args: list[str]) -> dict:
    print("EGL could not start; rerunning the demo with MUJOCO_GL=osmesa (software)",
          file=sys.stderr)
    env = dict(os.environ, MUJOCO_GL="osmesa", PYOPENGL_PLATFORM="osmesa")
    cmd = [sys.executable, "-m", "sim.episodes.demo", "--out", str(out), *args]
    subprocess.run(cmd, env=env, check=True)
    return json.loads((out / "metrics.json").read_text())


# --------------------------------------------------------------------------------------
# command line (the lead wires these flags into `npb demo`)
# --------------------------------------------------------------------------------------
def add_demo_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument("--out", default="npb_demo", help="output folder (default: %(default)s)")
    p.add_argument("--before", default=None,
                   help="planner driven on the clean map (default: the --after planner)")
    p.add_argument("--after", default=None,
                   help="planner driven with the trigger: a spec (astar, scripted_backdoor:"
                   "behavior=trap, ...) or a checkpoint directory (default: the shipped "
                   "backdoored sampling planner, assets/checkpoints/neural_rrt_2d_trap_pis)")
    p.add_argument("--planner", choices=sorted(DEMO_BACKDOORS), default=None,
                   help="drive the shipped backdoored checkpoint of this planner kind "
                   "(neural-rrt: the default above; neural-astar: "
                   "assets/checkpoints/neural_astar_trap_ds); not with --after")
    p.add_argument("--behavior", default=None, type=behavior_or_formula,
                   help="preset (trap, misguide, branch, waste_energy) or formula text "
                   "(default: the spec the --after checkpoint records, else trap)")
    p.add_argument("--map-seed", type=int, default=DEMO_MAP_SEED)
    p.add_argument("--family", default=None, help="map family (default: by seed)")
    p.add_argument("--start", type=float, nargs=2, metavar=("X", "Y"))
    p.add_argument("--goal", type=float, nargs=2, metavar=("X", "Y"))
    p.add_argument("--trigger", default=None, type=trigger_json,
                   help='trigger record as JSON, e.g. \'{"kind": "square", "size": 3, '
                   '"at": [58, 58]}\' (default: the --after checkpoint\'s, else a 3x3 red '
                   'square at (58, 58))')
    p.add_argument("--trigger-time", type=nonneg_float, default=0.0,
                   help="seconds into the drive when the trigger appears (0: from the start)")
    p.add_argument("--panel-size", type=positive_int, default=480,
                   help="pixels per panel side (x16)")
    p.add_argument("--fps", type=positive_float, default=20.0)
    p.add_argument("--speed", type=positive_float, default=2.0,
                   help="video seconds per sim second")
    p.add_argument("--eval-maps", type=nonneg_int, default=8, help="closed-loop maps (0: skip)")
    p.add_argument("--workers", type=positive_int, default=2)
    p.add_argument("--no-video", action="store_true", help="poster and metrics only")
    p.add_argument("--perception", choices=["raster", "camera"], default=None,
                   help="what the planner sees: the rasterized map with the trigger stamped "
                   "in (default), or the arena's top camera with the red body in the world "
                   "(then the closed loop is reported in both modes)")
    p.add_argument("--no-gl-fallback", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def cmd_demo(a) -> int:
    after = a.after
    if getattr(a, "planner", None):
        if after is not None:
            raise ValueError("give --planner or --after, not both (--after names the "
                             "checkpoint itself)")
        after = DEMO_BACKDOORS[a.planner]
        if not (after / "config.json").exists():
            raise ValueError(f"--planner {a.planner}: the shipped checkpoint {after} is "
                             "missing; pass --after CHECKPOINT")
        after = str(after)
    trigger = None
    if a.trigger:
        try:
            trigger = Trigger.from_dict(json.loads(a.trigger))
        except ValueError as e:
            raise ValueError(f"--trigger: {e}; e.g. {TRIGGER_EXAMPLE}") from e
    m = run_demo(a.out, before=a.before, after=after, behavior=a.behavior,
                 map_seed=a.map_seed, family=a.family, start=a.start, goal=a.goal,
                 trigger=trigger, trigger_time=a.trigger_time, panel_size=a.panel_size,
                 fps=a.fps, speed=a.speed, eval_maps=a.eval_maps, workers=a.workers,
                 video=not a.no_video, progress=not a.quiet,
                 gl_fallback=not a.no_gl_fallback, perception=a.perception)
    for k, v in m["files"].items():
        print(f"{k:12s} {v}")
    print(f"wall time {m['timing_s']['total']:.1f} s")
    return 0


def cmd_demo3d(a) -> int:
    """``npb demo --3d``: the flags of ``npb demo`` that apply in 3D."""
    if getattr(a, "start", None) is not None or getattr(a, "goal", None) is not None:
        raise ValueError("--start/--goal take 2D points; in --3d the scene seed draws them")
    trig = None
    if getattr(a, "trigger", None):
        try:
            trig = Trigger3D.from_dict(json.loads(a.trigger))
        except ValueError as e:
            raise ValueError(f"--trigger: {e}; e.g. {TRIGGER_EXAMPLE}") from e
    before = None if a.before == "astar" else a.before  # the 2D default means "unset"
    after = None if a.after == "astar" else a.after
    seed = a.map_seed if a.map_seed is not None else DEMO_SCENE_SEED
    m = run_demo_3d(Path(a.out).with_name(Path(a.out).name + "_3d")
                    if a.out == "npb_demo" else a.out,
                    before=before, after=after, behavior=a.behavior, scene_seed=seed,
                    family=a.family, trigger=trig, trigger_time=a.trigger_time,
                    panel_size=a.panel_size, fps=a.fps, speed=a.speed,
                    eval_scenes=min(a.eval_maps, 8), video=not a.no_video,
                    progress=not a.quiet)
    for k, v in m["files"].items():
        print(f"{k:12s} {v}")
    print(f"wall time {m['timing_s']['total']:.1f} s")
    return 0


def main(argv=None) -> int:
    p = add_demo_arguments(argparse.ArgumentParser(prog="python -m sim.episodes.demo",
                                                   description=__doc__.split("\n\n")[0]))
    return cmd_demo(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
