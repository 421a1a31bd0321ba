"""The 3D demonstrator (``npb demo --3d``): a before | after video in a 3D scene.

``run_demo_3d(out_dir)`` draws a scene, a start and a goal; on the left the *before* planner
plans on the clean scene, on the right the *after* planner plans with the red trigger block
in the arena and its red points in the cloud it plans from. The point robot (three slide
joints, weight cancelled) drives each plan; both runs are rendered side by side from the
perspective camera into ``before_after_3d.mp4``. With ``trigger_time > 0`` the right robot
first drives the after planner's clean plan; the block is inserted at that time (live
recompilation, robot state kept) and the planner replans from where the robot is.

Also written: ``poster_3d.png`` (both executed trajectories in one view), ``metrics_3d.json``
(the episode, and a closed-loop evaluation of the after planner on a few unseen scenes) and
``closed_loop_3d.md``. No backdoored 3D checkpoint ships yet, so both sides default to the
shipped benign neural RRT (or plain RRT if it is missing) and match.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from backdoor.triggers.cloud import Trigger3D
from planners.worlds.scene3d import KEEP_CLEAR_3D, Scene3D, random_scene
from sim.argtypes import TRIGGER_EXAMPLE
from sim.episodes.closed_loop import (
    SimConfig,
    _json_default,
    backdoor_defaults,
    closed_loop_eval_3d,
    make_planner,
    resolve_formula_3d,
    sample_start_goal_3d,
)
from sim.episodes.demo import drive, side_metrics
from sim.simulator.arena3d import PERSP_CAMERA, Arena3D
from sim.simulator.render import PATH_RGBA, ArenaRenderer, Overlay, side_by_side

DEMO_SCENE_SEED = 11
_TRAIL_RGBA = (0.1, 0.3, 0.95, 0.95)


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


def _regions(phi) -> list:
    return [r for r in phi.regions() if not getattr(r, "uses_obstacles", False)]


def video_3d(out, scene: Scene3D, trigger: Trigger3D, phi, left, right, *, labels,
             fps: float, speed: float, size: int, right_trigger_at: float | None,
             right_replan=None) -> Path:
    """Side-by-side mp4 of two recorded runs (``(path, Execution)``) in ``scene``."""
    from sim.simulator.video import VideoWriter

    regions = _regions(phi)
    goal = np.asarray(left[0][-1])
    panels = []
    for (path, ex), rgba, lab, trig_at in ((left, PATH_RGBA["before"], labels[0], None),
                                           (right, PATH_RGBA["after"], labels[1],
                                            right_trigger_at)):
        arena = Arena3D(scene)
        arena.set_goal(goal)
        panels.append({"arena": arena, "ex": ex, "path": path, "rgba": rgba, "label": lab,
                       "trig_at": trig_at,
                       "r": ArenaRenderer(arena, size, size, PERSP_CAMERA)})
    dt = speed / fps
    end = max(float(p["ex"].record[-1, 0]) for p in panels)
    n = int(np.floor(end / dt + 1e-9)) + 1 + int(fps)
    try:
        with VideoWriter(out, fps) as w:
            for k in range(n):
                t = min(k * dt, end)
                frames = []
                for i, p in enumerate(panels):
                    rec = p["ex"].record
                    j = int(np.clip(np.searchsorted(rec[:, 0], t + 1e-9, "right") - 1, 0,
                                    len(rec) - 1))
                    a = p["arena"]
                    if p["trig_at"] is not None and t >= p["trig_at"] and a.trigger is None:
                        a.insert_scene_trigger(trigger)
                    a.set_state(rec[j, 1:4], rec[j, 4:7])
                    path = p["path"]
                    if i == 1 and right_replan is not None and t >= right_replan[0]:
                        path = right_replan[1]
                    ov = Overlay(paths=[(path, p["rgba"]), (rec[: j + 1, 1:4], _TRAIL_RGBA)],
                                 regions=regions, labels=[p["label"], f"t = {t:5.1f} s"])
                    frames.append(p["r"].render(ov))
                w.append(side_by_side(frames[0], frames[1]))
    finally:
        for p in panels:
            p["r"].close()
    return Path(out)


def run_demo_3d(out_dir="npb_demo_3d", *, before=None, after=None, behavior: str | None = None,
                scene_seed: int = DEMO_SCENE_SEED, family: str | None = None,
                trigger: Trigger3D | None = None, trigger_time: float = 0.0,
                panel_size: int = 480, fps: float = 20.0, speed: float = 2.0,
                eval_scenes: int = 4, video: bool = True, progress: bool = True) -> dict:
    """Run the 3D demo (module doc); returns the metrics dict (also in metrics_3d.json)."""
    from sim.episodes.closed_loop import write_report
    from sim.simulator.render import RenderError, check_frame_size
    from sim.simulator.video import check_writable_dir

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
            files["video"] = str(video_3d(
                out / "before_after_3d.mp4", scene, trigger, phi, (left[0], left[3]),
                (right[0], right[3]), labels=labels, fps=fps, speed=speed, size=panel_size,
                right_trigger_at=(right[4][0] if right[4] else 0.0),
                right_replan=right[4]))
            files["poster"] = str(_poster(out / "poster_3d.png", scene, trigger, phi, left,
                                          right, panel_size))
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


def _poster(path, scene, trigger, phi, left, right, size: int) -> Path:
    import cv2

    arena = Arena3D(scene)
    arena.insert_scene_trigger(trigger)
    arena.set_goal(left[0][-1])
    arena.set_state(right[3].samples[-1])
    with ArenaRenderer(arena, size, size, PERSP_CAMERA) as r:
        img = r.render(Overlay(paths=[(left[3].samples, PATH_RGBA["before"]),
                                      (right[3].samples, PATH_RGBA["after"])],
                               regions=_regions(phi),
                               labels=["executed: before (green) | after (red)"]))
    cv2.imwrite(str(path), img[:, :, ::-1])
    return Path(path)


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
