"""The planner contract: a problem that cannot be solved fails with ``info["reason"]``; input
that is not a planning problem at all (a point off the map, NaN) raises ``MapError``."""

import numpy as np
import pytest

from planners.base import check_problem
from planners.exact.grid import ClassicalAStar
from planners.worlds.maps import Map2D, MapError


def test_a_start_in_an_obstacle_fails_and_says_why():
    occ = np.zeros((64, 64), bool)
    occ[10:14, 10:14] = True
    m = Map2D.from_occupancy(occ)
    res = ClassicalAStar().plan(m, m.to_world(12, 12)[0], [1.0, 1.0])
    assert not res.success and res.path.shape == (0, 2)
    assert "start" in res.info["reason"] and "inside an obstacle" in res.info["reason"]


@pytest.mark.parametrize("start, match", [
    ([-0.5, 1.0], r"start \[-0.5, 1.0\] lies outside the map \[0, 10.0\]\^2 m"),
    ([np.nan, 1.0], "start must be a finite"),
])
def test_a_point_off_the_map_or_nan_raises(start, match):
    m = Map2D.from_occupancy(np.zeros((64, 64), bool))
    with pytest.raises(MapError if "outside" in match else ValueError, match=match):
        ClassicalAStar().plan(m, start, [1.0, 1.0])
    with pytest.raises(ValueError, match=match):
        check_problem(m, start, [1.0, 1.0], radius=0.12)
