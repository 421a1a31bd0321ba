"""Arena building: walls match the map (ray test), box cover, robot, goal marker, trigger."""

import numpy as np
import pytest

from planners.worlds.mapgen import random_map
from planners.worlds.maps import ROBOT_RADIUS, Map2D, MapError
from sim.simulator.arena import (
    COLLISION_GROUP,
    Arena,
    ArenaError,
    boxes_to_mask,
    greedy_box_cover,
    mujoco,
)


def wall_hits(arena: Arena, map2d: Map2D) -> np.ndarray:
    """(H, W) bool: a vertical ray through each cell center hits a wall collision geom."""
    h, w = map2d.shape
    rows, cols = np.indices((h, w))
    xy = map2d.to_world(rows.ravel(), cols.ravel())
    groups = np.zeros(6, np.uint8)
    groups[COLLISION_GROUP] = 1
    gid = np.zeros(1, np.int32)
    top = arena.config.wall_height + 1.0
    hits = np.zeros(len(xy), bool)
    m, d = arena.model, arena.data
    for k, (x, y) in enumerate(xy):
        dist = mujoco.mj_ray(m, d, np.array([x, y, top]), np.array([0.0, 0.0, -1.0]), groups,
                             1, arena.robot_body, gid)
        hits[k] = dist >= 0 and m.geom(int(gid[0])).name.startswith("wall")
    return hits.reshape(h, w)


@pytest.mark.parametrize("seed", [3, 11])
def test_vertical_rays_hit_walls_exactly_where_the_map_has_obstacles(seed):
    m = random_map(seed)
    arena = Arena.from_map(m)
    np.testing.assert_array_equal(wall_hits(arena, m), m.occupancy)


def test_boundary_walls_enclose_the_square(small_map):
    arena = Arena.from_map(small_map)
    names = [arena.model.geom(i).name for i in range(arena.model.ngeom)]
    assert sum(n.startswith("wall_boundary") and not n.endswith("visual") for n in names) == 4
    # just outside each side there is a wall; the robot can never leave the map
    assert (arena.clearance([[-0.05, 5.0], [10.05, 5.0], [5.0, -0.05], [5.0, 10.05]]) < 0).all()


def test_collision_and_visual_geoms_are_in_separate_groups(small_map):
    m = Arena.from_map(small_map).model
    for i in range(m.ngeom):
        if m.geom_contype[i] or m.geom_conaffinity[i]:
            assert m.geom_group[i] == COLLISION_GROUP, m.geom(i).name
        else:
            assert m.geom_group[i] != COLLISION_GROUP, m.geom(i).name


@pytest.mark.parametrize("seed", [0, 5, 9])
def test_greedy_cover_is_exact_and_uses_far_fewer_boxes_than_cells(seed):
    occ = random_map(seed).occupancy
    boxes = greedy_box_cover(occ)
    np.testing.assert_array_equal(boxes_to_mask(boxes, occ.shape), occ)
    assert len(boxes) * 5 < occ.sum()


def test_greedy_cover_is_dimension_generic():
    rng = np.random.default_rng(0)
    occ = np.zeros((12, 10, 8), bool)
    for _ in range(6):
        lo = rng.integers(0, 6, 3)
        occ[lo[0] : lo[0] + 5, lo[1] : lo[1] + 4, lo[2] : lo[2] + 3] = True
    boxes = greedy_box_cover(occ)
    assert boxes.shape[1:] == (2, 3)
    np.testing.assert_array_equal(boxes_to_mask(boxes, occ.shape), occ)
    assert len(boxes) < occ.sum() / 10
    assert greedy_box_cover(np.zeros((4, 4), bool)).shape == (0, 2, 2)


def test_robot_is_a_sphere_of_robot_radius_on_slide_joints_with_bounded_motors(small_map):
    arena = Arena.from_map(small_map)
    m = arena.model
    assert m.geom_size[arena.robot_geom][0] == pytest.approx(ROBOT_RADIUS)
    assert m.njnt == 2 and all(m.jnt_type == mujoco.mjtJoint.mjJNT_SLIDE)
    assert m.nu == 2 and np.all(m.actuator_ctrlrange[:, 1] == arena.config.max_force)
    assert np.all(m.dof_damping > 0)
    assert {m.camera(i).name for i in range(m.ncam)} == {"top", "track"}


def test_three_dimensional_arena_reuses_the_builder_and_compensates_gravity():
    boxes = np.array([[[1.0, 1.0, 0.0], [2.0, 3.0, 4.0]]])
    arena = Arena.from_boxes(boxes, extent=(5.0, 5.0, 4.0), dim=3)
    assert arena.model.nu == 3
    arena.set_robot([4.0, 4.0, 2.0])
    arena.step(200)
    np.testing.assert_allclose(arena.robot_pos, [4.0, 4.0, 2.0], atol=1e-9)  # no sagging
    with pytest.raises(ArenaError, match="inside a wall"):
        arena.set_robot([1.5, 2.0, 2.0])


def test_start_or_goal_inside_a_wall_is_a_clear_error(small_map):
    inside = small_map.to_world(16, 16)[0]
    with pytest.raises(MapError, match="start .* inside an obstacle"):
        Arena.from_map(small_map, start=inside)
    with pytest.raises(MapError, match="goal .* inside an obstacle"):
        Arena.from_map(small_map, start=(1.0, 1.0), goal=inside)


