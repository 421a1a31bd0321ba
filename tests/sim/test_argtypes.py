"""Bad counts, rates, trigger records and behaviors are refused when the command line is
read, naming the flag and what it takes."""

import argparse

import pytest

from sim.argtypes import (
    behavior_or_formula,
    nonneg_float,
    nonneg_int,
    positive_float,
    positive_int,
    trigger_json,
)
from sim.cli.main import main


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


def test_a_trigger_must_be_a_json_object_and_a_behavior_a_preset_or_formula():
    assert trigger_json('{"kind": "square", "size": 3, "at": [58, 58]}').startswith("{")
    for bad, why in (("{bad", "is not JSON"), ("[1, 2]", "is not a JSON object")):
        with pytest.raises(argparse.ArgumentTypeError, match=why) as e:
            trigger_json(bad)
        assert '"kind": "square"' in str(e.value)  # an example to copy
    assert behavior_or_formula("Waste-Energy") == "Waste-Energy"
    assert behavior_or_formula("reach[0,T](circle(5,5,1))") == "reach[0,T](circle(5,5,1))"
    with pytest.raises(argparse.ArgumentTypeError,
                       match=r"neither a preset \(trap, misguide, branch, waste_energy\)"):
        behavior_or_formula("nosuch")


@pytest.mark.parametrize("argv, says", [
    (["demo", "--trigger", "{bad"], "argument --trigger: '{bad' is not JSON"),
    (["demo", "--behavior", "nosuch"], "argument --behavior: 'nosuch' is neither a preset"),
    (["sim", "eval", "--behavior", "nosuch"], "argument --behavior: 'nosuch' is neither"),
    (["defend", "finetune", "CKPT", "--data", "D", "--out", "O", "--behavior", "nosuch"],
     "argument --behavior: 'nosuch' is neither"),
])
def test_bad_triggers_and_behaviors_are_refused_naming_the_flag(argv, says, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert says in err and ("trap, misguide, branch, waste_energy" in err
                            or '"at": [58, 58]' in err)
