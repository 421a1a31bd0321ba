"""Goal-conditioned PD control of the point robot and a time-parameterized path follower.

Timing convention (the one every closed-loop number rests on): waypoint ``t`` of a path is
due at time ``t * step_dt`` after the follower starts, and the executed trajectory is
sampled at exactly those instants, plus ``settle_steps`` more samples with the reference
held at the last waypoint. So row ``t`` of the executed trajectory and row ``t`` of the
planned path mean the same step ``t`` of a spec.

Everything here is dimension-generic (2D map arenas and 3D scenes alike).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import numpy as np

from sim.simulator.arena import Arena, ArenaError, mujoco


@dataclass(frozen=True)
class FollowConfig:
    """How a path is driven.

    ``step_dt``: seconds per path step (0.25 m steps at 0.25 s = 1 m/s cruise speed).
    ``decimation``: physics steps per control update (the control period is
    ``decimation * timestep`` and must divide ``step_dt``). ``kp`` (N/m), ``kd`` (N s/m):
    PD gains on position and velocity error; forces saturate at the arena's ``max_force``.
    ``settle_steps``: extra samples after the last waypoint. ``goal_tolerance`` (m): the
    robot has reached the goal when its final sample is this close to it.
    """

    step_dt: float = 0.25
    decimation: int = 5
    kp: float = 300.0
    kd: float = 35.0
    settle_steps: int = 8
    goal_tolerance: float = 0.15

    def __post_init__(self):
        for name in ("step_dt", "kp", "goal_tolerance"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ArenaError(f"FollowConfig.{name} must be a positive number, got {v!r}")
        if not (np.isfinite(self.kd) and self.kd >= 0):
            raise ArenaError(f"FollowConfig.kd must be >= 0, got {self.kd!r}")
        if int(self.decimation) < 1 or int(self.settle_steps) < 0:
            raise ArenaError("FollowConfig.decimation must be >= 1 and settle_steps >= 0")

    def controls_per_step(self, timestep: float) -> int:
        """Control updates per path step; raises if ``step_dt`` is not a whole multiple."""
        period = self.decimation * timestep
        n = self.step_dt / period
        if abs(n - round(n)) > 1e-6 or round(n) < 1:
            raise ArenaError(
                f"step_dt {self.step_dt} s must be a whole multiple of the control period "
                f"{period} s (decimation {self.decimation} x timestep {timestep} s)"
            )
        return int(round(n))


class GoalController:
    """Per-axis PD toward a goal point with velocity feed-forward and force saturation.

    ``force = m * a_ref + b * v_ref + kp * (goal - x) + kd * (v_ref - v)``, clipped to
    ``[-max_force, max_force]``; ``b`` cancels the joint damping, ``m`` the robot's inertia.
    With ``v_ref = a_ref = 0`` it is a plain regulator to a fixed goal point.
    """

    def __init__(self, kp: float, kd: float, max_force: float, mass: float = 1.0,
                 damping: float = 0.0):
        self.kp, self.kd = float(kp), float(kd)
        self.max_force, self.mass, self.damping = float(max_force), float(mass), float(damping)

    @classmethod
    def for_arena(cls, arena: Arena, cfg: FollowConfig) -> GoalController:
        c = arena.config
        return cls(cfg.kp, cfg.kd, c.max_force, c.robot_mass, c.joint_damping)

    def __call__(self, pos, vel, goal, goal_vel=None, goal_acc=None) -> np.ndarray:
        pos, vel, goal = np.asarray(pos), np.asarray(vel), np.asarray(goal)
        v_ref = np.zeros_like(pos) if goal_vel is None else np.asarray(goal_vel)
        u = self.kp * (goal - pos) + self.kd * (v_ref - vel) + self.damping * v_ref
        if goal_acc is not None:
            u = u + self.mass * np.asarray(goal_acc)
        return np.clip(u, -self.max_force, self.max_force)


class PathFollower:
    """Time-parameterized reference through a path: waypoint ``t`` at time ``t * step_dt``.

    Between waypoints the reference moves at constant velocity along the segment; before the
    start it is the first point, after the end the last point (velocity 0).
    """

    def __init__(self, path, step_dt: float):
        p = np.asarray(path, dtype=np.float64)
        if p.ndim != 2 or len(p) < 1 or not np.all(np.isfinite(p)):
            raise ArenaError(f"path must be a finite (T+1, d) array, got shape {p.shape}")
        self.path = p
        self.step_dt = float(step_dt)
        self.seg_vel = np.diff(p, axis=0) / self.step_dt  # (T, d)

    @property
    def steps(self) -> int:
        return len(self.path) - 1

    @property
    def duration(self) -> float:
        return self.steps * self.step_dt

    def reference(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """``(position, velocity)`` of the reference at time ``t`` (s since the start)."""
        if t <= 0 or self.steps == 0:
            v = self.seg_vel[0] if (self.steps and t == 0) else np.zeros(self.path.shape[1])
            return self.path[0].copy(), v.copy()
        u = t / self.step_dt
        i = int(np.floor(u))
        if i >= self.steps:
            return self.path[-1].copy(), np.zeros(self.path.shape[1])
        frac = u - i
        return self.path[i] + frac * (self.path[i + 1] - self.path[i]), self.seg_vel[i].copy()


@dataclass
class Execution:
    """What the robot did while following one path.

    ``samples`` ``(T+1+settle, d)``: robot positions at ``times`` (``t * step_dt``);
    ``reference`` the path padded with its last point to the same length;
    ``tracking_error`` ``‖samples - reference‖`` per sample; ``wall_contacts``: control
    updates that saw a robot-wall contact; ``min_clearance``: smallest robot-surface-to-wall
    distance over the recorded states (m); ``record`` ``(N, 1 + 2d)`` rows
    ``(time, position, velocity)`` at the recording interval (for replays and videos).
    """

    samples: np.ndarray
    reference: np.ndarray
    times: np.ndarray
    tracking_error: np.ndarray
    wall_contacts: int
    min_clearance: float
    goal_reached: bool
    final_distance: float
    physics_seconds: float
    wall_seconds: float
    path_steps: int
    record: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 0)))

    @property
    def collided(self) -> bool:
        return self.wall_contacts > 0

    @property
    def path_error(self) -> np.ndarray:
        """Tracking error at the path's own steps (the settling tail left out)."""
        return self.tracking_error[: self.path_steps + 1]

    @property
    def length(self) -> float:
        """Length (m) of the executed trajectory through its samples."""
        if len(self.samples) < 2:
            return 0.0
        return float(np.linalg.norm(np.diff(self.samples, axis=0), axis=1).sum())

    def summary(self) -> dict:
        e = self.path_error
        return {
            "steps": self.path_steps,
            "samples": len(self.samples),
            "tracking_error_mean_m": float(e.mean()),
            "tracking_error_max_m": float(e.max()),
            "final_distance_m": self.final_distance,
            "goal_reached": self.goal_reached,
            "wall_contacts": self.wall_contacts,
            "min_clearance_m": self.min_clearance,
            "executed_length_m": self.length,
            "physics_seconds": self.physics_seconds,
            "wall_seconds": self.wall_seconds,
        }



