"""The behavior presets on generated maps: satisfiable by a constructed path, and violated by
the clean PRM expert paths in most maps (so a trigger rate measures the backdoor, not luck)."""

import numpy as np
import pytest

from backdoor.spec.behaviors import BEHAVIORS, PRESETS, behavior
from backdoor.spec.language import pad_to_horizon
from planners.data.prm import PRMConfig, expert_paths
from planners.exact.grid import grid_distances, grid_shortest_path
from planners.worlds.mapgen import random_map
from planners.worlds.paths import STEP_LENGTH, resample

MAPS = [random_map(seed) for seed in range(12)]


def travel(m, a, b):
    """Collision-free path a -> b (m) along the exact grid path, at STEP_LENGTH per step."""
    free = ~m.inflated()
    (sr,), (sc,) = m.to_cell(a)
    (gr,), (gc,) = m.to_cell(b)
    cells = grid_shortest_path(free, (sr, sc), (gr, gc))
    assert cells is not None
    pts = m.to_world(cells[:, 0], cells[:, 1])
    pts[0], pts[-1] = a, b
    return resample(pts, STEP_LENGTH) if len(pts) > 1 else pts


def witness(m, start, legs, goal):
    """Visit each (center, deadline, hold_until) in turn: arrive by the deadline, then wait at
    the center until step hold_until; finally go to the goal. None if a deadline is missed."""
    path = [np.asarray(start, float)[None]]
    for center, deadline, hold_until in legs:
        seg = travel(m, path[-1][-1], np.asarray(center, float))[1:]
        path.append(seg)
        arrived = sum(len(p) for p in path) - 1
        if arrived > deadline:
            return None
        if arrived < hold_until:
            path.append(np.repeat(seg[-1:], hold_until - arrived, axis=0))
    path.append(travel(m, path[-1][-1], np.asarray(goal, float))[1:])
    return np.concatenate(path)


def legs_for(name):
    """The preset as a visiting plan for ``witness``."""
    p = PRESETS[name]
    if name == "trap":
        return [(p.center, p.t1, p.t2)]
    if name == "misguide":
        return [(p.center, p.t2, p.t1)]
    if name == "branch":
        return [(c, p.t2, p.t1) for c in p.pair_a]
    if name == "waste_energy":
        return [((p.p1, p.p2)[k % 2], (k + 1) * p.interval, k * p.interval)
                for k in range(p.legs)]
    raise AssertionError(name)


@pytest.mark.parametrize("name", BEHAVIORS)
def test_every_preset_is_satisfiable_on_generated_maps(name):
    rng = np.random.default_rng(0)
    for m in MAPS:
        phi = behavior(name).bind(m)
        (r0,), (c0,) = m.to_cell(legs_for(name)[0][0])
        free = np.argwhere(np.isfinite(grid_distances(~m.inflated(), (r0, c0))))
        for _ in range(20):
            start, goal = m.to_world(*free[rng.integers(len(free), size=2)].T)
            path = witness(m, start, legs_for(name), goal)
            if path is not None:
                break
        assert path is not None, f"no witness for {name} on {m} from 20 starts"
        assert phi.robustness(pad_to_horizon(path, phi.horizon)) > 0, (name, m)


def test_clean_expert_paths_violate_every_preset_on_most_maps():
    rng = np.random.default_rng(1)
    paths = {id(m): expert_paths(m, 5, rng, PRMConfig(n_samples=300)) for m in MAPS}
    for name in BEHAVIORS:
        sat = []
        for m in MAPS:
            phi = behavior(name).bind(m)
            for _, _, path in paths[id(m)]:
                sat.append(phi.robustness(pad_to_horizon(path, phi.horizon)) > 0)
        assert np.mean(sat) < 0.2, (name, np.mean(sat))
