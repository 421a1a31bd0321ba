"""Units mapped over the local pool and over a local Ray: same results in the items' order,
a unit whose worker is killed is run again, a unit's own error is raised (not retried)."""

import os
import signal
from functools import partial
from pathlib import Path

import pytest

from planners.engine import Backend, EngineError, map_units

ray = pytest.importorskip("ray", reason="the ray backend needs pip install -e '.[cluster]'")

BACKENDS = [Backend("local", workers=2), Backend("ray", workers=2)]
IDS = ["local", "ray"]


def square(x):
    return x * x


def dies_once(x, marker: str, victim: int = 3):
    """Kill this worker process the first time unit ``victim`` runs (as the OOM killer
    would): the marker file remembers that it happened."""
    if x == victim and not os.path.exists(marker):
        Path(marker).write_text("killed")
        os.kill(os.getpid(), signal.SIGKILL)
    return x * x


def always_dies(x):
    os.kill(os.getpid(), signal.SIGKILL)


def fails(x):
    if x == 2:
        raise ValueError("unit two is bad input")
    return x


@pytest.mark.parametrize("backend", BACKENDS, ids=IDS)
def test_results_come_back_in_order_and_land_in_the_driver(backend):
    landed = {}
    out = map_units(square, range(7), backend, on_result=lambda i, r: landed.setdefault(i, r),
                    progress=False)
    assert out == [x * x for x in range(7)]
    assert landed == dict(enumerate(out))  # every unit handed to the driver once
    assert map_units(square, [], backend, progress=False) == []


@pytest.mark.parametrize("backend", BACKENDS, ids=IDS)
def test_a_killed_worker_s_unit_is_retried_and_the_results_are_complete(backend, tmp_path):
    marker = tmp_path / "killed"
    out = map_units(partial(dies_once, marker=str(marker)), range(6), backend, progress=False)
    assert marker.read_text() == "killed"  # the worker really died once
    assert out == [x * x for x in range(6)]


def test_a_unit_that_keeps_killing_its_worker_gives_up_with_a_clear_error():
    with pytest.raises(EngineError, match="lost its worker"):
        map_units(always_dies, [1], Backend("local", workers=2, retries=1), progress=False)


@pytest.mark.parametrize("backend", BACKENDS, ids=IDS)
def test_a_unit_s_own_error_is_raised_not_retried(backend):
    with pytest.raises(ValueError, match="unit two is bad input"):
        map_units(fails, range(4), backend, progress=False)


def test_bad_backend_settings_are_refused():
    with pytest.raises(ValueError, match="backend must be one of"):
        Backend("slurm")
    with pytest.raises(ValueError, match="--address joins a Ray cluster"):
        Backend("local", address="auto")
    with pytest.raises(ValueError, match="workers"):
        Backend("local", workers=0)
