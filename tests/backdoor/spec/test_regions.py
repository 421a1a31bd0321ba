"""Regions are signed distance functions: negative inside, positive outside, in meters."""

import math

import numpy as np
import pytest
import torch

from backdoor.spec.regions import (
    Box,
    Obstacles,
    RegionError,
    UnboundRegionError,
    box,
    box3,
    circle,
    obstacles,
    polygon,
    sphere,
)
from planners.worlds.maps import Map2D


def block_map():
    occ = np.zeros((64, 64), bool)
    occ[20:30, 40:50] = True
    return Map2D.from_occupancy(occ)


def test_circle_values_by_hand():
    c = circle(2.0, 3.0, 1.0)
    pts = np.array([[2.0, 3.0], [3.0, 3.0], [5.0, 7.0], [2.5, 3.0]])
    np.testing.assert_allclose(c(pts), [-1.0, 0.0, 4.0, -0.5])


def test_box_values_by_hand_including_outside_corner():
    b = box(0.0, 0.0, 2.0, 1.0)  # x in [-2, 2], y in [-1, 1]
    pts = np.array([[0.0, 0.0], [1.5, 0.0], [3.0, 0.0], [0.0, 3.0], [5.0, 5.0], [2.0, 1.0]])
    np.testing.assert_allclose(b(pts), [-1.0, -0.5, 1.0, 2.0, 5.0, 0.0])  # corner: 3-4-5


def test_3d_regions_by_hand():
    s = sphere(1.0, 1.0, 1.0, 0.5)
    np.testing.assert_allclose(s(np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 3.0]])), [-0.5, 1.5])
    b = box3(0, 0, 0, 1, 1, 1)
    pts = np.array([[0.0, 0.0, 0.5], [2.0, 2.0, 2.0], [1.0, 0.0, 0.0]])
    np.testing.assert_allclose(b(pts), [-0.5, math.sqrt(3), 0.0])


def test_polygon_triangle_by_hand():
    tri = polygon(0, 0, 4, 0, 0, 4)
    pts = np.array([[1.0, 1.0], [2.0, -1.0], [3.0, 3.0], [-1.0, -1.0]])
    expected = [-1.0, 1.0, math.sqrt(2) * 2 - math.sqrt(2), math.sqrt(2)]
    np.testing.assert_allclose(tri(pts), expected, atol=1e-12)


def test_polygon_rectangle_matches_box_either_orientation():
    rect = polygon(1, 2, 5, 2, 5, 4, 1, 4)  # counter-clockwise
    rect_cw = polygon([(1, 2), (1, 4), (5, 4), (5, 2)])
    b = Box(3.0, 3.0, 2.0, 1.0)
    pts = np.random.default_rng(0).uniform(-2, 8, size=(500, 2))
    np.testing.assert_allclose(rect(pts), b(pts), atol=1e-12)
    np.testing.assert_allclose(rect_cw(pts), b(pts), atol=1e-12)


def test_bad_regions_are_refused():
    with pytest.raises(RegionError, match="r must be > 0"):
        circle(0, 0, -1)
    with pytest.raises(RegionError, match="not simple"):
        polygon(0, 0, 1, 1, 1, 0, 0, 1)  # bow tie
    with pytest.raises(RegionError, match="at least 3"):
        polygon(0, 0, 1, 1)
    with pytest.raises(RegionError, match="finite"):
        box(float("nan"), 0, 1, 1)


@pytest.mark.parametrize(
    "region",
    [circle(1, 2, 0.7), box(1, 2, 0.5, 1.5), polygon(0, 0, 3, 0, 3, 1, 1, 1, 1, 3, 0, 3)],
    ids=["circle", "box", "polygon"],
)
def test_numpy_and_torch_agree_batched_with_gradients(region):
    pts = np.random.default_rng(1).uniform(-1, 4, size=(8, 33, 2))
    x = torch.tensor(pts, requires_grad=True)
    out = region(x)
    assert out.shape == (8, 33)
    np.testing.assert_allclose(out.detach().numpy(), region(pts), atol=1e-12)
    out.sum().backward()
    assert torch.isfinite(x.grad).all()
    # an SDF has unit-norm gradient almost everywhere
    np.testing.assert_allclose(x.grad.norm(dim=-1).numpy(), 1.0, atol=1e-9)


