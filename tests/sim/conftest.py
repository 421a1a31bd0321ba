"""Shared fixtures for the simulator tests: small maps and a rendering probe."""

import numpy as np
import pytest

from planners.worlds.maps import Map2D


def corridor_map(size: int = 32) -> Map2D:
    """A walled square with one block in the middle: easy straight and L-shaped paths."""
    occ = np.zeros((size, size), bool)
    q = size // 4
    occ[q : 3 * q, q + 2 : 3 * q - 2] = True
    return Map2D.from_occupancy(occ, seed=None)


@pytest.fixture
def small_map() -> Map2D:
    return corridor_map()


_GL = {}


def gl_status() -> tuple[bool, str]:
    """(works, reason) for offscreen rendering; probed once per session."""
    if not _GL:
        from sim.simulator.arena import Arena
        from sim.simulator.render import RenderError, render_frame

        try:
            render_frame(Arena.from_map(corridor_map(16)), 32, 32)
            _GL["status"] = (True, "")
        except RenderError as e:
            _GL["status"] = (False, f"offscreen rendering unavailable: {e}")
    return _GL["status"]


@pytest.fixture
def needs_gl():
    ok, reason = gl_status()
    if not ok:
        pytest.skip(reason)
