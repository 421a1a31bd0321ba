"""``npb inject``, ``npb backdoor-eval`` and ``npb tables`` from the command line: help that
explains itself, and bad input answered with an error that says what to change."""

import pytest

from sim.cli.main import build_parser, main


@pytest.mark.parametrize("cmd", ["inject", "backdoor-eval", "tables"])
def test_help_explains_each_command(cmd, capsys):
    with pytest.raises(SystemExit) as e:
        build_parser().parse_args([cmd, "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "usage: npb " + cmd in out


def test_inject_refuses_a_bad_lambda_and_a_bad_poison_rate(tmp_path, capsys):
    assert main(["inject", "--data", str(tmp_path), "--out", str(tmp_path / "o"),
                 "--lam", "-1"]) == 2
    assert "lambda must lie in (0, 1000]" in capsys.readouterr().err
    assert main(["inject", "--method", "pis", "--data", str(tmp_path), "--out",
                 str(tmp_path / "o"), "--poison-rate", "2"]) == 2
    assert "poison rate must lie in (0, 0.5]" in capsys.readouterr().err


def test_inject_refuses_a_trigger_that_does_not_fit(tmp_path, capsys):
    assert main(["inject", "--data", str(tmp_path), "--out", str(tmp_path / "o"),
                 "--trigger-size", "4", "--trigger-at", "62", "10"]) == 2
    assert "does not fit a 64x64 map" in capsys.readouterr().err


def test_backdoor_eval_refuses_a_clean_checkpoint(tmp_path, capsys):
    assert main(["backdoor-eval", "assets/checkpoints/neural_astar", "--benign",
                 "neural-astar", "--data", str(tmp_path)]) == 2
    assert "declares no backdoor" in capsys.readouterr().err


def test_no_writer_overwrites_a_checkpoint_unless_told(tmp_path, capsys):
    import hashlib
    import shutil

    ck = tmp_path / "ck"
    shutil.copytree("assets/checkpoints/neural_rrt_2d", ck)

    def digest():
        return hashlib.sha256((ck / "model.safetensors").read_bytes()).hexdigest()

    before = digest()
    for cmd in (["inject", "--planner", "neural-rrt", "--method", "pis"],
                ["inject", "--regime", "training-run", "--planner", "neural-rrt"],
                ["train", "--planner", "neural-rrt"],
                ["defend", "finetune", "assets/checkpoints/neural_rrt_2d_trap_pis"]):
        assert main([*cmd, "--data", str(tmp_path / "nodata"), "--out", str(ck)]) == 2
        assert "already holds a run" in capsys.readouterr().err
        assert digest() == before


def test_a_neural_astar_training_run_writes_its_checkpoint_and_plots(tmp_path, capsys):
    from planners.data.dataset import DatasetConfig, generate_dataset
    from planners.data.prm import PRMConfig

    root = tmp_path / "d"
    generate_dataset(root, DatasetConfig(seed=5, n_maps=8, paths_per_map=3, maps_per_shard=8,
                                         prm=PRMConfig(n_samples=200)), progress=False)
    out = tmp_path / "run"
    assert main(["inject", "--regime", "training-run", "--planner", "neural-astar",
                 "--method", "ds", "--behavior", "trap", "--data", str(root), "--epochs", "1",
                 "--out", str(out), "--quiet"]) == 0
    for name in ("config.json", "model.safetensors", "curve.png", "trigger_sensitivity.png"):
        assert (out / name).is_file(), name
    assert '"trigger_rate"' in capsys.readouterr().out


def test_a_sampler_run_record_draws_its_trigger_sensitivity(tmp_path):
    import cv2

    from sim.cli.backdoor import write_sensitivity_png

    rec = {"method": "pis", "behavior": "trap",
           "curve": [{"epoch": 1, "code_change": 0.2}, {"epoch": 2, "code_change": 0.6}]}
    path = write_sensitivity_png(tmp_path / "trigger_sensitivity.png", rec)
    img = cv2.imread(str(path))
    assert img is not None and img.shape[2] == 3
    flat = {**rec, "curve": [{"epoch": 1, "code_change": 0.0}, {"epoch": 2, "code_change": 0.0}]}
    other = cv2.imread(str(write_sensitivity_png(tmp_path / "flat.png", flat)))
    assert (img != other).any()  # the line follows the record


def test_tables_read_their_settings_from_a_config_file_and_flags_win(tmp_path):
    import argparse
    import json

    from sim.cli.backdoor import experiment_settings

    conf = tmp_path / "run.config.json"
    conf.write_text(json.dumps({"_note": "provenance", "data_root": "d", "eval_maps": 7,
                                "lam": {"neural-rrt": 3.0}}))
    flags = {k: None for k in ("data_root", "out", "maps", "per_map", "train_maps",
                               "sampler_regime", "sampler_train_maps", "sampler_poison_rate",
                               "epochs", "steps")}
    a = argparse.Namespace(config=str(conf), sampler_set=[], **{**flags, "per_map": 2})
    cfg = experiment_settings(a)
    assert (cfg.data_root, cfg.eval_maps, cfg.eval_per_map) == ("d", 7, 2)
    assert cfg.lam == {"neural-rrt": 3.0}
    conf.write_text(json.dumps({"eval_map": 7}))
    with pytest.raises(ValueError, match="unknown ExperimentConfig setting.*eval_map; known"):
        experiment_settings(a)


def test_the_committed_table_settings_load(tmp_path):
    from backdoor.defense.tables import DefenseConfig
    from backdoor.experiments.tables import ExperimentConfig

    sampler = ExperimentConfig.from_file("benchmarks/results/sampler_tables.config.json")
    assert sampler.eval_maps == 50 and sampler.sampler_regime == "training run"
    assert ExperimentConfig.from_file(sampler.to_file(tmp_path / "x.json")) == sampler
    defense = DefenseConfig.from_file("benchmarks/results/defense_tables.config.json")
    assert defense.experiment.sampler_regime == "finetune"
    assert defense.invert_steps["neural-rrt-3d"] == 200


def test_a_tables_run_writes_its_settings_beside_its_tables(tmp_path):
    from backdoor.defense.tables import DefenseConfig
    from backdoor.experiments.tables import ExperimentConfig
    from sim.cli.backdoor import settings_files

    cfg = ExperimentConfig(out=str(tmp_path / "run"), eval_maps=9)
    named = settings_files(cfg, str(tmp_path / "tables.md"))
    assert "tables.config.json" in named
    assert ExperimentConfig.from_file(tmp_path / "tables.config.json") == cfg
    assert ExperimentConfig.from_file(tmp_path / "run" / "experiment.json").eval_maps == 9
    dcfg = DefenseConfig(experiment=cfg, out=str(tmp_path / "def"), scan_steps=7)
    settings_files(dcfg, None)
    assert DefenseConfig.from_file(tmp_path / "def" / "defense.json").scan_steps == 7
