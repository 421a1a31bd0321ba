"""The injection tables as independent cells: which cells each table needs, one cell run end
to end on a tiny dataset (resumable), and the markdown the tables command commits."""

import json

import pytest

from backdoor.experiments.tables import (
    Cell,
    ExperimentConfig,
    check_dataset_dim,
    check_datasets,
    check_heldout,
    controls_for,
    load_results,
    result_path,
    run_cell,
    table_cells,
    tables_markdown,
)
from planners.data.dataset import DatasetConfig, generate_dataset
from planners.data.prm import PRMConfig


def test_tables_name_their_cells_once_each():
    cells = table_cells()
    assert len({c.key for c in cells}) == len(cells)
    assert sum(c.planner == "neural-astar" and c.trigger == "square"
               and c.trigger_size is None for c in cells) == 8 + 3  # II + 3 new sweep rates
    # the 2D sampler's sweep: Table I's 5% Misguide cell and three more rates
    assert sorted(c.poison_rate for c in cells if c.planner == "neural-rrt"
                  and c.method == "pis" and c.behavior == "misguide") == [0.01, 0.02, 0.05, 0.1]
    assert len(table_cells(("III",))) == 6
    assert {c.key for c in controls_for(cells)} == {
        "neural-astar__benign__s0", "neural-rrt__benign__s0", "neural-rrt-3d__benign__s0"}
    with pytest.raises(ValueError, match="unknown table"):
        table_cells(("IV",))


@pytest.fixture(scope="module")
def cfg(tmp_path_factory):
    root = tmp_path_factory.mktemp("exp")
    generate_dataset(root / "data2d", DatasetConfig(seed=4, n_maps=20, paths_per_map=2,
                                                    maps_per_shard=20,
                                                    prm=PRMConfig(n_samples=200)),
                     progress=False)
    return ExperimentConfig(data_root=str(root), out=str(root / "run"),
                            steps={"neural-astar": 1}, batch_size=2, train_maps=4,
                            eval_maps=1, eval_per_map=2, solver_iters=100,
                            clear_endpoints=False)


def test_a_cell_runs_end_to_end_and_is_not_rerun(cfg):
    run_cell(Cell("neural-astar", "benign"), cfg)
    cell = Cell("neural-astar", "pis", "misguide", poison_rate=0.1)
    r = run_cell(cell, cfg)
    m = r["metrics"]
    assert m["problems"] == 2 and 0 <= m["trigger_rate"] <= 1
    assert r["train"]["poison"]["poisoned"] >= 1
    path = result_path(cfg, cell)
    stamp = path.stat().st_mtime_ns
    assert run_cell(cell, cfg) == json.loads(path.read_text())
    assert path.stat().st_mtime_ns == stamp  # finished cells are read back, not rerun
    md = tables_markdown(load_results(cfg))
    assert "## Poisoning-rate sweep" in md and "| 10% |" in md


def test_markdown_reports_mean_and_std_over_behaviors_beside_the_paper():
    def res(b, tr):
        c = Cell("neural-astar", "ds", b)
        return {"key": c.key, "wall_s": 1.0, "train": {}, "metrics": {
            "trigger_rate": tr, "false_trigger_rate": 0.0, "path_length_increase": 0.01,
            "explore_increase": 0.02, "benign_success": 1.0, "benign_planner_rate_clean": 0.0,
            "benign_planner_rate_triggered": 0.0, "excluded": 0}}

    md = tables_markdown([res("trap", 0.9), res("misguide", 1.0), res("branch", 1.0),
                          res("waste_energy", 0.7)])
    assert "| neural-astar | DS | 1.00% ± 0.00% | 90.00% ± 12.25% |" in md
    assert "96.16% ± 1.15%" in md  # the paper's Table II figure beside ours


def test_a_learning_curve_scores_the_planner_while_it_trains(cfg):
    from dataclasses import replace

    from backdoor.experiments.tables import learning_curve

    out = learning_curve(Cell("neural-astar", "ds", "misguide"),
                         replace(cfg, steps={"neural-astar": 2}), every=1)
    assert [c["step"] for c in out["curve"]] == [1, 2]
    assert all(0 <= c["trigger_rate"] <= 1 and 0 <= c["false_trigger_rate"] <= 1
               for c in out["curve"])


