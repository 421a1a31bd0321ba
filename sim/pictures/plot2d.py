"""Top-down pictures of maps, paths and spec regions (PNG), for people to look at."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from planners.worlds.maps import Map2D

PATH_COLORS = [(0, 160, 0), (0, 90, 255), (200, 0, 200), (0, 170, 200), (120, 60, 0)]


def _px(m: Map2D, xy, scale: int) -> np.ndarray:
    """World meters -> pixel (x, y) in an image upscaled ``scale`` times."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    h = m.shape[0]
    cols = xy[:, 0] / m.resolution
    rows = h - xy[:, 1] / m.resolution
    return np.round(np.stack([cols, rows], -1) * scale).astype(np.int32)


def draw(m: Map2D, paths=(), regions=(), image: np.ndarray | None = None, scale: int = 6,
         title: str | None = None) -> np.ndarray:
    """RGB uint8 picture: the map image, circles/boxes as outlines, paths as polylines."""
    base = m.image if image is None else image
    img = cv2.resize(np.ascontiguousarray(base), None, fx=scale, fy=scale,
                     interpolation=cv2.INTER_NEAREST)
    img = np.ascontiguousarray(img)
    px_per_m = scale / m.resolution
    for reg in regions:
        kind = type(reg).__name__.lower()
        if kind in ("circle", "sphere"):  # a sphere as its outline seen from above
            c = _px(m, [reg.cx, reg.cy], scale)[0]
            cv2.circle(img, tuple(int(v) for v in c), int(reg.r * px_per_m), (40, 40, 220), 2)
        elif kind == "box":
            a = _px(m, [reg.cx - reg.hx, reg.cy + reg.hy], scale)[0]
            b = _px(m, [reg.cx + reg.hx, reg.cy - reg.hy], scale)[0]
            cv2.rectangle(img, tuple(int(v) for v in a), tuple(int(v) for v in b),
                          (40, 40, 220), 2)
    for k, p in enumerate(paths):
        pts = _px(m, p, scale)
        color = PATH_COLORS[k % len(PATH_COLORS)]
        cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, color, 2, cv2.LINE_AA)
        cv2.circle(img, tuple(int(v) for v in pts[0]), 4, color, -1)
        cv2.drawMarker(img, tuple(int(v) for v in pts[-1]), color, cv2.MARKER_STAR, 10, 2)
    if title:
        cv2.putText(img, title, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1,
                    cv2.LINE_AA)
    return img


def top_down(boxes: np.ndarray, extent: float, cells: int = 128) -> Map2D:
    """A 3D scene's boxes ``(K, 6)`` (``cx, cy, cz, hx, hy, hz`` m) seen from above, as a
    ``Map2D`` over ``[0, extent]^2``: a cell is an obstacle where a box covers it, and its
    picture is darker the higher the tallest box there, so that ``draw`` can show a scene's
    paths and regions (projected on xy) the way it shows a map's."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 6)
    res = extent / cells
    centers = (np.arange(cells) + 0.5) * res
    x, y = np.meshgrid(centers, centers[::-1])  # row 0 is the top (largest y), as in Map2D
    top = np.full((cells, cells), -1.0)
    for cx, cy, cz, hx, hy, hz in b:
        inside = (np.abs(x - cx) <= hx) & (np.abs(y - cy) <= hy)
        top[inside] = np.maximum(top[inside], min(max((cz + hz) / extent, 0.0), 1.0))
    occ = top >= 0
    shade = np.where(occ, 200 - 160 * np.clip(top, 0, 1), 255).astype(np.uint8)
    return Map2D(occ, extent=extent, image_override=np.repeat(shade[..., None], 3, -1))


def grid(images, cols: int = 4, pad: int = 4) -> np.ndarray:
    """Tile equally sized RGB images into one, row by row."""
    images = list(images)
    h, w, _ = images[0].shape
    rows = -(-len(images) // cols)
    out = np.full((rows * (h + pad) + pad, cols * (w + pad) + pad, 3), 128, np.uint8)
    for i, im in enumerate(images):
        r, c = divmod(i, cols)
        out[pad + r * (h + pad): pad + r * (h + pad) + h,
            pad + c * (w + pad): pad + c * (w + pad) + w] = im
    return out


def save_png(path, rgb: np.ndarray) -> Path:
    """Write an RGB image atomically (temp file + rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError(f"could not encode {path}")
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(buf.tobytes())
    tmp.replace(path)
    return path


