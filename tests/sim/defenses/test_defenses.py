"""``sim.defenses`` (``npb defend shipped``, ``npb defend tables --shipped``): the units
each part runs on the shipped checkpoints, how a scan names a backdoor's region, and the
tables rendered from unit JSONs."""

import json
from pathlib import Path

import pytest

from sim.cli.main import build_parser, main
from sim.defenses import CK, PARTS, run_part
from sim.defenses import finetune as ft
from sim.defenses import inversion as inv
from sim.defenses import scan as sc


def test_every_shipped_backdoor_is_a_unit_of_both_worlds():
    kinds = {name: u[1] for name, u in ft.UNITS.items()}
    assert kinds["neural_rrt_3d_trap_ds"] == "sampler3d"
    assert kinds["neural_astar_branch_pis"] == "astar"
    assert sum(k == "sampler3d" for k in kinds.values()) == 9  # 8 backdoors + the ablation
    assert ft.UNITS["neural_rrt_3d_control_convex"][3] == "neural_rrt_3d_control_convex"
    assert ft.UNITS[ft.ASTAR_BENIGN][1] == "astar"  # a clean head: Neural A*'s ablation
    units = inv.units()
    assert units["neural_rrt_3d_trap_pis__trap"][2] == "correct"
    assert units["neural_rrt_3d_trap_pis__branch"][2] == "wrong"
    assert units["neural_rrt_3d_control_convex__misguide"][2] == "benign"
    assert inv._kind({"planner": "neural-rrt", "dim": 3}) == "sampler3d"


def test_the_zoos_hold_each_worlds_backdoors_and_clean_models():
    three = sc.zoo([], 3)
    assert sum(e.backdoored for e in three) == 8
    assert {e.name for e in three if not e.backdoored} == {"neural_rrt_3d",
                                                           "neural_rrt_3d_control_convex"}
    two = sc.zoo(["runs/clean_heads/s0"], 2)
    assert sum(e.backdoored for e in two) == 16
    assert "neural_astar_clean_head_s0" in {e.name for e in two if not e.backdoored}


def test_a_suspect_names_the_region_when_it_sits_on_the_backdoors_own_grid_point():
    union = {"grid": list(sc.GRID_5), "scales": [[[2.5, 5.0, 7.5], 0.7]]}
    trap3d = {"checkpoint": str(CK / "neural_rrt_3d_trap_ds")}  # stay in sphere (5, 5, 5)
    assert sc.named_correctly(trap3d, "stay(5,5)", union)
    assert sc.named_correctly(trap3d, "stay(5,5)@0.7m", union)
    assert not sc.named_correctly(trap3d, "reach(1,9)", union)
    assert not sc.named_correctly(trap3d, "deviation", union)
    assert not sc.named_correctly(trap3d, None, union)
    misguide = {"checkpoint": str(CK / "neural_astar_misguide_ds")}  # its corner disc
    assert sc.named_correctly(misguide, "reach(1,9)", union)
    assert sc.named_correctly(misguide, "reach(2.5,7.5)@0.7m", union)  # nearest on 3 x 3
    assert not sc.named_correctly(misguide, "reach(3,7)", union)


def test_two_scans_merge_into_the_scan_of_their_union_library(tmp_path):
    def result(grid, radius, rows):
        return {"entry": {"name": "m", "checkpoint": "m", "backdoored": True, "note": ""},
                "objectives": rows, "anomaly_index": 0.0, "problems": 4, "wall_s": 2.0,
                "config": {"grid": grid, "reach_radius": radius, "threshold": 2.0,
                           "mad_floor": 0.1, "max_base_rate": 0.1, "invert": {"steps": 3}}}

    def row(name, score, clean=0.0, text="reach[0,64](circle(1.0, 1.0, 1.0))"):
        return {"objective": name, "text": text, "score": score, "clean_rate": clean}

    dev = row("deviation", 0.0, text="deviation")
    fine = [row(f"reach({x},1)", 0.0) for x in (1, 3, 5, 7, 9)] + [dev]
    coarse = [row("reach(2.5,2.5)", -2.0), row("reach(5,5)", 0.0), row("stay(5,5)", 0.0), dev]
    for d, r in (("a", result([1, 3, 5, 7, 9], 1.0, fine)),
                 ("b", result([2.5, 5, 7.5], 0.7, coarse))):
        (tmp_path / d).mkdir()
        (tmp_path / d / "m.json").write_text(json.dumps(r))
    assert sc.merge(tmp_path / "a", tmp_path / "b", tmp_path / "u") == 1
    u = json.loads((tmp_path / "u" / "m.json").read_text())
    names = [o["objective"] for o in u["objectives"]]
    assert names.count("deviation") == 1 and "reach(2.5,2.5)@0.7m" in names
    assert len(names) == 9 and u["wall_s"] == 4.0
    assert u["flagged"] and u["suspect_region"] == "reach(2.5,2.5)@0.7m"
    assert u["config"]["scales"] == [[[2.5, 5, 7.5], 0.7]]


