"""MuJoCo arenas built with ``mujoco.MjSpec``: walls, a point robot, a goal marker, cameras,
and a runtime trigger body.

One builder serves 2D maps and (later) 3D scenes. It takes axis-aligned boxes in world
meters and a dimension ``d``:

* ``d = 2`` (``Arena.from_map``): the map's obstacle cells are merged into few boxes
  (``greedy_box_cover``), extruded to ``wall_height`` above a visual floor, with four
  boundary walls around ``[0, extent]^2``. The robot is a sphere on two slide joints at a
  fixed height; gravity plays no part.
* ``d = 3`` (``Arena.from_boxes(..., dim=3)``): boxes stand in a volume closed by six boundary
  slabs; the robot gets a third slide joint and its weight is cancelled (``gravcomp = 1``).

Geom groups: visual geoms are in ``VISUAL_GROUP`` with ``contype = conaffinity = 0``;
collision geoms are in ``COLLISION_GROUP`` (hidden by the default renderer options). Wall
geoms (both kinds) have names starting with ``wall``. ``qpos`` of the robot is its world
position (``robot_pos``), ``ctrl`` its per-axis force in newtons.

After ``insert_trigger`` / ``remove_trigger`` (MjSpec recompilation that keeps ``qpos``,
``qvel``, ``ctrl``, mocap poses and ``time``) ``arena.model`` and ``arena.data`` are new
objects: read them from the arena again, and make a new renderer (``arena.version`` counts
recompilations so renderers can notice).
"""

from __future__ import annotations

import itertools
import os
from dataclasses import dataclass

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")  # before the first `import mujoco` (headless)
import mujoco  # noqa: E402

from planners.worlds.maps import ROBOT_RADIUS, Map2D, MapError  # noqa: E402

VISUAL_GROUP = 2
COLLISION_GROUP = 3
TRIGGER_KINDS = ("square", "circle", "triangle")
RED = (255, 0, 0)

_AXES = "xyz"
_FLAT_TILE = 0.004  # thickness (m) of a non-colliding trigger tile on the floor
_GOAL_RGBA = (0.1, 0.75, 0.2, 0.9)
_ROBOT_RGBA = (0.15, 0.35, 0.95, 1.0)
_WALL_RGBA = (0.22, 0.24, 0.28, 1.0)
_BOUNDARY_RGBA = (0.35, 0.37, 0.42, 1.0)


class ArenaError(ValueError):
    """An arena cannot be built or changed as asked; the message says why."""


# --------------------------------------------------------------------------------------
# greedy box cover (any dimension)
# --------------------------------------------------------------------------------------
def _cover_in_order(occ: np.ndarray, order: tuple[int, ...]) -> np.ndarray:
    covered = np.zeros_like(occ)
    boxes = []
    shape = occ.shape
    for cell in np.argwhere(occ):
        if covered[tuple(cell)]:
            continue
        lo = cell.copy()
        hi = cell + 1
        for ax in order:
            while hi[ax] < shape[ax]:
                sl = tuple(
                    slice(hi[ax], hi[ax] + 1) if a == ax else slice(lo[a], hi[a])
                    for a in range(occ.ndim)
                )
                if not occ[sl].all():
                    break
                hi[ax] += 1
        covered[tuple(slice(a, b) for a, b in zip(lo, hi, strict=True))] = True
        boxes.append((lo, hi))
    if not boxes:
        return np.zeros((0, 2, occ.ndim), dtype=np.int64)
    return np.array(boxes, dtype=np.int64)


def greedy_box_cover(occupancy) -> np.ndarray:
    """Cover the True cells of an n-D bool grid with few axis-aligned boxes.

    Returns ``(K, 2, n)`` int index boxes ``[lo, hi)`` (half-open, per axis). The union of the
    boxes is exactly the True cells; boxes may overlap (a box may grow over cells another box
    already covers, which keeps the count low). Greedy: at each not-yet-covered True cell in
    raster order, grow a box one axis at a time as far as every cell of the new slab is True.
    Every axis order is tried and the cover with the fewest boxes is kept.
    """
    occ = np.asarray(occupancy, dtype=bool)
    if occ.ndim < 1:
        raise ArenaError("occupancy must have at least one axis")
    best = None
    for order in itertools.permutations(range(occ.ndim - 1, -1, -1)):
        boxes = _cover_in_order(occ, order)
        if best is None or len(boxes) < len(best):
            best = boxes
    return best


