"""Where episode batches run: ``serial`` (in this process) or ``process`` (a local pool).

Tasks are ``(EpisodeSpec, seeds)`` chunks of a fixed size, cut independently of the number
of workers, and each runs the pure ``evaluation.run_episodes``: the same seeds give the same
records on every backend and any worker count.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor, as_completed

from .evaluation import EpisodeSpec, run_episodes

#: Episodes per task: each task steps this many episodes as one batch.
CHUNK = 25
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def chunks(seeds, size: int = CHUNK) -> list[list[int]]:
    """Split seeds into consecutive chunks of ``size``."""
    seeds = list(seeds)
    return [seeds[i:i + size] for i in range(0, len(seeds), size)]


def _task(args):
    spec, seeds, first = args
    return run_episodes(spec, seeds, record_tracks=first)


def run_tasks(tasks: list[tuple[EpisodeSpec, list[int], bool]], backend: str = "process",
              workers: int | None = None, progress=None) -> list[dict]:
    """Run ``(spec, seeds, record_tracks)`` tasks; results come back in task order.

    ``progress(n_done)`` is called as tasks finish (e.g. a tqdm update).
    """
    if backend not in ("serial", "process"):
        raise ValueError(f"unknown backend {backend!r}; use 'serial' or 'process'")
    workers = workers or os.cpu_count() or 1
    if backend == "serial" or workers == 1 or len(tasks) == 1:
        out = []
        for t in tasks:
            out.append(run_episodes(t[0], t[1], record_tracks=t[2]))
            if progress:
                progress(1)
        return out
    # one BLAS thread per worker: the matrices are tiny and the cores are the workers'
    saved = {k: os.environ.get(k) for k in _THREAD_VARS}
    os.environ.update({k: "1" for k in _THREAD_VARS})
    try:
        ctx = mp.get_context("spawn")
        results: list[dict | None] = [None] * len(tasks)
        with ProcessPoolExecutor(max_workers=min(workers, len(tasks)), mp_context=ctx) as pool:
            futures = {pool.submit(_task, t): i for i, t in enumerate(tasks)}
            for f in as_completed(futures):
                results[futures[f]] = f.result()
                if progress:
                    progress(1)
        return results
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
