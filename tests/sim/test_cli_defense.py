"""``npb defend finetune|invert|scan|tables`` from the command line: help that explains
itself, files written where asked, and bad input answered with what to change."""

import json

import pytest

from sim.cli import build_parser, main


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
