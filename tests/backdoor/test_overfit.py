"""The small-scale checks' command lines (``backdoor.overfit``, ``backdoor.sampler_oracle``)."""

import pytest

from backdoor.overfit import _short


def test_a_formula_set_on_the_command_line_names_its_run_directory_by_a_short_hash():
    assert _short(16) == "16" and _short(0.25) == "0.25" and _short(True) == "True"
    text = "(reach[0,96](circle(2.5, 7.5, 0.6))) & avoid[0,T](obstacles)"
    tag = _short(text)
    assert len(tag) == 8 and tag.isalnum() and tag == _short(text) != _short(text + " ")


def test_the_oracle_asks_for_a_dataset():
    from backdoor.sampler_oracle import main

    with pytest.raises(SystemExit):
        main([])
