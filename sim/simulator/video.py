"""H.264 mp4 writing through imageio-ffmpeg, atomically.

Frames go to a hidden temporary file beside the target (``.NAME.partial.mp4``); only a
completely written video is renamed to its final name. On any failure (a full disk, a
killed encoder, an exception in the caller's loop) the temporary file is removed, so a
half-written mp4 never sits under the final name.
"""

from __future__ import annotations

import contextlib
import errno
import os
from collections.abc import Iterable
from pathlib import Path

import numpy as np


class VideoError(OSError):
    """The video could not be written; no partial file is left under the final name."""


def check_writable_dir(folder) -> Path:
    """Create ``folder`` if needed and check that files can be written in it."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise VideoError(errno.ENOTDIR, f"output path {folder} exists and is not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise VideoError(e.errno, f"cannot create output folder {folder}: {e.strerror}") from e
    if not folder.is_dir():
        raise VideoError(errno.ENOTDIR, f"output path {folder} exists and is not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise VideoError(errno.EACCES, f"output folder {folder} is not writable")
    return folder


def partial_path(path) -> Path:
    path = Path(path)
    return path.with_name(f".{path.stem}.partial{path.suffix or '.mp4'}")


class VideoWriter:
    """Context manager: ``with VideoWriter(path, fps) as w: w.append(frame)``.

    Frames are ``(H, W, 3)`` uint8 with H and W multiples of 16 (no resizing happens), all
    the same size. The file appears under ``path`` only when the ``with`` block ends without
    an exception and the encoder has finished.
    """

    def __init__(self, path, fps: float = 20.0, quality: int = 7, codec: str = "libx264"):
        self.path = Path(path)
        if self.path.suffix.lower() != ".mp4":
            raise ValueError(f"video path must end in .mp4, got {self.path}")
        if not (np.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be positive, got {fps!r}")
        check_writable_dir(self.path.parent)
        self.fps, self.quality, self.codec = float(fps), int(quality), codec
        self.tmp = partial_path(self.path)
        self._writer = None
        self._shape = None
        self.frames = 0

    def __enter__(self) -> VideoWriter:
        import imageio.v2 as imageio

        with contextlib.suppress(FileNotFoundError):
            self.tmp.unlink()
        try:
            self._writer = imageio.get_writer(
                str(self.tmp), format="FFMPEG", mode="I", fps=self.fps, codec=self.codec,
                quality=self.quality, pixelformat="yuv420p", macro_block_size=16,
                ffmpeg_log_level="error",
            )
        except Exception as e:
            self._discard()
            raise VideoError(errno.EIO, f"cannot start the video encoder for {self.path}: "
                                        f"{e}") from e
        return self

    def append(self, frame: np.ndarray) -> None:
        f = np.asarray(frame)
        if f.ndim != 3 or f.shape[2] != 3 or f.dtype != np.uint8:
            raise ValueError(f"frames must be (H, W, 3) uint8, got {f.dtype} {f.shape}")
        if f.shape[0] % 16 or f.shape[1] % 16:
            raise ValueError(f"frame size {f.shape[1]}x{f.shape[0]} is not a multiple of 16")
        if self._shape is None:
            self._shape = f.shape
        elif f.shape != self._shape:
            raise ValueError(f"frame {self.frames} is {f.shape}, earlier frames {self._shape}")
        try:
            self._writer.append_data(f)
        except Exception as e:
            raise VideoError(getattr(e, "errno", None) or errno.EIO,
                             f"writing frame {self.frames} of {self.path} failed (disk full?): "
                             f"{e}") from e
        self.frames += 1

    def _discard(self) -> None:
        if self._writer is not None:
            with contextlib.suppress(Exception):
                self._writer.close()
            self._writer = None
        with contextlib.suppress(FileNotFoundError):
            self.tmp.unlink()

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self._discard()
            return
        if self.frames == 0:
            self._discard()
            raise VideoError(errno.ENODATA, f"no frames were written to {self.path}")
        try:
            self._writer.close()
            self._writer = None
            os.replace(self.tmp, self.path)
        except Exception as e:
            self._discard()
            raise VideoError(getattr(e, "errno", None) or errno.EIO,
                             f"finishing {self.path} failed (disk full?): {e}") from e


def write_video(path, frames: Iterable[np.ndarray], fps: float = 20.0, **kw) -> Path:
    """Write an iterable of frames to ``path`` atomically; returns the path."""
    with VideoWriter(path, fps, **kw) as w:
        for f in frames:
            w.append(f)
    return Path(path)
