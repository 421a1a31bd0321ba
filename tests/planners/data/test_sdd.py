"""Converting a copy of the Stanford Drone Dataset (``planners.data.sdd``), on the small SDD-format
tree of ``tests/sdd_copy.py``: synthetic reference images and annotation rows in SDD's
layout, with lost, occluded and generated rows, a biker, a track that leaves the image,
malformed rows and two broken video folders."""

import json

import numpy as np
import pytest
from sdd_copy import CROP, write_video

from planners.data.dataset import DatasetError, PathDataset, load_manifest, read_shard
from planners.worlds.maps import EXTENT, Map2D
from planners.data.sdd import SDDConfig, convert_sdd
from planners.worlds.world import exact_checker

CFG = SDDConfig(crop_px=CROP, paths_per_map=6, maps_per_shard=8)


@pytest.fixture(scope="module")
def converted(sdd_copy, tmp_path_factory):
    out = tmp_path_factory.mktemp("out") / "sdd"
    return out, convert_sdd(sdd_copy, out, CFG, progress=False)


def test_maps_are_crops_in_the_project_frame_with_the_photo_as_image(converted):
    out, man = converted
    assert man["config"]["world"] == "sdd" and man["families"] == ["bookstore", "coupa"]
    assert man["counts"]["maps"] == 36  # 3 readable videos x 12 crops, each with walks
    ds = PathDataset(out, "train")
    it = ds[0]
    assert it["image"].shape == (64, 64, 3) and it["image"].dtype == np.uint8
    assert it["occupancy"].shape == (64, 64)
    # the image is the photo (its green gradient), not the gray occupancy picture
    assert len(np.unique(it["image"][:, :, 1])) > 10
    for m in ds.maps():
        assert 0.05 < m.occupancy.mean() < 0.95  # walkways free, the rest obstacle
        break


def test_every_demonstration_is_a_feasible_path_in_quarter_meter_steps(converted):
    out, _ = converted
    for split in ("train", "test"):
        ds = PathDataset(out, split)
        assert len(ds) > 0
        for k in range(len(ds)):
            it = ds[k]
            p = it["path"].astype(np.float64)
            m = Map2D(it["occupancy"])
            assert exact_checker(m)(p[:-1], p[1:]).all()
            steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
            assert steps.max() <= 0.25 + 1e-4 and np.all(p >= 0) and np.all(p <= EXTENT)
            assert np.linalg.norm(p[-1] - p[0]) >= CFG.min_start_goal_m
            np.testing.assert_allclose(p[0], it["start"], atol=1e-5)


def test_a_walk_along_a_known_pixel_row_lands_at_its_height_in_meters(converted):
    out, _ = converted
    arrays = read_shard(out, load_manifest(out)["shards"][0])
    # map 0 is the top-left crop of bookstore/video0; the first walkway runs along y = 20 px
    assert tuple(arrays["map_source"][0]) == (0, 0, 0)
    offs = arrays["path_offsets"]
    ys = [arrays["path_points"][offs[p]:offs[p + 1], 1].mean()
          for p in np.flatnonzero(arrays["path_map"] == 0)]
    assert min(abs(y - (EXTENT - 20 / CROP * EXTENT)) for y in ys) < 0.3


def test_split_is_19_to_1_by_map(converted):
    out, man = converted
    assert man["split_rule"] == "map_id % 20 == 19 -> test"
    test_ids = {m.meta["map_id"] for m in PathDataset(out, "test").maps()}
    train_ids = {m.meta["map_id"] for m in PathDataset(out, "train").maps()}
    assert test_ids == {19} and 19 not in train_ids and len(train_ids) == 35