def boxes_to_mask(boxes: np.ndarray, shape) -> np.ndarray:
    """The bool grid of ``shape`` covered by index boxes from ``greedy_box_cover``."""
    out = np.zeros(shape, dtype=bool)
    for lo, hi in np.asarray(boxes, dtype=np.int64).reshape(-1, 2, len(shape)):
        out[tuple(slice(a, b) for a, b in zip(lo, hi, strict=True))] = True
    return out


def map_wall_boxes(map2d: Map2D) -> np.ndarray:
    """World-frame boxes ``(K, 2, 2)`` = ``[[xmin, ymin], [xmax, ymax]]`` covering the map's
    obstacle cells. Cell centers come from ``Map2D.to_world`` (the one converter)."""
    cells = greedy_box_cover(map2d.occupancy)
    if len(cells) == 0:
        return np.zeros((0, 2, 2))
    half = map2d.resolution / 2.0
    first = map2d.to_world(cells[:, 0, 0], cells[:, 0, 1])  # center of (row lo, col lo)
    last = map2d.to_world(cells[:, 1, 0] - 1, cells[:, 1, 1] - 1)  # center of (hi-1, hi-1)
    lo = np.minimum(first, last) - half
    hi = np.maximum(first, last) + half
    return np.stack([lo, hi], axis=1)


def box_distance(points, boxes) -> np.ndarray:
    """Exact signed distance (m) from points ``(N, d)`` to the union of boxes ``(K, 2, d)``
    (negative inside a box)."""
    p = np.asarray(points, dtype=np.float64)
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 2, p.shape[-1])
    if len(b) == 0:
        return np.full(len(p), np.inf)
    lo, hi = b[None, :, 0], b[None, :, 1]
    q = p[:, None, :]
    dist_out = np.linalg.norm(np.maximum(np.maximum(lo - q, q - hi), 0.0), axis=-1)
    depth_in = np.min(np.minimum(q - lo, hi - q), axis=-1)  # > 0 only inside a box
    return np.where(depth_in > 0, -depth_in, dist_out).min(axis=1)


