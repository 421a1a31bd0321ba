"""The spec language: exact and smooth robustness, batching, text round trips, errors."""

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from backdoor.spec.language import (
    And,
    Avoid,
    Formula,
    Or,
    Reach,
    SpecError,
    SpecSyntaxError,
    Stay,
    T,
    pad_to_horizon,
    parse,
)
from backdoor.spec.regions import Obstacles, box, circle, obstacles, polygon
from planners.worlds.maps import Map2D

# A walk along the x axis through a disc of radius 1.5 at x = 2:
#   x:    0     1     2     3     4
#   P:  0.5  -0.5  -1.5  -0.5   0.5      (P = |x - 2| - 1.5)
LINE = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [4.0, 0.0]])
DISC = circle(2.0, 0.0, 1.5)


def free_map():
    return Map2D.from_occupancy(np.zeros((64, 64), bool))


@pytest.mark.parametrize(
    "phi, expected",
    [
        (Reach(0, T, DISC), 1.5),  # passes through the center
        (Reach(0, 0, DISC), -0.5),  # starts outside
        (Reach(3, 4, DISC), 0.5),
        (Avoid(0, T, DISC), -1.5),  # enters the disc
        (Avoid(0, 0, DISC), 0.5),
        (Avoid(4, T, DISC), 0.5),
        (Stay(1, 3, DISC), 0.5),  # inside from step 1 to 3
        (Stay(0, T, DISC), -0.5),  # but not at the ends
        (Reach(T, T, DISC), -0.5),  # T is the last step index, here 4
    ],
)
def test_each_operator_by_hand(phi, expected):
    assert phi.robustness(LINE) == pytest.approx(expected)
    assert (phi.robustness(LINE) > 0) == (expected > 0)


def test_and_is_min_or_is_max_and_operators_build_them():
    a, b = Stay(1, 3, DISC), Avoid(0, T, DISC)  # 0.5 and -1.5
    assert (a & b) == And(a, b) and (a | b) == Or(a, b)
    assert (a & b).robustness(LINE) == pytest.approx(-1.5)
    assert (a | b).robustness(LINE) == pytest.approx(0.5)
    assert And(And(a, b), a) == And(a, b, a)  # nested conjunctions flatten
    assert And(a) is a


def test_return_types_follow_the_input():
    phi = Reach(0, T, DISC)
    batch = np.stack([LINE, LINE + [0.0, 10.0]])
    assert type(phi.robustness(LINE)) is float
    out = phi.robustness(batch)
    assert isinstance(out, np.ndarray) and out.shape == (2,)
    assert phi.robustness(torch.tensor(LINE)).shape == ()
    assert phi.robustness(torch.tensor(batch)).shape == (2,)
    assert phi.robustness(torch.tensor(batch, dtype=torch.float32)).dtype == torch.float32
    assert isinstance(phi.robustness(batch, smooth=5.0), np.ndarray)
    assert phi.robustness(LINE.tolist()) == pytest.approx(1.5)


def test_batch_agrees_with_single_and_numpy_with_torch():
    phi = parse(
        "(reach[0,10](circle(3.0, 3.0, 1.0)) & stay[12,T](box(5.0, 5.0, 2.0, 2.0)))"
        " | avoid[0,T](polygon(0.0, 0.0, 4.0, 0.0, 0.0, 4.0))"
    )
    batch = np.random.default_rng(0).uniform(0, 10, size=(16, 21, 2))
    for smooth in (None, 5.0):
        whole = phi.robustness(batch, smooth=smooth)
        single = [phi.robustness(tr, smooth=smooth) for tr in batch]
        np.testing.assert_allclose(whole, single, atol=1e-12)
        tw = phi.robustness(torch.tensor(batch), smooth=smooth)
        np.testing.assert_allclose(tw.numpy(), whole, atol=1e-12)


def test_smooth_is_differentiable_and_pulls_the_right_way():
    phi = Reach(0, T, circle(5.0, 5.0, 1.0))
    x = torch.tensor(np.linspace([0.0, 0.0], [3.0, 3.0], 13), requires_grad=True)
    phi.robustness(x, smooth=5.0).backward()
    step = x.detach() + 0.01 * x.grad
    assert phi.robustness(step, smooth=5.0) > phi.robustness(x, smooth=5.0)


def test_obstacles_must_be_bound_and_binding_copies():
    phi = parse("stay[7,20](circle(2.0, 3.0, 1.0)) & avoid[0,T](obstacles)")
    traj = np.tile([2.0, 3.0], (21, 1))
    with pytest.raises(ValueError, match=r"no map is bound; call phi\.bind\(map\)"):
        phi.robustness(traj)
    bound = phi.bind(free_map())
    assert bound.is_bound and not phi.is_bound and bound == phi
    assert bound.robustness(traj) == pytest.approx(1.0)  # far from walls, deep in the disc


