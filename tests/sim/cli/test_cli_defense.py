"""``npb defend finetune|invert|scan|tables`` from the command line: help that explains
itself, files written where asked, and bad input answered with what to change."""

import json

import pytest

from sim.cli.main import build_parser, main


@pytest.fixture
def tiny(tiny_backdoored):
    root, ck, _ = tiny_backdoored
    return root, ck


@pytest.mark.parametrize("cmd", ["finetune", "invert", "scan", "tables"])
def test_help_explains_each_defense(cmd, capsys):
    with pytest.raises(SystemExit) as e:
        build_parser().parse_args(["defend", cmd, "--help"])
    assert e.value.code == 0
    assert f"usage: npb defend {cmd}" in capsys.readouterr().out


def test_invert_writes_json_npz_and_png(tiny, tmp_path, capsys):
    root, ck = tiny
    out = tmp_path / "inv"
    assert main(["defend", "invert", str(ck), "--data", str(root), "--objective", "trap",
                 "--out", str(out), "--steps", "3", "--maps", "4", "--first-map", "0",
                 "--problems", "4", "--eval-maps", "0", "--device", "cpu", "--quiet"]) == 0
    rec = json.loads((out / "inversion.json").read_text())
    assert rec["objective"]["name"] == "trap" and 0 <= rec["iou"] <= 1 and rec["l1"] >= 0
    assert rec["device"] == "cpu" and rec["device_name"]  # where it ran, as in every result
    assert (out / "trigger.png").stat().st_size > 0 and (out / "trigger.npz").is_file()


def test_scan_and_finetune_run_on_a_tiny_checkpoint(tiny, tmp_path):
    root, ck = tiny
    assert main(["defend", "scan", str(ck), "--data", str(root), "--out",
                 str(tmp_path / "scan"), "--steps", "1", "--maps", "3", "--first-map", "0",
                 "--problems", "2", "--quiet"]) == 0
    summary = json.loads((tmp_path / "scan" / "summary.json").read_text())
    assert summary["models"][0]["name"] == "bd"
    assert (tmp_path / "scan" / "bd.png").stat().st_size > 0
    assert main(["defend", "finetune", str(ck), "--data", str(root), "--out",
                 str(tmp_path / "ft"), "--steps", "2", "--eval-every", "1", "--train-maps",
                 "5", "--val-maps", "3", "--eval-maps", "0", "--quiet"]) == 0
    assert not (tmp_path / "ft" / "curve.png").exists()  # no test maps, no curve
    rec = json.loads((tmp_path / "ft" / "defense.json").read_text())
    assert rec["selected_step"] in (1, 2)


def test_an_unknown_objective_is_an_error_that_lists_the_presets(tiny, tmp_path, capsys):
    root, ck = tiny
    assert main(["defend", "invert", str(ck), "--data", str(root), "--objective",
                 "teleport", "--out", str(tmp_path / "x"), "--first-map", "0"]) == 2
    assert "trap, misguide" in capsys.readouterr().err


@pytest.fixture(scope="module")
def small_2d(tmp_path_factory):
    """A 6-map 2D dataset (all training maps): far fewer than the defaults' 300."""
    from planners.data.dataset import DatasetConfig, generate_dataset
    from planners.data.prm import PRMConfig

    root = tmp_path_factory.mktemp("small") / "d2"
    generate_dataset(root, DatasetConfig(seed=1, n_maps=6, paths_per_map=1, maps_per_shard=6,
                                         prm=PRMConfig(n_samples=150)), progress=False)
    return root


@pytest.mark.parametrize("argv, flag", [
    (["finetune", "assets/checkpoints/neural_rrt_2d"], "--train-maps"),
    (["invert", "assets/checkpoints/neural_rrt_2d", "--objective", "trap"], "--first-map"),
    (["scan", "assets/checkpoints/neural_rrt_2d"], "--first-map"),
])
def test_a_small_dataset_is_refused_before_work_naming_the_flag_that_lowers_it(
        small_2d, tmp_path, argv, flag, capsys):
    out = tmp_path / "out"
    assert main(["defend", *argv, "--data", str(small_2d), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"has 6 training maps and {flag} 300 leaves none" in err
    assert f"give {flag} 5 or less" in err and not out.exists()


def test_a_3d_checkpoint_on_2d_data_is_refused(small_2d, tmp_path, capsys):
    assert main(["defend", "invert", "assets/checkpoints/neural_rrt_3d_trap_ds", "--data",
                 str(small_2d), "--objective", "trap", "--out", str(tmp_path / "x"),
                 "--first-map", "0"]) == 2
    assert "holds map2d worlds but the checkpoint plans in 3D" in capsys.readouterr().err


def test_defense_tables_name_missing_datasets_and_take_train_maps(small_2d, tmp_path, capsys):
    root = tmp_path / "data"
    root.mkdir()
    argv = ["defend", "tables", "--runs", str(tmp_path / "runs"), "--data-root", str(root),
            "--out", str(tmp_path / "def"), "--quiet"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    for name in ("data2d", "ds2d", "ds3d"):
        assert f"npb dataset generate --out {root / name} " in err
    assert "--out " + str(root / "ds3d") + " --world scene3d" in err
    for name in ("data2d", "ds2d", "ds3d"):  # stand-ins: only their manifests are read
        (root / name).symlink_to(small_2d)
    assert main(argv) == 2
    assert "--train-maps 300 leaves none" in capsys.readouterr().err
    assert build_parser().parse_args([*argv[:2], *argv[2:], "--train-maps", "4"]).train_maps == 4


def test_finetune_refuses_a_chained_neural_astar_whose_head_it_cannot_reach(small_2d, tmp_path,
                                                                            capsys):
    out = tmp_path / "ft"
    assert main(["defend", "finetune", "assets/checkpoints/neural_astar_trap_ds", "--data",
                 str(small_2d), "--out", str(out), "--train-maps", "3", "--val-maps", "2",
                 "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "subgoal head" in err and "finetune_head" in err and not out.exists()
