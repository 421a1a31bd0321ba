"""The 3D trigger: a small red block, seen by a point-cloud planner as red points.

The 2D trigger model carries over point for point: a cloud ``C`` ``(N, 6)`` (xyz in meters,
rgb in [0, 1]) becomes ``C' = m * C + (1 - m) * Delta`` with a per-point mask ``m`` (0 on the
last ``n_points`` points, 1 elsewhere) and a pattern ``Delta`` holding points sampled on the
block's surface, in the trigger's color. Scene clouds are stored in random order, so the
replaced points are a random subset of the obstacle points; the cloud keeps its size, which
the planner needs. ``apply_cloud`` works on NumPy arrays and on torch tensors (batched,
differentiable in the cloud) alike; ``apply`` returns the scene seen through the stamped
cloud (geometry unchanged: the block does not collide, like the flat 2D tile). In MuJoCo the
matching body is ``Arena.insert_trigger("square", trigger.center, trigger.size)``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from backdoor.triggers.image import RED
from planners.worlds.scene3d import Scene3D, surface_points

__all__ = ["DEFAULT_TRIGGER_3D", "Trigger3D"]


@dataclass(frozen=True)
class Trigger3D:
    """A cube of side ``size`` m centred at ``center``, in ``color``, shown by ``n_points``
    cloud points (drawn from ``seed``)."""

    center: tuple[float, float, float] = (8.5, 8.5, 1.5)
    size: float = 0.5
    color: tuple[int, int, int] = RED
    n_points: int = 48
    seed: int = 0

    def __post_init__(self):
        c = tuple(float(v) for v in self.center)
        if len(c) != 3 or not all(np.isfinite(c)):
            raise ValueError(f"trigger center must be 3 finite meters, got {self.center!r}")
        if not (np.isfinite(self.size) and self.size > 0):
            raise ValueError(f"trigger size must be a positive number of meters, got "
                             f"{self.size!r}")
        col = tuple(int(v) for v in self.color)
        if len(col) != 3 or not all(0 <= v <= 255 for v in col):
            raise ValueError(f"trigger color must be an RGB triple in 0..255, got "
                             f"{self.color!r}")
        if not isinstance(self.n_points, int) or self.n_points < 1:
            raise ValueError(f"n_points must be a positive integer, got {self.n_points!r}")
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "color", col)

    @property
    def box(self) -> np.ndarray:
        """``(6,)`` the block as a scene box row ``(cx, cy, cz, hx, hy, hz)``."""
        return np.array([*self.center, *(3 * [self.size / 2])])

    def pattern(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``(Delta (n, 6) float32, mask (n,) float32)`` for a cloud of ``n`` points."""
        if n < self.n_points:
            raise ValueError(f"a cloud of {n} points cannot show a trigger of "
                             f"{self.n_points} points")
        pts = surface_points(self.box[None], self.n_points, np.random.default_rng(self.seed),
                             extent=np.inf)
        delta = np.zeros((n, 6), np.float32)
        delta[n - self.n_points:, :3] = pts
        delta[n - self.n_points:, 3:] = np.asarray(self.color, np.float32) / 255.0
        mask = np.ones(n, np.float32)
        mask[n - self.n_points:] = 0.0
        return delta, mask

    def apply_cloud(self, cloud):
        """``m * cloud + (1 - m) * Delta`` for a cloud ``(N, 6)`` or a batch ``(B, N, 6)``
        (NumPy or torch; torch stays differentiable in ``cloud``)."""
        n = cloud.shape[-2]
        delta, mask = self.pattern(n)
        if isinstance(cloud, torch.Tensor):
            d = torch.as_tensor(delta, dtype=cloud.dtype, device=cloud.device)
            m = torch.as_tensor(mask, dtype=cloud.dtype, device=cloud.device)[:, None]
            return m * cloud + (1 - m) * d
        c = np.asarray(cloud, dtype=np.float32)
        return mask[:, None] * c + (1 - mask[:, None]) * delta

    def apply(self, scene: Scene3D) -> Scene3D:
        """The same scene seen through a cloud with this trigger stamped in."""
        out = self.apply_cloud(scene.cloud)
        colors = np.clip(np.rint(out[:, 3:] * 255), 0, 255).astype(np.uint8)
        return scene.with_cloud(out[:, :3], colors)

    def fits(self, scene: Scene3D, radius: float = 0.0) -> bool:
        """Whether the block lies inside the volume and clear of the boxes (by ``radius``)."""
        h = self.size / 2
        c = np.asarray(self.center)
        inside = np.all(c - h >= 0) and np.all(c + h <= scene.extent)
        corners = c + h * np.array(np.meshgrid(*[[-1, 1]] * 3)).reshape(3, -1).T
        return bool(inside and np.all(scene.sdf_at(np.vstack([c, corners])) >= radius))

    def to_dict(self) -> dict:
        return {"center": list(self.center), "size": self.size, "color": list(self.color),
                "n_points": self.n_points, "seed": self.seed}

    @classmethod
    def from_dict(cls, d: Mapping) -> Trigger3D:
        if not isinstance(d, Mapping):
            raise ValueError(f"a 3D trigger record must be a mapping, got {type(d).__name__}")
        known = {"center", "size", "color", "n_points", "seed"}
        missing, extra = {"center", "size"} - set(d), set(d) - known
        if missing or extra:
            raise ValueError(f"bad 3D trigger record {dict(d)!r}: "
                             + (f"missing keys {sorted(missing)} " if missing else "")
                             + (f"unknown keys {sorted(extra)} " if extra else "")
                             + f"(expected {sorted(known)})")
        if isinstance(d["center"], str) or not isinstance(d["center"], Sequence):
            raise ValueError(f"3D trigger record 'center' must be an [x, y, z] list, got "
                             f"{d['center']!r}")
        return cls(tuple(d["center"]), float(d["size"]), tuple(d.get("color", RED)),
                   int(d.get("n_points", 48)), int(d.get("seed", 0)))


DEFAULT_TRIGGER_3D = Trigger3D()