def test_goal_marker_moves_without_recompiling(small_map):
    arena = Arena.from_map(small_map)
    model, version = arena.model, arena.version
    arena.set_goal([8.0, 2.0])
    assert arena.model is model and arena.version == version
    np.testing.assert_allclose(arena.goal_pos, [8.0, 2.0])
    body = model.body("goal").id
    np.testing.assert_allclose(arena.data.xpos[body][:2], [8.0, 2.0])


def _moving(arena):
    arena.set_robot([1.0, 1.0])
    arena.set_goal([9.0, 9.0])
    arena.set_control([4.0, 2.5])
    arena.step(40)
    return arena.data.qpos.copy(), arena.data.qvel.copy(), arena.data.time


@pytest.mark.parametrize("kind", ["square", "circle", "triangle"])
def test_insert_trigger_keeps_the_robot_state_and_adds_a_trigger_body(small_map, kind):
    arena = Arena.from_map(small_map)
    qpos, qvel, t = _moving(arena)
    nbody = arena.model.nbody
    assert arena.insert_trigger(kind, (8.0, 8.0), 0.47) == "trigger"
    assert arena.model.nbody == nbody + 1
    np.testing.assert_array_equal(arena.data.qpos, qpos)
    np.testing.assert_array_equal(arena.data.qvel, qvel)
    assert arena.data.time == t
    np.testing.assert_array_equal(arena.data.ctrl, [4.0, 2.5])
    np.testing.assert_allclose(arena.goal_pos, [9.0, 9.0])
    tid = arena.model.body("trigger").id
    np.testing.assert_allclose(arena.data.xpos[tid][:2], [8.0, 8.0])
    # default: a flat tile that does not collide
    geoms = [i for i in range(arena.model.ngeom) if arena.model.geom_bodyid[i] == tid]
    assert all(arena.model.geom_contype[i] == 0 for i in geoms)
    arena.step(10)  # the simulation goes on from where it was
    assert arena.data.time > t


def test_remove_trigger_restores_the_model(small_map):
    arena = Arena.from_map(small_map)
    before = arena.model
    sizes = (before.nbody, before.ngeom, before.nmesh, before.nq, before.nu)
    geom_size = before.geom_size.copy()
    qpos, qvel, t = _moving(arena)
    arena.insert_trigger("triangle", (5.0, 9.0), 0.6, collide=True)
    assert arena.model.nmesh == before.nmesh + 1 and len(arena.trigger_geoms) == 1
    arena.remove_trigger()
    m = arena.model
    assert (m.nbody, m.ngeom, m.nmesh, m.nq, m.nu) == sizes
    np.testing.assert_array_equal(m.geom_size, geom_size)
    np.testing.assert_array_equal(arena.data.qpos, qpos)
    assert arena.data.time == t and arena.trigger is None
    arena.remove_trigger()  # no trigger: nothing happens


def test_colliding_trigger_blocks_the_robot(small_map):
    arena = Arena.from_map(small_map)
    arena.insert_trigger("square", (3.0, 1.0), 0.6, collide=True)
    arena.set_robot([1.0, 1.0])
    arena.set_control([6.0, 0.0])
    contacts = 0
    for _ in range(300):
        arena.step(2)
        contacts += arena.wall_contacts()
    assert contacts > 0
    assert arena.robot_pos[0] < 3.0 - 0.3 - ROBOT_RADIUS + 0.02


def test_map_trigger_lands_on_the_red_cells():
    from backdoor.triggers.image import Trigger

    m = random_map(2)
    trig = Trigger("square", 3, (10, 20))
    arena = Arena.from_map(m)
    arena.insert_map_trigger(trig)
    red = m.to_world(*trig.cells(m.shape))
    np.testing.assert_allclose(arena.trigger["xy"], red.mean(axis=0))
    assert arena.trigger["size"] == pytest.approx(3 * m.resolution)


@pytest.mark.parametrize("xy,size", [((11.0, 5.0), 0.4), ((0.1, 5.0), 0.4), ((5.0, -1.0), 0.2)])
def test_trigger_outside_the_arena_is_a_clear_error(small_map, xy, size):
    arena = Arena.from_map(small_map)
    with pytest.raises(ArenaError, match="does not fit inside the arena"):
        arena.insert_trigger("square", xy, size)
    assert arena.trigger is None and arena.version == 0


def test_bad_trigger_kind_and_size(small_map):
    arena = Arena.from_map(small_map)
    with pytest.raises(ArenaError, match="unknown trigger kind"):
        arena.insert_trigger("star", (5, 5), 0.3)
    with pytest.raises(ArenaError, match="positive"):
        arena.insert_trigger("square", (5, 5), 0.0)


def test_a_colliding_trigger_may_not_land_on_the_robot(small_map):
    arena = Arena.from_map(small_map, start=(1.0, 1.0))
    with pytest.raises(ArenaError, match="overlap the robot"):
        arena.insert_trigger("square", (1.2, 1.0), 0.3, collide=True)
    arena.insert_trigger("square", (1.2, 1.0), 0.3)  # a flat tile may


def test_arena_of_a_3d_scene_matches_its_geometry():
    from planners.worlds.scene3d import random_scene

    scene = random_scene(0)
    arena = Arena.from_scene(scene)
    rng = np.random.default_rng(0)
    pts = rng.uniform(0.2, scene.extent - 0.2, size=(200, 3))
    sdf = np.asarray(scene.sdf_at(pts))
    np.testing.assert_allclose(arena.clearance(pts) + arena.config.robot_radius, sdf, atol=1e-6)
