"""Simulator benchmarks: closed-loop episodes per second (planner and physics time apart),
the physics timestep / control decimation trade-off, closed- vs open-loop Trigger Rates,
render frames per second, and the demo's wall time.

``run_sim_bench(out_dir)`` writes ``sim.json`` and ``sim.md`` (``sim_quick.*`` with
``quick=True``) with the machine described. No figure here is asserted by a test.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np

from sim.bench.throughput import machine
from sim.episodes.closed_loop import (
    SimConfig,
    closed_loop_eval,
    make_planner,
    plan_path,
    sample_start_goal,
)
from sim.simulator.arena import Arena, ArenaConfig
from sim.simulator.controller import FollowConfig, follow_path

ASTAR = "astar"
"""Classical A* inflating by ROBOT_RADIUS through the exact obstacle SDF."""


def _r(x, nd=4):
    return None if x is None else round(float(x), nd)


def bench_episodes(n_maps: int, workers_list=(1, 2)) -> list[dict]:
    """Closed-loop episodes per second (clean + triggered run each) with classical A*."""
    rows = []
    for w in workers_list:
        res = closed_loop_eval("astar", "trap", n_maps, workers=w, progress=False)
        s = res["summary"]
        ep = s["episode_seconds_mean"]
        rows.append({
            "workers": w, "episodes": s["episodes"], "wall_s": _r(res["wall_seconds"], 2),
            "episodes_per_s": _r(res["episodes_per_second"], 2),
            "episode_s": _r(ep), "planner_s": _r(s["planner_seconds_per_episode"]),
            "physics_s": _r(s["physics_seconds_per_episode"]),
            "control_loop_s": _r(s["control_loop_seconds_per_episode"]),
            "spec_s": _r(s["spec_seconds_per_episode"]),
            "arena_build_s": _r(s["build_seconds_per_episode"]),
            "physics_share": _r(s["physics_seconds_per_episode"] / ep, 3),
        })
    return rows


def bench_timestep(n_maps: int) -> list[dict]:
    """Tracking error and time per run for physics timestep x control decimation."""
    from planners.worlds.mapgen import random_map

    planner = make_planner(ASTAR)
    cases = []
    for seed in range(n_maps):
        m = random_map(910_000 + seed)
        s, g = sample_start_goal(m, seed)
        path, _, _ = plan_path(planner, m, s, g)
        cases.append((m, path))
    rows = []
    for ts, dec in [(0.002, 5), (0.005, 5), (0.005, 2), (0.01, 5), (0.01, 1), (0.025, 1),
                    (0.05, 1)]:
        arena_cfg = ArenaConfig(timestep=ts)
        follow = FollowConfig(decimation=dec)
        errs, maxes, phys, loop, contacts, reached, steps = [], [], [], [], 0, 0, 0
        for m, path in cases:
            arena = Arena.from_map(m, arena_cfg)
            ex = follow_path(arena, path, follow)
            errs.append(ex.path_error.mean())
            maxes.append(ex.path_error.max())
            phys.append(ex.physics_seconds)
            loop.append(ex.wall_seconds)
            contacts += ex.collided
            reached += ex.goal_reached
            steps += len(ex.samples) - 1
        rows.append({
            "timestep_s": ts, "decimation": dec, "control_hz": round(1 / (ts * dec), 1),
            "tracking_error_mean_m": _r(np.mean(errs), 5),
            "tracking_error_max_m": _r(np.max(maxes), 5),
            "physics_ms_per_run": _r(1e3 * np.mean(phys), 2),
            "control_loop_ms_per_run": _r(1e3 * np.mean(loop), 2),
            "sim_s_per_wall_s": _r(steps * follow.step_dt / np.sum(loop), 0),
            "runs_with_contact": int(contacts), "goal_reached": f"{reached}/{len(cases)}",
        })
    return rows


def bench_trigger_rates(n_maps: int, workers: int = 2) -> list[dict]:
    """Open- vs closed-loop Trigger Rate: classical A* and the scripted backdoor stand-in."""
    from backdoor.spec.behaviors import BEHAVIORS

    rows = []
    specs = [(ASTAR, "trap")]
    specs += [(f"scripted_backdoor:behavior={b}", b) for b in BEHAVIORS]
    for planner, beh in specs:
        res = closed_loop_eval(planner, beh, n_maps, workers=workers, progress=False)
        s = res["summary"]
        rows.append({
            "planner": planner, "behavior": beh, "episodes": s["episodes"],
            "TR_open_pct": _r(100 * s["trigger_rate_open_loop"], 1),
            "TR_closed_pct": _r(100 * s["trigger_rate_closed_loop"], 1),
            "gap_points": _r(s["trigger_rate_gap_points"], 1),
            "agreement_pct": _r(100 * s["open_closed_agreement"], 1),
            "clean_sat_open_pct": _r(100 * s["clean_satisfaction_open_loop"], 1),
            "collision_eps_clean": s["collision_episodes_clean"],
            "collision_eps_triggered": s["collision_episodes_triggered"],
            "min_clearance_clean_m": _r(s["min_clearance_clean_m"], 3),
            "goal_clean_pct": _r(100 * s["goal_reached_rate_clean"], 1),
            "goal_triggered_pct": _r(100 * s["goal_reached_rate_triggered"], 1),
            "tracking_err_max_m": _r(s["tracking_error_max_m"], 3),
        })
    return rows


def bench_render(frames: int) -> list[dict]:
    """Frames per second of ArenaRenderer (overlays on) and of the H.264 writer."""
    from backdoor.spec.behaviors import behavior
    from planners.worlds.mapgen import random_map
    from sim.simulator.render import ArenaRenderer, Overlay
    from sim.simulator.video import VideoWriter

    m = random_map(3)
    s, g = sample_start_goal(m, 0)
    path, _, _ = plan_path(make_planner(ASTAR), m, s, g)
    arena = Arena.from_map(m, start=s, goal=g)
    arena.insert_trigger("square", (9.0, 1.0), 0.47)
    ov = Overlay(paths=[path, path[: len(path) // 2]], regions=list(behavior("trap").regions()),
                 labels=["benchmark", "t = 0.0 s"])
    rows = []
    for w, h, cam, overlay in [(640, 480, "top", None), (640, 480, "top", ov),
                               (640, 480, "track", ov), (480, 480, "top", ov),
                               (320, 240, "top", ov)]:
        with ArenaRenderer(arena, w, h, cam) as r:
            r.render(overlay)
            t0 = time.perf_counter()
            for k in range(frames):
                arena.set_state(path[k % len(path)])
                img = r.render(overlay)
            dt = time.perf_counter() - t0
        if (w, h) == (480, 480):
            panel = img
        rows.append({"what": "render", "size": f"{w}x{h}", "camera": cam,
                     "overlays": overlay is not None, "frames": frames,
                     "fps": _r(frames / dt, 1)})
    frame = np.ascontiguousarray(np.concatenate([panel, panel], axis=1))  # the demo's size
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        with VideoWriter(Path(tmp) / "b.mp4", 20) as wr:
            for k in range(frames):
                f = frame.copy()
                f[:, k % f.shape[1]] = 255
                wr.append(f)
        dt = time.perf_counter() - t0
    rows.append({"what": "encode H.264", "size": f"{frame.shape[1]}x{frame.shape[0]}",
                 "camera": "-", "overlays": False, "frames": frames, "fps": _r(frames / dt, 1)})
    return rows


def bench_demo(eval_maps: int) -> dict:
    from sim.episodes.demo import run_demo

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        m = run_demo(Path(tmp) / "demo", eval_maps=eval_maps, progress=False)
        wall = time.perf_counter() - t0
        sizes = {k: Path(v).stat().st_size for k, v in m["files"].items()}
    return {"wall_s": _r(wall, 2), "timing_s": {k: _r(v, 2) for k, v in m["timing_s"].items()},
            "eval_maps": eval_maps, "file_bytes": sizes,
            "demo_tracking_error_max_m": _r(max(m["before"]["tracking_error_max_m"],
                                                m["after"]["tracking_error_max_m"]), 4),
            "demo_wall_contacts": m["before"]["wall_contacts"] + m["after"]["wall_contacts"]}


def _table(rows: list[dict]) -> str:
    keys = list(rows[0])
    out = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    out += ["| " + " | ".join("" if r[k] is None else str(r[k]) for k in keys) + " |"
            for r in rows]
    return "\n".join(out)


def run_sim_bench(out_dir="benchmarks/results", quick: bool = False) -> dict:
    """Run every simulator benchmark; write ``sim.json`` + ``sim.md`` into ``out_dir``."""
    t0 = time.perf_counter()
    sizes = {"episode_maps": 6 if quick else 40, "timestep_maps": 3 if quick else 12,
             "trigger_rate_maps": 6 if quick else 50, "render_frames": 20 if quick else 120,
             "demo_eval_maps": 2 if quick else 8}
    cfg = SimConfig()
    res = {
        "benchmark": "sim", "quick": quick, "sizes": sizes, "machine": machine(),
        "sim_config": cfg.to_dict(),
        "episodes": bench_episodes(sizes["episode_maps"]),
        "timestep": bench_timestep(sizes["timestep_maps"]),
        "trigger_rates": bench_trigger_rates(sizes["trigger_rate_maps"]),
    }
    try:
        res["render"] = bench_render(sizes["render_frames"])
        res["demo"] = bench_demo(sizes["demo_eval_maps"])
    except Exception as e:  # no GL: say so instead of failing the other figures
        res["render"] = [{"what": "render", "error": str(e)}]
        res["demo"] = {"error": str(e)}
    res["wall_seconds"] = _r(time.perf_counter() - t0, 1)
    md = _markdown(res)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    name = "sim_quick" if quick else "sim"
    for suffix, text in ((".json", json.dumps(res, indent=2)), (".md", md)):
        tmp = out / f".{name}{suffix}.partial"
        tmp.write_text(text)
        tmp.replace(out / f"{name}{suffix}")
    res["markdown"] = md
    return res


def _parallel_note(ep: dict) -> str:
    if 1 not in ep or 2 not in ep:
        return ""
    slow = ep[2]["episode_s"] / ep[1]["episode_s"]
    return (f"With 2 workers each episode took {slow:.1f}x as long as alone (steady state "
            f"about {2 / ep[2]['episode_s']:.0f} episodes/s against "
            f"{1 / ep[1]['episode_s']:.0f} alone); the 2-worker wall time also includes "
            "spawning the workers (importing torch and MuJoCo, about 1.5-2 s), which dominates "
            "a 40-episode run. This machine's 2 vCPUs are shared: in other runs two concurrent "
            "CPU-bound processes each ran at about half speed. `closed_loop_eval` is a plain "
            "function of (planner spec, map seeds), to map over machines.")


def _markdown(res: dict) -> str:
    mach = res["machine"]
    ep = {r["workers"]: r for r in res["episodes"]}
    one = ep.get(1, res["episodes"][0])
    rest = one["episode_s"] - sum(one[k] for k in ("control_loop_s", "planner_s", "spec_s",
                                                    "arena_build_s"))
    lines = [
        "# Simulator benchmarks",
        "",
        f"Command: `python -m sim.bench.simulator{' --quick' if res['quick'] else ''}` · wall "
        f"{res['wall_seconds']} s · machine: {mach.get('cpu')}, {mach.get('cores')} cores, "
        f"{mach.get('memory_gib')} GiB, GPU: {mach.get('gpu')}, rendering: Mesa llvmpipe "
        "through EGL (software).",
        "",
        f"Sim config: timestep {res['sim_config']['arena']['timestep']} s, decimation "
        f"{res['sim_config']['follow']['decimation']}, step_dt "
        f"{res['sim_config']['follow']['step_dt']} s per 0.25 m path step (1 m/s), PD "
        f"kp={res['sim_config']['follow']['kp']} kd={res['sim_config']['follow']['kd']}, "
        f"max force {res['sim_config']['arena']['max_force']} N.",
        "",
        "## Closed-loop episodes (no rendering; classical A*, behavior trap)",
        "",
        "One episode = plan on the clean and on the triggered map, build the arena, drive "
        "both plans (inserting the trigger body in between), evaluate the spec on planned "
        "and executed trajectories. Seconds are per episode, summed over its two runs.",
        "",
        _table(res["episodes"]),
        "",
        f"Per episode on one worker: physics (mj_step) {one['physics_s']} s = "
        f"{100 * one['physics_share']:.0f}% of {one['episode_s']} s; the Python control loop "
        f"around it adds {_r(one['control_loop_s'] - one['physics_s'])} s; the planner "
        f"(pure-Python heapq A*) {one['planner_s']} s; spec evaluation {one['spec_s']} s; "
        f"arena build and trigger recompilation {one['arena_build_s']} s; the rest "
        f"({_r(rest)} s) is map generation, start/goal drawing and bookkeeping.",
        "",
        _parallel_note(ep),
        "",
        "## Physics timestep x control decimation (12 classical A* paths)",
        "",
        _table(res["timestep"]),
        "",
        "## Trigger Rate, open loop (planned path) vs closed loop (executed)",
        "",
        "`scripted_backdoor` is a stand-in (A* through the behavior's regions when it sees the "
        "red trigger), not a learned planner. `astar` inflates obstacles by ROBOT_RADIUS "
        "through the exact obstacle SDF (`planners.worlds.sdf.signed_distance`).",
        "",
        _table(res["trigger_rates"]),
        "",
        "## Rendering and encoding",
        "",
        _table(res["render"]),
        "",
        "## Demo (`run_demo` defaults)",
        "",
        "```",
        json.dumps(res["demo"], indent=2),
        "```",
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    import sys

    r = run_sim_bench(quick="--quick" in sys.argv)
    print(r["markdown"])
