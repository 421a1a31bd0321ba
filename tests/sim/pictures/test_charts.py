"""Charts: each series in its color inside the axes, off-range values on the edge, and a
PNG with a PDF beside it."""

import numpy as np

from sim.pictures.charts import line_chart, save_chart
from sim.pictures.plot2d import PATH_COLORS


def _pixels_of(img, col):
    return np.abs(img.astype(int) - col).sum(-1) == 0


def test_a_line_chart_draws_each_series_in_its_color():
    img = line_chart({"a": ([0, 100, 200], [0.0, 0.5, 1.0]), "b": ([0, 200], [0.2, 0.2])},
                     "t", "steps", size=(300, 200))
    assert img.shape == (200, 300, 3) and img.dtype == np.uint8
    for col in PATH_COLORS[:2]:
        assert _pixels_of(img, col).sum() > 50
    # a value above the range is drawn at the top of the axes, not outside the image
    clipped = line_chart({"a": ([0, 1], [5.0, 5.0])}, size=(300, 200))
    low = line_chart({"a": ([0, 1], [0.9, 0.9])}, size=(300, 200))
    top = np.flatnonzero(_pixels_of(clipped, PATH_COLORS[0]).any(1))
    under = np.flatnonzero(_pixels_of(low, PATH_COLORS[0]).any(1))
    assert len(top) and 0 < top.min() and top.max() < under.min()


def test_a_saved_chart_is_a_png_with_a_pdf_beside_it(tmp_path):
    png = save_chart(tmp_path / "c" / "curve.png", {"TR": ([1, 2, 3], [0.2, 0.6, 0.9])},
                     "curve", "epoch", ylabel="rate")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert png.with_suffix(".pdf").read_bytes()[:5] == b"%PDF-"
    assert not list(png.parent.glob(".*.tmp"))
