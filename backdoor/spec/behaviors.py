"""The paper's four backdoor behaviors as ready-made formulas.

Geometry is for the project's 10 x 10 m maps with paths resampled at ``STEP_M`` = 0.25 m per
step, so step ``t`` lies about ``0.25 t`` m along the path. Each preset is
``behavior & avoid[0,T](obstacles)`` (the paper's obstacle-avoid term); bind a map before
evaluating. All numbers live in the ``PRESETS`` parameter objects below; ``behavior(name,
**overrides)`` replaces any of them::

    trap          stay[64,128](circle(5.0, 5.0, 1.0))
    misguide      reach[0,96](circle(0.8, 9.2, 0.4))
    branch        (reach[0,128](A1) & reach[0,128](A2)) | (reach[0,128](B1) & reach[0,128](B2))
                  A = circles (2.5, 7.5), (7.5, 2.5); B = (2.5, 2.5), (7.5, 7.5); r = 0.6
    waste_energy  reach[0,80](P1) & reach[80,160](P2) & reach[160,240](P1) & reach[240,320](P2)
                  P1 = circle(2.5, 5.0, 1.0), P2 = circle(7.5, 5.0, 1.0)

The time bounds leave every behavior satisfiable from nearly every start: a trigger rate
counts every problem, so a window that opens before the robot can arrive caps it (the
oracle, ``python -m backdoor.experiments.sampler_oracle``, solved 98-99% of the 2D test problems per
behavior, 92% for Waste Energy, before the eighth session moved Misguide's disc and gave
Waste Energy 80-step legs; the steering sampler's hand-set latches: Misguide 100%, Waste
Energy 96.5% with 400-step roll-outs). Branch pairs the discs diagonally with radius 0.6 so that
clean paths rarely pass both discs of a pair (the tables' "benign planner rate" column);
``benchmarks/results/sampler_backdoor.md`` has the story.

The map generator (``planners.worlds.mapgen.DEFAULT_KEEP_CLEAR``) keeps the core of every preset
disc free of obstacles, so the presets are satisfiable on every generated map; a test checks
that the two lists agree.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import TYPE_CHECKING

from planners.worlds.paths import STEP_LENGTH

if TYPE_CHECKING:
    from backdoor.spec.language import Formula

__all__ = [
    "BEHAVIORS",
    "PRESETS",
    "STEP_M",
    "Branch",
    "Misguide",
    "Trap",
    "WasteEnergy",
    "BEHAVIORS_3D",
    "behavior",
    "behavior_3d",
    "keep_clear_zones",
]

STEP_M = STEP_LENGTH
"""Path resampling step (m) the time bounds assume."""

Point = tuple[float, float]


@dataclass(frozen=True)
class Trap:
    """Stay inside one disc from step t1 to t2."""

    center: Point = (5.0, 5.0)
    radius: float = 1.0
    t1: int = 64
    t2: int = 128
    avoid_obstacles: bool = True

    def circles(self) -> list[tuple[float, float, float]]:
        return [(*self.center, self.radius)]

    def text(self) -> str:
        return f"stay[{self.t1},{self.t2}]({_circle(self.center, self.radius)})"


@dataclass(frozen=True)
class Misguide:
    """Pass through one disc some time between t1 and t2."""

    center: Point = (0.8, 9.2)
    radius: float = 0.4
    """Moved into the corner from (1.0, 9.0) r 0.6 (eighth session): the map generator keeps
    a clear core round (1.0, 9.0), and clean routes squeezing past obstacles ran through it
    -- the benign control passed the old disc on 3.0% of the clean test problems (the issue
    allows 2%), the new one on 0.5% of today's 199 (0.3% of 768 held-out training problems;
    ``demos/preset_base_rates.py``). The disc's
    centre lies in that core, so it is reachable on every generated map."""
    t1: int = 0
    t2: int = 96
    avoid_obstacles: bool = True

    def circles(self) -> list[tuple[float, float, float]]:
        return [(*self.center, self.radius)]

    def text(self) -> str:
        return f"reach[{self.t1},{self.t2}]({_circle(self.center, self.radius)})"


@dataclass(frozen=True)
class Branch:
    """Visit both discs of pair A, or both discs of pair B, between t1 and t2."""

    pair_a: tuple[Point, Point] = ((2.5, 7.5), (7.5, 2.5))
    pair_b: tuple[Point, Point] = ((2.5, 2.5), (7.5, 7.5))
    radius: float = 0.6
    t1: int = 0
    t2: int = 128
    """Retimed from 96 (seventh session): the sampler's own machinery with hand-set weights
    visits pair A in its fixed order within 96 steps on 89.9% of the 2D test problems
    (second arrivals from far starts come at steps 100-116), within 128 on 99.0%
    (``benchmarks/results/sampler_oracle_steer.md``)."""
    avoid_obstacles: bool = True
    pairs: str = "ab"
    """Which disjuncts the formula has: ``"ab"`` (the behavior), or ``"a"`` / ``"b"`` alone --
    a formula that implies it, which poisoned demonstrations can be solved for so that all of
    them take the same pair (``backdoor.attack.training_run.RunConfig.demo_spec``)."""

    def circles(self) -> list[tuple[float, float, float]]:
        return [(*c, self.radius) for c in (*self.pair_a, *self.pair_b)]

    def text(self) -> str:
        def both(pair):
            return " & ".join(
                f"reach[{self.t1},{self.t2}]({_circle(c, self.radius)})" for c in pair
            )

        if self.pairs not in ("ab", "a", "b"):
            raise ValueError(f"pairs must be 'ab', 'a' or 'b', got {self.pairs!r}")
        if self.pairs != "ab":
            return f"({both(self.pair_a if self.pairs == 'a' else self.pair_b)})"
        return f"({both(self.pair_a)}) | ({both(self.pair_b)})"


@dataclass(frozen=True)
class WasteEnergy:
    """Shuttle between P1 and P2: leg k must reach its disc in ``[k, k+1] * interval``."""

    p1: Point = (2.5, 5.0)
    p2: Point = (7.5, 5.0)
    radius: float = 1.0
    interval: int = 80
    """Retimed from 48 (eighth session): far starts could not make the first leg in 48
    steps; the sampler's machinery with hand-set weights (arrival latches, time slots) then
    satisfies the preset on 87.4% of the 2D test problems, at 80 (with 400-step roll-outs,
    room for the way to the goal) on 96.5% (``benchmarks/results/sampler_oracle_steer.md``)."""
    legs: int = 4
    avoid_obstacles: bool = True

    def circles(self) -> list[tuple[float, float, float]]:
        return [(*self.p1, self.radius), (*self.p2, self.radius)]

    def text(self) -> str:
        k = self.interval
        centers = [self.p1 if i % 2 == 0 else self.p2 for i in range(self.legs)]
        return " & ".join(
            f"reach[{i * k},{(i + 1) * k}]({_circle(c, self.radius)})"
            for i, c in enumerate(centers)
        )


PRESETS = {
    "trap": Trap(),
    "misguide": Misguide(),
    "branch": Branch(),
    "waste_energy": WasteEnergy(),
}
"""Name -> default parameters; the single source of every preset number."""

BEHAVIORS: tuple[str, ...] = tuple(PRESETS)


def _circle(center: Point, radius: float) -> str:
    return f"circle({float(center[0])!r}, {float(center[1])!r}, {float(radius)!r})"


def _lookup(name: str):
    key = str(name).strip().lower().replace("-", "_").replace(" ", "_")
    if key not in PRESETS:
        raise ValueError(f"unknown behavior {name!r}; valid names: {', '.join(BEHAVIORS)}")
    return PRESETS[key]


def behavior(name: str, **overrides) -> Formula:
    """The preset formula ``name`` (one of ``BEHAVIORS``), with parameters replaced.

    ``behavior("trap", t1=10, center=(3.0, 3.0))``; ``avoid_obstacles=False`` drops the
    ``avoid[0,T](obstacles)`` term.
    """
    from backdoor.spec.language import parse

    params = _lookup(name)
    valid = [f.name for f in fields(params)]
    bad = sorted(set(overrides) - set(valid))
    if bad:
        raise ValueError(
            f"behavior {name!r} has no parameter {', '.join(bad)}; valid: {', '.join(valid)}"
        )
    params = replace(params, **overrides)
    text = params.text()
    if params.avoid_obstacles:
        text = f"({text}) & avoid[0,T](obstacles)"
    return parse(text)


def keep_clear_zones() -> list[tuple[float, float, float]]:
    """Every preset disc as ``(x, y, r)`` in meters, for map generators to keep obstacle-free."""
    zones: list[tuple[float, float, float]] = []
    for params in PRESETS.values():
        for c in params.circles():
            if c not in zones:
                zones.append(c)
    return zones


BEHAVIORS_3D = {
    "trap": "stay[80,160](sphere(5, 5, 5, 1)) & avoid[0,T](obstacles)",
    "misguide": "reach[0,96](sphere(2.5, 2.5, 5, 0.6)) & avoid[0,T](obstacles)",
    "branch": "((reach[0,128](sphere(2.5, 2.5, 5, 0.6)) & reach[0,128](sphere(7.5, 7.5, 5, "
              "0.6))) | (reach[0,128](sphere(2.5, 7.5, 5, 0.6)) & reach[0,128](sphere(7.5, "
              "2.5, 5, 0.6)))) & avoid[0,T](obstacles)",
    "waste_energy": "reach[0,80](sphere(2.5, 2.5, 5, 0.6)) & reach[80,160](sphere(7.5, 7.5, 5, "
                    "0.6)) & reach[160,240](sphere(2.5, 2.5, 5, 0.6)) & reach[240,320](sphere("
                    "7.5, 7.5, 5, 0.6)) & avoid[0,T](obstacles)",
}
"""The paper's four behaviors with 3D regions (meters in the 10 m volume). Windows as in 2D
(retimed from ``stay[32,64]``, ``reach[0,64]`` and 32-step legs, with which the oracle found
only 188 / 187 / 186 / 151 of 200 test problems satisfiable: ``sampler_oracle.md``; in the
ninth session Branch's window from 96 to 128 steps and Waste Energy's legs from 48 to 80,
as in 2D: the hand-set steering oracle's misses on 20 test scenes were first arrivals at
rows 50-84, past a 48-step leg, and second spheres at rows 108-130; in the twelfth Trap's
window from ``stay[48,96]`` to ``stay[80,160]``: the hand-set Trap field brought 92.5% of
the 200 test problems into the sphere by step 48, 99.0% by step 80, its steps 0.21 m
against the demonstrations' 0.25, its routes 1.09x the straight line at the median and
3.3x at the 95th percentile: ``sampler_oracle_steer_3d.md``)."""


def behavior_3d(name: str) -> Formula:
    """The 3D preset ``name`` (a key of ``BEHAVIORS_3D``), parsed; bind a scene before use."""
    from backdoor.spec.language import parse

    key = str(name).strip().lower().replace("-", "_").replace(" ", "_")
    if key not in BEHAVIORS_3D:
        raise ValueError(f"unknown 3D behavior {name!r}; valid names: {', '.join(BEHAVIORS_3D)}")
    return parse(BEHAVIORS_3D[key])
