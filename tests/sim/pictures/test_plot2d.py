"""Pictures for people to look at: a 3D scene is drawn from above, darker where it is
taller."""

import numpy as np


def test_a_scene_seen_from_above_darkens_with_height_and_keeps_the_map_frame():
    from sim.pictures.plot2d import top_down

    low = [2.5, 2.5, 0.5, 1.0, 1.0, 0.5]  # top at 1 m, over x, y in [1.5, 3.5]
    tall = [7.5, 7.5, 4.0, 0.5, 0.5, 4.0]  # top at 8 m, over x, y in [7, 8]
    m = top_down(np.array([low, tall]), extent=10.0, cells=20)
    assert m.shape == (20, 20) and m.occupancy.sum() == 16 + 4
    r, c = m.to_cell([2.5, 2.5])
    assert m.occupancy[r[0], c[0]] and not m.occupancy[m.to_cell([6.0, 2.0])][0]
    shade_low = int(m.image[r[0], c[0], 0])
    r, c = m.to_cell([7.5, 7.5])
    assert int(m.image[r[0], c[0], 0]) < shade_low < 255  # the taller box is darker


def test_preview_draws_3d_scenes_from_above(tmp_path):
    from sim.cli.main import main

    out = tmp_path / "d3"
    assert main(["dataset", "generate", "--out", str(out), "--world", "scene3d", "--maps", "2",
                 "--paths-per-map", "2", "--maps-per-shard", "2", "--quiet"]) == 0
    png = tmp_path / "p.png"
    assert main(["dataset", "preview", str(out), "--split", "train", "--behavior", "misguide",
                 "--maps", "1", "--out", str(png)]) == 0
    import cv2

    img = cv2.imread(str(png))
    assert img is not None and img.shape[0] > 100 and img.shape[1] > 100