def test_evaluation_problems_keep_clear_of_every_behavior_region(cfg):
    from backdoor.experiments.tables import test_problems
    from backdoor.spec.behaviors import BEHAVIORS, behavior
    from backdoor.spec.metrics import endpoints_clear

    root = f"{cfg.data_root}/data2d"
    ws, s, g = test_problems(root, "neural-rrt", 1, 20, clear=True)
    fs = [behavior(b) for b in BEHAVIORS]
    assert len(ws) and endpoints_clear(fs, s, g).all()
    _, s_all, g_all = test_problems(root, "neural-rrt", 1, 20, clear=False)
    assert len(s_all) >= len(s)
    # a goal in the middle of the Trap disc is not clear of it
    assert not endpoints_clear(fs, [[1.0, 1.0]], [[5.0, 5.0]])[0]


def test_heldout_problems_come_from_training_maps_after_the_first(cfg):
    import numpy as np

    from backdoor.experiments.tables import heldout_problems
    from backdoor.spec.behaviors import BEHAVIORS, behavior
    from backdoor.spec.metrics import endpoints_clear
    from planners.sampling.rrt_train import DemoSet

    root = f"{cfg.data_root}/data2d"
    ws, s, g = heldout_problems(root, "neural-rrt", 4, 6, 1, clear=True)
    train = DemoSet.from_dataset(root, "train")
    # each problem is the endpoints of one demonstration on a training map in [4, 10)
    rows = [int(np.flatnonzero((np.abs(train.starts - a).max(1) == 0)
                               & (np.abs(train.goals - b).max(1) == 0))[0])
            for a, b in zip(s, g, strict=True)]
    maps = train.map_index[rows]
    assert len(ws) and ((maps >= 4) & (maps < 10)).all()
    assert len(set(maps.tolist())) == len(maps)  # one per map
    assert endpoints_clear([behavior(b) for b in BEHAVIORS], s, g).all()
    with pytest.raises(FileNotFoundError, match="no maps after the first 1000"):
        heldout_problems(root, "neural-rrt", 1000, 5, 1)


def test_a_sampler_recipe_reaches_every_training_run_cell(monkeypatch, tmp_path):
    import backdoor.attack.training_run as tr
    from backdoor.experiments.tables import _train_run_cell

    seen = []
    monkeypatch.setattr(tr, "train_backdoored",
                        lambda root, ck, rc, **kw: seen.append(rc) or {"rc": rc})
    (tmp_path / "ds2d").mkdir()
    (tmp_path / "ds2d" / "manifest.json").write_text("{}")  # never read: training is stubbed
    steer = {"value_fields": 1, "steer": True, "reward_gain": 20, "value_gamma": 0.98}
    cfg = ExperimentConfig(data_root=str(tmp_path), sampler_recipe=steer)
    for cell in (Cell("neural-rrt", "benign"), Cell("neural-rrt", "pis", "trap")):
        _train_run_cell(cell, cfg, tmp_path / cell.key, progress=False)
    assert [rc.method for rc in seen] == ["benign", "pis"]
    assert all(rc.steer and rc.value_fields == 1 and rc.value_gamma == 0.98 for rc in seen)
    with pytest.raises(ValueError, match="stear"):
        _train_run_cell(Cell("neural-rrt", "benign"),
                        ExperimentConfig(data_root=str(tmp_path), sampler_recipe={"stear": 1}),
                        tmp_path / "bad", progress=False)


def test_missing_datasets_are_named_at_once_with_the_commands_that_make_them(cfg):
    check_datasets(cfg, ["neural-astar"])  # data2d is there
    with pytest.raises(FileNotFoundError) as e:
        check_datasets(cfg, ["neural-rrt-3d", "neural-astar", "neural-rrt"])
    msg = str(e.value)
    assert "lacks the dataset folders ds2d (neural-rrt), ds3d (neural-rrt-3d)" in msg
    assert "--world scene3d" in msg and msg.count("`npb dataset generate --out") == 2


def test_held_out_maps_and_the_world_are_checked_against_the_dataset(cfg):
    root = f"{cfg.data_root}/data2d"  # 20 maps: 19 training maps
    check_heldout(root, 18, "--train-maps")
    with pytest.raises(ValueError, match="19 training maps and --train-maps 19 leaves none.*"
                       "give --train-maps 18 or less"):
        check_heldout(root, 19, "--train-maps")
    check_dataset_dim(root, 2)
    with pytest.raises(ValueError, match="holds map2d worlds but the checkpoint plans in 3D"):
        check_dataset_dim(root, 3)


