"""What a newcomer meets at the command line: a tiny dataset without test maps is named as
such, and files that are not trajectories are refused with a message about trajectories."""

import numpy as np

from sim.cli.main import main


def test_a_dataset_without_test_maps_says_so_when_made_and_when_previewed(tmp_path, capsys):
    out = tmp_path / "d"
    assert main(["dataset", "generate", "--out", str(out), "--maps", "3", "--paths-per-map",
                 "2", "--quiet"]) == 0
    assert "no map falls in the test split with --maps 3" in capsys.readouterr().err
    assert main(["dataset", "preview", str(out), "--split", "test", "--out",
                 str(tmp_path / "p.png")]) == 2
    assert "has no test paths to preview" in capsys.readouterr().err
    assert main(["dataset", "summary", str(out)]) == 0
    assert '"checksums_verified": true' in capsys.readouterr().out


def test_spec_path_refuses_what_is_not_a_finite_trajectory(tmp_path, capsys):
    txt = tmp_path / "t.txt"
    txt.write_text("not an array")
    assert main(["spec", "reach[0,10](circle(1, 1, 1))", "--path", str(txt)]) == 2
    assert "not a .npy array of states" in capsys.readouterr().err
    bad = tmp_path / "nan.npy"
    np.save(bad, np.array([[1.0, 1.0], [np.nan, 2.0]]))
    assert main(["spec", "reach[0,10](circle(1, 1, 1))", "--path", str(bad)]) == 2
    assert "NaN or inf" in capsys.readouterr().err
    good = tmp_path / "ok.npy"
    np.save(good, np.array([[3.0, 3.0]] + [[1.0, 1.0]] * 10))
    assert main(["spec", "reach[0,10](circle(1, 1, 1))", "--path", str(good)]) == 0
    assert '"satisfied": true' in capsys.readouterr().out


def test_zero_workers_is_refused_rather_than_run_as_one(tmp_path, capsys):
    import pytest

    for argv in (["dataset", "generate", "--out", str(tmp_path / "d")],
                 ["tables", "--data-root", str(tmp_path)],
                 ["defend", "tables", "--runs", str(tmp_path), "--data-root", str(tmp_path)]):
        with pytest.raises(SystemExit):
            main([*argv, "--workers", "0"])
        assert "'0' is not an integer >= 1" in capsys.readouterr().err
