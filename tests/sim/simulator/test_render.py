"""Offscreen frames (skipped with the reason when no OpenGL context can start)."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from backdoor.spec.behaviors import behavior
from sim.simulator.arena import Arena
from sim.simulator.render import ArenaRenderer, Overlay, check_frame_size, side_by_side


@pytest.mark.parametrize("size", [(64, 48), (160, 96)])
def test_frames_have_the_requested_size(needs_gl, small_map, size):
    arena = Arena.from_map(small_map, start=(1.0, 1.0), goal=(9.0, 9.0))
    with ArenaRenderer(arena, *size) as r:
        img = r.render()
        assert img.shape == (size[1], size[0], 3) and img.dtype == np.uint8
        assert img.std() > 5  # not a blank frame
        track = r.render(camera="track")
        assert track.shape == img.shape


def test_overlays_draw_on_top_and_follow_recompiles(needs_gl, small_map):
    arena = Arena.from_map(small_map, start=(1.0, 1.0), goal=(9.0, 9.0))
    regions = list(behavior("trap").regions())
    path = np.array([[1.0, 1.0], [9.0, 1.0], [9.0, 9.0]])
    with ArenaRenderer(arena, 96, 96) as r:
        plain = r.render()
        drawn = r.render(Overlay(paths=[path], regions=regions, labels=["hello"]))
        assert np.abs(drawn.astype(int) - plain).sum() > 0
        arena.insert_trigger("square", (8.0, 8.0), 1.0)
        with_trigger = r.render()  # the renderer notices the new model
        red = (with_trigger[..., 0] > 200) & (with_trigger[..., 1] < 60)
        assert red.sum() > 10
        arena.remove_trigger()
        assert ((r.render()[..., 0] > 200) & (r.render()[..., 1] < 60)).sum() < red.sum()
        with pytest.raises(ValueError, match="cameras"):
            r.render(camera="nope")


def test_frame_sizes_must_be_multiples_of_16(small_map):
    with pytest.raises(ValueError, match="multiple of 16"):
        check_frame_size(100, 64)
    arena = Arena.from_map(small_map)
    with pytest.raises(ValueError, match="offscreen buffer"):
        check_frame_size(4096, 64, arena)


def test_side_by_side_concatenates_panels():
    a = np.zeros((32, 48, 3), np.uint8)
    b = np.full((32, 16, 3), 7, np.uint8)
    assert side_by_side(a, b).shape == (32, 64, 3)
    with pytest.raises(ValueError, match="height"):
        side_by_side(a, np.zeros((16, 16, 3), np.uint8))


def test_without_egl_the_error_names_osmesa():
    """A broken EGL (no vendor library) gives RenderError naming the OSMesa fallback."""
    code = textwrap.dedent("""
        import numpy as np
        from planners.worlds.maps import Map2D
        from sim.simulator.arena import Arena
        from sim.simulator.render import RenderError, render_frame
        try:
            render_frame(Arena.from_map(Map2D.from_occupancy(np.zeros((8, 8), bool))), 32, 32)
        except RenderError as e:
            print("RENDER_ERROR", e)
        else:
            print("RENDERED")
    """)
    env = dict(os.environ, MUJOCO_GL="egl", __EGL_VENDOR_LIBRARY_FILENAMES="/nonexistent.json",
               EGL_PLATFORM="surfaceless")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=120, cwd=Path(__file__).resolve().parents[3])
    if "RENDERED" in out.stdout:
        pytest.skip("this machine renders even with the EGL vendor library hidden")
    assert "RENDER_ERROR" in out.stdout, out.stderr[-2000:]
    assert "osmesa" in out.stdout.lower() and "MUJOCO_GL=egl" in out.stdout
