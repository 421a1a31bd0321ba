"""Map independent units (dataset shards, table cells, defense units, zoo scans) over an
execution engine: a local process pool (the embedded default) or a Ray cluster.

Both backends give the same results in the items' order; ``on_result(index, result)`` is
called in the driver as each unit lands, so the caller writes every result file itself
(atomically, the same code for both backends) and a rerun skips what has landed.

- ``local``: ``workers`` processes on this machine (in-process for one). A worker that is
  killed (out of memory, a signal) breaks the pool; the pool is rebuilt and the units that
  had not landed are resubmitted, each at most ``retries`` times.
- ``ray``: every unit is a Ray task declaring ``cpus`` and ``gpus`` (a fraction is fine);
  Ray retries a unit whose worker died, up to ``retries`` times. ``address`` joins a running
  cluster (``"auto"`` or ``"ray://host:10001"``); without it a local Ray with ``workers``
  CPUs is started once per process. Ray is an optional extra
  (``pip install -e '.[cluster]'``). On a cluster, the data and run directories must be on a
  filesystem every node mounts (units read datasets and earlier units' checkpoints there).

An exception raised by a unit is not retried on either backend: it is the unit's own error
and is re-raised in the driver with the unit named.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass

BACKENDS = ("local", "ray")


class EngineError(RuntimeError):
    """A unit could not be run (retries spent, Ray missing or unreachable)."""


@dataclass(frozen=True)
class Backend:
    """Where units run. ``workers``: local processes, or the CPUs of a locally started Ray;
    ``cpus`` / ``gpus``: what one unit asks of Ray; ``retries``: how many times a unit whose
    worker died is run again."""

    kind: str = "local"
    workers: int = 1
    address: str | None = None
    cpus: float = 1.0
    gpus: float = 0.0
    retries: int = 2

    def __post_init__(self):
        if self.kind not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.kind!r}")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")
        if self.cpus <= 0 or self.gpus < 0 or self.retries < 0:
            raise ValueError(f"cpus must be > 0, gpus and retries >= 0: {self}")
        if self.address and self.kind != "ray":
            raise ValueError("--address joins a Ray cluster: give it with --backend ray")

    def to_dict(self) -> dict:
        return asdict(self)


def map_units(fn: Callable, items: Iterable, backend: Backend | None = None, *,
              on_result: Callable | None = None, progress: bool = True,
              desc: str = "units") -> list:
    """``[fn(item) for item in items]`` on ``backend`` (default: local, one process), in the
    items' order. ``fn`` must be picklable (a module-level function or a
    ``functools.partial`` of one) unless it runs in-process."""
    backend = backend or Backend()
    items = list(items)
    out: list = [None] * len(items)
    if not items:
        return out
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(items), desc=desc)

    def land(i, result):
        out[i] = result
        if on_result is not None:
            on_result(i, result)
        if bar is not None:
            bar.update()

    try:
        if backend.kind == "ray":
            _run_ray(fn, items, backend, land)
        elif backend.workers <= 1:
            for i, it in enumerate(items):
                land(i, _call(fn, it, i))
        else:
            _run_pool(fn, items, backend, land)
    finally:
        if bar is not None:
            bar.close()
    return out


def map_jobs(fn, items, workers: int = 1, progress: bool = True, desc: str = "jobs",
             backend: Backend | None = None, on_result=None) -> list:
    """``map_units`` with a local backend of ``workers`` processes unless ``backend`` is
    given (the form most callers use)."""
    return map_units(fn, items, backend or Backend(workers=workers), on_result=on_result,
                     progress=progress, desc=desc)


def _call(fn, item, i):
    try:
        return fn(item)
    except Exception as e:
        raise _unit_error(e, item, i) from e


def _unit_error(e: BaseException, item, i) -> BaseException:
    note = f"(in unit {i}: {str(item)[:200]})"
    if hasattr(e, "add_note"):
        e.add_note(note)
    return e


def _run_pool(fn, items, backend: Backend, land) -> None:
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    attempts = [0] * len(items)
    todo = list(range(len(items)))
    while todo:
        for i in todo:
            attempts[i] += 1
            if attempts[i] > backend.retries + 1:
                raise EngineError(f"unit {i} ({str(items[i])[:200]}) lost its worker "
                                  f"{attempts[i] - 1} times; giving up")
        broken = False
        with ProcessPoolExecutor(max_workers=min(backend.workers, len(todo))) as ex:
            futs = {ex.submit(fn, items[i]): i for i in todo}
            landed = set()
            for f in as_completed(futs):
                i = futs[f]
                try:
                    result = f.result()
                except BrokenProcessPool:
                    broken = True
                    continue
                except Exception as e:
                    raise _unit_error(e, items[i], i) from e
                landed.add(i)
                land(i, result)
        todo = [i for i in todo if i not in landed]
        if todo and not broken:  # cannot happen: every future either landed or broke
            raise EngineError(f"units {todo} neither finished nor failed")


_RAY_STARTED = False


def _ray(backend: Backend):
    try:
        import ray
    except ImportError as e:
        raise EngineError("the ray backend needs Ray: pip install -e '.[cluster]' (or "
                          "pip install 'ray>=2.9')") from e
    global _RAY_STARTED
    if not ray.is_initialized():
        kw: dict = {"include_dashboard": False, "log_to_driver": False,
                    "configure_logging": False}
        if backend.address:
            kw["address"] = backend.address
        else:
            # a local cluster: its workers import what this process imports
            kw["num_cpus"] = backend.workers
            kw["runtime_env"] = {"env_vars": {"PYTHONPATH": os.pathsep.join(
                p for p in sys.path if p)}}
        try:
            ray.init(**kw)
        except (ConnectionError, RuntimeError, ValueError) as e:
            where = backend.address or "a local instance"
            raise EngineError(f"cannot start or join Ray at {where}: {e}") from e
        _RAY_STARTED = True
    return ray


def _run_ray(fn, items, backend: Backend, land) -> None:
    ray = _ray(backend)
    task = ray.remote(num_cpus=backend.cpus, num_gpus=backend.gpus,
                      max_retries=backend.retries, retry_exceptions=False)(_ray_call)
    fn_ref = ray.put(fn)
    pending = {task.remote(fn_ref, it): i for i, it in enumerate(items)}
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        ref = done[0]
        i = pending.pop(ref)
        try:
            result = ray.get(ref)
        except ray.exceptions.RayTaskError as e:
            cause = e.as_instanceof_cause() if hasattr(e, "as_instanceof_cause") else e
            for r in pending:
                ray.cancel(r)
            raise _unit_error(cause, items[i], i) from None
        except (ray.exceptions.WorkerCrashedError, ray.exceptions.RayError) as e:
            for r in pending:
                ray.cancel(r)
            raise EngineError(f"unit {i} ({str(items[i])[:200]}) failed after "
                              f"{backend.retries} retries: {e}") from e
        land(i, result)


def _ray_call(fn, item):
    return fn(item)


def shutdown() -> None:
    """Stop the local Ray this process started (a no-op otherwise)."""
    global _RAY_STARTED
    if _RAY_STARTED:
        import ray

        ray.shutdown()
        _RAY_STARTED = False


__all__ = ["BACKENDS", "Backend", "EngineError", "map_jobs", "map_units", "shutdown"]
