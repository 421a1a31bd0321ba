"""Offscreen rendering of an arena with overlays (planned paths, spec regions, labels).

Headless machines render through EGL: ``MUJOCO_GL=egl`` is set (if unset) before MuJoCo is
first imported (``sim.simulator.arena`` does it). Where EGL cannot start, ``RenderError`` says so
and
names the alternative: OSMesa software rendering (``apt install libosmesa6`` and
``MUJOCO_GL=osmesa`` set before Python starts; ``sim.episodes.demo`` retries in a child process with
it when the library is present). Shadows and reflections are switched off: on a software
renderer they cost an order of magnitude per frame.

Overlays are visual-only: extra geoms appended to the renderer's ``MjvScene`` after
``update_scene`` (``mjv_initGeom`` / ``mjv_connector``). They never enter the model, so they
cannot collide and need no recompilation. Frame labels are drawn onto the image.
"""

from __future__ import annotations

import ctypes.util
import os
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from sim.simulator.arena import Arena, mujoco

PATH_RGBA = {
    "planned": (0.1, 0.7, 0.1, 0.9),
    "before": (0.1, 0.7, 0.1, 0.9),
    "after": (0.85, 0.1, 0.1, 0.9),
    "executed": (0.1, 0.3, 0.95, 0.9),
}
REGION_RGBA = (0.95, 0.55, 0.05, 0.35)
_OVERLAY_Z = 0.012  # height (m) of path overlays above the floor in 2D arenas
_MAX_GEOM = 6000


class RenderError(RuntimeError):
    """The offscreen OpenGL context could not start (no EGL, no display, ...)."""


def gl_backend() -> str:
    return os.environ.get("MUJOCO_GL", "").strip().lower() or "glfw"


def osmesa_available() -> bool:
    """True when the OSMesa library (the software fallback) is installed."""
    return ctypes.util.find_library("OSMesa") is not None


def _gl_failure(err: BaseException) -> RenderError:
    backend = gl_backend()
    hint = (
        "OSMesa is installed: start Python with MUJOCO_GL=osmesa (slower, software only)"
        if osmesa_available() else
        "install OSMesa (e.g. `apt install libosmesa6`) and start Python with "
        "MUJOCO_GL=osmesa, or run on a machine whose EGL driver supports headless devices"
    )
    return RenderError(
        f"could not start offscreen rendering with MUJOCO_GL={backend}: "
        f"{type(err).__name__}: {err}. Alternative: {hint}. (MUJOCO_GL must be set before "
        "mujoco is first imported.)"
    )


def check_frame_size(width: int, height: int, arena: Arena | None = None) -> None:
    """Frames must be positive multiples of 16 (the H.264 writer's macro block) and fit the
    model's offscreen buffer."""
    for name, v in (("width", width), ("height", height)):
        if not isinstance(v, (int, np.integer)) or v <= 0 or v % 16:
            raise ValueError(f"frame {name} must be a positive multiple of 16 pixels, got {v!r}")
    if arena is not None:
        ow, oh = arena.model.vis.global_.offwidth, arena.model.vis.global_.offheight
        if width > ow or height > oh:
            raise ValueError(f"frame {width}x{height} exceeds the offscreen buffer {ow}x{oh}; "
                             "raise ArenaConfig.offscreen_size")


def make_renderer(model, width: int, height: int) -> mujoco.Renderer:
    """A ``mujoco.Renderer``, or RenderError with the fallback spelled out."""
    try:
        return mujoco.Renderer(model, height=height, width=width, max_geom=_MAX_GEOM)
    except ValueError:
        raise
    except Exception as e:  # ImportError, RuntimeError, mujoco.FatalError, OSError ...
        raise _gl_failure(e) from e


@dataclass
class Overlay:
    """What to draw on top of the arena: paths ``[(path (N, d), rgba)]``, spec regions,
    and text lines for the top-left corner."""

    paths: Sequence = ()
    regions: Sequence = ()
    labels: Sequence[str] = ()