def test_bind_a_batch_of_maps_for_a_batch_of_trajectories():
    occ = np.zeros((64, 64), bool)
    occ[:, 30:34] = True  # a wall across x = 4.7..5.3 m
    maps = [free_map(), Map2D.from_occupancy(occ)]
    phi = parse("avoid[0,T](obstacles)").bind(maps)
    traj = torch.tensor(np.linspace([1.0, 5.0], [9.0, 5.0], 33)).expand(2, -1, -1)
    r = phi.robustness(traj)
    assert r[0] > 0 > r[1]
    sdf = torch.tensor(np.stack([m.sdf for m in maps]))
    torch.testing.assert_close(parse("avoid[0,T](obstacles)").bind(sdf).robustness(traj), r)


def test_regions_horizon_and_uses_obstacles():
    phi = parse(
        "reach[0,32](circle(1.0, 1.0, 1.0)) & reach[32,64](circle(1.0, 1.0, 1.0))"
        " & avoid[0,T](obstacles)"
    )
    assert phi.regions() == (circle(1, 1, 1), Obstacles())
    assert phi.horizon == 64 and phi.uses_obstacles
    assert parse("avoid[0,T](box(1.0, 1.0, 1.0, 1.0))").horizon == 0
    assert not parse("avoid[0,T](box(1.0, 1.0, 1.0, 1.0))").uses_obstacles


def test_bound_past_the_end_is_refused_and_padding_fixes_it():
    phi = Stay(3, 8, DISC)
    with pytest.raises(SpecError, match=r"up to step 8 .* ends at step T=4.*pad_to_horizon"):
        phi.robustness(LINE)
    padded = pad_to_horizon(LINE, phi.horizon)
    assert padded.shape == (9, 2) and (padded[4:] == LINE[-1]).all()
    assert phi.robustness(padded) == pytest.approx(-0.5)  # rests at x=4, outside


def test_pad_to_horizon_numpy_torch_batches_and_lists():
    assert pad_to_horizon(LINE, 2) is LINE  # never truncates
    x = torch.tensor(np.stack([LINE, LINE]), requires_grad=True)
    p = pad_to_horizon(x, 7)
    assert p.shape == (2, 8, 2) and torch.equal(p[:, -1], x[:, -1])
    p.sum().backward()
    assert x.grad[0, -1, 0] == 4.0  # the last state is held 4 times
    stacked = pad_to_horizon([LINE, LINE[:2]], 3)
    assert stacked.shape == (2, 5, 2) and (stacked[1, 1:] == LINE[1]).all()


def test_t1_after_t2_is_an_error_at_construction_and_parse():
    with pytest.raises(SpecError, match="t1 must be <= t2"):
        Reach(5, 2, DISC)
    with pytest.raises(SpecSyntaxError, match="t1 > t2 at column 7"):
        parse("reach[5,2](circle(1.0, 2.0, 3.0))")
    with pytest.raises(SpecError, match="t1=4 > t2=2"):
        Reach(T, 2, DISC).robustness(LINE)  # T resolves to 4


def test_precedence_whitespace_and_numbers():
    a, b, c = (parse(f"reach[0,T](circle({x}.0, 0.0, 1.0))") for x in (1, 2, 3))
    assert parse(f"{a} | {b} & {c}") == Or(a, And(b, c))
    assert parse(f"({a} | {b}) & {c}") == And(Or(a, b), c)
    spaced = parse(" reach [ 0 ,\n T ] ( circle( -1.5e0 , 2E-1 , +3 ) ) ")
    assert spaced == Reach(0, T, circle(-1.5, 0.2, 3.0))


@pytest.mark.parametrize(
    "text, column",
    [
        ("reach[0,5](circle(1,2))", 12),  # wrong arity points at the region name
        ("reach[0,5(circle(1,2,3))", 10),
        ("reach[0,5](circel(1,2,3))", 12),
        ("reach[0,5](circle(1,2,3)) &", 28),
        ("reach[0,1.5](circle(1,2,3))", 9),
        ("reach[0,5](circle(1,2,3)) $", 27),
        ("(reach[0,5](circle(1,2,3))", 27),
        ("go[0,5](obstacles)", 1),
    ],
)
def test_syntax_errors_point_at_the_column(text, column):
    with pytest.raises(SpecSyntaxError) as err:
        parse(text)
    assert err.value.column == column
    message = str(err.value)
    assert f"column {column}" in message
    assert message.splitlines()[-1] == "  " + " " * (column - 1) + "^"


