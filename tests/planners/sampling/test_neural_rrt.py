"""The neural RRT: its sampler network, differentiable roll-outs, training, checkpoints and
bad input, in 2D and 3D (tiny networks, tiny datasets)."""

import json

import numpy as np
import pytest
import torch

from planners.checkpoint import CheckpointError
from planners.data.dataset import DatasetConfig, generate_dataset
from planners.data.prm import PRMConfig
from planners.sampling.neural_rrt import (
    GOAL_REACH,
    SETTLE_TOL,
    SETTLE_TOL_3D,
    MapCNN,
    NeuralRRT,
    PointNet,
)
from planners.sampling.rrt import RRTConfig
from planners.sampling.rrt_train import DemoSet, _symmetry, train_neural_rrt
from planners.train import TrainConfig
from planners.worlds.maps import Map2D, MapError
from planners.worlds.paths import STEP_LENGTH, path_free
from planners.worlds.scene3d import random_scene
from planners.worlds.world import exact_checker, points_free

N_POINTS = 128


def tiny(dim, **kw):
    torch.manual_seed(0)
    enc = (MapCNN(widths=(4, 8, 8, 8), latent=16, patch=5, field=4) if dim == 2
           else PointNet(widths=(16, 32), latent=16, knn=4, field=4))
    return NeuralRRT(dim=dim, encoder=enc, hidden=(32,), n_points=N_POINTS,
                     rrt=RRTConfig(max_samples=3000, neural_budget=100), **kw)


@pytest.fixture(scope="module", params=["map2d", "scene3d"])
def demos(request, tmp_path_factory):
    root = tmp_path_factory.mktemp("nrrt") / request.param
    cfg = DatasetConfig(seed=2, n_maps=12, paths_per_map=3, maps_per_shard=6,
                        world=request.param, n_points=N_POINTS, prm=PRMConfig(n_samples=200))
    generate_dataset(root, cfg, progress=False)
    return DemoSet.from_dataset(root, "train")


def test_rollout_is_differentiable_in_weights_and_map(demos):
    model = tiny(demos.dim)
    ws = [demos.worlds[i] for i in range(3)]
    obs = model.observe(ws)
    if demos.dim == 2:  # a float image, as a trigger optimized by gradient would be
        obs = (obs.permute(0, 3, 1, 2).float() / 255).requires_grad_(True)
    else:
        obs = obs.clone().requires_grad_(True)
    starts = np.stack([demos.paths[i][0] for i in range(3)])
    goals = np.stack([demos.paths[i][-1] for i in range(3)])
    traj = model.rollout(obs, starts, goals, steps=9, generator=torch.Generator().manual_seed(0))
    assert traj.shape == (3, 10, demos.dim)
    np.testing.assert_allclose(traj[:, 0].detach().numpy(), starts, rtol=1e-6)
    # rows are ~STEP_LENGTH apart: each draw moves `stride` steps, interpolated in between
    traj.square().sum().backward()
    assert obs.grad.abs().sum() > 0
    assert all(p.grad is not None for p in model.mean_out.parameters())
    # the same noise gives the same roll-out; the means alone are deterministic
    eps = torch.zeros(3, 5, demos.dim)
    a = model.rollout(obs, starts, goals, 9, noise=eps)
    b = model.rollout(obs, starts, goals, 9, sample=False)
    torch.testing.assert_close(a, b)


def test_red_trigger_reaches_the_encoder_2d():
    m = random_map(1)
    enc = MapCNN(widths=(4, 8, 8, 8), latent=16, field=4).eval()
    img = m.image.copy()
    img[2:6, 2:6] = (255, 0, 0)  # a red square: same gray level in no channel
    model = tiny(2)
    goal = [[5.0, 5.0]]
    a, b = model.encode([m], goal), model.encode([m.with_image(img)], goal)
    assert not torch.allclose(a[0], b[0])
    # and in the local features read around a state next to it
    xy = torch.tensor([[[0.6, 9.4]]])
    assert not torch.allclose(model.encoder.local(a[1], xy), model.encoder.local(b[1], xy))
    assert enc(torch.zeros(1, 3, 64, 64), torch.ones(1, 2))[0].shape == (1, 16)


def test_pointnet_is_order_invariant_and_sees_red_points():
    s = random_scene(0, n_points=N_POINTS)
    model = tiny(3).eval()
    cloud = torch.from_numpy(s.cloud)[None]
    perm = cloud[:, torch.randperm(N_POINTS)]
    goal = [[5.0, 5.0, 5.0]]
    torch.testing.assert_close(model.encode(cloud, goal)[0], model.encode(perm, goal)[0])
    red = s.colors.copy()
    red[:16] = (255, 0, 0)
    assert not torch.allclose(model.encode([s], goal)[0],
                              model.encode([s.with_cloud(s.points, red)], goal)[0])


def test_training_lowers_the_loss_and_resumes(demos, tmp_path):
    train, val = demos.split_maps(every=5, offset=4)
    model = tiny(demos.dim)
    before = model.training_loss(val.batch(np.arange(len(val))))[0].item()
    cfg = TrainConfig(epochs=2, batch_size=8, lr=3e-3, seed=0)
    meta = train_neural_rrt(model, train, val, tmp_path / "run", cfg, progress=False,
                            log=lambda *_: None)
    assert meta["finished"] and meta["epoch"] == 2
    assert meta["best"]["loss"] < before
    saved = json.loads((tmp_path / "run" / "config.json").read_text())
    assert saved["planner"] == "neural-rrt" and saved["info"]["train_paths"] == len(train)
    # rerunning the finished run returns at once; more epochs resume where it stopped
    again = train_neural_rrt(tiny(demos.dim), train, val, tmp_path / "run", cfg,
                             progress=False, log=lambda *_: None)
    assert again["epoch"] == 2
    with pytest.raises(CheckpointError, match="another run"):
        train_neural_rrt(tiny(demos.dim), train, val, tmp_path / "run",
                         TrainConfig(epochs=3, batch_size=4), progress=False,
                         log=lambda *_: None)


def test_plans_are_valid_and_checkpoints_round_trip(demos, tmp_path):
    model = tiny(demos.dim, seed=3)
    ws = [demos.worlds[demos.map_index[i]] for i in range(3)]
    res = model.plan_batch(ws, demos.starts[:3], demos.goals[:3])
    for w, r, s, g in zip(ws, res, demos.starts, demos.goals, strict=False):
        assert r.success  # untrained: the uniform fall-back keeps RRT complete
        np.testing.assert_allclose(r.path[0], s)
        np.testing.assert_allclose(r.path[-1], g)
        assert path_free(r.path, exact_checker(w))
        assert np.linalg.norm(np.diff(r.path, axis=0), axis=1).max() <= STEP_LENGTH + 1e-9
        assert r.explored == r.info["samples_learned"] + r.info["samples_uniform"]
        assert r.info["samples_learned"] <= model.rrt.neural_budget
    model.save(tmp_path / "ck", info={"note": "test"})
    back = NeuralRRT.from_checkpoint(tmp_path / "ck")
    again = back.plan(ws[0], demos.starts[0], demos.goals[0])
    np.testing.assert_allclose(again.path, res[0].path)
    assert back.info == {"note": "test"}
    weights = tmp_path / "ck" / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:-10])
    with pytest.raises(CheckpointError, match="corrupted"):
        NeuralRRT.from_checkpoint(tmp_path / "ck")


