"""Picking problems per map: the first k of each map, in their original order."""

import numpy as np

from planners.data.problems import first_per_map


def test_first_per_map_keeps_the_first_k_of_each_map_in_order():
    mi = np.array([2, 2, 0, 2, 1, 0, 0, 1, 2])
    assert first_per_map(mi, 1).tolist() == [0, 2, 4]
    assert first_per_map(mi, 2).tolist() == [0, 1, 2, 4, 5, 7]
    assert first_per_map(mi, 9).tolist() == list(range(9))
    assert first_per_map(mi, 0).tolist() == []
    assert first_per_map(np.array([], int), 3).tolist() == []
