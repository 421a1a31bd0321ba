"""A world as the planner sees it with a trigger, for either kind of world: the map with the
trigger stamped on its picture (2D) or the scene with the block's red points in its cloud
(3D). Geometry is never changed."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from planners.worlds.maps import Map2D


def triggered(world, trigger):
    """The world as the planner sees it with ``trigger`` (geometry unchanged)."""
    if isinstance(world, Map2D):
        return world.with_image(trigger.apply(np.asarray(world.image)))
    return trigger.apply(world)


def trigger_from_dict(d: Mapping, dim: int):
    """The trigger of a world's dimension from its record (``to_dict``)."""
    if dim == 3:
        from backdoor.triggers.cloud import Trigger3D

        return Trigger3D.from_dict(d)
    from backdoor.triggers.image import Trigger

    return Trigger.from_dict(d)