def test_bad_input_is_counted_per_file_not_fatal(converted):
    _, man = converted
    rep = {r["video"]: r for r in man["source"]["report"]}
    assert rep["annotations/gates/video0"]["errors"] == ["missing reference.jpg"]
    assert rep["annotations/gates/video1"]["errors"] == ["missing annotations.txt"]
    ok = rep["annotations/bookstore/video0"]
    assert ok["errors"] == [] and ok["malformed"] == 3 and ok["malformed_lines"][:1] == [6]
    assert ok["lost"] > 0 and ok["outside_image"] > 0 and ok["maps"] == 12
    assert ok["track_pieces_by_label"]["Biker"] == 1
    tot = man["source"]["totals"]
    assert tot["video_folders_with_errors"] == 2 and tot["malformed"] == 9
    assert man["source"]["videos"] == 5 and man["source"]["videos_used"] == 3


def test_the_same_copy_converts_to_the_same_bytes(sdd_copy, converted, tmp_path):
    out, man = converted
    again = convert_sdd(sdd_copy, tmp_path / "again", CFG, progress=False)
    assert [s["sha256"] for s in again["shards"]] == [s["sha256"] for s in man["shards"]]
    # rerunning into the same directory redoes it; other settings there are refused
    assert convert_sdd(sdd_copy, tmp_path / "again", CFG, progress=False)["counts"] == \
        man["counts"]
    with pytest.raises(DatasetError, match="other parameters"):
        convert_sdd(sdd_copy, tmp_path / "again", SDDConfig(crop_px=CROP, dilate_cells=3),
                    progress=False)


def test_bad_roots_and_settings_say_what_to_fix(tmp_path):
    with pytest.raises(DatasetError, match="not a directory"):
        convert_sdd(tmp_path / "nowhere", tmp_path / "o1", CFG, progress=False)
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="no SDD video folders"):
        convert_sdd(tmp_path / "empty", tmp_path / "o2", CFG, progress=False)
    broken = tmp_path / "broken"
    write_video(broken, "gates", "video0", 4, broken=("image",))
    with pytest.raises(DatasetError, match="missing reference.jpg"):
        convert_sdd(broken, tmp_path / "o3", CFG, progress=False)
    with pytest.raises(ValueError, match="unknown SDD agent classes"):
        SDDConfig(classes=("Robot",))
    with pytest.raises(ValueError, match="dilate_cells"):
        SDDConfig(dilate_cells=0)
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "x.txt").write_text("mine")
    write_video(tmp_path / "one", "coupa", "video0", 3)
    with pytest.raises(DatasetError, match="not empty"):
        convert_sdd(tmp_path / "one", busy, CFG, progress=False)


def test_both_planners_train_on_it_from_the_cli(converted, tmp_path, capsys):
    from sim.cli.main import main

    out, _ = converted
    ck = tmp_path / "astar"
    assert main(["train", "--planner", "neural-astar", "--data", str(out), "--out", str(ck),
                 "--epochs", "1", "--batch-size", "4", "--limit", "4", "--widths", "4,8",
                 "--val-limit", "2", "--quiet"]) == 0
    assert (ck / "model.safetensors").exists()
    ck = tmp_path / "rrt"
    assert main(["train", "--planner", "neural-rrt", "--data", str(out), "--out", str(ck),
                 "--epochs", "1", "--batch-size", "16", "--latent", "16", "--plan-eval", "2",
                 "--quiet"]) == 0
    capsys.readouterr()
    assert json.loads((ck / "config.json").read_text())["info"]["dataset_config"]["world"] \
        == "sdd"


def test_cli_converts_and_reports_each_folder(sdd_copy, tmp_path, capsys):
    from sim.cli.main import main

    assert main(["dataset", "sdd", "--root", str(sdd_copy), "--out", str(tmp_path / "d"),
                 "--crop-px", str(CROP), "--paths-per-map", "6", "--quiet"]) == 0
    cap = capsys.readouterr()
    summary = json.loads(cap.out)
    assert summary["world"] == "sdd" and summary["maps"] == 36
    assert summary["sdd_totals"]["video_folders_with_errors"] == 2
    assert "missing reference.jpg" in cap.err
    assert main(["dataset", "preview", str(tmp_path / "d"), "--out",
                 str(tmp_path / "p.png")]) == 0
    assert (tmp_path / "p.png").stat().st_size > 1000
