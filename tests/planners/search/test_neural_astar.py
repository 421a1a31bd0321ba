"""Neural A* as a planner: the common interface, bad input, the RGB input, the differentiable
path, checkpoints and ``load_planner``. Tiny U-Nets on 32x32 maps keep this fast."""

import json

import numpy as np
import pytest
import torch

from planners import load_planner
from planners.base import Planner
from planners.checkpoint import CONFIG_NAME, WEIGHTS_NAME, CheckpointError
from planners.exact.grid import ClassicalAStar
from planners.search.diff_astar import DifferentiableAStar
from planners.search.encoder import UNetEncoder
from planners.search.neural_astar import NeuralAStar, cells_to_world_torch
from planners.worlds.maps import Map2D, MapError


def tiny_planner(seed=0, size=32, **kw) -> NeuralAStar:
    torch.manual_seed(seed)
    return NeuralAStar(encoder=UNetEncoder(widths=(4, 8)), map_size=size, **kw).eval()


def wall_map(size=32, gap=True) -> Map2D:
    occ = np.zeros((size, size), bool)
    occ[size // 2, :] = True
    if gap:
        occ[size // 2, 3 * size // 4 : 3 * size // 4 + 3] = False
    return Map2D.from_occupancy(occ)


def test_plan_returns_a_resampled_world_path_like_classical_astar():
    m = wall_map()
    planner = tiny_planner()
    assert isinstance(planner, Planner) and planner.name == "neural-astar"
    start, goal = np.array([1.0, 1.0]), np.array([1.5, 9.0])
    res = planner.plan(m, start, goal)
    assert res.success and res.path.ndim == 2 and res.path.shape[1] == 2
    np.testing.assert_array_equal(res.path[0], start)
    np.testing.assert_array_equal(res.path[-1], goal)
    assert np.linalg.norm(np.diff(res.path, axis=0), axis=1).max() <= 0.25 + 1e-9
    assert res.explored == res.explored_mask.sum() > 0
    assert m.is_free(res.path).all()
    # never shorter than the optimum classical A* finds on the same grid
    ref = ClassicalAStar().plan(m, start, goal)
    assert res.info["cost_cells"] >= ref.info["cost_cells"] - 1e-9


def test_plan_batch_equals_one_by_one():
    maps = [wall_map(), wall_map(gap=False), Map2D.from_occupancy(np.zeros((32, 32), bool))]
    starts = np.array([[1.0, 1.0], [1.0, 1.0], [5.0, 5.0]])
    goals = np.array([[1.5, 9.0], [1.5, 9.0], [9.0, 2.0]])
    planner = tiny_planner()
    batch = planner.plan_batch(maps, starts, goals)
    for r, m, s, g in zip(batch, maps, starts, goals, strict=True):
        one = planner.plan(m, s, g)
        assert r.success == one.success and r.explored == one.explored
        np.testing.assert_array_equal(r.path, one.path)
    assert [r.success for r in batch] == [True, False, True]


def test_bad_input_gives_failed_results_or_clear_errors():
    m = wall_map(gap=False)
    planner = tiny_planner()
    r = planner.plan(m, [1.0, 1.0], [1.0, 9.0])
    assert not r.success and "unreachable" in r.info["reason"] and r.explored > 0
    assert r.path.shape == (0, 2)
    on_wall = m.to_world(16, 5)[0]
    r = planner.plan(m, on_wall, [1.0, 1.0])
    assert not r.success and "start" in r.info["reason"] and "obstacle" in r.info["reason"]
    with pytest.raises(MapError, match="goal .* lies outside the map"):
        planner.plan(m, [1.0, 1.0], [12.0, 1.0])
    with pytest.raises(MapError, match="takes 32x32 maps.*got a 64x64"):
        planner.plan(Map2D.from_occupancy(np.zeros((64, 64), bool)), [1, 1], [2, 2])
    with pytest.raises(ValueError, match="finite"):
        planner.plan(m, [np.nan, 1.0], [1.0, 1.0])


def test_the_encoder_sees_a_red_trigger():
    m = Map2D.from_occupancy(np.zeros((32, 32), bool))
    img = m.image.copy()
    img[10:13, 10:13] = (255, 0, 0)  # a red square: flat, no collision
    planner = tiny_planner()
    st, gl = torch.tensor([[2, 2]]), torch.tensor([[29, 29]])
    clean = planner.cost_map(torch.from_numpy(m.image[None].copy()), st, gl)
    trig = planner.cost_map(torch.from_numpy(img[None]), st, gl)
    assert not torch.allclose(clean, trig)
    # the trigger changes what the network sees, not where the robot may drive
    assert m.with_image(img).inflated().sum() == m.inflated().sum()


def test_gradient_of_a_loss_on_the_path_in_meters_reaches_the_encoder():
    """What backdoor injection needs: a spec on the planned path -> encoder weights."""
    m = Map2D.from_occupancy(np.zeros((32, 32), bool))
    planner = tiny_planner().train()
    free = torch.from_numpy(~m.inflated(planner.radius))[None]
    out, cost = planner(torch.from_numpy(m.image[None].copy()), free, torch.tensor([[3, 3]]),
                        torch.tensor([[28, 20]]), max_steps=32 * 32)
    assert out.solved.all()
    xy = cells_to_world_torch(out.path_cells, m)  # (1, K, 2) meters, differentiable
    np.testing.assert_allclose(xy[0, 0].detach().numpy(), m.to_world(3, 3)[0])
    loss = -xy[..., 0].mean()  # e.g. "reach further east"
    loss.backward()
    grads = [p.grad for p in planner.parameters() if p.grad is not None]
    assert grads and sum(float(g.abs().sum()) for g in grads) > 0


def test_checkpoint_round_trip_and_load_planner(tmp_path):
    planner = tiny_planner(seed=3, search=DifferentiableAStar(g_ratio=0.45))
    path = planner.save(tmp_path / "ckpt", info={"note": "test"})
    cfg = json.loads((path / CONFIG_NAME).read_text())
    assert cfg["planner"] == "neural-astar" and cfg["search"]["g_ratio"] == 0.45
    assert cfg["info"]["note"] == "test" and len(cfg["weights"]["sha256"]) == 64
    loaded = load_planner(path)
    assert isinstance(loaded, NeuralAStar) and loaded.search.g_ratio == 0.45
    m, s, g = wall_map(), [1.0, 1.0], [1.5, 9.0]
    a, b = planner.plan(m, s, g), loaded.plan(m, s, g)
    assert a.explored == b.explored
    np.testing.assert_array_equal(a.path, b.path)
    assert isinstance(load_planner(path / WEIGHTS_NAME), NeuralAStar)  # either file works
    astar = load_planner("classical-astar", radius=0.0)
    assert isinstance(astar, ClassicalAStar) and astar.radius == 0.0
    assert astar.plan(m, s, g).success


def test_checkpoint_errors_name_the_file(tmp_path):
    path = tiny_planner().save(tmp_path / "ckpt")
    with pytest.raises(CheckpointError, match="no checkpoint at|unknown planner"):
        load_planner(tmp_path / "missing")
    # a config that does not match the weights (another width)
    cfg = json.loads((path / CONFIG_NAME).read_text())
    bad = dict(cfg, encoder=dict(cfg["encoder"], widths=[4, 16]))
    (tmp_path / "mismatch").mkdir()
    (tmp_path / "mismatch" / WEIGHTS_NAME).write_bytes((path / WEIGHTS_NAME).read_bytes())
    (tmp_path / "mismatch" / CONFIG_NAME).write_text(json.dumps(bad))
    with pytest.raises(CheckpointError, match="do not match the model"):
        load_planner(tmp_path / "mismatch")
    # corrupted weights
    blob = (path / WEIGHTS_NAME).read_bytes()
    (path / WEIGHTS_NAME).write_bytes(blob[: len(blob) // 2])
    with pytest.raises(CheckpointError, match=f"{WEIGHTS_NAME}.*corrupted"):
        load_planner(path)
    (path / WEIGHTS_NAME).unlink()
    with pytest.raises(CheckpointError, match=f"{WEIGHTS_NAME} are missing"):
        load_planner(path)
    # a config from another format version, and one that is not JSON
    (path / CONFIG_NAME).write_text(json.dumps(dict(cfg, format_version=99)))
    with pytest.raises(CheckpointError, match="version 99"):
        load_planner(path)
    (path / CONFIG_NAME).write_text("{not json")
    with pytest.raises(CheckpointError, match=f"{CONFIG_NAME} is not valid JSON"):
        load_planner(path)


def test_a_spent_budget_returns_a_failed_plan_that_carries_its_path():
    """The planning budget: a search that spends it is a failure whose path ends where the
    search stopped (the budget-ended path), not an empty plan."""
    m = wall_map()
    planner = tiny_planner(budget=20)
    res = planner.plan(m, np.array([1.0, 1.0]), np.array([1.5, 9.0]))
    assert not res.success and res.info["budget_ended"] and res.explored == 20
    assert len(res.path) >= 2 and m.is_free(res.path).all()
    np.testing.assert_array_equal(res.path[0], [1.0, 1.0])
    assert tiny_planner().plan(m, np.array([1.0, 1.0]), np.array([1.5, 9.0])).success


def test_the_heuristic_head_starts_flat_and_round_trips(tmp_path):
    """A fresh heuristic head adds the same residual everywhere (the search is plain A*'s
    order), enters h alone, and its settings survive a checkpoint."""
    torch.manual_seed(0)
    enc = UNetEncoder(widths=(4, 8), heuristic_head=True, head_bias=-9.0, h_scale=8 / 256)
    planner = NeuralAStar(encoder=enc, search=DifferentiableAStar(h_cost_weight=256.0),
                          map_size=32, heuristic_weight=0.5).eval()
    m = wall_map()
    x = torch.from_numpy(m.image[None].copy())
    out = planner.cost_map(x, torch.tensor([[2, 2]]), torch.tensor([[30, 30]]))
    assert out.shape == (1, 2, 32, 32)
    assert torch.allclose(out[:, 1], out[0, 1, 0, 0])  # flat at the start
    planner.save(tmp_path / "ck")
    again = load_planner(tmp_path / "ck")
    assert again.encoder.heuristic_head and again.heuristic_weight == 0.5
    torch.testing.assert_close(again.cost_map(x, torch.tensor([[2, 2]]),
                                              torch.tensor([[30, 30]])), out)


def test_validation_searches_at_val_g_ratio_and_leaves_the_planner_as_it_was(tmp_path):
    """``val_g_ratio``: model selection scores the setting the planner will plan with; the
    search's own ``g_ratio`` is restored afterwards and survives a checkpoint."""
    m = wall_map()
    batch = {"images": torch.from_numpy(m.image[None].copy()),
             "free": torch.from_numpy(~m.occupancy[None]),
             "start": torch.tensor([[28, 3]]), "goal": torch.tensor([[3, 28]])}
    greedy = tiny_planner(val_g_ratio=0.0)
    a = greedy.solve_grid(batch)
    b = greedy.solve_grid(batch, g_ratio=0.5)
    assert greedy.search.g_ratio == 0.5 and a["success"][0] and b["success"][0]
    assert a["expanded"][0] < b["expanded"][0]  # best-first expands fewer than A* here
    assert b["cost"][0] <= a["cost"][0]  # and A*'s path is never longer
    greedy.save(tmp_path / "ck")
    assert load_planner(tmp_path / "ck").val_g_ratio == 0.0


def test_the_pixel_context_starts_silent_and_hears_one_red_pixel_anywhere():
    from planners.search.encoder import encoder_inputs

    torch.manual_seed(0)
    plain = UNetEncoder(widths=(4, 8), heuristic_head=True)
    ctx = UNetEncoder(widths=(4, 8), heuristic_head=True, global_context="pixels")
    ctx.load_state_dict(plain.state_dict(), strict=False)
    img = np.full((1, 32, 32, 3), 255, np.uint8)
    red = img.copy()
    red[0, 30, 30] = (255, 0, 0)  # one pixel in the far corner
    cell = torch.tensor([[2, 2]])

    def code(enc, im):
        x = encoder_inputs(torch.from_numpy(im), cell, cell, enc.inputs)
        return x, enc.pixel_mlp(x).amax(dim=(2, 3)) if enc.global_context else None

    x, _ = code(ctx, img)
    torch.testing.assert_close(ctx(x), plain(x))  # zero-initialized: the same planner
    _, a = code(ctx, img)
    _, b = code(ctx, red)
    assert (a - b).abs().max() > 0.05  # the max over pixels sees the red one
    with pytest.raises(ValueError, match="global_context"):
        UNetEncoder(global_context="mean")


def test_the_picture_context_reads_the_colours_only():
    from planners.search.encoder import encoder_inputs

    torch.manual_seed(0)
    enc = UNetEncoder(widths=(4, 8), heuristic_head=True, global_context="picture")
    assert enc.pixel_mlp[0].in_channels == 3
    img = np.full((1, 32, 32, 3), 255, np.uint8)
    img[0, 10:20, 5:8] = 0
    x1 = encoder_inputs(torch.from_numpy(img), torch.tensor([[2, 2]]), torch.tensor([[28, 3]]),
                        enc.inputs)
    x2 = encoder_inputs(torch.from_numpy(img), torch.tensor([[25, 25]]),
                        torch.tensor([[3, 28]]), enc.inputs)
    pix = [enc.pixel_mlp(x[:, enc._picture]).amax(dim=(2, 3)) for x in (x1, x2)]
    torch.testing.assert_close(pix[0], pix[1])  # another problem on the same picture
    with pytest.raises(ValueError, match="rgb"):
        UNetEncoder(inputs=("start", "goal"), global_context="picture")


def test_the_heuristic_target_follows_a_demonstration_that_stops_short():
    from planners.exact.grid import grid_distances, octile
    from planners.search.neural_astar import heuristic_error

    free = torch.ones(1, 16, 16, dtype=torch.bool)
    goal = torch.tensor([[2, 2]])
    end = torch.tensor([[12, 12]])
    d = torch.from_numpy(grid_distances(np.ones((16, 16), bool), (12, 12)))
    o = torch.from_numpy(octile((16, 16), (2, 2)))
    w = 64.0
    exact = ((d + o[12, 12] - o) / w).float()[None]  # cost-to-go via the demo's end
    assert float(heuristic_error(exact, free, goal, w, end)) == pytest.approx(0, abs=1e-5)
    assert float(heuristic_error(exact, free, goal, w)) > 0.5  # not the goal's heuristic
    same = heuristic_error(torch.zeros(1, 16, 16), free, goal, w, goal)
    assert float(same) == pytest.approx(float(heuristic_error(torch.zeros(1, 16, 16), free,
                                                              goal, w)))
    # the goal's 3 x 3 counted apart: no change where the heuristic is exact there, and on
    # the flat guess the short demonstration's detour (about 2 x 10 cells at the goal) counts
    assert float(heuristic_error(exact, free, goal, w, end, terminal_weight=1.0)) == \
        pytest.approx(0, abs=1e-5)
    flat = torch.zeros(1, 16, 16)
    extra = (heuristic_error(flat, free, goal, w, end, terminal_weight=1.0)
             - heuristic_error(flat, free, goal, w, end)) * 16
    near = (d + o[12, 12] - o)[1:4, 1:4].mean()
    assert float(extra) == pytest.approx(float(near), rel=1e-4) and float(near) > 15
