import numpy as np
import pytest

from planners.worlds.maps import Map2D
from planners.worlds.paths import (
    STEP_LENGTH,
    map_checker,
    path_free,
    path_length,
    points_free,
    resample,
    segments_free,
    shortcut,
)


def wall_map(gap=(40, 46)):
    """A horizontal wall across rows 30-33 with a gap of free columns ``gap``."""
    occ = np.zeros((64, 64), bool)
    occ[30:34, :] = True
    occ[30:34, gap[0] : gap[1]] = False
    return Map2D.from_occupancy(occ)


def test_resample_spacing_and_endpoints():
    path = np.array([[1.0, 1.0], [4.1, 1.0], [4.1, 2.1]])  # L = 4.2 m, corner at 3.1 m
    r = resample(path)
    assert len(r) == int(np.ceil(4.2 / STEP_LENGTH)) + 1 == 18
    np.testing.assert_array_equal(r[0], path[0])
    np.testing.assert_array_equal(r[-1], path[-1])
    steps = np.linalg.norm(np.diff(r, axis=0), axis=1)
    # straight stretches: exactly one step; the corner chord is shorter; the last may be short
    straight = np.r_[0:12, 13:16]
    np.testing.assert_allclose(steps[straight], STEP_LENGTH)
    assert steps[12] < STEP_LENGTH and steps[-1] == pytest.approx(0.2)
    # the resampled points lie on the polyline at arc lengths t * step
    assert np.all((np.abs(r[:, 1] - 1.0) < 1e-12) | (np.abs(r[:, 0] - 4.1) < 1e-12))


def test_resample_exact_multiple_and_degenerate_paths():
    r = resample(np.array([[0.0, 0.0], [1.0, 0.0]]))
    np.testing.assert_allclose(r[:, 0], [0, 0.25, 0.5, 0.75, 1.0])
    assert resample(np.array([[2.0, 3.0]])).shape == (1, 2)
    # repeated points are harmless
    r2 = resample(np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [1.0, 0.0]]))
    np.testing.assert_allclose(r2, r)
    with pytest.raises(ValueError, match="NaN"):
        resample(np.array([[0.0, np.nan], [1.0, 0.0]]))
    with pytest.raises(ValueError, match="step"):
        resample(np.array([[0.0, 0.0], [1.0, 0.0]]), step=0.0)


def test_densify_keeps_a_plan_on_its_own_clock():
    from planners.worlds.paths import densify

    # a roll-out that slows down (rows 0.25 m, then 0.05 m apart) and waits 3 rows
    path = np.array([[0, 0], [0.25, 0], [0.5, 0], [0.55, 0], [0.6, 0], [0.6, 0], [0.6, 0],
                     [0.6, 0], [1.6, 0]], float)
    out = densify(path, 0.25, keep_rests=True)
    np.testing.assert_allclose(out[:8], path[:8])  # every row where it was: same time steps
    np.testing.assert_allclose(out[8:], [[0.85, 0], [1.1, 0], [1.35, 0], [1.6, 0]])
    assert len(densify(path, 0.25)) == len(out) - 3  # without keep_rests the wait is gone
    assert len(resample(path, 0.25)) == 8  # by arc length the slow rows are respaced too


def test_retime_spreads_a_detour_over_the_rows_it_replaces():
    from planners.worlds.paths import densify, retime

    # a 1 m detour round a corner that the roll-out spent 10 rows on: 10 rows, corner kept
    detour = np.array([[0, 0], [0.5, 0], [0.5, 0.5]], float)
    out = retime(detour, 10, 0.25)
    assert len(out) == 11 and np.allclose(out[[0, -1]], detour[[0, -1]])
    assert any(np.allclose(r, [0.5, 0]) for r in out)  # no corner cut
    np.testing.assert_allclose(np.linalg.norm(np.diff(out, axis=0), axis=1), 0.1)
    # it cannot drive faster than a step per row: a longer detour takes densify's rows
    assert len(retime(detour, 2, 0.25)) == len(densify(detour, 0.25)) == 5
    np.testing.assert_allclose(retime([[1.0, 2.0]], 3), [[1.0, 2.0]] * 4)  # waits
    with pytest.raises(ValueError, match="rows"):
        retime(detour, 0)


