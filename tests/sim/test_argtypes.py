"""Bad counts and rates are refused when the command line is read, naming the flag."""

import argparse

import pytest

from sim.argtypes import nonneg_float, nonneg_int, positive_float, positive_int
from sim.cli import main


def test_each_type_takes_its_range_and_says_what_it_wanted():
    assert positive_int("3") == 3 and nonneg_int("0") == 0
    assert positive_float("0.5") == 0.5 and nonneg_float("0") == 0.0
    for parse, bad in ((positive_int, "0"), (positive_int, "2.5"), (nonneg_int, "-1"),
                       (positive_float, "0"), (positive_float, "nan"),
                       (nonneg_float, "-5"), (nonneg_float, "inf")):
        with pytest.raises(argparse.ArgumentTypeError, match="is not"):
            parse(bad)


@pytest.mark.parametrize("argv, flag", [
    (["demo", "--fps", "0", "--no-video"], "--fps"),
    (["demo", "--trigger-time", "-5"], "--trigger-time"),
    (["demo", "--workers", "0"], "--workers"),
    (["maps", "--count", "0"], "--count"),
    (["sim", "eval", "--workers", "0"], "--workers"),
])
def test_the_commands_refuse_them_before_running(argv, flag, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert flag in err and "is not" in err