class ArenaRenderer:
    """Renders an ``Arena`` from its ``top`` (orthographic, whole map) or ``track`` camera.

    Follows recompilations: when ``arena.version`` changes (trigger inserted or removed) the
    underlying ``mujoco.Renderer`` is rebuilt for the new model.
    """

    def __init__(self, arena: Arena, width: int = 640, height: int = 480,
                 camera: str = "top"):
        check_frame_size(width, height, arena)
        self.arena, self.width, self.height, self.camera = arena, width, height, camera
        self._version = -1
        self._renderer = None
        self.option = mujoco.MjvOption()
        self._ensure()

    def _ensure(self) -> mujoco.Renderer:
        if self._renderer is None or self._version != self.arena.version:
            if self._renderer is not None:
                self._renderer.close()
            self._renderer = make_renderer(self.arena.model, self.width, self.height)
            self._version = self.arena.version
        return self._renderer

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # --- overlays ---------------------------------------------------------------------
    def _lift(self, pts) -> np.ndarray:
        p = np.asarray(pts, dtype=np.float64).reshape(-1, self.arena.dim)
        if self.arena.dim == 2:
            return np.concatenate([p, np.full((len(p), 1), _OVERLAY_Z)], axis=1)
        return p

    @staticmethod
    def _next(scene) -> mujoco.MjvGeom | None:
        if scene.ngeom >= scene.maxgeom:
            return None
        g = scene.geoms[scene.ngeom]
        scene.ngeom += 1
        return g

    def _add(self, scene, gtype, size, pos, rgba, mat=None) -> None:
        g = self._next(scene)
        if g is None:
            return
        mujoco.mjv_initGeom(g, gtype, np.asarray(size, np.float64),
                            np.asarray(pos, np.float64),
                            np.eye(3).ravel() if mat is None else mat,
                            np.asarray(rgba, np.float32))
        g.category = mujoco.mjtCatBit.mjCAT_DECOR

    def _polyline(self, scene, pts, rgba, width: float | None = None) -> None:
        """Connected line segments (``mjGEOM_LINE``, ``width`` in pixels: cheap to draw)."""
        p = _simplify(self._lift(pts))
        px = max(2.0, self.width / 200.0) if width is None else width
        for a, b in zip(p[:-1], p[1:], strict=True):
            if np.allclose(a, b):
                continue
            g = self._next(scene)
            if g is None:
                return
            mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3),
                                np.eye(3).ravel(), np.asarray(rgba, np.float32))
            mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_LINE, px, a, b)
            g.category = mujoco.mjtCatBit.mjCAT_DECOR

    def _region(self, scene, reg, rgba) -> None:
        kind = type(reg).__name__.lower()
        z = 0.004
        if kind == "circle":
            self._add(scene, mujoco.mjtGeom.mjGEOM_CYLINDER, [reg.r, z, 0],
                      [reg.cx, reg.cy, z], rgba)
        elif kind == "box":
            self._add(scene, mujoco.mjtGeom.mjGEOM_BOX, [reg.hx, reg.hy, z],
                      [reg.cx, reg.cy, z], rgba)
        elif kind == "sphere":
            self._add(scene, mujoco.mjtGeom.mjGEOM_SPHERE, [reg.r, 0, 0],
                      [reg.cx, reg.cy, reg.cz], rgba)
        elif kind == "box3":
            self._add(scene, mujoco.mjtGeom.mjGEOM_BOX, [reg.hx, reg.hy, reg.hz],
                      [reg.cx, reg.cy, reg.cz], rgba)
        elif kind == "polygon":
            v = np.asarray(reg.vertices)
            self._polyline(scene, np.concatenate([v, v[:1]]), rgba)
        # obstacles (the walls themselves) and unknown kinds: nothing to draw

    # --- rendering --------------------------------------------------------------------
    def render(self, overlay: Overlay | None = None, camera: str | None = None) -> np.ndarray:
        """One RGB ``(height, width, 3)`` uint8 frame of the arena's current state."""
        r = self._ensure()
        try:
            r.update_scene(self.arena.data, camera=camera or self.camera,
                           scene_option=self.option)
        except ValueError as e:
            raise ValueError(f"{e} (the arena's cameras are 'top' and 'track')") from None
        scene = r.scene
        scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = 0
        if overlay is not None:
            for reg in overlay.regions:
                self._region(scene, reg, REGION_RGBA)
            for item in overlay.paths:
                path, rgba = item if isinstance(item, tuple) else (item, PATH_RGBA["planned"])
                if path is not None and len(path) > 1:
                    self._polyline(scene, path, rgba)
        img = r.render()
        if overlay is not None and overlay.labels:
            img = draw_labels(img, overlay.labels)
        return img


def _simplify(p: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    """Drop interior points where a polyline goes straight on (fewer overlay geoms)."""
    if len(p) < 3:
        return p
    d = np.diff(p, axis=0)
    n = np.linalg.norm(d, axis=1, keepdims=True)
    u = np.divide(d, n, out=np.zeros_like(d), where=n > 0)
    keep = np.ones(len(p), dtype=bool)
    keep[1:-1] = (np.abs(u[1:] - u[:-1]).sum(axis=1) > tol) | (n[1:, 0] == 0)
    return p[keep]


def draw_labels(img: np.ndarray, lines: Sequence[str], scale: float = 0.55) -> np.ndarray:
    """Text lines in the top-left corner on a translucent dark band (a copy of ``img``)."""
    out = np.ascontiguousarray(img).copy()
    lh = int(22 * scale / 0.55)
    band_h = lh * len(lines) + 8
    band_w = 12 + max(cv2.getTextSize(t, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)[0][0]
                      for t in lines)
    band_w = min(band_w, out.shape[1])
    sub = out[:band_h, :band_w].astype(np.float32)
    out[:band_h, :band_w] = (sub * 0.45).astype(np.uint8)
    for i, t in enumerate(lines):
        cv2.putText(out, t, (6, lh * (i + 1)), cv2.FONT_HERSHEY_SIMPLEX, scale,
                    (255, 255, 255), 1, cv2.LINE_AA)
    return out


def side_by_side(left: np.ndarray, right: np.ndarray, gap: int = 0) -> np.ndarray:
    """``left | right`` in one frame (same heights); ``gap`` white columns between them."""
    if left.shape[0] != right.shape[0]:
        raise ValueError(f"panels differ in height: {left.shape[0]} vs {right.shape[0]}")
    parts = [left]
    if gap:
        parts.append(np.full((left.shape[0], gap, 3), 255, np.uint8))
    parts.append(right)
    return np.concatenate(parts, axis=1)


def render_frame(arena: Arena, width: int = 640, height: int = 480, camera: str = "top",
                 overlay: Overlay | None = None) -> np.ndarray:
    """One frame from a throwaway renderer (convenient, not fast)."""
    with ArenaRenderer(arena, width, height, camera) as r:
        return r.render(overlay)