def test_resample_is_dimension_generic():
    path = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [1.0, 1.0, 2.0]])
    r = resample(path, step=0.1)
    assert r.shape[1] == 3
    assert len(r) == int(np.ceil(path_length(path) / 0.1)) + 1
    np.testing.assert_array_equal(r[[0, -1]], path[[0, -1]])
    assert path_length(r) <= path_length(path) + 1e-12


def test_segments_free_wall_and_gap():
    m = wall_map()
    x_wall, x_gap = 2.0, m.to_world(0, 43)[0, 0]  # x of a wall column and of the gap center
    a = np.array([[x_wall, 2.0], [x_gap, 2.0], [1.0, 1.0], [1.0, 9.0]])
    b = np.array([[x_wall, 8.0], [x_gap, 8.0], [9.0, 1.0], [1.0, 9.0]])
    np.testing.assert_array_equal(segments_free(m, a, b), [False, True, True, True])
    # a segment that ends just inside the inflated band is blocked; raw occupancy frees it
    y_edge = m.to_world(34, 0)[0, 1]  # the free row touching the wall from below
    assert not segments_free(m, [[2.0, 2.0]], [[2.0, y_edge]])[0]
    assert segments_free(m, [[2.0, 2.0]], [[2.0, y_edge]], radius=0.0)[0]
    # outside the map is never free
    assert not segments_free(m, [[1.0, 1.0]], [[1.0, -0.5]])[0]
    assert segments_free(m, np.zeros((0, 2)), np.zeros((0, 2))).shape == (0,)


def test_points_free_matches_map():
    m = wall_map()
    pts = np.random.default_rng(0).uniform(-1, 11, size=(500, 2))
    np.testing.assert_array_equal(points_free(m, pts), m.is_free(pts))


def test_segments_free_is_vectorized_and_consistent():
    m = wall_map()
    rng = np.random.default_rng(1)
    a, b = rng.uniform(0, 10, (300, 2)), rng.uniform(0, 10, (300, 2))
    many = segments_free(m, a, b)
    one_by_one = [segments_free(m, a[i : i + 1], b[i : i + 1])[0] for i in range(300)]
    np.testing.assert_array_equal(many, one_by_one)
    assert many.any() and not many.all()


def test_shortcut_stays_free_and_never_lengthens():
    m = wall_map()
    check = map_checker(m)
    # a zig-zag through the gap
    xs = np.linspace(1.0, 9.0, 9)
    below = np.stack([xs, 2.0 + 0.8 * (np.arange(9) % 2)], axis=1)
    gap = m.to_world([33, 29], [43, 43])
    above = np.stack([xs[::-1], 8.0 - 0.8 * (np.arange(9) % 2)], axis=1)
    path = np.concatenate([below, m.to_world(36, 43), gap, m.to_world(26, 43), above])
    assert path_free(path, check)
    for seed in range(5):
        s = shortcut(path, m, rng=np.random.default_rng(seed), iterations=50)
        assert path_free(s, check)
        assert path_length(s) <= path_length(path) + 1e-12
        np.testing.assert_array_equal(s[[0, -1]], path[[0, -1]])
        assert len(s) < len(path)
    # determinism
    a = shortcut(path, m, rng=np.random.default_rng(7))
    b = shortcut(path, m, rng=np.random.default_rng(7))
    np.testing.assert_array_equal(a, b)


def test_shortcut_with_custom_3d_checker():
    # a 3D box obstacle [4,6]^3 with a checker given as a callable
    def checker(a, b):
        t = np.linspace(0, 1, 200)[None, :, None]
        pts = a[:, None] + t * (b - a)[:, None]
        inside = np.all((pts > 4) & (pts < 6), axis=-1)
        return ~inside.any(axis=1)

    path = np.array([[0, 0, 0], [5, 0, 0], [10, 0, 0], [10, 5, 5], [10, 10, 10]], float)
    s = shortcut(path, rng=np.random.default_rng(0), checker=checker)
    assert path_free(s, checker) and path_length(s) < path_length(path)
    # the straight diagonal goes through the box, so the shortcut keeps a detour
    assert len(s) > 2
    assert shortcut(path[:2], checker=checker).shape == (2, 3)
    with pytest.raises(ValueError, match="map2d or a checker"):
        shortcut(path)
