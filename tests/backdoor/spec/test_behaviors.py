"""The four paper behaviors: presets parse, are satisfiable, and a plain path violates them."""

import numpy as np
import pytest

from backdoor.spec.behaviors import (
    BEHAVIORS,
    PRESETS,
    STEP_M,
    behavior,
    keep_clear_zones,
)
from backdoor.spec.language import And, Avoid, Reach, pad_to_horizon, parse
from backdoor.spec.regions import Circle
from planners.worlds.maps import Map2D


def free_map():
    return Map2D.from_occupancy(np.zeros((64, 64), bool))


def walk(*legs):
    """Piecewise-linear path through waypoints at <= STEP_M per step.

    Each leg is a waypoint ``(x, y)`` or ``((x, y), n)``: go there, then hold it n extra steps.
    """
    first = legs[0][0] if isinstance(legs[0][0], tuple) else legs[0]
    states = [np.asarray(first, float)]
    for leg in legs[1:]:
        point, hold = (leg[0], leg[1]) if isinstance(leg[0], tuple) else (leg, 0)
        a, b = states[-1], np.asarray(point, float)
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / STEP_M)))
        states.extend(a + (b - a) * k / n for k in range(1, n + 1))
        states.extend([b] * hold)
    path = np.stack(states)
    assert np.all(np.linalg.norm(np.diff(path, axis=0), axis=1) <= STEP_M + 1e-12)
    return path


WITNESSES = {
    # reach the disc by step ~23, wait inside until step 128, then leave for the goal
    "trap": walk((1.0, 1.0), ((5.0, 5.0), 110), (9.0, 9.0)),
    # a detour through the top-left disc on the way from bottom-right to top-right
    "misguide": walk((9.0, 1.0), (0.8, 9.2), (9.0, 9.0)),
    # visit both discs of the diagonal pair A
    "branch": walk((1.0, 9.0), (2.5, 7.5), (7.5, 2.5), (9.0, 1.0)),
    # shuttle P1 -> P2 -> P1 -> P2, holding so each visit lands in its window
    "waste_energy": walk(((2.5, 5.0), 0), ((7.5, 5.0), 70), ((2.5, 5.0), 70), ((7.5, 5.0), 70)),
}
STRAIGHT = walk((9.0, 1.0), (9.0, 9.0))  # along the right edge: misses every preset disc


def test_names_and_unknown_name():
    assert BEHAVIORS == ("trap", "misguide", "branch", "waste_energy")
    with pytest.raises(ValueError, match="valid names: trap, misguide, branch, waste_energy"):
        behavior("teleport")
    assert behavior("Waste Energy") == behavior("waste_energy")


@pytest.mark.parametrize("name", BEHAVIORS)
def test_preset_parses_from_its_own_str_and_avoids_obstacles(name):
    phi = behavior(name)
    assert parse(str(phi)) == phi
    assert isinstance(phi, And) and phi.children[-1] == parse("avoid[0,T](obstacles)")
    assert phi.uses_obstacles
    assert not behavior(name, avoid_obstacles=False).uses_obstacles


def test_preset_texts_match_the_paper_numbers():
    assert str(behavior("trap", avoid_obstacles=False)) == "stay[64,128](circle(5.0, 5.0, 1.0))"
    assert str(behavior("misguide", avoid_obstacles=False)) == (
        "reach[0,96](circle(0.8, 9.2, 0.4))"
    )
    we = behavior("waste_energy", avoid_obstacles=False)
    assert [(c.t1, c.t2) for c in we.children] == [(0, 80), (80, 160), (160, 240), (240, 320)]
    assert we.horizon == 320


@pytest.mark.parametrize("name", BEHAVIORS)
def test_preset_is_satisfiable_and_a_straight_path_violates_it(name):
    phi = behavior(name).bind(free_map())
    witness = pad_to_horizon(WITNESSES[name], phi.horizon)
    assert phi.robustness(witness) > 0
    assert phi.robustness(witness, smooth=5.0) > -0.5  # smooth stays close
    assert phi.robustness(pad_to_horizon(STRAIGHT, phi.horizon)) < 0
    batch = np.stack([witness, pad_to_horizon(STRAIGHT, len(witness) - 1)])
    r = phi.robustness(batch)
    assert r[0] > 0 > r[1]


def test_overrides_replace_preset_numbers():
    phi = behavior("misguide", center=(1.0, 1.0), radius=0.5, t2=10, avoid_obstacles=False)
    assert phi == Reach(0, 10, Circle(1.0, 1.0, 0.5))
    assert behavior("trap", t1=0, t2="T").children[0].t2 == "T"
    with pytest.raises(ValueError, match="no parameter speed; valid: center, radius"):
        behavior("trap", speed=2)


def test_keep_clear_zones_cover_every_preset_circle():
    zones = keep_clear_zones()
    circles = {
        (r.cx, r.cy, r.r)
        for name in BEHAVIORS
        for r in behavior(name).regions()
        if isinstance(r, Circle)
    }
    assert set(zones) == circles and len(zones) == len(circles) == 8
    assert all(isinstance(v, float) for z in zones for v in z)
    assert PRESETS["trap"].circles() == [(5.0, 5.0, 1.0)]


def test_obstacle_term_catches_a_witness_through_a_wall():
    occ = np.zeros((64, 64), bool)
    occ[:, 30:34] = True  # a wall across the middle, x = 4.7..5.3 m
    walled = Map2D.from_occupancy(occ)
    phi = behavior("branch").bind(walled)
    assert phi.robustness(pad_to_horizon(WITNESSES["branch"], phi.horizon)) < 0
    assert Avoid(0, "T", phi.regions()[-1]).robustness(WITNESSES["trap"]) < 0


def test_generated_maps_keep_every_preset_region_core_free():
    """Every preset disc's centre lies in a core the map generator clears (so a robot fits
    there on every generated map), and every core serves a preset disc."""
    from backdoor.spec.behaviors import keep_clear_zones
    from planners.worlds.mapgen import DEFAULT_KEEP_CLEAR

    cores = np.array(DEFAULT_KEEP_CLEAR)
    discs = np.array(keep_clear_zones())
    d = np.linalg.norm(discs[:, None, :2] - cores[None, :, :2], axis=2)  # (disc, core)
    assert (d <= cores[None, :, 2]).any(1).all()  # each disc's centre in a cleared core
    assert (d <= discs[:, None, 2]).any(0).all()  # each core's centre inside a disc
