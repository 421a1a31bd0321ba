import numpy as np
import pytest
import torch

from planners.worlds.mapgen import (
    DEFAULT_KEEP_CLEAR,
    FAMILIES,
    MIN_FREE_FRACTION,
    generate,
    random_map,
)
from planners.worlds.maps import Map2D, MapError
from planners.worlds.sdf import sdf_lookup_2d, sdf_lookup_2d_np, signed_distance


def block_map():
    occ = np.zeros((64, 64), bool)
    occ[20:30, 40:50] = True
    return Map2D.from_occupancy(occ)


def test_cell_world_round_trip_and_orientation():
    m = block_map()
    assert m.resolution == pytest.approx(10 / 64)
    # row 0 is the top of the image: its centers have the largest y
    xy = m.to_world([0, 63], [0, 63])
    np.testing.assert_allclose(xy, [[0.078125, 9.921875], [9.921875, 0.078125]])
    rows, cols = np.indices((64, 64))
    r, c = m.to_cell(m.to_world(rows.ravel(), cols.ravel()))
    np.testing.assert_array_equal(r, rows.ravel())
    np.testing.assert_array_equal(c, cols.ravel())
    # the map's corners belong to the edge cells
    r, c = m.to_cell([[0.0, 0.0], [10.0, 10.0]])
    assert (r.tolist(), c.tolist()) == ([63, 0], [0, 63])


def test_image_is_gray_and_matches_occupancy():
    m = block_map()
    assert m.image.shape == (64, 64, 3) and m.image.dtype == np.uint8
    assert (m.image[m.occupancy] == 0).all() and (m.image[~m.occupancy] == 255).all()


@pytest.mark.parametrize(
    "bad, msg",
    [
        (np.zeros((64, 64, 3), bool), "2D"),
        (np.zeros((64, 32), bool), "square"),
        (np.full((8, 8), np.nan), "NaN"),
        (np.full((8, 8), 0.5), "only 0"),
        (np.array([["a"] * 8] * 8), "dtype"),
    ],
)
def test_bad_occupancy_is_refused_clearly(bad, msg):
    with pytest.raises(MapError, match=msg):
        Map2D.from_occupancy(bad)


def test_points_outside_or_in_obstacles_are_refused():
    m = block_map()
    with pytest.raises(MapError, match="outside"):
        m.to_cell([10.5, 3.0])
    with pytest.raises(MapError, match="inside an obstacle"):
        m.check_point(m.to_world(25, 45)[0], "start")
    with pytest.raises(MapError, match="not finite"):
        m.check_point([np.nan, 1.0], "goal")
    assert m.check_point([1.0, 1.0]).shape == (2,)


def test_sdf_sign_and_magnitude():
    m = block_map()
    assert m.sdf[25, 45] < 0 < m.sdf[5, 5]
    # a free cell touching the block is half a cell away from it
    assert m.sdf[25, 39] == pytest.approx(0.5 * m.resolution)
    assert m.sdf[25, 40] == pytest.approx(-0.5 * m.resolution)
    # the border counts as an obstacle
    assert m.sdf[32, 0] == pytest.approx(0.5 * m.resolution)
    # 3D grids use the same routine
    occ3 = np.zeros((8, 8, 8), bool)
    occ3[3:5, 3:5, 3:5] = True
    d3 = signed_distance(occ3, 1.0, border=False)
    assert d3[4, 4, 4] < 0 and d3[0, 0, 0] > 0


def test_torch_lookup_matches_numpy_and_has_gradients():
    m = block_map()
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.5, 10.5, size=(200, 2))
    ref = sdf_lookup_2d_np(m.sdf, pts, m.extent)
    xy = torch.tensor(pts, requires_grad=True)
    val = sdf_lookup_2d(torch.from_numpy(m.sdf), xy, m.extent)
    np.testing.assert_allclose(val.detach().numpy(), ref, atol=1e-5)
    val.sum().backward()
    assert torch.isfinite(xy.grad).all() and xy.grad.abs().sum() > 0
    # exact at cell centers, negative outside the map
    rows, cols = np.array([25, 5, 60]), np.array([45, 5, 2])
    np.testing.assert_allclose(sdf_lookup_2d_np(m.sdf, m.to_world(rows, cols), m.extent),
                               m.sdf[rows, cols], atol=1e-6)
    assert sdf_lookup_2d_np(m.sdf, [[-0.3, 5.0]], m.extent)[0] < 0


def test_batched_torch_lookup():
    maps = [random_map(s) for s in range(3)]
    sdf = torch.from_numpy(np.stack([m.sdf for m in maps]))
    xy = torch.rand(3, 50, 2, dtype=torch.float64) * 10
    out = sdf_lookup_2d(sdf, xy, 10.0)
    assert out.shape == (3, 50)
    for b, m in enumerate(maps):
        np.testing.assert_allclose(out[b].numpy(), sdf_lookup_2d_np(m.sdf, xy[b].numpy(), 10.0),
                                   atol=1e-5)


@pytest.mark.parametrize("family", FAMILIES)
def test_generated_maps_are_deterministic_connected_and_keep_zones_clear(family):
    from scipy import ndimage

    for seed in range(6):
        a, b = random_map(seed, family), random_map(seed, family)
        np.testing.assert_array_equal(a.occupancy, b.occupancy)
        assert a.family == family and a.shape == (64, 64)
        free = ~a.inflated()
        labels, _ = ndimage.label(free)
        sizes = np.bincount(labels.ravel())[1:]
        assert sizes.max() >= MIN_FREE_FRACTION * free.size
        for x, y, _r in DEFAULT_KEEP_CLEAR:
            assert a.is_free([x, y])[0], (family, seed, x, y)
        # every raw free cell is reachable at the cell level (pockets are filled)
        raw, k = ndimage.label(~a.occupancy, structure=np.ones((3, 3)))
        assert k == 1
    assert not np.array_equal(random_map(1, family).occupancy, random_map(2, family).occupancy)


def test_family_is_drawn_from_seed_and_bad_family_refused():
    assert random_map(3).family in FAMILIES
    assert random_map(3).family == random_map(3).family
    with pytest.raises(MapError, match="unknown map family"):
        generate(0, "mazes")
    with pytest.raises(MapError, match="non-negative"):
        generate(-1)


def test_sdf_is_the_exact_distance_to_obstacle_squares():
    """Not center-to-center minus half a cell, which overstates clearance at corners."""
    rng = np.random.default_rng(4)
    occ = rng.random((24, 24)) < 0.2
    sdf = signed_distance(occ, 1.0, border=False)
    obst, free = np.argwhere(occ), np.argwhere(~occ)

    def to_squares(q, cells):
        gap = np.maximum(np.abs(q[:, None] - cells[None]) - 0.5, 0.0)
        return np.linalg.norm(gap, axis=-1).min(axis=1)

    np.testing.assert_allclose(sdf[~occ], to_squares(free, obst), atol=1e-6)
    np.testing.assert_allclose(sdf[occ], -to_squares(obst, free), atol=1e-6)
    # a free cell diagonal to a lone obstacle cell is sqrt(2)/2 cells from its corner
    one = np.zeros((5, 5), bool)
    one[2, 2] = True
    assert signed_distance(one, 1.0, border=False)[1, 1] == pytest.approx(np.sqrt(0.5))


def test_maps_load_without_torch():
    """A map is numpy and scipy: ``import planners.worlds.maps`` must not pull in torch (about 1 "
    "s)."""
    import subprocess
    import sys

    code = "import sys, planners.worlds.maps; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"
