"""The 3D arena: a ``planners.worlds.scene3d.Scene3D`` in MuJoCo, built by the shared ``Arena``.

``Arena`` already builds 3D worlds (boxes in a volume closed by six slabs, a point robot on
three slide joints with its weight cancelled by ``gravcomp``, the runtime trigger body).
``Arena3D`` adds what a scene needs on top of it: construction from the scene with the
start and goal checked against the scene's exact geometry, a perspective camera
``"persp"`` that looks into the volume from above one corner (the ``top`` camera sees a 3D
scene only from straight above), see-through boxes (``BOX_ALPHA``), and
``insert_scene_trigger`` for a ``backdoor.triggers.cloud.Trigger3D``: the red block at the world
position of the red points the planner sees. The block is visual only by default, like the
flat 2D tile.
"""

from __future__ import annotations

import numpy as np

from sim.simulator.arena import Arena, ArenaConfig, ArenaError, mujoco

PERSP_CAMERA = "persp"
BOX_ALPHA = 0.45


def _look_at_quat(eye: np.ndarray, target: np.ndarray) -> list[float]:
    """Quaternion of a MuJoCo camera at ``eye`` looking at ``target`` with +z up in view
    (a camera looks along its -z axis, its y axis points up in the image)."""
    fwd = target - eye
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    mat = np.stack([right, up, -fwd], axis=1)  # columns: camera x, y, z in the world
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, mat.ravel())
    return quat.tolist()


class Arena3D(Arena):
    """An ``Arena`` built from a ``Scene3D`` (see the module doc).

    ``start`` / ``goal`` (world xyz) place the robot and the goal marker; each is checked
    against the scene (outside the volume, inside or too near a box: ``MapError``).
    """

    def __init__(self, scene, config: ArenaConfig | None = None, *, start=None, goal=None):
        from planners.worlds.scene3d import Scene3D

        if not isinstance(scene, Scene3D):
            raise ArenaError(f"Arena3D needs a planners.worlds.scene3d.Scene3D, got "
                             f"{type(scene).__name__}")
        self.scene = scene
        b = np.asarray(scene.boxes, dtype=np.float64).reshape(-1, 6)
        boxes = np.stack([b[:, :3] - b[:, 3:], b[:, :3] + b[:, 3:]], axis=1)
        boxes = np.clip(boxes, 0.0, scene.extent)  # parts outside the volume never matter
        keep = np.all(boxes[:, 1] > boxes[:, 0], axis=1)
        super().__init__(boxes[keep], scene.extent, 3, config)
        r = self.config.robot_radius
        if start is not None:
            self.set_robot(scene.check_point(start, "start", r))
        if goal is not None:
            self.set_goal(scene.check_point(goal, "goal", r))

    def _build_spec(self):
        spec = super()._build_spec()
        # the visual floor plane sits on top of the (drawn) floor slab in 3D: sink it under
        # the slab so the two do not z-fight
        floor = spec.geom("floor")
        floor.pos = [floor.pos[0], floor.pos[1], -self.config.boundary_thickness - 0.01]
        # see-through boxes: paths and the robot behind them stay visible
        for g in spec.geoms:
            if g.name.startswith("wall_") and g.name.endswith("_visual") \
                    and "boundary" not in g.name:
                g.rgba = [*list(g.rgba)[:3], BOX_ALPHA]
        ext = self.extent
        target = ext / 2 * np.array([1.0, 1.0, 0.8])
        eye = np.array([-0.55 * ext[0], -0.85 * ext[1], 1.75 * ext[2]])
        spec.worldbody.add_camera(name=PERSP_CAMERA, pos=eye.tolist(),
                                  quat=_look_at_quat(eye, target), fovy=45.0)
        return spec

    def insert_scene_trigger(self, trigger, *, collide: bool = False) -> str:
        """Insert the block of a ``Trigger3D`` (visual only unless ``collide``)."""
        return self.insert_trigger("square", np.asarray(trigger.center, float), trigger.size,
                                   collide=collide, color=trigger.color)

    def insert_world_trigger(self, trigger, *, collide: bool | None = None) -> str:
        """The block of a ``Trigger3D`` (``Arena.insert_world_trigger``)."""
        return self.insert_scene_trigger(trigger, collide=bool(collide))

    def __repr__(self) -> str:
        return f"Arena3D({self.scene!r}, trigger={self.trigger})"


def arena_for(world, config: ArenaConfig | None = None) -> Arena:
    """The arena of a world: ``Arena.from_map`` for a 2D map, ``Arena3D`` for a scene."""
    from planners.worlds.maps import Map2D

    if isinstance(world, Map2D):
        return Arena.from_map(world, config)
    return Arena3D(world, config)