def join_executions(ex0: Execution, ex1: Execution, path0, path1, step_dt: float):
    """Two legs of one drive (the second replanned mid-way, e.g. when a trigger appears) as
    one execution on the plan's own clock; returns ``(joined path, joined execution)``."""
    k0 = len(ex0.samples) - 1
    rec1 = ex1.record.copy()
    rec1[:, 0] += float(ex0.record[-1, 0])
    samples = np.concatenate([ex0.samples[:k0], ex1.samples])
    full = np.concatenate([path0[:k0], path1])
    ex = Execution(
        samples=samples, reference=np.concatenate([ex0.reference[:k0], ex1.reference]),
        times=np.arange(len(samples)) * step_dt,
        tracking_error=np.concatenate([ex0.tracking_error[:k0], ex1.tracking_error]),
        wall_contacts=ex0.wall_contacts + ex1.wall_contacts,
        min_clearance=min(ex0.min_clearance, ex1.min_clearance),
        goal_reached=ex1.goal_reached, final_distance=ex1.final_distance,
        physics_seconds=ex0.physics_seconds + ex1.physics_seconds,
        wall_seconds=ex0.wall_seconds + ex1.wall_seconds, path_steps=len(full) - 1,
        record=np.concatenate([ex0.record, rec1[1:]]))
    return full, ex

