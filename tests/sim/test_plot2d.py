"""Charts for people to look at: lines land inside the axes in their legend's color."""

import numpy as np

from sim.plot2d import PATH_COLORS, line_chart


def test_a_line_chart_draws_each_series_in_its_color():
    img = line_chart({"a": ([0, 100, 200], [0.0, 0.5, 1.0]), "b": ([0, 200], [0.2, 0.2])},
                     "t", "steps", size=(300, 200))
    assert img.shape == (200, 300, 3) and img.dtype == np.uint8
    for col in PATH_COLORS[:2]:
        assert (np.abs(img.astype(int) - col).sum(-1) == 0).sum() > 50
    # a value above the range is drawn at the top edge, not outside the image
    clipped = line_chart({"a": ([0, 1], [5.0, 5.0])}, size=(300, 200))
    rows = np.flatnonzero((np.abs(clipped.astype(int) - PATH_COLORS[0]).sum(-1) == 0).any(1))
    assert rows.min() >= 20
