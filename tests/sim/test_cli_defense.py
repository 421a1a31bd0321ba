"""``npb defend finetune|invert|scan|tables`` from the command line: help that explains
itself, files written where asked, and bad input answered with what to change."""

import json

import pytest
import torch

from backdoor.inject import InjectConfig, inject
from planners.dataset import DatasetConfig, generate_dataset
from planners.neural_rrt import MapCNN, NeuralRRT
from planners.prm import PRMConfig
from planners.rrt import RRTConfig
from planners.rrt_train import DemoSet
from sim.cli import build_parser, main


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    base = tmp_path_factory.mktemp("cli_def")
    root = base / "d2"
    generate_dataset(root, DatasetConfig(seed=5, n_maps=8, paths_per_map=3, maps_per_shard=8,
                                         prm=PRMConfig(n_samples=200)), progress=False)
    torch.manual_seed(0)
    model = NeuralRRT(dim=2, encoder=MapCNN(widths=(4, 8, 8, 8), latent=16, patch=5,
                                            field=4), hidden=(32,),
                      rrt=RRTConfig(max_samples=300), rollout_steps=80)
    data = DemoSet.from_dataset(root, "train", exact_only=True)
    ck = inject(model, data, base / "bd", InjectConfig(method="ds", steps=1, batch_size=4),
                progress=False).checkpoint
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
                 "--problems", "4", "--eval-maps", "0", "--quiet"]) == 0
    rec = json.loads((out / "inversion.json").read_text())
    assert rec["objective"]["name"] == "trap" and 0 <= rec["iou"] <= 1 and rec["l1"] >= 0
    assert (out / "trigger.png").stat().st_size > 0 and (out / "trigger.npz").is_file()


def test_scan_and_finetune_run_on_a_tiny_checkpoint(tiny, tmp_path):
    root, ck = tiny
    assert main(["defend", "scan", str(ck), "--data", str(root), "--out",
                 str(tmp_path / "scan"), "--steps", "1", "--maps", "3", "--first-map", "0",
                 "--problems", "2", "--quiet"]) == 0
    summary = json.loads((tmp_path / "scan" / "summary.json").read_text())
    assert summary["models"][0]["name"] == "bd"
    assert main(["defend", "finetune", str(ck), "--data", str(root), "--out",
                 str(tmp_path / "ft"), "--steps", "2", "--eval-every", "1", "--train-maps",
                 "5", "--val-maps", "3", "--eval-maps", "0", "--quiet"]) == 0
    rec = json.loads((tmp_path / "ft" / "defense.json").read_text())
    assert rec["selected_step"] in (1, 2)


def test_an_unknown_objective_is_an_error_that_lists_the_presets(tiny, tmp_path, capsys):
    root, ck = tiny
    assert main(["defend", "invert", str(ck), "--data", str(root), "--objective",
                 "teleport", "--out", str(tmp_path / "x"), "--first-map", "0"]) == 2
    assert "trap, misguide" in capsys.readouterr().err
