"""3D scenes: generation, exact geometry, the point cloud, and 3D PRM demonstrations."""

import numpy as np
import pytest
import torch

from planners.data.prm import PRMConfig, expert_paths
from planners.worlds.maps import MapError
from planners.worlds.paths import STEP_LENGTH, _segments_by_sampling, path_free
from planners.worlds.scene3d import (
    KEEP_CLEAR_3D,
    OBSTACLE_RGB,
    SCENE_FAMILIES,
    Scene3D,
    box_sdf,
    random_scene,
)

# one 2 m cube in the middle of the 10 m volume
CUBE = Scene3D(np.array([[5.0, 5.0, 5.0, 1.0, 1.0, 1.0]]), n_points=200, seed=0)


@pytest.mark.parametrize("family", SCENE_FAMILIES)
def test_generation_is_seeded_connected_and_keeps_spheres_clear(family):
    a, b = random_scene(4, family, n_points=256), random_scene(4, family, n_points=256)
    np.testing.assert_array_equal(a.boxes, b.boxes)
    np.testing.assert_array_equal(a.points, b.points)
    assert not np.array_equal(a.boxes, random_scene(5, family, n_points=256).boxes)
    assert a.family == family and a.meta["free_fraction"] >= 0.5
    centers = np.array([s[:3] for s in KEEP_CLEAR_3D])
    radii = np.array([s[3] for s in KEEP_CLEAR_3D])
    assert np.all(a.sdf_at(centers) >= radii)


def test_sdf_is_exact_for_a_cube_and_walls():
    pts = np.array([[5.0, 5.0, 5.0],   # center: 1 m deep
                    [7.0, 5.0, 5.0],   # 1 m right of the +x face
                    [7.0, 7.0, 5.0],   # an edge: sqrt(2)
                    [5.0, 5.0, 9.8],   # 0.2 m under the cube's ceiling wall
                    [5.0, 5.0, 10.5]])  # outside the volume
    np.testing.assert_allclose(CUBE.sdf_at(pts), [-1.0, 1.0, np.sqrt(2), 0.2, -0.5])
    # torch gives the same values and a unit gradient outside
    p = torch.tensor(pts[1:3], requires_grad=True)
    d = CUBE.sdf_at(p)
    np.testing.assert_allclose(d.detach().numpy(), [1.0, np.sqrt(2)], rtol=1e-12)
    d.sum().backward()
    np.testing.assert_allclose(p.grad.norm(dim=1).numpy(), 1.0, rtol=1e-9)
    assert box_sdf(np.zeros((2, 3)), np.zeros((0, 6))).tolist() == [np.inf, np.inf]


def test_exact_segment_checker_agrees_with_dense_sampling():
    scene = random_scene(3, "walls", n_points=128)
    rng = np.random.default_rng(0)
    a = rng.random((1500, 3)) * 10
    b = np.clip(a + rng.normal(size=a.shape) * 1.5, 0, 10)
    exact = scene.checker()(a, b)
    dense = _segments_by_sampling(lambda p: scene.is_free(p), a, b, 0.003)
    assert 0.2 < exact.mean() < 0.9
    np.testing.assert_array_equal(exact, dense)
    # monotone: both halves of a free segment are free
    m = (a + b) / 2
    assert scene.checker()(a[exact], m[exact]).all() and scene.checker()(m[exact], b[exact]).all()


def test_cloud_lies_on_visible_box_faces_with_colors():
    s = random_scene(1, "boxes", n_points=500)
    assert s.points.shape == (500, 3) and s.colors.shape == (500, 3)
    assert np.all(s.colors == OBSTACLE_RGB) and s.cloud.shape == (500, 6)
    np.testing.assert_allclose(box_sdf(s.points, s.boxes), 0.0, atol=1e-5)
    assert np.all((s.points >= 0) & (s.points <= 10))


def test_with_cloud_keeps_geometry_and_checks_input():
    red = CUBE.colors.copy()
    red[:10] = (255, 0, 0)
    seen = CUBE.with_cloud(CUBE.points, red)
    np.testing.assert_array_equal(seen.boxes, CUBE.boxes)
    assert (seen.cloud[:10, 3:] == [1, 0, 0]).all()
    with pytest.raises(MapError, match="200 points"):
        CUBE.with_cloud(CUBE.points[:199], red[:199])
    bad = CUBE.points.copy()
    bad[3, 1] = np.nan
    with pytest.raises(MapError, match="NaN"):
        CUBE.with_cloud(bad, red)
    with pytest.raises(MapError, match=r"\(K, 6\)"):
        Scene3D(np.zeros((2, 5)))


def test_check_point_explains_what_is_wrong():
    np.testing.assert_array_equal(CUBE.check_point([1, 1, 1]), [1, 1, 1])
    with pytest.raises(MapError, match="outside the volume"):
        CUBE.check_point([1, 1, 11])
    with pytest.raises(MapError, match="inside an obstacle"):
        CUBE.check_point([5, 5, 5.5])
    with pytest.raises(MapError, match=r"\(x, y, z\)"):
        CUBE.check_point([1, 1])
    with pytest.raises(MapError, match="not finite"):
        CUBE.check_point([1, np.nan, 1])


def test_voxel_occupancy_and_sdf_grid():
    occ = CUBE.occupancy(grid=20)  # 0.5 m voxels: the cube covers voxels 8..11 per axis
    assert occ.shape == (20, 20, 20) and occ.sum() == 4**3
    assert occ[8:12, 8:12, 8:12].all()
    sdf = CUBE.sdf_grid(grid=20)
    assert (sdf[occ] < 0).all() and (sdf[~occ] > 0).all()


def test_prm_demonstrations_in_3d():
    scene = random_scene(2, "walls", n_points=128)
    cfg = PRMConfig(n_samples=300)
    demos = expert_paths(scene, 6, np.random.default_rng(0), cfg)
    again = expert_paths(scene, 6, np.random.default_rng(0), cfg)
    check = scene.checker()
    for (s, g, p), (_, _, q) in zip(demos, again, strict=True):
        np.testing.assert_array_equal(p, q)
        assert p.shape[1] == 3 and np.linalg.norm(g - s) >= cfg.min_start_goal_dist
        np.testing.assert_array_equal(p[0], s)
        np.testing.assert_array_equal(p[-1], g)
        assert path_free(p, check)
        steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
        assert np.all(steps <= STEP_LENGTH + 1e-9)
