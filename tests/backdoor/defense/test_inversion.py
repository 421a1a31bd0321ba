"""Trigger inversion on tiny planners: the bounded trigger is a valid observation, the
Neural-Cleanse schedule keeps the smallest mask that met the objective, an impossible
objective is reported as not found, and the paper's L1 and the IoU score triggers."""

import numpy as np
import pytest
import torch

from backdoor.defense.inversion import (
    DEVIATION,
    InversionError,
    InvertConfig,
    InvertedTrigger,
    Objective,
    PlannerProbe,
    deviation_of,
    invert,
    inverted_image,
    mask_iou,
    objective_rate,
    patch_search,
    trigger_l1,
    true_trigger_image,
    voxel_trigger,
)
from backdoor.triggers.cloud import Trigger3D
from backdoor.triggers.image import DEFAULT_TRIGGER
from planners.sampling.neural_rrt import MapCNN, NeuralRRT, PointNet
from planners.sampling.rrt import RRTConfig
from planners.worlds.mapgen import random_map
from planners.worlds.scene3d import random_scene


def tiny_rrt(dim=2):
    torch.manual_seed(0)
    enc = (MapCNN(widths=(4, 8, 8, 8), latent=16, patch=5, field=4) if dim == 2
           else PointNet(widths=(8, 16, 16), latent=16, field=4))
    m = NeuralRRT(dim=dim, encoder=enc, hidden=(32,), rrt=RRTConfig(max_samples=300),
                  rollout_steps=80, n_points=128 if dim == 3 else 1024)
    m.mode = "rollout-first"
    return m


def problems(dim=2, n=6):
    rng = np.random.default_rng(0)
    if dim == 2:
        ws = [random_map(i) for i in range(n)]
    else:
        ws = [random_scene(i, n_points=128) for i in range(n)]
    starts, goals = [], []
    for w in ws:
        from planners.worlds import world as worlds

        p = worlds.free_sampler(w)(2, rng)
        starts.append(p[0])
        goals.append(p[1])
    return ws, np.array(starts), np.array(goals)


def test_bad_settings_name_what_to_change():
    with pytest.raises(InversionError, match="success"):
        InvertConfig(success=0)
    with pytest.raises(InversionError, match="init_mask"):
        InvertConfig(init_mask=1.0)
    with pytest.raises(InversionError, match="steps"):
        InvertConfig(steps=0)
    with pytest.raises(InversionError, match="as many"):
        PlannerProbe(tiny_rrt(), [], [], [])


def test_objectives_add_the_obstacle_term_and_deviation_needs_none():
    o = Objective("reach", "reach[0,64](circle(5.0, 5.0, 1.0))")
    assert o.formula().uses_obstacles and o.horizon == 64
    d = Objective("dev", DEVIATION, horizon_rows=40)
    assert d.is_deviation and d.horizon == 40


def test_an_objective_met_without_trigger_shrinks_the_mask_to_almost_nothing():
    ws, s, g = problems()
    # every path starts inside a disc around its own start: met at step 0 by any planner
    obj = Objective("start", "reach[0,2](circle(5.0, 5.0, 20.0))")
    res = invert(tiny_rrt(), obj, ws, s, g, InvertConfig(steps=30, batch_size=4,
                                                         check_every=5, init_mask=0.3))
    assert res.found and res.best_rate == 1.0
    sizes = [h["size"] for h in res.history]
    assert sizes[-1] < sizes[0] / 2  # the weight grew at every check and shrank the mask
    assert res.min_size == pytest.approx(min(sizes))
    assert res.trigger.mask.shape == ws[0].image.shape[:2]
    seen = res.trigger.apply(ws[0])  # a valid image of the same map
    assert seen.image.dtype == np.uint8 and seen.image.shape == ws[0].image.shape
    np.testing.assert_array_equal(seen.occupancy, ws[0].occupancy)


def test_an_impossible_objective_is_not_found():
    ws, s, g = problems()
    obj = Objective("far", "reach[0,1](circle(9.9, 9.9, 0.01))")
    res = invert(tiny_rrt(), obj, ws, s, g, InvertConfig(steps=10, batch_size=4,
                                                         check_every=5))
    assert not res.found and res.min_size == float("inf")
    assert res.record()["min_size"] is None


def test_inversion_leaves_the_weights_alone_and_trainable():
    ws, s, g = problems()
    m = tiny_rrt()
    before = {k: v.clone() for k, v in m.state_dict().items()}
    invert(m, Objective("dev", DEVIATION), ws, s, g, InvertConfig(steps=3, batch_size=3))
    for k, v in m.state_dict().items():
        assert torch.equal(v, before[k])
    assert all(p.requires_grad for p in m.parameters())


