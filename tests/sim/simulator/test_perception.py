"""The planner's map seen through the arena's top camera: the perceived picture matches
the rasterized one cell for cell, with and without the red trigger body, and a camera
frame that cannot be a map is refused with a reason."""

import numpy as np
import pytest

from backdoor.triggers.image import DEFAULT_TRIGGER, Trigger
from planners.worlds.mapgen import random_map
from sim.episodes.closed_loop import SimConfig, run_episode
from sim.simulator.arena import Arena
from sim.simulator.perception import PerceptionError, agreement, classify_cells, perceive

RED = np.array([255, 0, 0])


@pytest.mark.parametrize("seed", [0, 2, 5, 11])
def test_the_camera_sees_the_rasterized_map_and_the_trigger(seed, needs_gl):
    m = random_map(seed)
    arena = Arena.from_map(m)
    assert agreement(perceive(arena), m.image) >= 0.99
    free = ~m.occupancy
    at = next((r, c) for r in range(8, 56) for c in range(8, 56)
              if free[r:r + 5, c:c + 5].all())  # a tile on the floor, not under a wall
    trig = Trigger("circle", 5, at)
    arena.insert_map_trigger(trig)
    seen = perceive(arena)
    want = trig.apply(m.image)
    assert agreement(seen, want) >= 0.99
    np.testing.assert_array_equal(np.all(seen == RED, -1), np.all(want == RED, -1))
    arena.remove_trigger()
    assert not np.all(perceive(arena) == RED, -1).any()


def test_the_robot_and_goal_marker_are_not_seen_as_obstacles(needs_gl):
    m = random_map(3)
    arena = Arena.from_map(m)
    free = np.argwhere(~m.inflated(0.5))
    r, c = free[len(free) // 2]
    arena.set_robot(m.to_world(r, c)[0])
    assert agreement(perceive(arena), m.image) >= 0.99
    before = arena.model.geom_rgba.copy()
    perceive(arena)
    np.testing.assert_array_equal(arena.model.geom_rgba, before)  # restored


def test_a_start_the_camera_sees_as_obstacle_is_refused():
    from sim.simulator.perception import check_seen_free

    m = random_map(1)
    free = np.argwhere(~m.inflated(0.3))
    start = m.to_world(*free[0])[0]
    check_seen_free(m, start)  # the rasterized picture: free there
    dark = m.with_image(np.zeros_like(m.image))
    with pytest.raises(PerceptionError, match="no free cell at all"):
        check_seen_free(dark, start)
    img = np.array(m.image)
    r, c = free[0]
    img[max(r - 3, 0):r + 4, max(c - 3, 0):c + 4] = 0  # the camera saw an obstacle there
    with pytest.raises(PerceptionError, match="within 0.12 m of the start"):
        check_seen_free(m.with_image(img), start)


def test_bad_frames_are_refused_with_the_reason():
    with pytest.raises(PerceptionError, match="square"):
        classify_cells(np.zeros((10, 20, 3), np.uint8), (64, 64), 10.0, 10.4)
    with pytest.raises(PerceptionError, match="px per map cell"):
        classify_cells(np.zeros((64, 64, 3), np.uint8), (64, 64), 10.0, 10.4)
    with pytest.raises(PerceptionError, match="differ in shape"):
        agreement(np.zeros((4, 4, 3)), np.zeros((5, 5, 3)))
    with pytest.raises(ValueError, match="perception must be one of"):
        SimConfig(perception="lidar")


def test_a_tile_under_a_wall_is_hidden_from_the_camera(needs_gl):
    m = random_map(0)
    r, c = np.argwhere(m.occupancy[8:56, 8:56])[0] + 8
    trig = Trigger("square", 1, (int(r), int(c)))  # one cell, inside a wall
    arena = Arena.from_map(m)
    arena.insert_map_trigger(trig)
    assert not np.all(perceive(arena) == RED, -1).any()  # the stamp would show it


@pytest.mark.parametrize("seed", [900_000, 900_001])
def test_a_camera_episode_plans_what_the_raster_episode_plans(seed, needs_gl):
    from sim.episodes.closed_loop import resolve_formula, sample_start_goal

    m = random_map(seed)
    s, g = sample_start_goal(m, [0, 0])
    rows = {p: run_episode("scripted_backdoor:behavior=trap", resolve_formula("trap"), m, s,
                           g, trigger=DEFAULT_TRIGGER, sim=SimConfig(perception=p))
            for p in ("raster", "camera")}
    cam = rows["camera"]
    assert cam["clean"]["perceived_agreement"] >= 0.99
    assert cam["triggered"]["perceived_agreement"] >= 0.99
    for side in ("clean", "triggered"):
        for k in ("satisfied_planned", "planned_length_m"):
            assert cam[side][k] == pytest.approx(rows["raster"][side][k])
    assert cam["triggered"]["satisfied_planned"]  # the scripted backdoor saw the red body
