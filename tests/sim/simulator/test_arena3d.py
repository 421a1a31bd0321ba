"""The 3D arena, closed loop and demo: a scene in MuJoCo, driven by a 3D plan."""

import json

import imageio_ffmpeg
import numpy as np
import pytest

from backdoor.triggers.cloud import Trigger3D
from planners.sampling.rrt import UniformRRT
from planners.worlds.maps import MapError
from planners.worlds.scene3d import Scene3D, random_scene
from sim.episodes.closed_loop import BEHAVIORS_3D, closed_loop_eval_3d, resolve_formula_3d
from sim.episodes.demo import run_demo_3d
from sim.simulator.arena3d import PERSP_CAMERA, Arena3D
from sim.simulator.controller import follow_path

CUBE = Scene3D(np.array([[5.0, 5.0, 5.0, 1.0, 1.0, 1.0]]), n_points=64)


def test_robot_floats_on_three_slide_joints_and_follows_a_3d_plan():
    start, goal = np.array([2.0, 2.0, 2.0]), np.array([8.0, 8.0, 8.0])
    arena = Arena3D(CUBE, start=start, goal=goal)
    assert arena.dim == 3 and arena.model.nq == 3
    arena.step(200)  # no control: gravity is compensated, the robot stays put
    np.testing.assert_allclose(arena.robot_pos, start, atol=1e-6)
    plan = UniformRRT(seed=0).plan(CUBE, start, goal)
    ex = follow_path(arena, plan.path)
    assert ex.goal_reached and ex.wall_contacts == 0 and ex.min_clearance > 0
    assert ex.samples.shape[1] == 3


def test_trigger_block_is_inserted_at_runtime_without_collision():
    arena = Arena3D(CUBE, start=[2.0, 2.0, 2.0])
    arena.set_robot([2.0, 2.0, 2.0], vel=[0.3, 0.0, 0.0])
    t = Trigger3D(center=(8.0, 2.0, 2.0), size=0.5)
    arena.insert_scene_trigger(t)
    assert arena.version == 1 and arena.trigger["xy"] == [8.0, 2.0, 2.0]
    np.testing.assert_allclose(arena.robot_vel, [0.3, 0.0, 0.0])  # state kept
    assert len(arena.trigger_geoms) == 0  # visual only
    assert PERSP_CAMERA in [arena.model.camera(i).name for i in range(arena.model.ncam)]


def test_bad_start_and_scene():
    with pytest.raises(MapError, match="inside an obstacle"):
        Arena3D(CUBE, start=[5.0, 5.0, 5.0])
    with pytest.raises(ValueError, match="Scene3D"):
        Arena3D("not a scene")


def test_closed_loop_3d_rows_and_presets():
    for name in BEHAVIORS_3D:
        assert resolve_formula_3d(name).horizon >= 64
    res = closed_loop_eval_3d("uniform_rrt", "misguide", [random_scene(1, n_points=64)],
                              progress=False)
    s = res["summary"]
    assert s["episodes"] == 1 and s["goal_reached_rate_clean"] == 1.0
    ep = res["episodes"][0]
    assert ep["clean"]["plan_success"] and ep["triggered"]["plan_success"]


def test_demo_3d_writes_video_poster_and_metrics(needs_gl, tmp_path):
    m = run_demo_3d(tmp_path / "d3", before="uniform_rrt", after="uniform_rrt",
                    trigger_time=1.0, panel_size=96, fps=6, speed=6.0, eval_scenes=1,
                    progress=False)
    out = tmp_path / "d3"
    for name in ("before_after_3d.mp4", "poster_3d.png", "metrics_3d.json",
                 "closed_loop_3d.md"):
        assert (out / name).is_file(), name
    meta = next(imageio_ffmpeg.read_frames(str(out / "before_after_3d.mp4")))
    assert tuple(meta["size"]) == (192, 96)
    disk = json.loads((out / "metrics_3d.json").read_text())
    assert disk["after"]["goal_reached"] and disk["trigger_time"] == 1.0
    assert m["closed_loop"]["episodes"] == 1