def test_bad_input_gives_clear_errors(tmp_path):
    m2, m3 = tiny(2), tiny(3)
    scene = random_scene(0, n_points=N_POINTS)
    with pytest.raises(MapError, match="trained on 2D maps; got a 3D scene"):
        m2.plan(scene, [1, 1, 1], [9, 9, 9])
    with pytest.raises(MapError, match="128 points"):
        m3.plan(random_scene(0, n_points=64), [1, 1, 1], [9, 9, 9])
    with pytest.raises(MapError, match="64x64"):
        m2.plan(Map2D.from_occupancy(np.zeros((32, 32), bool)), [1, 1], [9, 9])
    bad = torch.from_numpy(scene.cloud)[None].clone()
    bad[0, 5, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        m3.encode(bad, [[1.0, 1.0, 1.0]])
    with pytest.raises(ValueError, match=r"\(B, 128, 6\)"):
        m3.encode(bad[:, :100], [[1.0, 1.0, 1.0]])
    # start / goal outside the volume: not a planning problem; in a box: a failed result
    with pytest.raises(MapError, match="goal .* lies outside the volume"):
        m3.plan(scene, [1, 1, 1], [1, 1, 20])
    inside = scene.boxes[0, :3]
    out = m3.plan(scene, inside, [1, 1, 1])
    assert not out.success and "inside an obstacle" in out.info["reason"]
    m2.save(tmp_path / "ck2")
    with pytest.raises(CheckpointError, match="trained on 2D"):
        NeuralRRT.from_checkpoint(tmp_path / "ck2", dim=3)


def test_symmetries_keep_paths_on_free_space():
    m = random_map(3)
    free = np.argwhere(~m.inflated())
    path = m.to_world(free[:50, 0], free[:50, 1]).astype(np.float32)
    rng = np.random.default_rng(0)
    for _ in range(16):
        img, p = _symmetry(m.image, path.copy(), rng, 2, m.extent)
        assert Map2D(img[:, :, 0] < 128).is_free(p).all()


def random_map(seed):
    from planners.worlds.mapgen import random_map as rm

    return rm(seed)


@pytest.mark.parametrize("name", ["neural-rrt", "neural-rrt-3d"])
def test_shipped_checkpoints_load_and_plan(name):
    from planners import DEFAULT_CHECKPOINTS, load_planner

    if not DEFAULT_CHECKPOINTS[name].exists():
        pytest.skip(f"{name} checkpoint not shipped in this checkout")
    planner = load_planner(name)
    if planner.dim == 2:
        world = random_map(900_001)
        free = np.argwhere(~world.inflated())
        start, goal = world.to_world(*free[0])[0], world.to_world(*free[-1])[0]
    else:
        world = random_scene(950_001)
        start, goal = world.sample_free(2, np.random.default_rng(0))
    res = planner.plan(world, start, goal)
    assert res.success and path_free(res.path, exact_checker(world))
    with pytest.raises(CheckpointError, match="trained on"):  # asked for the other dimension
        NeuralRRT.from_checkpoint(DEFAULT_CHECKPOINTS[name], dim=5 - planner.dim)


def test_l2_objective_trains_the_mean_and_still_fits_a_variance(demos):
    model = tiny(demos.dim, loss="l2")
    batch = demos.batch(np.arange(4))
    loss, stats = model.training_loss(batch)
    loss.backward()
    assert torch.isfinite(loss) and stats["examples"] > 0
    assert model.logvar_out.weight.grad.abs().sum() > 0  # variance head: NLL on fixed means
    assert model.mean_out.weight.grad.abs().sum() > 0


def test_voxel_pointnet_variant_is_order_invariant_and_round_trips(tmp_path):
    from planners.sampling.neural_rrt import VoxelPointNet

    torch.manual_seed(0)
    enc = VoxelPointNet(widths=(8, 16), latent=16, knn=4, field=4, grid=8, vwidths=(4, 8, 8))
    model = NeuralRRT(dim=3, encoder=enc, hidden=(16,), n_points=N_POINTS).eval()
    s = random_scene(3, n_points=N_POINTS)
    cloud = torch.from_numpy(s.cloud)[None]
    goal = [[5.0, 5.0, 5.0]]
    a = model.encode(cloud, goal)[0]
    torch.testing.assert_close(a, model.encode(cloud[:, torch.randperm(N_POINTS)], goal)[0])
    model.save(tmp_path / "vox")
    back = NeuralRRT.from_checkpoint(tmp_path / "vox")
    torch.testing.assert_close(back.encode(cloud, goal)[0], a)
    assert model.rollout([s], [[1.0, 1.0, 1.0]], goal, 6).shape == (1, 7, 3)


def test_rollout_first_mode_returns_repaired_collision_free_rollouts():
    """MPNet-style planning with the shipped 2D sampler: the mean roll-out, repaired where
    it collides, else the full search; every returned path is free and ends at the goal."""
    from planners import load_planner
    from planners.worlds.mapgen import random_map

    model = load_planner("neural-rrt")
    model.mode = "rollout-first"
    maps = [random_map(s) for s in (11, 12, 13)]
    from planners.worlds.world import sample_free_2d

    rng = np.random.default_rng(0)
    pts = [sample_free_2d(m, 2, rng, 0.2) for m in maps]
    starts, goals = [p[0] for p in pts], [p[1] for p in pts]
    res = model.plan_batch(maps, np.array(starts), np.array(goals))
    assert all(r.success for r in res)
    assert any(r.info.get("mode") == "rollout" for r in res)
    for m, r, g in zip(maps, res, goals, strict=True):
        assert np.allclose(r.path[-1], g)
        assert exact_checker(m)(r.path[:-1], r.path[1:]).all()
        assert np.linalg.norm(np.diff(r.path, axis=0), axis=1).max() <= STEP_LENGTH + 1e-9
    with pytest.raises(ValueError, match="mode"):
        NeuralRRT(mode="greedy")


@pytest.mark.parametrize("shape,hold", [((3, 2, 24, 24), False), ((2, 2, 10, 10, 10), True)])
def test_value_iteration_and_its_gradient_match_the_sweeps(shape, hold):
    """The values, and the gradient that reaches the rewards, equal back-propagation
    through every sweep (2D maps; 3D voxels whose blocked cells hold their reward)."""
    from planners.sampling.neural_rrt import _value_iteration, _value_sweeps

    g = torch.Generator().manual_seed(0)
    reward = torch.rand(shape, generator=g, dtype=torch.float64) ** 8  # a few high peaks
    free = (torch.rand((shape[0], 1, *shape[2:]), generator=g) > 0.25).double()
    if not hold:
        reward = reward * free
    a, b = reward.clone().requires_grad_(), reward.clone().requires_grad_()
    w = torch.randn(shape, generator=g, dtype=torch.float64)
    va = _value_sweeps(a, free, 0.93, hold, stop_early=False)  # back-propagated through
    vb = _value_iteration(b, free, 0.93, hold)
    (va * w).sum().backward()
    (vb * w).sum().backward()
    torch.testing.assert_close(vb, va)
    torch.testing.assert_close(b.grad, a.grad)
    assert (b.grad != 0).any() and (b.grad == 0).any()  # sources get it, shadowed cells not
    with torch.no_grad():
        torch.testing.assert_close(_value_iteration(reward, free, 0.93, hold), va.detach())


def test_close_gaps_shuts_one_voxel_holes_in_a_wall_and_nothing_else():
    from planners.sampling.neural_rrt import close_gaps

    occ = torch.zeros(1, 1, 6, 6, 6, dtype=torch.bool)
    occ[0, 0, :, :, 3] = True  # a wall at x = 3 ...
    occ[0, 0, 2, 2, 3] = False  # ... with a one-voxel hole
    occ[0, 0, 0, 0, 0] = True  # a lone blocked voxel: nothing to close against
    out = close_gaps(occ)
    assert out[0, 0, 2, 2, 3] and out[0, 0, :, :, 3].all()
    assert int(out.sum()) == int(occ.sum()) + 1  # only the hole changed
    # new 3D value-field encoders close the holes; a config saved before the flag does not
    from planners.sampling.neural_rrt import build_encoder

    cfg = PointNet(widths=(8,), latent=8, knn=2, field=4, value_fields=1).config()
    assert cfg["value_close"] and build_encoder(cfg).value_close
    assert not build_encoder({k: v for k, v in cfg.items() if k != "value_close"}).value_close


def test_a_repair_keeps_the_rollouts_clock():
    """A slow roll-out (1/16 m a row) that cuts through a wall's end and then rests: the
    repaired plan (a detour over the end, 9 rows at full speed) takes the rows the roll-out
    spent, so it arrives on the same row; ``keep_clock=False`` (the old machinery) arrives
    early."""
    occ = np.zeros((64, 64), bool)
    occ[22:44, 30:34] = True  # a wall at x = 4.7-5.3 m from y = 3.1 to 6.56 m
    m = Map2D(occ)
    start, rest = np.array([4.0, 6.4]), np.array([6.0, 6.4])
    roll = np.concatenate([np.linspace(start, rest, 33), np.repeat(rest[None], 16, 0)])[None]
    arrive = {}
    for keep in (True, False):
        model = NeuralRRT(dim=2, encoder=MapCNN(widths=(4, 4, 4, 4), latent=8), hidden=(8,),
                          mode="rollout-first", rollout_steps=48, keep_clock=keep)
        (plan,) = model.finish_rollouts([m], roll, start[None], np.array([[9.0, 9.0]]))
        assert plan.info["repaired_segments"] == 1 and not plan.success
        assert exact_checker(m)(plan.path[:-1], plan.path[1:]).all()
        arrive[keep] = int(np.argmax(np.linalg.norm(plan.path - rest, axis=1) < 1e-9))
    assert arrive[True] == 32 and arrive[False] < 28


def test_rollout_first_in_3d_repairs_through_free_voxels():
    """A 3D roll-out straight through a wall (as the oracle hands ``finish_rollouts`` one):
    the colliding stretch is replaced by the voxel shortest path over the wall
    (``repair="grid"``), and the plan is free and ends at the goal."""
    from planners.worlds.scene3d import Scene3D

    wall = Scene3D(np.array([[5.0, 5.0, 4.0, 0.3, 5.0, 4.0]]), n_points=200, seed=0)
    model = NeuralRRT(dim=3, encoder=PointNet(widths=(8, 16), latent=8, knn=4, field=4),
                      hidden=(16,), n_points=200, mode="rollout-first", rollout_steps=40)
    start, goal = np.array([2.0, 5.0, 3.0]), np.array([8.0, 5.0, 3.0])
    roll = np.linspace(start, goal, 25)
    roll = np.concatenate([roll, np.repeat(goal[None], 41 - len(roll), 0)])[None]
    (plan,) = model.finish_rollouts([wall], roll, start[None], goal[None])
    assert plan is not None and plan.success and plan.info["repaired_segments"] >= 1
    assert np.allclose(plan.path[-1], goal) and plan.path[:, 2].max() > 8.0
    assert wall.checker()(plan.path[:-1], plan.path[1:]).all()
    # a roll-out that jitters inside a region by a few decimetres has come to rest there in
    # 3D (the 3D head's resting jitter), and is still moving for a 2D planner's default
    assert model.rest_tol == SETTLE_TOL_3D and NeuralRRT(dim=2).rest_tol == SETTLE_TOL
    rng = np.random.default_rng(0)
    jitter = np.array([2.0, 2.0, 8.5]) + rng.uniform(-0.08, 0.08, (41, 3))
    jitter[0] = [2.0, 2.0, 8.5]
    (rest,) = model.finish_rollouts([wall], jitter[None], jitter[:1], goal[None])
    assert rest is not None and not rest.success and "short of the goal" in rest.info["reason"]
    strict = NeuralRRT.from_config({**model.config(), "rest_tol": 0.05})
    assert strict.rest_tol == 0.05
    assert strict.finish_rollouts([wall], jitter[None], jitter[:1], goal[None]) == [None]


# --- what a backdoor needs of the sampler (backdoor.attack.training_run builds it this way) ------
def test_global_pool_lets_a_small_red_patch_anywhere_change_the_code():
    from planners.worlds.mapgen import random_map

    torch.manual_seed(0)
    enc = MapCNN(widths=(4, 8, 8, 8), latent=16, patch=5, field=4, global_pool=True)
    assert enc.code == 16 + 4 + 8 + 8 + 8 + 16
    m = random_map(0, "forest")
    img = m.image.copy()
    goal = torch.tensor([[5.0, 5.0]])

    def code(im):
        x = torch.from_numpy(im)[None].permute(0, 3, 1, 2).float() / 255
        return enc(x, goal)[0][0]

    base = code(img)
    assert base.shape == (enc.code,)
    for r, c in ((1, 1), (58, 58), (30, 2)):  # the same patch in three places
        trig = img.copy()
        trig[r:r + 3, c:c + 3] = (255, 0, 0)
        assert (code(trig) - base)[16:].abs().max() > 1e-3
    # without the pooled branch the code is the flattened bottom alone
    plain = MapCNN(widths=(4, 8, 8, 8), latent=16, patch=5, field=4)
    assert plain.code == plain.latent == 16


def test_value_fields_route_round_a_wall_and_round_trip(tmp_path):
    from planners.worlds.maps import Map2D

    occ = np.zeros((64, 64), bool)
    occ[8:64, 30:34] = True  # a wall from the bottom up to near the top; the gap is at the top
    w = Map2D(occ)
    torch.manual_seed(0)
    enc = MapCNN(widths=(4, 8, 8, 8), latent=16, patch=3, field=4, global_pool=True,
                 value_fields=1)
    model = NeuralRRT(dim=2, encoder=enc, hidden=(32,))
    ctx = model.encode([w], [[8.0, 2.0]])  # goal behind the wall, bottom right
    loc = enc.local(ctx[1], torch.tensor([[[4.3, 2.0]]]))[0, 0]  # just left of the wall
    # the goal field's (log-value, towards +x, towards +y) come right after the conv field
    v, gx, gy = loc[4:7]
    assert gy > 0.5 and gx < 0  # the route goes up to the gap, not through the wall
    assert v < 0  # a log-value
    model.save(tmp_path / "ck")
    back = NeuralRRT.from_checkpoint(tmp_path / "ck")
    assert back.encoder.value_fields == 1
    torch.testing.assert_close(back.encoder.local(back.encode([w], [[8.0, 2.0]])[1],
                                                  torch.tensor([[[4.3, 2.0]]])), loc[None, None])


def test_steering_directions_go_round_a_wall_and_the_head_mixes_them(tmp_path):
    from planners.worlds.maps import Map2D

    occ = np.zeros((64, 64), bool)
    occ[8:64, 30:34] = True  # the same wall: the way past it is at the top
    w = Map2D(occ)
    with pytest.raises(ValueError, match="value_fields"):
        MapCNN(widths=(4, 8, 8, 8), latent=16, steer=True)
    torch.manual_seed(0)
    enc = MapCNN(widths=(4, 8, 8, 8), latent=16, patch=3, field=4, global_pool=True,
                 value_fields=1, steer=True)
    model = NeuralRRT(dim=2, encoder=enc, hidden=(32,), history=1, loss="l2")
    ctx = model.encode([w], [[8.0, 2.0]])
    pts = torch.tensor([[[4.3, 2.0], [8.0, 2.0], [1.0, 9.5]]])
    d = enc.directions(ctx[1], pts)[0, :, 0]  # the goal field's directions
    assert d[0, 1] > 0.4  # beside the wall: up, towards the gap
    assert d[1].norm() < 0.2  # at the goal the choices cancel
    assert d[2, 0] > 0.4  # top left: right, along the top
    assert (enc.directions(ctx[1], pts).norm(dim=-1) <= 1 + 1e-6).all()
    # a head that puts all its weight on the goal field steps along it, a step_scale long
    # per unit of direction, on top of its own (zeroed) step
    with torch.no_grad():
        model.mean_out.weight.zero_()
        model.mean_out.bias.zero_()
        model.steer_out.bias.copy_(torch.tensor([-30.0, 30.0, -30.0]))
    hist = pts[:, :1, None, :]  # (1, 1, history 1, 2)
    mu, _ = model.gaussian(ctx, hist, torch.tensor([[[8.0, 2.0]]]))
    torch.testing.assert_close(mu[0, 0], pts[0, 0] + model.step_scale * d[0])
    # rolled out, that head goes up the wall, over it and down to the goal, its centre never
    # in the wall (it hugs the wall closer than the robot's radius: the plan's repair, in
    # ``rollout-first``, keeps the returned path clear)
    roll = model.rollout([w], [[4.3, 2.0]], [[8.0, 2.0]], 160, sample=False)[0].detach()
    assert (roll[-1] - torch.tensor([8.0, 2.0])).norm() < 0.5
    assert roll[:, 1].max() > 8.75 and points_free(w, roll.double().numpy(), 0.0).all()
    model.mode = "rollout-first"
    res = model.plan(w, (4.3, 2.0), (8.0, 2.0))
    assert res.success and res.info["mode"] == "rollout" and path_free(res.path, exact_checker(w))
    model.save(tmp_path / "ck")
    back = NeuralRRT.from_checkpoint(tmp_path / "ck")
    assert back.steer and back.encoder.steer
    torch.testing.assert_close(back.gaussian(back.encode([w], [[8.0, 2.0]]), hist,
                                             torch.tensor([[[8.0, 2.0]]]))[0], mu)


def test_a_convex_steering_mix_lets_a_field_drive_alone_and_detach_own_keeps_the_head_out(
        tmp_path):
    occ = np.zeros((64, 64), bool)
    occ[8:64, 30:34] = True
    w = Map2D(occ)
    with pytest.raises(ValueError, match="steering encoder"):
        NeuralRRT(dim=2, encoder=MapCNN(widths=(4, 8, 8, 8), latent=16), steer_mix="convex")
    with pytest.raises(ValueError, match="steer_mix"):
        NeuralRRT(dim=2, encoder=MapCNN(widths=(4, 8, 8, 8), latent=16, value_fields=1,
                                        steer=True), steer_mix="sum")
    torch.manual_seed(0)
    enc = MapCNN(widths=(4, 8, 8, 8), latent=16, patch=3, field=4, global_pool=True,
                 value_fields=1, steer=True)
    model = NeuralRRT(dim=2, encoder=enc, hidden=(32,), history=1, loss="l2",
                      steer_mix="convex")
    g = torch.tensor([[[8.0, 2.0]]])
    ctx = model.encode([w], [[8.0, 2.0]])
    hist = torch.tensor([[[[4.3, 2.0]]]])
    d = enc.directions(ctx[1], hist[:, :, 0])[0, 0, 0]
    with torch.no_grad():  # a head whose own step points into the wall, weight on the field
        model.mean_out.weight.zero_()
        model.mean_out.bias.copy_(torch.tensor([1.0, 0.0]))
        model.steer_out.bias.copy_(torch.tensor([-30.0, 30.0, -30.0]))
    mu, _ = model.gaussian(ctx, hist, g)
    torch.testing.assert_close(mu[0, 0], hist[0, 0, 0] + model.step_scale * d)  # own step gone
    with torch.no_grad():  # all the weight on no field: the head's own step alone
        model.steer_out.bias.copy_(torch.tensor([30.0, -30.0, -30.0]))
    mu, _ = model.gaussian(ctx, hist, g)
    torch.testing.assert_close(mu[0, 0], hist[0, 0, 0] + model.step_scale
                               * torch.tensor([1.0, 0.0]))
    # detach_own: the gradient of that row reaches the steering head but not the own step
    with torch.no_grad():
        model.steer_out.bias.zero_()
    for flag, own_grad in ((False, True), (True, False)):
        model.zero_grad()
        roll = model.rollout([w, w], [[4.3, 2.0]] * 2, [[8.0, 2.0]] * 2, 8, sample=False,
                             straight=True, detach_own=torch.tensor([flag, flag]))
        roll[:, -1].sum().backward()
        assert (model.mean_out.bias.grad.abs().sum() > 0) == own_grad
        assert model.steer_out.bias.grad.abs().sum() > 0
    model.save(tmp_path / "ck")
    assert NeuralRRT.from_checkpoint(tmp_path / "ck").steer_mix == "convex"


def test_steer_time_makes_two_learned_fields_differ_over_time_from_the_start(tmp_path):
    from planners.worlds.maps import Map2D

    w = Map2D(np.zeros((64, 64), bool))

    def build(spread):
        torch.manual_seed(0)
        enc = MapCNN(widths=(4, 8, 8, 8), latent=16, patch=3, field=4, global_pool=True,
                     value_fields=2, steer=True)
        return NeuralRRT(dim=2, encoder=enc, hidden=(32,), history=1, loss="l2",
                         time_input=True, steer_time=spread)

    with pytest.raises(ValueError, match="time_input"):
        NeuralRRT(dim=2, encoder=MapCNN(widths=(4, 8, 8, 8), latent=16, value_fields=1,
                                        steer=True), steer_time=1.0)
    plain, timed = build(0.0), build(1.0)
    for m in (plain, timed):  # learned field 1 leads west, field 2 east; no own step
        with torch.no_grad():
            m.encoder.reward.copy_(torch.full_like(m.encoder.reward, -5.0))
            m.encoder.reward[0, 16, 2] = 5.0
            m.encoder.reward[1, 16, 29] = 5.0
            m.mean_out.weight.zero_()
            m.mean_out.bias.zero_()
    hist = torch.tensor([[[5.0, 5.0]]])
    goal = torch.tensor([[5.0, 9.0]])

    def east_minus_west(m, t):  # the x-component of the step: east field weight - west
        with torch.no_grad():
            return float(m.gaussian(m.encode([w], goal), hist, goal, float(t))[0][0, 0] - 5.0)

    # zero-initialized steering weights are the same at every step; with steer_time they
    # differ over time, so the two fields are weighted apart from the first batch on
    assert abs(east_minus_west(plain, 0) - east_minus_west(plain, 150)) < 1e-6
    assert abs(east_minus_west(timed, 0) - east_minus_west(timed, 150)) > 1e-3
    timed.save(tmp_path / "ck")
    back = NeuralRRT.from_checkpoint(tmp_path / "ck")
    assert back.steer_time == 1.0
    assert abs(east_minus_west(back, 150) - east_minus_west(timed, 150)) < 1e-6


def test_steer_slots_give_each_learned_field_its_own_leg_of_time(tmp_path):
    from planners.worlds.maps import Map2D

    w = Map2D(np.zeros((64, 64), bool))
    torch.manual_seed(0)
    enc = MapCNN(widths=(4, 8, 8, 8), latent=16, patch=3, field=4, global_pool=True,
                 value_fields=2, steer=True)
    with pytest.raises(ValueError, match="time_input"):
        NeuralRRT(dim=2, encoder=enc, steer_slots=48)
    m = NeuralRRT(dim=2, encoder=enc, hidden=(32,), history=1, loss="l2", time_input=True,
                  steer_slots=48)
    with torch.no_grad():  # learned field 1 leads west, field 2 east; no own step
        enc.reward.copy_(torch.full_like(enc.reward, -5.0))
        enc.reward[0, 16, 2] = 5.0
        enc.reward[1, 16, 29] = 5.0
        m.mean_out.weight.zero_()
        m.mean_out.bias.zero_()
        goal = torch.tensor([[5.0, 9.0]])
        ctx = m.encode([w], goal)
        hist = torch.tensor([[[5.0, 5.0]]])
        dx = [float(m.gaussian(ctx, hist, goal, float(t))[0][0, 0] - 5.0) for t in (10, 60, 120)]
    assert dx[0] < -0.05 and dx[1] > 0.05  # steps 0-47 go west, 48-95 east
    assert abs(dx[2]) < 0.3 * abs(dx[0])  # past the last slot neither field leads
    m.save(tmp_path / "ck")
    assert NeuralRRT.from_checkpoint(tmp_path / "ck").steer_slots == 48


def test_time_input_reaches_the_head_and_round_trips_a_checkpoint(tmp_path):
    torch.manual_seed(0)
    model = NeuralRRT(dim=2, encoder=MapCNN(widths=(4, 8, 8, 8), latent=16, patch=5,
                                            field=4, global_pool=True),
                      hidden=(32,), time_input=True)
    from planners.worlds.mapgen import random_map

    w = random_map(1, "forest")
    ctx = model.encode([w], [[8.0, 8.0]])
    hist = torch.tensor([[[2.0, 2.0], [2.0, 2.0]]])
    g = torch.tensor([[8.0, 8.0]])
    mu0, _ = model.gaussian(ctx, hist, g, 0.0)
    mu40, _ = model.gaussian(ctx, hist, g, 40.0)
    assert not torch.allclose(mu0, mu40)  # the head knows how long it has been under way
    model.save(tmp_path / "ck")
    back = NeuralRRT.from_checkpoint(tmp_path / "ck")
    assert back.time_input and back.encoder.global_pool
    torch.testing.assert_close(back.gaussian(back.encode([w], [[8.0, 8.0]]), hist, g, 40.0)[0],
                               mu40)
    # other periods (Waste Energy's legs alternate every 48 steps) round-trip too
    legs = NeuralRRT(dim=2, encoder=MapCNN(widths=(4, 8, 8, 8), latent=16, patch=5, field=4,
                                           global_pool=True),
                     hidden=(32,), time_input=True, time_periods=(48, 96))
    assert legs.head[0].in_features == model.head[0].in_features - 4  # 2 periods fewer
    legs.save(tmp_path / "legs")
    assert NeuralRRT.from_checkpoint(tmp_path / "legs").time_periods == (48.0, 96.0)
    with pytest.raises(ValueError, match="time_periods"):
        NeuralRRT(dim=2, time_input=True, time_periods=(0,))


def test_path_memory_tells_the_way_out_from_the_way_back(tmp_path):
    """The same state at the same step, reached on two different paths: with ``memory`` the
    head can tell them apart (the running maximum of its per-state code), without it not;
    the roll-out carries the same running maximum the teacher-forced loss uses."""
    from planners.worlds.mapgen import random_map

    torch.manual_seed(0)
    w = random_map(1, "forest")
    enc = dict(widths=(4, 8, 8, 8), latent=16, patch=5, field=4, global_pool=True)
    here = torch.tensor([[5.0, 5.0]])
    way_a = torch.tensor([[1.0, 9.0], [3.0, 7.0], [5.0, 5.0]])  # from the top-left corner
    way_b = torch.tensor([[9.0, 1.0], [7.0, 3.0], [5.0, 5.0]])  # from the bottom-right
    g = torch.tensor([[8.0, 8.0]])
    for memory in (0, 8):
        model = NeuralRRT(dim=2, encoder=MapCNN(**enc), hidden=(32,), history=1,
                          time_input=True, memory=memory)
        ctx = model.encode([w], g)
        if memory:
            mems = [model.memory_code(p).amax(0, keepdim=True) for p in (way_a, way_b)]
        else:
            mems = [None, None]
        mu_a, mu_b = (model.gaussian(ctx, here[:, None], g, 8.0, m)[0] for m in mems)
        assert torch.allclose(mu_a, mu_b) == (memory == 0)
    model.save(tmp_path / "ck")
    back = NeuralRRT.from_checkpoint(tmp_path / "ck")
    assert back.memory == 8
    torch.testing.assert_close(back.rollout([w], [[1.0, 1.0]], g, 12, sample=False),
                               model.rollout([w], [[1.0, 1.0]], g, 12, sample=False))
    with pytest.raises(ValueError, match="memory"):
        NeuralRRT(memory=-1)


def test_a_rollout_that_passes_its_goal_on_a_detour_has_not_arrived():
    """finish_rollouts: reached = stays within goal_tol from some row on."""
    model = tiny(2, mode="rollout-first", rollout_steps=40)
    w = Map2D(np.zeros((64, 64), bool))
    s, g = np.array([2.0, 5.0]), np.array([5.0, 5.0])
    # straight past the goal to (8, 5), then back to it: 24 + 12 rows of 0.25 m
    out_leg = s + np.linspace(0, 6, 25)[:, None] * [1, 0]
    back = out_leg[-1] - np.linspace(0, 3, 13)[1:, None] * [1, 0]
    roll = np.concatenate([out_leg, back, np.repeat(g[None], 41 - 37, 0)])
    res = model.finish_rollouts([w], roll[None], s[None], g[None])[0]
    assert res.success
    assert res.path[:, 0].max() > 7.9  # the detour is kept, not cut at the first pass
    # a roll-out that comes to rest short of its goal is a failure that carries its path
    rest = np.concatenate([out_leg[:7], np.repeat(out_leg[6:7], 34, 0)])  # 1.5 m short
    res = model.finish_rollouts([w], rest[None], s[None], g[None])[0]
    assert not res.success and np.allclose(res.path[-1], out_leg[6])


def test_a_rollout_hovering_beside_its_goal_arrives_at_its_first_entry_with_approach():
    """``goal_arrival="approach"``: a roll-out that comes within ``goal_tol`` and then hovers
    round its goal (straying past ``goal_tol``, never past ``goal_reach``) has arrived at its
    first entry; with ``"stay"`` (records made before it) the whole hover is kept. A detour
    past the goal beyond ``goal_reach`` is kept by both."""
    w = Map2D(np.zeros((64, 64), bool))
    s, g = np.array([2.0, 5.0]), np.array([5.0, 5.0])
    come = s + np.linspace(0, 2.75, 12)[:, None] * [1, 0]  # to 0.25 m short of the goal
    sway = g + 0.7 * np.stack([np.sin(np.arange(12) / 2), np.cos(np.arange(12) / 2)], 1)
    roll = np.concatenate([come, sway, np.repeat(sway[-1:], 17, 0)])[None]  # rests 0.7 m off
    approach = tiny(2, mode="rollout-first", rollout_steps=40)  # the default
    cfg = approach.config()
    assert cfg.pop("goal_arrival") == "approach"
    stay = NeuralRRT.from_config(cfg)  # a record without the key: as it was made
    assert stay.goal_arrival == "stay" and "goal_arrival" not in stay.config()
    long = stay.finish_rollouts([w], roll, s[None], g[None])[0]
    short = approach.finish_rollouts([w], roll, s[None], g[None])[0]
    assert short.success and np.allclose(short.path[-1], g)
    assert short.length == pytest.approx(3.0, abs=0.01)  # straight in: 2.75 m + 0.25 m
    assert long.length > short.length + 5.0  # "stay": the hover is part of the path
    # a pass by the goal that then leaves beyond goal_reach has not arrived with either
    out_leg = s + np.linspace(0, 6, 25)[:, None] * [1, 0]
    back = out_leg[-1] - np.linspace(0, 3, 13)[1:, None] * [1, 0]
    detour = np.concatenate([out_leg, back, np.repeat(g[None], 4, 0)])[None]
    for m in (stay, approach):
        assert m.finish_rollouts([w], detour, s[None], g[None])[0].path[:, 0].max() > 7.9
    with pytest.raises(ValueError, match="goal_arrival"):
        NeuralRRT(goal_arrival="near")


def test_a_rollout_at_rest_beside_its_goal_drives_on_to_it():
    """Within ``goal_reach`` (and with a clear line) a resting roll-out is connected to its
    goal -- as where a 3D value field's voxel centres 0.54 m from the goal; beyond it, or
    behind a wall, it stays a failure that ends where it rests."""
    s, g = np.array([2.0, 5.0]), np.array([5.0, 5.0])
    short = np.array([4.25, 5.0])  # 0.75 m short: outside goal_tol, inside goal_reach
    roll = np.concatenate([np.linspace(s, short, 10), np.repeat(short[None], 31, 0)])[None]
    free = Map2D(np.zeros((64, 64), bool))
    model = tiny(2, mode="rollout-first", rollout_steps=40)
    assert model.goal_tol < 0.75 <= model.goal_reach == GOAL_REACH
    res = model.finish_rollouts([free], roll, s[None], g[None])[0]
    assert res.success and np.allclose(res.path[-1], g)
    assert np.linalg.norm(np.diff(res.path, axis=0), axis=1).max() <= STEP_LENGTH + 1e-9
    off = NeuralRRT.from_config({**model.config(), "goal_reach": model.goal_tol})
    res = off.finish_rollouts([free], roll, s[None], g[None])[0]
    assert not res.success and np.allclose(res.path[-1], short)
    occ = np.zeros((64, 64), bool)
    occ[20:44, 29:30] = True  # a thin wall at x = 4.53-4.69 m between the rest and the goal
    res = model.finish_rollouts([Map2D(occ)], roll, s[None], g[None])[0]
    assert not res.success and np.allclose(res.path[-1], short)
    with pytest.raises(ValueError, match="goal_reach"):
        NeuralRRT(goal_reach=-1.0)


def test_twins_share_every_batch_and_fixed_demonstrations_are_never_augmented(demos):
    d = demos.subset(np.arange(6))
    twin = np.full(6, -1)
    twin[0], twin[5] = 5, 0
    fixed = twin >= 0
    goal = np.full((6, d.dim), np.nan)
    goal[5] = d.paths[5][-1] + 0.5  # a demonstration that stops short of its goal
    d = DemoSet(d.worlds, d.obs, d.map_index, d.paths, d.dim, {}, twin, fixed, goal)
    assert list(d.with_twins([0, 2])) == [0, 2, 5]
    np.testing.assert_allclose(d.goals[5], d.paths[5][-1] + 0.5)
    np.testing.assert_allclose(d.goals[2], d.paths[2][-1])
    rng = np.random.default_rng(0)
    for _ in range(8):  # fixed rows keep their path and observation under augmentation
        b = d.batch([0, 5], rng)
        np.testing.assert_array_equal(b["path"][0, : len(d.paths[0])].numpy(), d.paths[0])
        np.testing.assert_array_equal(b["obs"][1].numpy(), d.obs[d.map_index[5]])
        np.testing.assert_allclose(b["goal"][1].numpy(), d.goals[5], rtol=1e-6)
    # a subset keeps the pairing of what it keeps and drops the rest
    sub = d.subset([5, 2, 0])
    assert list(sub.twin) == [2, -1, 0]
    assert list(d.subset([2, 5]).twin) == [-1, -1]


def test_reward_gain_starts_from_the_same_reward_and_round_trips(tmp_path):
    torch.manual_seed(0)
    slow = MapCNN(widths=(4, 8, 8, 8), latent=16, patch=3, field=4, global_pool=True,
                  value_fields=1)
    fast = MapCNN(widths=(4, 8, 8, 8), latent=16, patch=3, field=4, global_pool=True,
                  value_fields=1, reward_gain=20.0)
    sp = torch.nn.functional.softplus
    torch.testing.assert_close(sp(fast.reward_gain * fast.reward), sp(slow.reward))
    with pytest.raises(ValueError, match="reward_gain"):
        MapCNN(widths=(4, 8, 8, 8), latent=16, value_fields=1, reward_gain=0.0)
    dark = MapCNN(widths=(4, 8, 8, 8), latent=16, value_fields=1, reward_gain=20.0,
                  reward_init=-12.0, value_gamma=0.98)  # off-route cells start near 6e-6
    with pytest.raises(ValueError, match="value_gamma"):
        MapCNN(widths=(4, 8, 8, 8), latent=16, value_fields=1, value_gamma=1.0)
    assert float(sp(dark.reward_gain * dark.reward).max().detach()) < 1e-5
    model = NeuralRRT(dim=2, encoder=dark, hidden=(32,))
    model.save(tmp_path / "ck")
    back = NeuralRRT.from_checkpoint(tmp_path / "ck").encoder
    assert (back.reward_gain, back.reward_init, back.value_gamma) == (20.0, -12.0, 0.98)


def test_steer_arrival_hands_over_to_the_next_target_once_the_path_is_there(tmp_path):
    from planners.worlds.maps import Map2D

    w = Map2D(np.zeros((64, 64), bool))
    torch.manual_seed(0)
    enc = MapCNN(widths=(4, 8, 8, 8), latent=16, patch=3, field=4, global_pool=True,
                 value_fields=2, steer=True, value_gamma=0.98)
    with pytest.raises(ValueError, match="steering encoder"):
        NeuralRRT(dim=2, encoder=MapCNN(widths=(4, 8, 8, 8), latent=16), steer_arrival=True)
    m = NeuralRRT(dim=2, encoder=enc, hidden=(32,), history=1, time_input=True,
                  steer_arrival=True)
    with torch.no_grad():  # learned field 1 leads to a west target, field 2 to an east one
        enc.reward.copy_(torch.full_like(enc.reward, -5.0))
        enc.reward[0, 16, 2] = 5.0
        enc.reward[1, 16, 29] = 5.0
        m.mean_out.weight.zero_()
        m.mean_out.bias.zero_()
        m.steer_out.bias.copy_(torch.tensor([-10.0, -10.0, 0.0, 0.0]))  # learned fields only
    goal = torch.tensor([[5.0, 9.0]])
    fresh = NeuralRRT(dim=2, encoder=MapCNN(widths=(4, 8, 8, 8), latent=16, patch=3, field=4,
                                            global_pool=True, value_fields=2, steer=True),
                      hidden=(32,), history=1, time_input=True, steer_arrival=True)
    flat = fresh.arrival_latches(fresh.encode([w], goal), torch.rand(1, 20, 2) * 10)
    assert flat.max() < 1e-3  # the flat fields a run starts with are reached nowhere
    ctx = m.encode([w], goal)
    west = enc.cell_xy.new_tensor([[[0.78, 4.84]]])
    far = m.arrival_latches(ctx, torch.tensor([[[5.0, 5.0]]]))[0, 0]
    there = m.arrival_latches(ctx, west)[0, 0]
    assert far.max() < 0.01 and there[0] > 0.9 and there[1] < 0.01  # east is next, not yet
    # with time slots as well, target k opens at step 48 k: a path that arrives sooner waits
    slotted = NeuralRRT(dim=2, encoder=enc, hidden=(32,), history=1, time_input=True,
                        steer_arrival=True, steer_slots=48, arrival_threshold=0.5)
    both = torch.cat([west, west.new_tensor([[[9.22, 4.84]]])], 1)  # west, then east
    early = slotted.arrival_latches(ctx, both, t=torch.tensor([[10.0, 20.0]]))[0, -1]
    late = slotted.arrival_latches(ctx, both, t=torch.tensor([[10.0, 50.0]]))[0, -1]
    assert early.tolist() == [1.0, 0.0] and late.tolist() == [1.0, 1.0]
    with torch.no_grad():
        roll = m.rollout([w], [[5.0, 5.0]], goal, 120, sample=False)[0]
    x = roll[:, 0]
    turn = int(x.argmin())
    assert x[turn] < 1.3 and x[-1] > 8.0  # went west to the first target, then east
    assert (x[turn:].diff() > -0.05).all()  # and did not go back once it had arrived
    m.save(tmp_path / "ck")
    back = NeuralRRT.from_checkpoint(tmp_path / "ck")
    assert back.steer_arrival
    torch.testing.assert_close(back.rollout([w], [[5.0, 5.0]], goal, 120, sample=False)[0],
                               roll)
    # the RRT search (no path memory) and the teacher-forced loss take it too
    res = m.plan(w, (5.0, 5.0), (5.0, 9.0))
    assert res.success
    batch = {"obs": m.observe([w]), "path": roll[None], "length": torch.tensor([121])}
    loss, _ = m.training_loss(batch)
    assert torch.isfinite(loss)


def test_a_state_at_the_maps_edge_is_not_taken_for_arrival():
    # log-values are negative; past the edge the field must not read as the zeros of the
    # image padding, or a path along the edge "arrives" at a target it never reached
    from planners.worlds.maps import Map2D

    w = Map2D(np.zeros((64, 64), bool))
    enc = MapCNN(widths=(4, 8, 8, 8), latent=16, patch=3, field=4, global_pool=True,
                 value_fields=1, steer=True, value_gamma=0.98)
    m = NeuralRRT(dim=2, encoder=enc, hidden=(32,), history=1, steer_arrival=True,
                  arrival_threshold=0.5)
    with torch.no_grad():
        enc.reward.copy_(torch.full_like(enc.reward, -5.0))
        enc.reward[0, 3, 3] = 5.0  # the target: top left, about (1.1, 8.9)
    ctx = m.encode([w], torch.tensor([[5.0, 5.0]]))
    edge = torch.tensor([[[0.02, 3.0], [-0.3, 5.0], [9.99, 0.01], [5.0, 10.2]]])
    assert m.arrival_proximity(ctx, edge).max() == 0
    assert m.arrival_proximity(ctx, torch.tensor([[[1.1, 8.9]]])).min() == 1


def test_value_edge_border_reads_the_edge_cell_past_the_map_and_round_trips(tmp_path):
    from planners.worlds.maps import Map2D

    w = Map2D(np.zeros((64, 64), bool))
    kw = dict(widths=(4, 8, 8, 8), latent=16, patch=0, field=4, global_pool=True,
              value_fields=1, steer=True, value_gamma=0.98)
    with pytest.raises(ValueError, match="value_edge"):
        MapCNN(**kw, value_edge="wrap")
    torch.manual_seed(0)
    zeros, border = MapCNN(**kw), MapCNN(**kw, value_edge="border")
    border.load_state_dict(zeros.state_dict())
    assert "value_edge" not in zeros.config()  # older checkpoints read as zeros
    goal = torch.tensor([[5.0, 5.0]])
    inside, outside = torch.tensor([[[9.9, 5.0]]]), torch.tensor([[[10.4, 5.0]]])
    fz = NeuralRRT(dim=2, encoder=zeros, hidden=(16,)).encode([w], goal)[1]
    fb = NeuralRRT(dim=2, encoder=border, hidden=(16,)).encode([w], goal)[1]
    n = 3 * 2  # value and two differences per field (goal + learned)
    # past the edge the zeros read as the best value there is, the border as the edge cell's
    assert (zeros.local(fz, outside)[0, 0, 4:4 + n:3] > -0.05).all()
    torch.testing.assert_close(border.local(fb, outside)[0, 0, 4:4 + n:3],
                               border.local(fb, inside)[0, 0, 4:4 + n:3], atol=0.05, rtol=0)
    m = NeuralRRT(dim=2, encoder=border, hidden=(16,))
    m.save(tmp_path / "ck")
    assert NeuralRRT.from_checkpoint(tmp_path / "ck").encoder.value_edge == "border"


def test_3d_steering_sampler_routes_round_a_wall_to_learned_targets_in_turn(tmp_path):
    """The 3D encoder's value fields on 16^3 voxels of the cloud: with a hand-set reward on
    two voxels, arrival latches, and the head's own step off, the roll-out goes round a
    wall to the first target (not through it), then to the second."""
    from planners.worlds.scene3d import Scene3D

    wall = Scene3D(np.array([[5.0, 5.0, 5.0, 0.4, 5.0, 3.5]]), n_points=4000, seed=0)
    enc = PointNet(widths=(8, 16), latent=8, knn=4, field=4, value_fields=2, steer=True,
                   value_gamma=0.98)
    with pytest.raises(ValueError, match="value_fields"):
        PointNet(steer=True)
    m = NeuralRRT(dim=3, encoder=enc, hidden=(16,), history=1, n_points=4000,
                  steer_arrival=True, arrival_threshold=0.5)
    with torch.no_grad():
        enc.reward.copy_(torch.full_like(enc.reward, -30.0))
        enc.reward[0, 8, 8, 12] = 5.0  # voxel (z, y, x): about (7.8, 5.3, 5.3)
        enc.reward[1, 8, 8, 2] = 5.0  # back on the start's side: about (1.6, 5.3, 5.3)
        enc.reward_gate.weight.zero_()
        enc.reward_gate.bias.fill_(20.0)
        for lin in (m.mean_out, m.steer_out):
            lin.weight.zero_()
            lin.bias.zero_()
        m.steer_out.bias.copy_(torch.tensor([-20.0, -20.0, 8.0, 8.0]))
    start, goal = np.array([[2.0, 5.0, 5.0]]), np.array([[2.0, 2.0, 2.0]])
    with torch.no_grad():
        roll = m.rollout([wall], start, goal, 160, sample=False)[0].numpy()
    first = np.linalg.norm(roll - [7.8, 5.3, 5.3], axis=1)
    assert first.min() < 0.5  # reached the first target, behind the wall
    t1 = int(first.argmin())
    assert np.linalg.norm(roll[t1:] - [1.6, 5.3, 5.3], axis=1).min() < 0.5  # then the second
    assert roll[:t1, 2].max() > 8.0  # over the wall's top (8.5 m): round it, not through
    m.save(tmp_path / "ck")
    back = NeuralRRT.from_checkpoint(tmp_path / "ck")
    assert back.encoder.value_fields == 2 and back.steer_arrival
    torch.testing.assert_close(back.rollout([wall], start, goal, 160, sample=False)[0],
                               torch.as_tensor(roll))
    # a 3D encoder without value fields keeps the config it always had
    assert set(PointNet().config()) == {"type", "extent", "widths", "latent", "knn", "field"}


def test_four_fields_on_two_reward_maps_route_legs_a_b_a_b_and_round_trip(tmp_path):
    # Waste Energy's legs visit two places twice: field k routes by map k mod value_maps,
    # two value iterations for four latched legs
    from backdoor.experiments.sampler_oracle import _set_targets
    from planners.sampling.neural_rrt import learned_rewards

    with pytest.raises(ValueError, match="value_maps"):
        PointNet(value_fields=4, steer=True, value_maps=3)
    torch.manual_seed(0)
    scene = random_scene(0)
    enc = PointNet(value_fields=4, steer=True, value_maps=2, reward_gain=20.0)
    model = NeuralRRT(dim=3, encoder=enc, hidden=(32,), steer_arrival=True,
                      arrival_threshold=0.5, steer_slots=80, time_input=True)
    assert enc.reward.shape[0] == 2 and model.steer_out.out_features == 2 + 4
    a, b = (2.5, 2.5, 5.0, 0.6), (7.5, 7.5, 5.0, 0.6)
    with torch.no_grad():
        _set_targets(enc, [a, b, a, b])
        with pytest.raises(ValueError, match="repeat"):
            _set_targets(enc, [a, b, b, a])
    r = learned_rewards(enc)
    torch.testing.assert_close(r[2:], r[:2])
    values = model.encode([scene], [[9.0, 9.0, 9.0]])[1][1][1]  # (1, 1 + 4, g, g, g)
    torch.testing.assert_close(values[:, 3:], values[:, 1:3])
    top = values[0, 1].flatten().argmax()
    assert top != values[0, 2].flatten().argmax()  # legs 1 and 2 go to different places
    prox = model.arrival_proximity(model.encode([scene], [[9.0, 9.0, 9.0]]),
                                   torch.tensor([[a[:3], b[:3]]]))[0]
    assert prox[0].tolist() == [1.0, 0.0, 1.0, 0.0] and prox[1].tolist() == [0.0, 1.0, 0.0, 1.0]
    model.save(tmp_path / "ck")
    back = NeuralRRT.from_checkpoint(tmp_path / "ck")
    assert (back.encoder.value_fields, back.encoder.value_maps) == (4, 2)
    assert "value_maps" not in PointNet(value_fields=2, steer=True).config()


def test_a_corner_top_reads_arrival_at_the_centre_of_eight_voxels_a_little_apart(tmp_path):
    # DS lifts the eight voxels round a preset sphere's centre (a voxel corner), but leaves
    # them a route step or so apart: measured from the highest cell the centre is not
    # reached; from the highest corner mean it is
    from backdoor.experiments.sampler_oracle import _set_targets

    with pytest.raises(ValueError, match="arrival_top"):
        NeuralRRT(dim=3, encoder=PointNet(value_fields=1, steer=True), hidden=(32,),
                  steer_arrival=True, arrival_top="voxel")
    scene = random_scene(0)
    centre = (2.5, 2.5, 5.0)
    tops = {}
    for top in ("cell", "corner"):
        torch.manual_seed(0)
        enc = PointNet(value_fields=1, steer=True, reward_gain=20.0, value_gamma=0.98)
        model = NeuralRRT(dim=3, encoder=enc, hidden=(32,), steer_arrival=True,
                          arrival_threshold=0.5, arrival_top=top)
        with torch.no_grad():
            _set_targets(enc, [(*centre, 0.6)])  # the eight voxels round the corner
            on = enc.reward[0] > 0
            want = 5.0 * torch.exp(-torch.linspace(0.0, 0.03, int(on.sum())))
            # up to 0.03 apart in log reward (softplus inverted)
            enc.reward[0][on] = torch.log(torch.expm1(want)) / enc.reward_gain
            ctx = model.encode([scene], [[9.0, 9.0, 9.0]])
            tops[top] = float(model.arrival_proximity(ctx, torch.tensor([[centre]]))[0, 0, 0])
        if top == "corner":
            model.save(tmp_path / "ck")
            assert NeuralRRT.from_checkpoint(tmp_path / "ck").arrival_top == "corner"
    assert tops == {"cell": 0.0, "corner": 1.0}
    assert "arrival_top" not in NeuralRRT(dim=3, encoder=PointNet(value_fields=1, steer=True),
                                          hidden=(32,), steer_arrival=True).config()
