"""Every shipped checkpoint loads, says how it was made, and -- when backdoored -- declares a
spec and a trigger the evaluation tools can read."""

from pathlib import Path

import pytest

from backdoor.attack.inject import backdoor_record, record_formula, record_trigger
from planners import load_planner

SHIPPED = sorted(p for p in (Path(__file__).resolve().parents[2] / "assets" /
                             "checkpoints").iterdir() if p.is_dir())


@pytest.mark.parametrize("ck", SHIPPED, ids=lambda p: p.name)
def test_a_shipped_checkpoint_loads_with_its_readme_and_record(ck):
    assert (ck / "README.md").is_file()
    planner = load_planner(ck)
    assert planner is not None
    rec = backdoor_record(ck)
    if "_pis" in ck.name or "_ds" in ck.name:  # the backdoored ones
        assert rec is not None
        assert record_formula(rec).horizon > 0 and record_trigger(rec) is not None