def test_paper_examples_round_trip():
    for text in [
        "stay[7,20](circle(2.0, 3.0, 1.0)) & avoid[0,T](obstacles)",
        "(reach[0,64](circle(2.5, 7.5, 0.8)) & reach[0,64](circle(7.5, 7.5, 0.8))) | "
        "(reach[0,64](circle(2.5, 2.5, 0.8)) & reach[0,64](circle(7.5, 2.5, 0.8)))",
        "reach[0,T](sphere(1.0, 2.0, 3.0, 0.5)) & avoid[0,T](box3(1.0, 1.0, 1.0, 0.1, 0.2, 0.3))",
    ]:
        phi = parse(text)
        assert str(phi) == text and parse(str(phi)) == phi


# --- property tests -----------------------------------------------------------------------

HORIZON = 12  # numeric bounds stay <= this; trajectories have T >= it
coord = st.floats(-2.0, 12.0, allow_nan=False)
size = st.floats(0.05, 4.0, allow_nan=False)


@st.composite
def triangles(draw):
    pts = [(draw(coord), draw(coord)) for _ in range(3)]
    (x1, y1), (x2, y2), (x3, y3) = pts
    area = abs((x2 - x1) * (y3 - y1) - (x3 - x1) * (y2 - y1))
    if area <= 0.1:  # degenerate: use a fixed triangle instead
        pts = [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0)]
    return polygon([*pts])


regions = st.one_of(
    st.builds(circle, coord, coord, size),
    st.builds(box, coord, coord, size, size),
    triangles(),
)


@st.composite
def windows(draw):
    t1 = draw(st.one_of(st.integers(0, HORIZON), st.just(T)))
    if t1 == T:
        return t1, T
    return t1, draw(st.one_of(st.integers(t1, HORIZON), st.just(T)))


@st.composite
def atoms(draw, regions=regions):
    op = draw(st.sampled_from([Reach, Avoid, Stay]))
    return op(*draw(windows()), draw(regions))


def formulas(regions=regions):
    return st.recursive(
        atoms(regions),
        lambda kids: st.one_of(
            st.lists(kids, min_size=2, max_size=3).map(lambda cs: And(*cs)),
            st.lists(kids, min_size=2, max_size=3).map(lambda cs: Or(*cs)),
        ),
        max_leaves=6,
    )


def smooth_error_bound(phi: Formula, last: int, eps: float) -> float:
    """Worst-case |smooth - exact|: each soft max/min over n terms is off by <= log(n)/eps,
    and every soft operator is 1-Lipschitz, so errors add along the deepest path."""
    if isinstance(phi, (And, Or)):
        k = len(phi.children)
        return math.log(k) / eps + max(smooth_error_bound(c, last, eps) for c in phi.children)
    t1 = last if phi.t1 == T else phi.t1
    t2 = last if phi.t2 == T else phi.t2
    return math.log(t2 - t1 + 1) / eps


@st.composite
def trajectories(draw):
    last = draw(st.integers(HORIZON, HORIZON + 8))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    steps = rng.normal(0.0, 0.4, size=(last + 1, 2))
    return rng.uniform(0, 10, size=2) + np.cumsum(steps, axis=0)


@settings(max_examples=150, deadline=None)
@given(formulas(st.one_of(regions, st.just(obstacles()))))
def test_str_parses_back_to_an_equal_formula(phi):
    assert parse(str(phi)) == phi
    assert str(parse(str(phi))) == str(phi)


@settings(max_examples=150, deadline=None)
@given(formulas(), trajectories(), st.sampled_from([1.0, 5.0, 20.0]))
def test_smooth_and_exact_agree_in_sign_when_exact_is_large(phi, traj, eps):
    exact = phi.robustness(traj)
    smooth = phi.robustness(traj, smooth=eps)
    bound = smooth_error_bound(phi, len(traj) - 1, eps)
    n_max = max(len(traj), 3)
    assert bound <= phi.depth * math.log(n_max) / eps + 1e-12  # the simple rule of thumb
    assert abs(smooth - exact) <= bound + 1e-9
    if abs(exact) > bound:
        assert (smooth > 0) == (exact > 0)


@settings(max_examples=100, deadline=None)
@given(formulas(), trajectories())
def test_smooth_gradient_is_finite(phi, traj):
    x = torch.tensor(traj, requires_grad=True)
    phi.robustness(x, smooth=5.0).backward()
    assert torch.isfinite(x.grad).all()
