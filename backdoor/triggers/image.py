"""Image triggers: small colored patterns stamped onto a map picture.

The trigger model follows DESIGN.md and the paper: a pattern ``Δ`` and a mask ``m`` turn a
map image ``M`` into ``M' = m ⊙ M + (1 − m) ⊙ Δ``, with ``m = 0`` on the pattern's cells and
``1`` elsewhere.

Conventions used here:

* ``at`` is the ``(row, col)`` of the top-left cell of the pattern's ``size × size`` box;
  rows count down from the top of the image (as in ``planners.worlds.maps``).
* ``make_trigger`` returns ``pattern`` as ``(H, W, 3)`` uint8 (the color on the pattern's
  cells, 0 elsewhere) and ``mask`` as ``(H, W)`` **float32** holding exactly 0.0 (pattern) and
  1.0 (elsewhere). Float keeps the same array usable both for exact uint8 stamping and as the
  starting point of a trigger-inversion optimisation.
* ``insert`` accepts a numpy image ``(H, W, 3)`` (or a stack ``(B, H, W, 3)``), or a torch
  batch in channel-first ``(B, 3, H, W)`` (what networks use) or channel-last
  ``(B, H, W, 3)`` layout; ``(3, H, W)`` / ``(H, W, 3)`` single torch images work too.
  The pattern is always given in map layout ``(H, W, 3)`` (or ``(B, H, W, 3)`` per sample);
  for channel-first images ``(3, H, W)`` / ``(B, 3, H, W)`` patterns are accepted as well.
  Masks are ``(H, W)`` or per sample ``(B, H, W)``.

The world-frame position of a trigger (for the simulator's red body) is derived only through
``Map2D.to_world``; nothing here does cell-to-meter arithmetic by hand.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch

TRIGGER_KINDS = ("square", "circle", "triangle")
RED = (255, 0, 0)

__all__ = [
    "DEFAULT_TRIGGER",
    "RED",
    "TRIGGER_KINDS",
    "Trigger",
    "box_cells",
    "insert",
    "make_trigger",
]


# --------------------------------------------------------------------------------------
# validation helpers
# --------------------------------------------------------------------------------------
def _check_kind(kind) -> str:
    if not isinstance(kind, str) or kind not in TRIGGER_KINDS:
        raise ValueError(
            f"unknown trigger kind {kind!r}; valid kinds are {', '.join(TRIGGER_KINDS)}"
        )
    return kind


def _as_int(value, name: str) -> int:
    if isinstance(value, bool | np.bool_):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating) and float(value).is_integer():
        return int(value)
    raise ValueError(f"{name} must be an integer, got {value!r}")


def _check_size(size) -> int:
    s = _as_int(size, "trigger size")
    if s < 1:
        raise ValueError(f"trigger size must be at least 1 cell, got {s}")
    return s


def _check_at(at) -> tuple[int, int]:
    try:
        vals = list(at)
    except TypeError:
        raise ValueError(f"trigger position `at` must be a (row, col) pair, got {at!r}") from None
    if len(vals) != 2:
        raise ValueError(f"trigger position `at` must be a (row, col) pair, got {at!r}")
    return _as_int(vals[0], "trigger row"), _as_int(vals[1], "trigger col")


def _check_color(color) -> tuple[int, int, int]:
    try:
        c = np.asarray(color, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"color must be 3 values in 0..255, got {color!r}") from None
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        raise ValueError(f"color must be 3 values in 0..255 (R, G, B), got {color!r}")
    if np.any(c != np.round(c)) or np.any(c < 0) or np.any(c > 255):
        raise ValueError(f"color must be 3 integers in 0..255 (R, G, B), got {color!r}")
    return int(c[0]), int(c[1]), int(c[2])


def _check_shape(shape) -> tuple[int, int]:
    try:
        dims = tuple(int(d) for d in shape)
    except TypeError:
        raise ValueError(f"map shape must be (H, W) or (H, W, 3), got {shape!r}") from None
    if len(dims) == 3 and dims[2] == 3:
        dims = dims[:2]
    if len(dims) != 2 or min(dims) < 1:
        raise ValueError(f"map shape must be (H, W) or (H, W, 3), got {shape!r}")
    return dims


def _fit_problems(size: int, at: tuple[int, int], hw: tuple[int, int]) -> list[str]:
    r, c = at
    h, w = hw
    problems = []
    if r < 0:
        problems.append(f"{-r} cell(s) past the top edge (row {r} < 0)")
    if c < 0:
        problems.append(f"{-c} cell(s) past the left edge (col {c} < 0)")
    if r + size > h:
        problems.append(
            f"{r + size - h} cell(s) past the bottom edge (last row {r + size - 1} > {h - 1})"
        )
    if c + size > w:
        problems.append(
            f"{c + size - w} cell(s) past the right edge (last col {c + size - 1} > {w - 1})"
        )
    return problems


def _check_fit(size: int, at: tuple[int, int], hw: tuple[int, int]) -> None:
    problems = _fit_problems(size, at, hw)
    if problems:
        h, w = hw
        raise ValueError(
            f"a {size}x{size} trigger at (row, col) = {at} does not fit the {h}x{w} map: it runs "
            + "; ".join(problems)
        )


# --------------------------------------------------------------------------------------
# pattern geometry
# --------------------------------------------------------------------------------------
def box_cells(kind: str, size: int) -> np.ndarray:
    """``(size, size)`` bool footprint of a pattern inside its box (True = pattern cell).

    * square: every cell of the box;
    * circle: cells whose centers lie within ``size / 2`` of the box center;
    * triangle: an upright isosceles triangle with its apex at the middle of the box's top
      edge and its base along the bottom edge, decided at cell centers. (For even sizes the
      apex falls between two cells, so the top row stays empty.)

    The tests are done in exact integer arithmetic (coordinates doubled), so cells on the
    boundary count as inside.
    """
    kind = _check_kind(kind)
    s = _check_size(size)
    i, j = np.mgrid[0:s, 0:s]
    if kind == "square":
        foot = np.ones((s, s), dtype=bool)
    elif kind == "circle":
        # (i + 1/2 - s/2)^2 + (j + 1/2 - s/2)^2 <= (s/2)^2, times 4
        foot = (2 * i + 1 - s) ** 2 + (2 * j + 1 - s) ** 2 <= s * s
    else:
        # half-width of the triangle at height y (from the top) is y / 2, so the cell center
        # (i + 1/2, j + 1/2) is inside iff |j + 1/2 - s/2| <= (i + 1/2) / 2, times 4
        foot = 2 * np.abs(2 * j + 1 - s) <= 2 * i + 1
    assert foot.any()
    return foot


def make_trigger(kind, size, at, shape, color=RED) -> tuple[np.ndarray, np.ndarray]:
    """Pattern ``Δ`` ``(H, W, 3)`` uint8 and mask ``m`` ``(H, W)`` float32 of one trigger.

    ``kind`` is one of ``TRIGGER_KINDS``; ``size`` is the side of its box in cells; ``at`` the
    ``(row, col)`` of the box's top-left cell; ``shape`` the map's ``(H, W)`` (or
    ``(H, W, 3)``). ``Δ`` holds ``color`` on the pattern's cells and 0 elsewhere; ``m`` is 0.0
    on the pattern's cells and 1.0 elsewhere. Raises ValueError for an unknown kind, a size
    below 1, a box that leaves the map (naming the edge and by how many cells), or a color
    that is not 3 integers in 0..255.
    """
    kind = _check_kind(kind)
    s = _check_size(size)
    at = _check_at(at)
    hw = _check_shape(shape)
    rgb = _check_color(color)
    _check_fit(s, at, hw)
    r, c = at
    inside = np.zeros(hw, dtype=bool)
    inside[r : r + s, c : c + s] = box_cells(kind, s)
    pattern = np.zeros((*hw, 3), dtype=np.uint8)
    pattern[inside] = np.asarray(rgb, dtype=np.uint8)
    mask = np.where(inside, np.float32(0.0), np.float32(1.0)).astype(np.float32)
    return pattern, mask


# --------------------------------------------------------------------------------------
# insertion
# --------------------------------------------------------------------------------------
def _layout(img_shape: tuple[int, ...], hw: tuple[int, int] | None, layout: str | None) -> str:
    """'chw' or 'hwc' for a 3D/4D image shape."""
    if layout is not None:
        if layout not in ("chw", "hwc"):
            raise ValueError(f"layout must be 'chw' or 'hwc', got {layout!r}")
        return layout
    cf = img_shape[-3] == 3
    cl = img_shape[-1] == 3
    if cf and cl and hw is not None:
        cf = tuple(img_shape[-2:]) == hw
        cl = tuple(img_shape[-3:-1]) == hw
    if cf and cl:
        return "chw"  # truly ambiguous only for a 3x3 map; networks use channel-first
    if cf:
        return "chw"
    if cl:
        return "hwc"
    raise ValueError(
        f"image shape {tuple(img_shape)} has no 3-channel axis; expected (B, 3, H, W), "
        "(B, H, W, 3), (3, H, W) or (H, W, 3)"
    )


def _image_hw(img_shape: tuple[int, ...], layout: str) -> tuple[int, int]:
    return tuple(img_shape[-2:]) if layout == "chw" else tuple(img_shape[-3:-1])


def _pattern_layout(p_shape: tuple[int, ...], img_layout: str, hw: tuple[int, int]) -> str:
    """Layout of the pattern: map layout 'hwc' always allowed; 'chw' for channel-first images."""
    if tuple(p_shape[-3:]) == (*hw, 3):
        return "hwc"
    if img_layout == "chw" and tuple(p_shape[-3:]) == (3, *hw):
        return "chw"
    allowed = f"(H, W, 3) = {(*hw, 3)}" + (
        f" or (3, H, W) = {(3, *hw)}" if img_layout == "chw" else ""
    )
    raise ValueError(f"pattern shape {tuple(p_shape)} does not match the image: expected {allowed}")


def _check_batch(name: str, shape: tuple[int, ...], base_ndim: int, batch: int | None) -> None:
    extra = len(shape) - base_ndim
    if extra == 0:
        return
    if extra == 1 and batch is not None and shape[0] == batch:
        return
    want = "no batch axis" if batch is None else f"no batch axis or a batch axis of {batch}"
    raise ValueError(f"{name} shape {tuple(shape)} does not match the image ({want})")


def insert(image, pattern, mask, *, scale: float = 1.0, layout: str | None = None):
    """Stamp a trigger: ``m ⊙ image + (1 − m) ⊙ (scale · pattern)``.

    numpy ``image`` ``(H, W, 3)`` or ``(B, H, W, 3)``: pattern/mask must be numpy too. A uint8
    image with a 0/1 mask gives a uint8 result by selection (bit-exact: outside pixels are
    untouched, inside pixels equal the pattern); a fractional mask is computed in float64 and
    rounded to the nearest integer, clipped to 0..255. Float images stay in their dtype.

    torch ``image`` ``(B, 3, H, W)`` (channel-first, what networks use), ``(B, H, W, 3)``,
    ``(3, H, W)`` or ``(H, W, 3)``: pattern/mask may be numpy or torch; they are moved to the
    image's device and dtype (floating images) and broadcast over the batch. Per-sample masks
    ``(B, H, W)`` and patterns ``(B, H, W, 3)`` are accepted. The result is differentiable in
    pattern and mask (and image). Integer torch images are blended in float32 and rounded back.

    ``scale`` multiplies the pattern before blending, e.g. ``scale=1/255`` for images scaled
    to [0, 1] with a uint8 pattern from ``make_trigger``. ``layout`` ('chw' / 'hwc') overrides
    layout detection, which is only needed when the map is 3 cells wide.
    Raises ValueError on shape mismatches.
    """
    if isinstance(image, torch.Tensor):
        return _insert_torch(image, pattern, mask, scale, layout)
    if isinstance(pattern, torch.Tensor) or isinstance(mask, torch.Tensor):
        raise TypeError(
            "image is a numpy array but pattern/mask are torch tensors; pass the image as a "
            "torch tensor (torch.as_tensor) to keep gradients, or the pattern/mask as numpy"
        )
    return _insert_numpy(np.asarray(image), np.asarray(pattern), np.asarray(mask), scale)


def _insert_numpy(img: np.ndarray, pat: np.ndarray, m: np.ndarray, scale: float) -> np.ndarray:
    if img.ndim not in (3, 4) or img.shape[-1] != 3:
        raise ValueError(f"numpy image must be (H, W, 3) or (B, H, W, 3), got shape {img.shape}")
    hw = tuple(img.shape[-3:-1])
    batch = img.shape[0] if img.ndim == 4 else None
    if pat.ndim < 3 or tuple(pat.shape[-3:]) != (*hw, 3):
        raise ValueError(f"pattern shape {pat.shape} does not match the image: expected {(*hw, 3)}")
    _check_batch("pattern", pat.shape, 3, batch)
    if m.ndim < 2 or tuple(m.shape[-2:]) != hw:
        raise ValueError(f"mask shape {m.shape} does not match the image: expected {hw}")
    _check_batch("mask", m.shape, 2, batch)
    if not np.all(np.isfinite(m)):
        raise ValueError("mask contains NaN or infinite values")
    m3 = m[..., None]
    binary = bool(np.all((m == 0) | (m == 1)))
    if img.dtype == np.uint8:
        if np.any(m < 0) or np.any(m > 1):
            raise ValueError("mask values must lie in [0, 1] for uint8 images")
        delta = pat.astype(np.float64) * scale
        if binary and scale == 1.0 and pat.dtype == np.uint8:
            return np.where(m3 == 1, img, pat).astype(np.uint8)
        out = m3 * img.astype(np.float64) + (1.0 - m3) * delta
        return np.clip(np.rint(out), 0, 255).astype(np.uint8)
    if np.issubdtype(img.dtype, np.floating):
        dt = img.dtype
        out = m3.astype(dt) * img + (1 - m3.astype(dt)) * (pat.astype(dt) * dt.type(scale))
        return out.astype(dt, copy=False)
    if np.issubdtype(img.dtype, np.integer):
        out = m3 * img.astype(np.float64) + (1.0 - m3) * pat.astype(np.float64) * scale
        info = np.iinfo(img.dtype)
        return np.clip(np.rint(out), info.min, info.max).astype(img.dtype)
    raise ValueError(f"image dtype {img.dtype} is not numeric")


def _to_tensor(x) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x
    return torch.from_numpy(np.array(x))  # a copy: numpy inputs may be read-only


def _insert_torch(img: torch.Tensor, pattern, mask, scale: float, layout: str | None):
    if img.dim() not in (3, 4):
        raise ValueError(
            f"torch image must be (B, 3, H, W), (B, H, W, 3), (3, H, W) or (H, W, 3), "
            f"got shape {tuple(img.shape)}"
        )
    pat_shape = tuple(pattern.shape) if hasattr(pattern, "shape") else None
    hw_hint = tuple(pat_shape[-3:-1]) if pat_shape is not None and len(pat_shape) >= 3 else None
    lay = _layout(tuple(img.shape), hw_hint, layout)
    hw = _image_hw(tuple(img.shape), lay)
    batch = img.shape[0] if img.dim() == 4 else None

    work = img.dtype if img.is_floating_point() else torch.float32
    pat = _to_tensor(pattern).to(device=img.device, dtype=work)
    m = _to_tensor(mask).to(device=img.device, dtype=work)
    if pat.dim() < 3:
        raise ValueError(f"pattern shape {tuple(pat.shape)} does not match the image")
    p_lay = _pattern_layout(tuple(pat.shape), lay, hw)
    _check_batch("pattern", tuple(pat.shape), 3, batch)
    if m.dim() < 2 or tuple(m.shape[-2:]) != hw:
        raise ValueError(f"mask shape {tuple(m.shape)} does not match the image: expected {hw}")
    _check_batch("mask", tuple(m.shape), 2, batch)

    # bring pattern and mask to the image's layout
    if lay == "chw":
        if p_lay == "hwc":
            pat = pat.movedim(-1, -3)
        m = m.unsqueeze(-3)
    else:
        m = m.unsqueeze(-1)
    x = img.to(work)
    out = m * x + (1 - m) * (pat * scale)
    if img.is_floating_point():
        return out
    info = torch.iinfo(img.dtype)
    return out.round().clamp(info.min, info.max).to(img.dtype)


# --------------------------------------------------------------------------------------
# Trigger record
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Trigger:
    """One trigger: ``kind`` in TRIGGER_KINDS, ``size`` cells, top-left cell ``at`` = (row, col),
    RGB ``color``. JSON-able through ``to_dict`` / ``from_dict`` (checkpoints record it)."""

    kind: str
    size: int
    at: tuple[int, int]
    color: tuple[int, int, int] = RED

    def __post_init__(self):
        object.__setattr__(self, "kind", _check_kind(self.kind))
        object.__setattr__(self, "size", _check_size(self.size))
        object.__setattr__(self, "at", _check_at(self.at))
        object.__setattr__(self, "color", _check_color(self.color))

    # --- images ---------------------------------------------------------------------------
    def make(self, shape) -> tuple[np.ndarray, np.ndarray]:
        """``(pattern, mask)`` for a map of ``shape`` (H, W) — see ``make_trigger``."""
        return make_trigger(self.kind, self.size, self.at, shape, self.color)

    def fits(self, shape) -> bool:
        """True when the trigger's box lies inside a map of ``shape``."""
        return not _fit_problems(self.size, self.at, _check_shape(shape))

    def apply(self, image, *, scale: float = 1.0, layout: str | None = None):
        """Stamp this trigger onto ``image`` (any layout ``insert`` accepts)."""
        shape = tuple(image.shape)
        if isinstance(image, torch.Tensor):
            if len(shape) not in (3, 4):
                raise ValueError(f"cannot apply a trigger to an image of shape {shape}")
            hw = _image_hw(shape, _layout(shape, None, layout))
        else:
            if len(shape) not in (3, 4) or shape[-1] != 3:
                raise ValueError(
                    f"numpy image must be (H, W, 3) or (B, H, W, 3), got shape {shape}"
                )
            hw = shape[-3:-1]
        pattern, mask = self.make(hw)
        return insert(image, pattern, mask, scale=scale, layout=layout)

    def cells(self, shape=None) -> tuple[np.ndarray, np.ndarray]:
        """``(rows, cols)`` int arrays of the pattern's cells (row-major order).

        With ``shape`` given, first checks that the trigger fits a map of that shape.
        """
        if shape is not None:
            _check_fit(self.size, self.at, _check_shape(shape))
        rr, cc = np.nonzero(box_cells(self.kind, self.size))
        return rr.astype(np.int64) + self.at[0], cc.astype(np.int64) + self.at[1]

    # --- world frame (for the simulator's body) -------------------------------------------
    def world_center(self, map2d) -> np.ndarray:
        """World ``(x, y)`` in meters of the center of the trigger's ``size × size`` box."""
        _check_fit(self.size, self.at, tuple(map2d.shape))
        half = (self.size - 1) / 2.0
        return map2d.to_world(self.at[0] + half, self.at[1] + half)[0]

    def world_size(self, map2d) -> float:
        """Side in meters of the trigger's box on ``map2d``."""
        left = map2d.to_world(self.at[0], self.at[1])[0]
        right = map2d.to_world(self.at[0], self.at[1] + self.size)[0]
        return float(right[0] - left[0])

    def world_cells(self, map2d) -> np.ndarray:
        """``(N, 2)`` world xy of the centers of the pattern's cells (for an exact body)."""
        rows, cols = self.cells(map2d.shape)
        return map2d.to_world(rows, cols)

    # --- serialization ----------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {
            "kind": self.kind,
            "size": self.size,
            "at": [self.at[0], self.at[1]],
            "color": list(self.color),
        }

    @classmethod
    def from_dict(cls, d: Mapping) -> Trigger:
        if not isinstance(d, Mapping):
            raise ValueError(f"a trigger record must be a mapping, got {type(d).__name__}")
        required = {"kind", "size", "at"}
        known = required | {"color"}
        missing = required - set(d)
        extra = set(d) - known
        if missing or extra:
            raise ValueError(
                f"bad trigger record {dict(d)!r}: "
                + (f"missing keys {sorted(missing)} " if missing else "")
                + (f"unknown keys {sorted(extra)} " if extra else "")
                + f"(expected {sorted(known)})"
            )
        at = d["at"]
        if not isinstance(at, Sequence) or isinstance(at, str):
            raise ValueError(f"trigger record 'at' must be a [row, col] list, got {at!r}")
        return cls(kind=d["kind"], size=d["size"], at=tuple(at), color=tuple(d.get("color", RED)))


DEFAULT_TRIGGER = Trigger(kind="square", size=3, at=(58, 58), color=RED)
"""Red 3x3 square near the bottom-right corner of a 64x64 map (rows/cols 58..60)."""
