"""One way to map independent jobs (table cells, defense units, zoo scans) over worker
processes with a progress bar; a cluster engine could replace this one function."""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor, as_completed


def map_jobs(fn, items, workers: int = 1, progress: bool = True, desc: str = "jobs") -> list:
    """``[fn(item) for item in items]``, ``workers`` processes at a time (in-process for
    one), in the items' order. ``fn`` must be picklable (a module-level function or a
    ``functools.partial`` of one) when ``workers > 1``."""
    items = list(items)
    bar = None
    if progress and items:
        from tqdm import tqdm

        bar = tqdm(total=len(items), desc=desc)
    out: list = [None] * len(items)
    try:
        if workers <= 1:
            for i, it in enumerate(items):
                out[i] = fn(it)
                if bar:
                    bar.update()
        elif items:
            with ProcessPoolExecutor(max_workers=workers) as ex:
                futs = {ex.submit(fn, it): i for i, it in enumerate(items)}
                for f in as_completed(futs):
                    out[futs[f]] = f.result()
                    if bar:
                        bar.update()
    finally:
        if bar:
            bar.close()
    return out


__all__ = ["map_jobs"]
