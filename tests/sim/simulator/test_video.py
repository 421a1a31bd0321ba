"""Atomic mp4 writing: the final name only ever holds a complete video."""

import errno

import imageio_ffmpeg
import numpy as np
import pytest

from sim.simulator.video import VideoError, VideoWriter, partial_path, write_video


def frames(n=12, h=48, w=64):
    for i in range(n):
        f = np.zeros((h, w, 3), np.uint8)
        f[:, : (i * 5) % w] = 200
        yield f


def test_video_is_h264_with_all_frames(tmp_path):
    out = write_video(tmp_path / "clip.mp4", frames(), fps=10)
    assert out.exists() and not partial_path(out).exists()
    n, _ = imageio_ffmpeg.count_frames_and_secs(str(out))
    assert n == 12
    meta = next(imageio_ffmpeg.read_frames(str(out)))
    assert meta["codec"] == "h264" and tuple(meta["size"]) == (64, 48)


def test_failure_mid_video_leaves_no_file(tmp_path, monkeypatch):
    """Simulate a disk that fills after a few frames: nothing under the final name."""
    out = tmp_path / "clip.mp4"
    import imageio.v2 as imageio

    real = imageio.get_writer

    def filling_writer(*a, **kw):
        w = real(*a, **kw)
        calls = {"n": 0}
        orig = w.append_data

        def append(frame):
            calls["n"] += 1
            if calls["n"] > 3:
                raise OSError(errno.ENOSPC, "No space left on device")
            return orig(frame)

        w.append_data = append
        return w

    monkeypatch.setattr(imageio, "get_writer", filling_writer)
    with pytest.raises(VideoError, match="disk full"):
        write_video(out, frames(), fps=10)
    assert not out.exists() and not partial_path(out).exists()
    assert list(tmp_path.iterdir()) == []


def test_exception_in_the_callers_loop_leaves_no_file(tmp_path):
    out = tmp_path / "clip.mp4"
    with pytest.raises(RuntimeError):
        with VideoWriter(out, 10) as w:
            w.append(next(frames()))
            raise RuntimeError("render failed")
    assert list(tmp_path.iterdir()) == []


def test_an_old_video_survives_a_failed_rewrite(tmp_path):
    out = write_video(tmp_path / "clip.mp4", frames(), fps=10)
    size = out.stat().st_size
    with pytest.raises(ValueError, match="multiple of 16"):
        write_video(out, [np.zeros((50, 64, 3), np.uint8)], fps=10)
    assert out.stat().st_size == size and not partial_path(out).exists()


def test_unwritable_output_folder_is_a_clear_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(VideoError, match="cannot create output folder|not a folder"):
        VideoWriter(blocker / "sub" / "clip.mp4")
    with pytest.raises(VideoError, match="not a folder"):
        VideoWriter(blocker / "clip.mp4")


def test_bad_frames_and_names(tmp_path):
    with pytest.raises(ValueError, match=".mp4"):
        VideoWriter(tmp_path / "clip.avi")
    with pytest.raises(VideoError, match="no frames"):
        write_video(tmp_path / "empty.mp4", [], fps=10)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.skipif(hasattr(__import__("os"), "geteuid") and __import__("os").geteuid() == 0,
                    reason="root may write into read-only folders")
def test_read_only_folder_is_a_clear_error(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(VideoError, match="not writable"):
            VideoWriter(ro / "clip.mp4")
    finally:
        ro.chmod(0o700)