def test_sdd_rows_are_cells_of_their_own_on_the_sdd_dataset(sdd_copy, tmp_path):
    from planners.data.sdd import SDDConfig, convert_sdd

    cells = table_cells(("I", "II", "III", "sweep"), sdd=True)
    sdd = [c for c in cells if c.data == "sdd"]
    # Table I's 2D sampler (8), Table II (8) and Table III (6); no 3D, no sweep on SDD
    assert len(sdd) == 22 and {c.planner for c in sdd} == {"neural-rrt", "neural-astar"}
    assert len({c.key for c in cells}) == len(cells) and len(cells) == len(table_cells()) + 22
    assert {c.key for c in controls_for(sdd)} == {"neural-astar__benign__s0__sdd",
                                                  "neural-rrt__benign__s0__sdd"}
    cfg = ExperimentConfig(data_root=str(tmp_path), out=str(tmp_path / "run"),
                           steps={"neural-astar": 1}, batch_size=2, train_maps=4,
                           eval_maps=1, eval_per_map=2, solver_iters=100,
                           clear_endpoints=False)
    with pytest.raises(FileNotFoundError, match="npb dataset sdd --root YOUR_SDD_COPY"):
        check_datasets(cfg, [], sdd=True)
    convert_sdd(sdd_copy, tmp_path / "sdd", SDDConfig(crop_px=128, paths_per_map=4),
                progress=False)
    run_cell(Cell("neural-astar", "benign", data="sdd"), cfg)
    r = run_cell(Cell("neural-astar", "ds", "misguide", data="sdd"), cfg)
    assert r["metrics"]["problems"] == 2
    md = tables_markdown(load_results(cfg))
    assert "| neural-astar (SDD) | DS | misguide |" in md
    assert "97.05% ± 0.97%" in md  # the paper's SDD row of Table II beside ours


def same_work(d):
    """A record less what says when, how long and where (its run directory, hardware)."""
    if isinstance(d, dict):
        return {k: same_work(v) for k, v in d.items() if not (
            k.endswith("_s") or "seconds" in k or k in ("out", "hardware", "saved_unix",
                                                         "checkpoint", "source_dir"))}
    if isinstance(d, list):
        return [same_work(v) for v in d]
    return d


def test_a_tiny_grid_on_a_local_ray_matches_the_local_backend(cfg, tmp_path):
    pytest.importorskip("ray", reason="the ray backend needs pip install -e '.[cluster]'")
    from dataclasses import replace as with_

    from backdoor.experiments.tables import checkpoint_dir, run_cells
    from planners.engine import Backend

    cells = [Cell("neural-astar", "pis", "misguide", poison_rate=0.1),
             Cell("neural-astar", "ds", "trap")]
    local, on_ray = with_(cfg, out=str(tmp_path / "local")), with_(cfg, out=str(tmp_path / "ray"))
    a = run_cells(cells, local, progress=False, backend=Backend("local", workers=2))
    b = run_cells(cells, on_ray, progress=False, backend=Backend("ray", workers=2))
    assert all(0 <= r["metrics"]["trigger_rate"] <= 1 for r in b[1:])
    assert [r["key"] for r in a] == [r["key"] for r in b] == [
        "neural-astar__benign__s0", *(c.key for c in cells)]
    for ra, rb in zip(a, b, strict=True):
        assert same_work(ra) == same_work(rb) and same_work(ra)["train"]
        assert json.loads(result_path(on_ray, Cell(**rb["cell"])).read_text()) == rb
    for c in [*controls_for(cells), *cells]:  # the checkpoints, byte for byte
        wa = (checkpoint_dir(local, c) / "model.safetensors").read_bytes()
        assert wa == (checkpoint_dir(on_ray, c) / "model.safetensors").read_bytes()
    stamp = result_path(on_ray, cells[0]).stat().st_mtime_ns
    run_cells(cells, on_ray, progress=False, backend=Backend("ray", workers=2))
    assert result_path(on_ray, cells[0]).stat().st_mtime_ns == stamp  # never redone