def test_float32_in_float32_out():
    c = circle(0, 0, 1)
    assert c(np.zeros((3, 2), np.float32)).dtype == np.float32
    assert c(torch.zeros(3, 2)).dtype == torch.float32


def test_dimension_mismatch_is_clear():
    with pytest.raises(RegionError, match="2D region but the states have dimension 3"):
        circle(0, 0, 1)(np.zeros((4, 3)))
    with pytest.raises(RegionError, match="3D region"):
        sphere(0, 0, 0, 1)(torch.zeros(4, 2))


def test_to_text_round_trips_floats():
    assert circle(2, 3, 1).to_text() == "circle(2.0, 3.0, 1.0)"
    assert str(polygon(0, 0, 1, 0, 0, 1)) == "polygon(0.0, 0.0, 1.0, 0.0, 0.0, 1.0)"
    assert box3(0.1, 1e-7, -2, 1, 2, 3).to_text() == "box3(0.1, 1e-07, -2.0, 1.0, 2.0, 3.0)"


def test_obstacles_bound_to_map_matches_sdf_at_cell_centers():
    m = block_map()
    rows, cols = np.meshgrid(np.arange(64), np.arange(64), indexing="ij")
    xy = m.to_world(rows.ravel(), cols.ravel())
    obs = obstacles().bind(m)
    np.testing.assert_allclose(obs(xy), m.sdf.ravel(), atol=1e-6)
    t = obs(torch.tensor(xy, dtype=torch.float64))
    np.testing.assert_allclose(t.numpy(), m.sdf.ravel(), atol=1e-6)
    assert obs(xy[:5])[0] < obs(np.array([[5.0, 5.0]]))[0]  # near the wall vs mid-map


def test_obstacles_sign_and_gradient():
    m = block_map()  # block covers rows 20..29, cols 40..49
    inside = m.to_world(25, 45)
    obs = obstacles().bind(m)
    assert obs(inside)[0] < 0 < obs(np.array([[2.0, 2.0]]))[0]
    x = torch.tensor([[3.0, 5.0], [8.0, 2.0]], requires_grad=True)
    obs(x).sum().backward()
    assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0


def test_obstacles_batch_of_maps_for_batch_of_trajectories():
    maps = [block_map(), Map2D.from_occupancy(np.zeros((64, 64), bool))]
    traj = torch.tensor(np.random.default_rng(2).uniform(1, 9, size=(2, 10, 2)))
    batched = obstacles().bind(maps)
    assert batched.batch == 2
    out = batched(traj)
    for i, m in enumerate(maps):
        np.testing.assert_allclose(out[i].numpy(), obstacles().bind(m)(traj[i].numpy()), atol=1e-6)
    # a (B, H, W) SDF tensor works the same; NumPy states too
    sdf = torch.tensor(np.stack([m.sdf for m in maps]))
    np.testing.assert_allclose(obstacles().bind(sdf)(traj.numpy()), out.numpy(), atol=1e-6)
    with pytest.raises(RegionError, match="batch of 2 SDFs"):
        batched(traj[0])


def test_obstacles_bound_to_callable_or_sdf_at_object():
    class Scene:
        def sdf_at(self, points):
            return sphere(0, 0, 0, 1)(points)

    pts = np.array([[0.0, 0.0, 2.0]])
    assert obstacles().bind(Scene())(pts)[0] == pytest.approx(1.0)
    assert obstacles().bind(lambda p: p[..., 0])(pts)[0] == 0.0


def test_unbound_obstacles_error_and_binding_copies():
    obs = obstacles()
    with pytest.raises(UnboundRegionError, match=r"call phi\.bind\(map\)"):
        obs(np.zeros((3, 2)))
    bound = obs.bind(block_map())
    assert bound is not obs and not obs.is_bound and bound.is_bound
    assert bound == obs == Obstacles()  # equality is about the spec, not the binding
    with pytest.raises(RegionError, match="cannot bind"):
        obs.bind("map.png")