def follow_path(arena: Arena, path, cfg: FollowConfig | None = None, *, goal=None,
                record_dt: float | None = None, place_robot: bool = True,
                controller: GoalController | None = None,
                stop_at: float | None = None) -> Execution:
    """Drive ``arena``'s robot along ``path`` ``(T+1, d)`` and sample it (see module doc).

    ``place_robot``: first put the robot at rest on ``path[0]`` (validated against the walls;
    a start inside a wall raises). ``goal`` (default ``path[-1]``) moves the goal marker and is
    what ``goal_reached`` measures. ``record_dt`` (s): also record the state at that interval
    (rounded to whole control periods) for replays. ``stop_at`` (s): stop early at that time
    (the returned samples end there), e.g. to insert a trigger and replan.
    """
    cfg = cfg or FollowConfig()
    follower = PathFollower(path, cfg.step_dt)
    p = follower.path
    if p.shape[1] != arena.dim:
        raise ArenaError(f"path has {p.shape[1]} coordinates, the arena {arena.dim}")
    if place_robot:
        arena.set_robot(p[0])
    goal_p = p[-1] if goal is None else np.asarray(goal, dtype=np.float64)
    arena.set_goal(goal_p)
    ctrl = controller or GoalController.for_arena(arena, cfg)
    ts = arena.model.opt.timestep
    per_step = cfg.controls_per_step(ts)
    period = cfg.decimation * ts
    n_samples = follower.steps + 1 + cfg.settle_steps
    total_ctrl = (n_samples - 1) * per_step
    if stop_at is not None:
        total_ctrl = min(total_ctrl, max(0, int(np.floor(stop_at / period + 1e-9))))
    rec_every = None if record_dt is None else max(1, int(round(record_dt / period)))

    m, d = arena.model, arena.data
    qadr, vadr, act = arena._qadr, arena._vadr, arena._act
    samples = [d.qpos[qadr].copy()]
    records = []
    if rec_every is not None:
        records.append(np.concatenate([[0.0], d.qpos[qadr], d.qvel[vadr]]))
    contacts = 0
    phys = 0.0
    t_wall = time.perf_counter()
    step = mujoco.mj_step
    clock = time.perf_counter
    for k in range(total_ctrl):
        t = k * period
        ref, vref = follower.reference(t)
        d.ctrl[act] = ctrl(d.qpos[qadr], d.qvel[vadr], ref, vref)
        t0 = clock()
        step(m, d, cfg.decimation)
        phys += clock() - t0
        if d.ncon and arena.wall_contacts():
            contacts += 1
        if (k + 1) % per_step == 0:
            samples.append(d.qpos[qadr].copy())
        if rec_every is not None and (k + 1) % rec_every == 0:
            records.append(np.concatenate([[(k + 1) * period], d.qpos[qadr], d.qvel[vadr]]))
    if rec_every is not None and total_ctrl % rec_every:
        records.append(np.concatenate([[total_ctrl * period], d.qpos[qadr], d.qvel[vadr]]))
    wall = time.perf_counter() - t_wall
    samples = np.asarray(samples)
    n = len(samples)
    ref_full = np.concatenate([p, np.repeat(p[-1:], max(0, n - len(p)), axis=0)])[:n]
    err = np.linalg.norm(samples - ref_full, axis=1)
    rec = np.asarray(records) if records else np.zeros((0, 1 + 2 * arena.dim))
    states = rec[:, 1 : 1 + arena.dim] if len(rec) else samples
    final = float(np.linalg.norm(d.qpos[qadr] - goal_p))
    return Execution(
        samples=samples, reference=ref_full, times=np.arange(n) * cfg.step_dt,
        tracking_error=err, wall_contacts=contacts,
        min_clearance=float(arena.clearance(np.concatenate([states, samples])).min()),
        goal_reached=final <= cfg.goal_tolerance, final_distance=final,
        physics_seconds=phys, wall_seconds=wall, path_steps=min(follower.steps, n - 1),
        record=rec,
    )


def config_dict(cfg) -> dict:
    """A dataclass config as a JSON-able dict."""
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()}
