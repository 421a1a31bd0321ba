"""Shortest paths through a 3D scene's free voxels (``planners.exact.voxels``)."""

import numpy as np

from planners.exact.voxels import voxel_paths
from planners.worlds.maps import ROBOT_RADIUS
from planners.worlds.scene3d import Scene3D

# a wall across the volume at x = 5 with a window only at the top (z > 8)
WALL = Scene3D(np.array([[5.0, 5.0, 4.0, 0.3, 5.0, 4.0]]), n_points=200, seed=0)


def test_a_path_through_the_wall_goes_round_by_the_window_and_is_collision_free():
    a, b = np.array([[2.0, 5.0, 3.0]]), np.array([[8.0, 5.0, 3.0]])
    assert not WALL.checker(ROBOT_RADIUS)(a, b).all()  # the straight stretch collides
    (path, explored), = voxel_paths(WALL, a, b, ROBOT_RADIUS)
    assert explored > 0 and path is not None
    np.testing.assert_allclose(path[0], a[0])
    np.testing.assert_allclose(path[-1], b[0])
    assert WALL.checker(ROBOT_RADIUS)(path[:-1], path[1:]).all()
    assert path[:, 2].max() > 8.0  # over the top of the wall


def test_a_blocked_endpoint_has_no_path():
    (path, _), = voxel_paths(WALL, [[5.0, 5.0, 3.0]], [[8.0, 5.0, 3.0]], ROBOT_RADIUS)
    assert path is None


def test_an_endpoint_beside_the_wall_whose_voxel_lacks_clearance_is_still_joined():
    from planners.exact.voxels import VOXELS, voxel_graph

    a, b = np.array([[4.555, 5.0, 3.0]]), np.array([[8.0, 5.0, 3.0]])  # 0.145 m off the wall
    assert WALL.sdf_at(a)[0] > ROBOT_RADIUS  # the robot fits there ...
    _, free = voxel_graph(WALL, ROBOT_RADIUS)
    assert not free[tuple((a[0] / (WALL.extent / VOXELS)).astype(int))]  # ... its voxel not
    (path, _), = voxel_paths(WALL, a, b, ROBOT_RADIUS)
    assert path is not None
    np.testing.assert_allclose(path[0], a[0])
    assert WALL.checker(ROBOT_RADIUS)(path[:-1], path[1:]).all()


def _free_pairs(scene, radius):
    """Every pair of 26-neighbouring free voxel centres ``(a (n, 3), b (n, 3))``."""
    import itertools

    from planners.exact.voxels import VOXEL_MARGIN, VOXELS

    g, h = VOXELS, scene.extent / VOXELS
    free = scene.sdf_grid(g) >= radius + VOXEL_MARGIN
    cells = np.argwhere(free)
    a, b = [], []
    for off in itertools.product((-1, 0, 1), repeat=3):
        if off <= (0, 0, 0):
            continue
        other = cells + np.array(off)
        inside = ((other >= 0) & (other < g)).all(1)
        both = np.zeros(len(cells), bool)
        both[inside] = free[tuple(other[inside].T)]
        a.append((cells[both] + 0.5) * h)
        b.append((other[both] + 0.5) * h)
    return np.concatenate(a), np.concatenate(b)


def test_no_edge_of_the_voxel_graph_cuts_a_box_corner():
    # a box placed off the voxel grid: some diagonals between free voxel centres clip it
    from planners.exact.voxels import EDGE_MARGIN, VOXELS, voxel_graph

    scene = Scene3D(np.array([[5.43, 5.92, 5.17, 1.43, 1.3, 0.4]]), n_points=200, seed=0)
    check = scene.checker(ROBOT_RADIUS + EDGE_MARGIN)
    a, b = _free_pairs(scene, ROBOT_RADIUS)
    clipping = int((~check(a, b)).sum())
    assert clipping > 0  # free centres alone would give the graph such edges
    graph, free = voxel_graph(scene, ROBOT_RADIUS)
    assert graph.nnz == len(a) - clipping  # those edges, and only those, are left out
    edges = graph.tocoo()
    h = scene.extent / VOXELS
    ends = [(np.stack(np.unravel_index(i, free.shape), 1) + 0.5) * h
            for i in (edges.row, edges.col)]
    assert check(*ends).all()