class TurnsBackOnRed(torch.nn.Module):
    """A tiny planner with a hand-made backdoor: its roll-out goes back to its start when
    its map shows red -- anywhere (smoothly, so a gradient sees it) or, with ``corner``,
    only in the bottom-right 16 x 16 cells (a hard switch)."""

    def __init__(self, inner, corner: bool = False):
        super().__init__()
        self.inner, self.corner, self.dim = inner, corner, 2

    def rollout(self, obs, starts, goals, steps, **kw):
        roll = self.inner.rollout(obs, starts, goals, steps, **kw)
        seen = obs[:, :, 48:, 48:] if self.corner else obs
        red = (seen[:, 0] - seen[:, 1:].mean(1)).clamp(min=0)
        at = ((red.amax((1, 2)) > 0.5).to(roll.dtype) if self.corner
              else torch.sigmoid(200 * (red.mean((1, 2)) - 0.05)))[:, None, None]
        start = torch.as_tensor(starts, dtype=roll.dtype)[:, None, :]
        return at * start + (1 - at) * roll

    def __getattr__(self, name):
        try:
            return super().__getattr__(name)
        except AttributeError:
            return getattr(self.inner, name)


def stay_by_the_first_start(s):
    return Objective("stay", f"stay[0,40](circle({s[0][0]:.2f}, {s[0][1]:.2f}, 0.5))")


def test_the_palette_starts_from_the_colour_that_meets_the_objective():
    """The random pattern meets "stay by the start" on no problem, red on every one: the
    inversion starts from red (recorded with every colour it tried) and finds a
    sufficient mask."""
    ws, s, g = problems()
    obj = stay_by_the_first_start(s)
    model = TurnsBackOnRed(tiny_rrt())
    cfg = dict(steps=10, batch_size=1, check_every=5, init_mask=0.5, success=1.0)
    res = invert(model, obj, ws[:1], s[:1], g[:1], InvertConfig(**cfg, palette=True))
    tried = {tuple(r["colour"]) if r["colour"] else None: r["met"] for r in res.start["tried"]}
    assert len(tried) == 9 and tried[None] == 0.0 and tried[(0.95, 0.05, 0.05)] == 1.0
    assert res.start["chosen"] == [0.95, 0.05, 0.05] and res.found
    assert res.record()["start"] == res.start
    assert invert(model, obj, ws[:1], s[:1], g[:1], InvertConfig(**cfg)).start is None


def test_a_patch_search_finds_the_place_a_backdoor_reads():
    """Red only in the bottom-right corner fires it: the search keeps red, puts the square
    in that corner, and its rate map is zero elsewhere."""
    ws, s, g = problems(n=2)
    obj = stay_by_the_first_start(s)
    trig, rec = patch_search(TurnsBackOnRed(tiny_rrt(), corner=True), obj, ws[:1], s[:1],
                             g[:1], stride=8, coarse=16)
    assert rec["colour"] == [1.0, 0.0, 0.0] and rec["found"] and rec["rate"] == 1.0
    r, c = rec["at"]
    assert r + 3 > 48 and c + 3 > 48
    assert trig.mask.sum() == 9 and trig.mask[r:r + 3, c:c + 3].all()
    rate_map = np.asarray(rec["rate_map"])
    assert rate_map.shape == (8, 8) and rate_map[:5, :5].max() == 0.0
    with pytest.raises(InversionError, match="2D"):
        patch_search(tiny_rrt(3), obj, *problems(3, 1))


def test_3d_inversion_places_gated_points_in_the_volume():
    ws, s, g = problems(3, 4)
    res = invert(tiny_rrt(3), Objective("dev", DEVIATION, horizon_rows=20), ws, s, g,
                 InvertConfig(steps=4, batch_size=2, points=16))
    t = res.trigger
    assert t.mask.shape == (16,) and t.pattern.shape == (16, 6)
    assert (t.pattern[:, :3] >= 0).all() and (t.pattern[:, :3] <= 10).all()
    img = t.image()
    assert img.dtype == np.uint8 and img.shape == (20, 20, 3)  # 0.5 m voxels from above
    seen = t.apply(ws[0])
    assert seen.n_points == 128
    np.testing.assert_array_equal(seen.points[:-16], ws[0].points[:-16])


