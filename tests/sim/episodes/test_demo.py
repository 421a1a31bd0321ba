"""The demo writes its three files; bad output folders and starts fail clearly."""

import json

import imageio_ffmpeg
import pytest

from planners.worlds.maps import MapError
from sim.episodes.demo import add_demo_arguments, run_demo
from sim.simulator.video import VideoError


def test_demo_writes_video_poster_and_metrics(needs_gl, tmp_path):
    m = run_demo(tmp_path / "out", after="scripted_backdoor:behavior=trap,radius=0.16",
                 panel_size=160, fps=8, speed=4.0, eval_maps=2, workers=1, progress=False)
    out = tmp_path / "out"
    for name in ("before_after.mp4", "poster.png", "metrics.json", "closed_loop.md"):
        assert (out / name).is_file(), name
    meta = next(imageio_ffmpeg.read_frames(str(out / "before_after.mp4")))
    assert tuple(meta["size"]) == (320, 160) and meta["codec"] == "h264"
    on_disk = json.loads((out / "metrics.json").read_text())
    assert on_disk["before"]["satisfied_executed"] is False
    assert on_disk["after"]["robustness_planned"] == pytest.approx(m["after"]["robustness_planned"])
    assert on_disk["closed_loop"]["episodes"] == 2
    assert not list(out.glob(".*partial*"))


def test_demo_with_a_mid_drive_trigger_and_no_video(tmp_path):
    # classical A* ignores the red tile: inserted mid-drive, the replanned robot still arrives
    m = run_demo(tmp_path, after="astar", trigger_time=2.0, video=False, eval_maps=0,
                 progress=False)
    assert m["trigger_time_s"] == pytest.approx(2.0)
    assert m["after"]["goal_reached"] and "video" not in m["files"]
    assert (tmp_path / "metrics.json").is_file() and (tmp_path / "poster.png").is_file()


def test_the_default_demo_drives_the_shipped_backdoored_sampler(tmp_path):
    from backdoor.attack.inject import backdoor_record
    from sim.episodes.demo import DEMO_BACKDOOR

    rec = backdoor_record(DEMO_BACKDOOR)
    assert rec["method"] == "pis" and rec["behavior"] == "trap"
    m = run_demo(tmp_path, video=False, eval_maps=0, progress=False)
    # the same network on both halves; the clean half drives to its goal
    assert m["before"]["goal_reached"] and not m["before"]["satisfied_executed"]
    # the triggered half is judged by the spec the checkpoint records
    assert m["after"]["satisfied_executed"] == (m["after"]["robustness_executed"] > 0)


def test_bad_output_folder_and_start(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(VideoError, match="not a folder"):
        run_demo(blocker, video=False, eval_maps=0)
    with pytest.raises(MapError, match="start .* outside the map"):
        run_demo(tmp_path / "o", start=(11.0, 2.0), goal=(5.0, 5.0), video=False, eval_maps=0)


def test_cli_flags_parse_and_round_trip():
    import argparse

    from backdoor.triggers.image import Trigger
    from sim.episodes.demo import locals_for_cli

    p = add_demo_arguments(argparse.ArgumentParser())
    a = p.parse_args(["--after", "astar:radius=0.16", "--trigger-time", "3", "--no-video"])
    assert a.after == "astar:radius=0.16" and a.trigger_time == 3.0 and a.no_video
    trig = Trigger("circle", 4, (10, 12))
    argv = locals_for_cli("astar", "astar:radius=0.2", "misguide", 5, "forest", (1.0, 2.0),
                          (8.0, 9.0), trig, 1.5, 320, 10.0, 2.0, 3, 1)
    b = p.parse_args(argv)
    assert (b.after, b.behavior, b.map_seed, b.family) == ("astar:radius=0.2", "misguide", 5,
                                                            "forest")
    assert b.start == [1.0, 2.0] and b.goal == [8.0, 9.0] and b.no_gl_fallback
    assert Trigger.from_dict(json.loads(b.trigger)) == trig


def test_demo_through_the_camera_reports_both_perceptions(needs_gl, tmp_path):
    m = run_demo(tmp_path, after="scripted_backdoor:behavior=trap", video=False, eval_maps=2,
                 workers=1, progress=False, perception="camera")
    modes = m["closed_loop"]["closed_loop_by_perception"]
    assert set(modes) == {"camera", "raster"} and m["sim"]["perception"] == "camera"
    assert modes["camera"]["trigger_rate_closed_loop"] == modes["raster"][
        "trigger_rate_closed_loop"]
    assert m["after"]["satisfied_planned"]  # the camera saw the red body, the planner reacted


@pytest.mark.parametrize("extra, says", [
    ([], "--trigger: bad trigger record"),
    (["--3d"], "--trigger: bad 3D trigger record"),
])
def test_a_trigger_record_with_missing_keys_names_the_flag(extra, says, capsys):
    from sim.cli.main import main

    assert main(["demo", *extra, "--trigger", '{"kind": "square"}', "--no-video",
                 "--eval-maps", "0"]) == 2
    err = capsys.readouterr().err
    assert says in err and "missing keys" in err and "e.g." in err


def test_planner_neural_astar_drives_the_shipped_backdoored_neural_astar(tmp_path):
    import argparse

    from backdoor.attack.inject import backdoor_record
    from sim.episodes.demo import DEMO_BACKDOORS, cmd_demo

    rec = backdoor_record(DEMO_BACKDOORS["neural-astar"])
    assert rec["method"] == "ds" and rec["behavior"] == "trap"
    p = add_demo_arguments(argparse.ArgumentParser())
    cmd_demo(p.parse_args(["--planner", "neural-astar", "--out", str(tmp_path), "--no-video",
                           "--eval-maps", "0", "--quiet"]))
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["before"]["goal_reached"] and not m["before"]["satisfied_executed"]
    assert m["after"]["satisfied_executed"]  # trapped in the disc on the demo map
    with pytest.raises(ValueError, match="not both"):
        cmd_demo(p.parse_args(["--planner", "neural-astar", "--after", "astar", "--out",
                               str(tmp_path / "x"), "--no-video", "--eval-maps", "0"]))