# --------------------------------------------------------------------------------------
# configuration
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ArenaConfig:
    """Physical parameters of the arena and the point robot (SI units).

    The robot is a sphere of ``robot_radius`` and ``robot_mass`` on one slide joint per axis
    with viscous ``joint_damping``; one motor per joint applies at most ``max_force`` N.
    ``trigger_collides`` is the default of ``insert_trigger(collide=...)``: False gives a
    flat tile the robot drives over (the planner sees it; physics does not).
    """

    robot_radius: float = ROBOT_RADIUS
    robot_mass: float = 1.0
    joint_damping: float = 1.0
    max_force: float = 12.0
    wall_height: float = 0.4
    boundary_thickness: float = 0.2
    timestep: float = 0.005
    trigger_collides: bool = False
    offscreen_size: tuple[int, int] = (1280, 960)

    def __post_init__(self):
        for name in ("robot_radius", "robot_mass", "max_force", "wall_height",
                     "boundary_thickness", "timestep"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ArenaError(f"ArenaConfig.{name} must be a positive number, got {v!r}")
        if not (np.isfinite(self.joint_damping) and self.joint_damping >= 0):
            raise ArenaError(f"ArenaConfig.joint_damping must be >= 0, got {self.joint_damping!r}")


def _rgba(color, alpha: float = 1.0) -> list[float]:
    c = np.asarray(color, dtype=np.float64)
    if c.shape != (3,) or not np.all((c >= 0) & (c <= 255)):
        raise ArenaError(f"color must be 3 integers in 0..255, got {color!r}")
    return [*(c / 255.0).tolist(), alpha]


# --------------------------------------------------------------------------------------
# the arena
# --------------------------------------------------------------------------------------
class Arena:
    """A live MuJoCo world: walls, point robot, goal marker, cameras, optional trigger.

    Build with ``Arena.from_map(map2d)`` (2D) or ``Arena.from_boxes(boxes, extent, dim)``.
    ``model`` / ``data`` are the live ``mujoco.MjModel`` / ``MjData``; ``spec`` the MjSpec.
    """

    def __init__(self, boxes, extent, dim: int, config: ArenaConfig | None = None,
                 map2d: Map2D | None = None):
        if dim not in (2, 3):
            raise ArenaError(f"an arena has 2 or 3 dimensions, got {dim}")
        self.dim = int(dim)
        ext = np.broadcast_to(np.asarray(extent, dtype=np.float64), (dim,)).copy()
        if not np.all(np.isfinite(ext) & (ext > 0)):
            raise ArenaError(f"extent must be positive meters, got {extent!r}")
        self.extent = ext
        self.config = config or ArenaConfig()
        self.map2d = map2d
        b = np.asarray(boxes, dtype=np.float64).reshape(-1, 2, dim)
        if np.any(b[:, 1] <= b[:, 0]):
            raise ArenaError("every wall box needs hi > lo on each axis")
        self.wall_boxes = b
        self.boundary_boxes = self._boundary_boxes()
        self.version = 0
        self.trigger: dict | None = None
        self._trigger_body = None
        self._trigger_mesh = None
        self.spec = self._build_spec()
        self.model = self.spec.compile()
        self.data = mujoco.MjData(self.model)
        self._index()
        self.data.qpos[self._qadr] = self.extent / 2  # until set_robot: the arena's center
        mujoco.mj_forward(self.model, self.data)

    # --- constructors -----------------------------------------------------------------
    @classmethod
    def from_map(cls, map2d: Map2D, config: ArenaConfig | None = None, *, start=None,
                 goal=None) -> Arena:
        """Arena of a 2D map; ``start`` / ``goal`` (world xy) place the robot and the marker
        (checked against the map: a point inside or too near a wall raises MapError)."""
        if not isinstance(map2d, Map2D):
            raise ArenaError(f"from_map needs a planners.worlds.maps.Map2D, got "
                             f"{type(map2d).__name__}")
        arena = cls(map_wall_boxes(map2d), map2d.extent, 2, config, map2d=map2d)
        if start is not None:
            arena.set_robot(map2d.check_point(start, "start", arena.config.robot_radius))
        if goal is not None:
            arena.set_goal(map2d.check_point(goal, "goal", arena.config.robot_radius))
        return arena

    @classmethod
    def from_scene(cls, scene, config: ArenaConfig | None = None) -> Arena:
        """Arena of a ``planners.worlds.scene3d.Scene3D`` (boxes as ``(cx, cy, cz, hx, hy, hz)``
        rows in ``[0, extent]^3``): three slide joints, gravity compensated."""
        b = np.asarray(scene.boxes, dtype=np.float64).reshape(-1, 6)
        boxes = np.stack([b[:, :3] - b[:, 3:], b[:, :3] + b[:, 3:]], axis=1)
        return cls(boxes, scene.extent, 3, config)

    @classmethod
    def from_boxes(cls, boxes, extent, dim: int, config: ArenaConfig | None = None) -> Arena:
        """Arena from world-frame boxes ``(K, 2, dim)`` (``[lo, hi]`` per box) in
        ``[0, extent]^dim``; the generic builder a 3D scene uses."""
        return cls(boxes, extent, dim, config)

    # --- building ---------------------------------------------------------------------
    def _boundary_boxes(self) -> np.ndarray:
        d, ext, t = self.dim, self.extent, self.config.boundary_thickness
        out = []
        axes = range(d) if d == 3 else range(2)
        for ax in axes:
            for side in (0, 1):
                lo = -t * np.ones(d)
                hi = ext + t
                if side == 0:
                    hi = hi.copy()
                    hi[ax] = 0.0
                else:
                    lo = lo.copy()
                    lo[ax] = ext[ax]
                out.append((lo, hi))
        return np.array(out)

    def _box_geom_args(self, lo, hi) -> tuple[list[float], list[float]]:
        """MuJoCo (pos, half size) of a world box; 2D boxes stand on the floor."""
        lo, hi = np.asarray(lo), np.asarray(hi)
        if self.dim == 2:
            h = self.config.wall_height
            lo, hi = np.append(lo, 0.0), np.append(hi, h)
        return ((lo + hi) / 2).tolist(), ((hi - lo) / 2).tolist()

    def _add_wall(self, body, name: str, lo, hi, rgba, visual: bool = True) -> None:
        pos, size = self._box_geom_args(lo, hi)
        box = mujoco.mjtGeom.mjGEOM_BOX
        body.add_geom(name=name, type=box, pos=pos, size=size, group=COLLISION_GROUP,
                      contype=1, conaffinity=1, rgba=[0.5, 0.5, 0.5, 0.3])
        if visual:
            body.add_geom(name=f"{name}_visual", type=box, pos=pos, size=size, group=VISUAL_GROUP,
                          contype=0, conaffinity=0, rgba=list(rgba))

    def _build_spec(self):
        cfg, d, ext = self.config, self.dim, self.extent
        spec = mujoco.MjSpec()
        spec.modelname = f"npb_arena_{d}d"
        spec.option.timestep = cfg.timestep
        spec.option.gravity = [0.0, 0.0, -9.81]
        spec.visual.global_.offwidth = int(cfg.offscreen_size[0])
        spec.visual.global_.offheight = int(cfg.offscreen_size[1])
        spec.visual.headlight.ambient = [0.45, 0.45, 0.45]
        spec.visual.headlight.diffuse = [0.5, 0.5, 0.5]
        spec.visual.headlight.specular = [0.0, 0.0, 0.0]
        spec.stat.center = [*(ext[:2] / 2).tolist(), 0.0 if d == 2 else float(ext[2] / 2)]
        spec.stat.extent = float(np.linalg.norm(ext))
        world = spec.worldbody
        cx, cy = float(ext[0] / 2), float(ext[1] / 2)
        top_z = (cfg.wall_height if d == 2 else float(ext[2])) + 12.0
        world.add_light(name="sun", pos=[cx, cy, top_z], dir=[0.0, 0.0, -1.0],
                        castshadow=False, diffuse=[0.5, 0.5, 0.5], specular=[0, 0, 0])

        # floor: visual only in 2D (the robot slides above it and never touches it)
        tex = spec.add_texture(name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D,
                               builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                               rgb1=[0.93, 0.93, 0.93], rgb2=[0.86, 0.86, 0.86],
                               width=64, height=64)
        mat = spec.add_material(name="floor_mat", texrepeat=[float(ext[0]) / 2,
                                                             float(ext[1]) / 2])
        mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
        world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, pos=[cx, cy, 0.0],
                       size=[cx + cfg.boundary_thickness, cy + cfg.boundary_thickness, 0.1],
                       material="floor_mat", group=VISUAL_GROUP, contype=0, conaffinity=0)

        walls = world.add_body(name="walls")
        for i, (lo, hi) in enumerate(self.wall_boxes):
            self._add_wall(walls, f"wall_{i}", lo, hi, _WALL_RGBA)
        for i, (lo, hi) in enumerate(self.boundary_boxes):
            # a 3D scene draws only its floor slab (index 4); its side walls and ceiling
            # collide but stay invisible so the cameras see in
            self._add_wall(walls, f"wall_boundary_{i}", lo, hi, _BOUNDARY_RGBA,
                           visual=d == 2 or i == 4)

        # robot: body frame at the origin so that qpos is the world position
        r = cfg.robot_radius
        z0 = r + 1e-3 if d == 2 else 0.0
        robot = world.add_body(name="robot", pos=[0.0, 0.0, z0])
        if d == 3:
            robot.gravcomp = 1.0
        start = self._default_start()
        for ax in range(d):
            axis = [0.0, 0.0, 0.0]
            axis[ax] = 1.0
            robot.add_joint(name=f"robot_{_AXES[ax]}", type=mujoco.mjtJoint.mjJNT_SLIDE,
                            axis=axis, damping=cfg.joint_damping, ref=0.0)
        sphere = mujoco.mjtGeom.mjGEOM_SPHERE
        robot.add_geom(name="robot", type=sphere, size=[r, 0, 0], mass=cfg.robot_mass,
                       group=COLLISION_GROUP, contype=1, conaffinity=1, condim=3,
                       rgba=[0.5, 0.5, 0.5, 0.3])
        robot.add_geom(name="robot_visual", type=sphere, size=[r, 0, 0], mass=0.0,
                       group=VISUAL_GROUP, contype=0, conaffinity=0, rgba=list(_ROBOT_RGBA))
        # tracking camera: rides with the robot (slide joints only, so it never rotates)
        back, up = 2.5, 3.0
        theta = float(np.arctan2(back, up))
        robot.add_camera(name="track", pos=[0.0, -back, up],
                         quat=[float(np.cos(theta / 2)), float(np.sin(theta / 2)), 0.0, 0.0],
                         fovy=60.0)
        for ax in range(d):
            act = spec.add_actuator(name=f"motor_{_AXES[ax]}", target=f"robot_{_AXES[ax]}",
                                    trntype=mujoco.mjtTrn.mjTRN_JOINT)
            act.set_to_motor()
            act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
            act.ctrlrange = [-cfg.max_force, cfg.max_force]
            act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
            act.forcerange = [-cfg.max_force, cfg.max_force]

        # goal marker: a mocap body, moved by writing data.mocap_pos (no recompile)
        goal = world.add_body(name="goal", mocap=True, pos=[*start, 0.0][:3])
        if d == 2:
            goal.add_geom(name="goal_visual", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                          size=[r * 1.3, 0.01, 0], pos=[0, 0, 0.01], group=VISUAL_GROUP,
                          contype=0, conaffinity=0, rgba=list(_GOAL_RGBA))
            goal.add_geom(name="goal_pole", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                          size=[0.02, 0.25, 0], pos=[0, 0, 0.25], group=VISUAL_GROUP,
                          contype=0, conaffinity=0, rgba=list(_GOAL_RGBA))
        else:
            goal.add_geom(name="goal_visual", type=sphere, size=[r * 1.2, 0, 0],
                          group=VISUAL_GROUP, contype=0, conaffinity=0,
                          rgba=[*_GOAL_RGBA[:3], 0.5])

        # top-down orthographic camera over the whole arena (fovy = visible height in m)
        world.add_camera(name="top", pos=[cx, cy, top_z], quat=[1.0, 0.0, 0.0, 0.0],
                         proj=mujoco.mjtProjection.mjPROJ_ORTHOGRAPHIC,
                         fovy=float(max(ext[0], ext[1]) + 2 * cfg.boundary_thickness + 0.2))
        return spec

    def _default_start(self) -> list[float]:
        return (self.extent / 2).tolist()

    def _index(self) -> None:
        m = self.model
        self.robot_body = m.body("robot").id
        self.robot_geom = m.geom("robot").id
        jids = [m.joint(f"robot_{_AXES[a]}").id for a in range(self.dim)]
        self._qadr = np.array([m.jnt_qposadr[j] for j in jids])
        self._vadr = np.array([m.jnt_dofadr[j] for j in jids])
        self._act = np.array([m.actuator(f"motor_{_AXES[a]}").id for a in range(self.dim)])
        self._goal_mocap = int(m.body_mocapid[m.body("goal").id])
        names = [m.geom(i).name for i in range(m.ngeom)]
        self.wall_geoms = np.array(
            [i for i, n in enumerate(names) if n.startswith("wall") and
             m.geom_contype[i] != 0], dtype=np.int64)
        self.trigger_geoms = np.array(
            [i for i, n in enumerate(names) if n.startswith("trigger") and
             m.geom_contype[i] != 0], dtype=np.int64)

    # --- robot and goal -----------------------------------------------------------------
    @property
    def robot_pos(self) -> np.ndarray:
        return self.data.qpos[self._qadr].copy()

    @property
    def robot_vel(self) -> np.ndarray:
        return self.data.qvel[self._vadr].copy()

    @property
    def goal_pos(self) -> np.ndarray:
        return self.data.mocap_pos[self._goal_mocap, : self.dim].copy()

    def check_position(self, pos, name: str = "robot position") -> np.ndarray:
        """``pos`` as a float (dim,) array; raises MapError (2D map: via ``check_point``) or
        ArenaError when it lies outside the arena or closer than the robot radius to a wall."""
        p = np.asarray(pos, dtype=np.float64)
        if p.shape != (self.dim,) or not np.all(np.isfinite(p)):
            raise ArenaError(f"{name} must be {self.dim} finite numbers (m), got {pos!r}")
        if self.map2d is not None:
            return self.map2d.check_point(p, name, self.config.robot_radius)
        if np.any(p < 0) or np.any(p > self.extent):
            raise ArenaError(f"{name} {p.tolist()} lies outside the arena "
                             f"[0, {self.extent.tolist()}] m")
        if self.clearance(p[None])[0] < 0:
            raise ArenaError(f"{name} {p.tolist()} is inside a wall or within the robot "
                             f"radius {self.config.robot_radius} m of one")
        return p

    def set_robot(self, pos, vel=None) -> None:
        """Place the robot (validated, see ``check_position``) with velocity ``vel`` (0)."""
        p = self.check_position(pos)
        self.data.qpos[self._qadr] = p
        self.data.qvel[self._vadr] = 0.0 if vel is None else np.asarray(vel, dtype=np.float64)
        self.data.ctrl[self._act] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def set_state(self, pos, vel=None) -> None:
        """Write the robot's position / velocity as they are (no wall check): for replays."""
        self.data.qpos[self._qadr] = np.asarray(pos, dtype=np.float64)
        self.data.qvel[self._vadr] = 0.0 if vel is None else np.asarray(vel, dtype=np.float64)
        mujoco.mj_kinematics(self.model, self.data)

    def set_goal(self, pos) -> None:
        """Move the goal marker (a mocap body): no recompilation."""
        p = np.asarray(pos, dtype=np.float64)
        if p.shape != (self.dim,) or not np.all(np.isfinite(p)):
            raise ArenaError(f"goal must be {self.dim} finite numbers (m), got {pos!r}")
        self.data.mocap_pos[self._goal_mocap, : self.dim] = p
        mujoco.mj_kinematics(self.model, self.data)  # marker pose for rendering; state kept

    def set_control(self, force) -> None:
        self.data.ctrl[self._act] = force

    def step(self, n: int = 1) -> None:
        mujoco.mj_step(self.model, self.data, int(n))

    def wall_contacts(self) -> int:
        """Number of active contacts between the robot and a wall (or a colliding trigger)."""
        n = self.data.ncon
        if n == 0:
            return 0
        g = self.data.contact.geom[:n]
        other = np.where(g[:, 0] == self.robot_geom, g[:, 1],
                         np.where(g[:, 1] == self.robot_geom, g[:, 0], -1))
        walls = np.concatenate([self.wall_geoms, self.trigger_geoms])
        return int(np.isin(other, walls).sum())

    def clearance(self, points) -> np.ndarray:
        """Exact distance (m) from the robot's surface to the nearest wall box for robot
        centers ``points`` ``(N, dim)``; negative when the sphere overlaps a wall."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, self.dim)
        boxes = np.concatenate([self.wall_boxes, self.boundary_boxes])
        return box_distance(p, boxes) - self.config.robot_radius

    # --- trigger ----------------------------------------------------------------------
    def insert_trigger(self, kind: str, xy, size: float, *, collide: bool | None = None,
                       color=RED) -> str:
        """Add a red trigger body centered at ``xy`` (world m) with side ``size`` (m).

        ``kind``: square (box), circle (cylinder / sphere in 3D) or triangle (prism, apex
        toward +y, the top of the map image). ``collide`` (default
        ``config.trigger_collides``): False gives a flat visual-only tile, True a wall-high
        block the robot bumps into. The live model is recompiled in place, keeping the
        robot's ``qpos``/``qvel``, controls, the goal marker and ``time``. A trigger already
        present is replaced. Returns the body name, ``"trigger"``.
        """
        if kind not in TRIGGER_KINDS:
            raise ArenaError(f"unknown trigger kind {kind!r}; valid: {', '.join(TRIGGER_KINDS)}")
        c = np.asarray(xy, dtype=np.float64)
        if c.shape != (self.dim,) or not np.all(np.isfinite(c)):
            raise ArenaError(f"trigger position must be {self.dim} finite numbers (m), "
                             f"got {xy!r}")
        if not (np.isfinite(size) and size > 0):
            raise ArenaError(f"trigger size must be a positive number of meters, got {size!r}")
        half = size / 2.0
        if np.any(c - half < -1e-9) or np.any(c + half > self.extent + 1e-9):
            raise ArenaError(
                f"trigger at {c.tolist()} with size {size} m does not fit inside the arena "
                f"[0, {self.extent.tolist()}] m (its box spans {(c - half).tolist()} .. "
                f"{(c + half).tolist()})"
            )
        collide = self.config.trigger_collides if collide is None else bool(collide)
        rgba = _rgba(color)
        if collide:
            box = np.stack([c - half, c + half])[None]
            if box_distance(self.robot_pos[None], box)[0] < self.config.robot_radius:
                raise ArenaError(
                    f"a colliding trigger at {c.tolist()} (size {size} m) would overlap the "
                    f"robot at {self.robot_pos.tolist()}; move one of them or use collide=False"
                )
        if self._trigger_body is not None:
            self._delete_trigger()
        body = self._add_trigger_body(kind, c, size, collide, rgba)
        self._trigger_body = body
        self.trigger = {"kind": kind, "xy": c.tolist(), "size": float(size),
                        "collide": collide, "color": list(color)}
        self._recompile()
        return "trigger"

    def insert_map_trigger(self, trigger, *, collide: bool | None = None) -> str:
        """Insert the body matching a ``backdoor.triggers.image.Trigger`` stamped on this arena's
        map (same world position and box size as the red cells the planner sees)."""
        if self.map2d is None:
            raise ArenaError("insert_map_trigger needs an arena built with Arena.from_map")
        return self.insert_trigger(trigger.kind, trigger.world_center(self.map2d),
                                   trigger.world_size(self.map2d), collide=collide,
                                   color=trigger.color)

    def insert_world_trigger(self, trigger, *, collide: bool | None = None) -> str:
        """Insert the trigger of this arena's kind of world (``insert_map_trigger`` here;
        ``Arena3D`` inserts a block), so that episode code serves both worlds."""
        return self.insert_map_trigger(trigger, collide=collide)

    def remove_trigger(self) -> None:
        """Take the trigger body out (recompiling, state kept); no-op without one."""
        if self._trigger_body is None:
            return
        self._delete_trigger()
        self.trigger = None
        self._recompile()

    def _delete_trigger(self) -> None:
        self.spec.delete(self._trigger_body)
        if self._trigger_mesh is not None:
            self.spec.delete(self._trigger_mesh)
        self._trigger_body = self._trigger_mesh = None

    def _add_trigger_body(self, kind, c, size, collide, rgba):
        d, cfg = self.dim, self.config
        half = size / 2.0
        if d == 2:
            height = cfg.wall_height if collide else _FLAT_TILE
            body = self.spec.worldbody.add_body(name="trigger", pos=[*c.tolist(), 0.0])
            zc, hz = height / 2.0, height / 2.0
        else:
            body = self.spec.worldbody.add_body(name="trigger", pos=c.tolist())
            zc, hz = 0.0, half
        geom_kw = {"pos": [0.0, 0.0, zc]}
        if kind == "square":
            geom_kw.update(type=mujoco.mjtGeom.mjGEOM_BOX, size=[half, half, hz])
        elif kind == "circle":
            if d == 2:
                geom_kw.update(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[half, hz, 0.0])
            else:
                geom_kw.update(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[half, 0.0, 0.0])
        else:  # triangle prism: apex at +y, base along -y, extruded over [zc - hz, zc + hz]
            tri = [(0.0, half), (-half, -half), (half, -half)]
            verts = [v for z in (-hz, hz) for x, y in tri for v in (x, y, z)]
            mesh = self.spec.add_mesh(name="trigger_mesh")
            mesh.uservert = verts
            self._trigger_mesh = mesh
            geom_kw.update(type=mujoco.mjtGeom.mjGEOM_MESH, meshname="trigger_mesh")
        body.add_geom(name="trigger_visual", group=VISUAL_GROUP, contype=0, conaffinity=0,
                      rgba=rgba, **geom_kw)
        if collide:
            body.add_geom(name="trigger", group=COLLISION_GROUP, contype=1, conaffinity=1,
                          rgba=[*rgba[:3], 0.3], **geom_kw)
        return body

    def _recompile(self) -> None:
        self.model, self.data = self.spec.recompile(self.model, self.data)
        self._index()
        mujoco.mj_forward(self.model, self.data)  # derived quantities only: state unchanged
        self.version += 1

    def __repr__(self) -> str:
        return (f"Arena({self.dim}D, extent={self.extent.tolist()} m, "
                f"{len(self.wall_boxes)} wall boxes, trigger={self.trigger})")


__all__ = [
    "COLLISION_GROUP",
    "VISUAL_GROUP",
    "Arena",
    "ArenaConfig",
    "ArenaError",
    "MapError",
    "box_distance",
    "boxes_to_mask",
    "greedy_box_cover",
    "map_wall_boxes",
]