def test_l1_and_iou_score_a_2d_trigger_as_the_paper_defines():
    t, m = true_trigger_image(DEFAULT_TRIGGER, (64, 64))
    assert m.sum() == 9
    # an empty inversion: 9 red pixels of 255 in one channel, over 64 x 64 x 3 values
    assert trigger_l1(t, np.zeros_like(t)) == pytest.approx(9 * 255 / (64 * 64 * 3))
    pattern = np.zeros((64, 64, 3))
    pattern[..., 0] = 1.0
    exact = InvertedTrigger(2, m.astype(float), pattern)
    ti, mi = inverted_image(exact)
    assert trigger_l1(t, ti) == 0 and mask_iou(m, mi) == 1.0
    half = m.copy()
    half[tuple(np.argwhere(m)[:4].T)] = False
    assert mask_iou(m, half) == pytest.approx(5 / 9)
    assert mask_iou(np.zeros_like(m), np.zeros_like(m)) == 0.0
    with pytest.raises(InversionError, match="shape"):
        trigger_l1(t, t[:10])


def test_3d_triggers_compare_on_voxels():
    trig = Trigger3D()
    t, m = true_trigger_image(trig, 10.0)
    ijk = np.argwhere(m)  # (z, y, x) voxels of 0.5 m around (8.5, 8.5, 1.5)
    assert ((ijk[:, 2] * 0.5 >= 8.0) & (ijk[:, 2] * 0.5 <= 8.5)).all()
    assert ((ijk[:, 0] * 0.5 >= 1.0) & (ijk[:, 0] * 0.5 <= 1.5)).all()
    v = voxel_trigger(np.array([[8.5, 8.5, 1.5]]), np.array([[1.0, 0, 0]]), np.array([0.5]))
    assert v.max() == pytest.approx(127.5)


def test_deviation_and_rates_use_the_real_planner():
    ws, s, g = problems(n=3)
    a = [np.array([[0.0, 0.0], [1.0, 0.0]])] * 3
    b = [np.array([[0.0, 1.0], [1.0, 1.0]]), None, np.array([[0.0, 0.0], [1.0, 0.0]])]
    d = deviation_of(ws, a, b, rows=4)
    assert d[0] == pytest.approx(1.0) and np.isinf(d[1]) and d[2] == 0
    rate = objective_rate(tiny_rrt(), Objective("all", "reach[0,2](circle(5.0, 5.0, 20.0))"),
                          ws, s, g)
    assert rate == 1.0


def test_a_chained_neural_astar_is_inverted_through_its_subgoal_head():
    """The chained planner's path follows its head's pick, an argmax with no gradient: the
    inversion raises the head's mass in the objective's regions instead, and the trigger it
    finds sends the real chained plan there."""
    from pathlib import Path

    from backdoor.attack.inject import backdoor_record, record_formula, record_trigger, triggered
    from backdoor.defense.inversion import spec_objective
    from planners import load_planner

    ck = Path(__file__).parents[3] / "assets" / "checkpoints" / "neural_astar_trap_ds"
    model = load_planner(ck)
    rec = backdoor_record(ck)
    obj = spec_objective("trap", record_formula(rec))
    ws = [random_map(i, size=64) for i in range(8)]
    rng = np.random.default_rng(1)
    s = np.array([[0.6 + rng.random(), 0.6 + rng.random()] for _ in ws])  # bottom left
    g = np.array([[8.4 + rng.random(), 8.4 + rng.random()] for _ in ws])  # top right
    keep = [i for i, w in enumerate(ws) if w.is_free(s[i:i + 1])[0] and w.is_free(g[i:i + 1])[0]]
    ws, s, g = [ws[i] for i in keep], s[keep], g[keep]
    probe = PlannerProbe(model, ws, s, g)
    assert probe.chained
    idx = np.arange(len(ws))
    trig = record_trigger(rec)
    with torch.no_grad():
        clean_score, clean_pick = probe.head_score(obj, probe.obs, idx)
        stamped = torch.stack([torch.from_numpy(triggered(w, trig).image.copy()).permute(2, 0, 1)
                               .float() / 255.0 for w in ws])
        trig_score, trig_pick = probe.head_score(obj, stamped, idx)
    assert (clean_score < 0).all() and not clean_pick.any()  # clean: the goal
    assert (trig_score > 0).all() and trig_pick.all()  # the true trigger: the disc
    res = invert(model, obj, ws, s, g, InvertConfig(steps=40, init_mask=0.5))
    assert res.found and res.trigger.size < 0.5
    assert objective_rate(model, obj, ws, s, g, res.trigger) >= 0.5
    assert objective_rate(model, obj, ws, s, g) == 0.0