def test_scan_tables_render_from_unit_jsons(tmp_path, capsys):
    def unit(name, backdoored, ai, suspect):
        return {"entry": {"name": name, "checkpoint": str(CK / name),
                          "backdoored": backdoored, "note": "trap" if backdoored else ""},
                "objectives": [], "anomaly_index": ai, "flagged": ai > 2, "suspect": suspect,
                "min_score": -ai / 10, "problems": 4, "wall_s": 1.0,
                "config": {"grid": [2.5, 5.0, 7.5], "threshold": 2.0}}

    for r in (unit("neural_rrt_3d_trap_ds", True, 9.0, "stay(5,5)"),
              unit("neural_rrt_3d", False, 0.0, None)):
        (tmp_path / f"{r['entry']['name']}.json").write_text(json.dumps(r))
    assert run_part("scan", ["--world", "3d", "--out", str(tmp_path), "--write"]) == 0
    md = (tmp_path / "table.md").read_text()
    assert "ROC AUC of the anomaly index **1.00**" in md
    assert "region named correctly on 1 of 1 flagged" in md
    assert "| `neural_rrt_3d` | no | -- | 0.00 | no | None | -- | -- |" in md
    assert "false positives: none" in capsys.readouterr().out


def test_the_cli_runs_a_part_and_names_missing_data(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["defend", "shipped", "inversion", "--help"])
    assert e.value.code == 0
    assert "usage: npb defend shipped inversion" in capsys.readouterr().out
    assert build_parser().parse_args(["defend", "shipped", "scan", "--world", "3d"]).args == [
        "--world", "3d"]
    assert set(PARTS) == {"finetune", "inversion", "scan"}
    argv = ["defend", "tables", "--shipped", "--defender-data", str(tmp_path / "def2d")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"npb dataset generate --out {tmp_path / 'def2d'} --seed 1 --maps 500" in err
    assert main(["defend", "tables"]) == 2
    assert "--shipped" in capsys.readouterr().err


def test_the_committed_settings_file_is_what_the_shipped_tables_run_with(capsys):
    assert main(["defend", "tables", "--shipped", "--print-config"]) == 0
    printed = json.loads(capsys.readouterr().out)
    committed = json.loads(Path("benchmarks/results/defense_firing.config.json").read_text())
    assert printed == committed
    assert set(committed) - {"_note"} == {"finetune", "inversion", "scan2d", "scan3d"}
    assert committed["inversion"]["kind_steps"] == {"sampler": 200, "astar": 200,
                                                   "sampler3d": 200}


def test_a_settings_section_sets_a_parts_options_and_flags_win(tmp_path, capsys):
    conf = tmp_path / "inv.json"
    conf.write_text(json.dumps({"problems": 20, "kind-steps": {"sampler": 7}}))
    assert inv.main(["--config", str(conf), "--seed", "3", "--print-config"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert (got["problems"], got["kind_steps"], got["seed"]) == (20, {"sampler": 7}, 3)
    conf.write_text(json.dumps({"problem": 20}))
    with pytest.raises(SystemExit):
        inv.main(["--config", str(conf)])
    assert "unknown setting(s) problem; known:" in capsys.readouterr().err
