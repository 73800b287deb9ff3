"""Where episode batches run: ``serial`` (in this process), ``process`` (a local pool, the
default) or ``ray`` (Ray core tasks, on this machine or a cluster; ``pip install .[ray]``).

Tasks are ``(EpisodeSpec, seeds)`` chunks of a fixed size, cut independently of the number
of workers, and each runs the pure ``evaluation.run_episodes``: the same seeds give the same
records on every backend and any worker count.

The Ray backend starts a local Ray instance (``address=None``; ~5 s and ~0.9 GB, so it is not
the default) or connects to a running cluster (``address="auto"`` or ``"ray://host:10001"``).
It keeps Ray's session files in a short temporary directory, never in ``$HOME``, and shuts
down the Ray it started on success, on errors and on Ctrl-C, so no workers linger.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import secrets
import shutil
import signal
import sys
import tempfile
import threading
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from typing import TYPE_CHECKING

from uavtrack_env import plugins

if TYPE_CHECKING:
    from .evaluation import EpisodeSpec

#: Episodes per task: each task steps this many episodes as one batch.
CHUNK = 25
#: Episodes per task for the policies of :data:`BATCH_FREE`: a larger batch shares each step's
#: fixed cost (the team picture, the decision, the recording) among more episodes.
LARGE_CHUNK = 100
#: Policies whose numbers for an episode do not depend on the other episodes of its batch (each
#: env decided on its own, as the replay tests check for the env faces), with any parameters,
#: and every ``ppo:`` model (its numba forward runs row by row). Not here: ``rho`` (one stacked
#: solve over the batch's envs), ``random`` (one generator per batch, seeded by its first seed)
#: and any policy from outside the package; they keep :data:`CHUNK`.
BATCH_FREE = ("feedback", "lgvf", "offset_pursuit", "pursuit")
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
BACKENDS = ("serial", "process", "ray")


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`run_tasks`: ``results`` holds the finished tasks' results (task order),
    ``None`` where a task had not finished. Queued tasks were cancelled and the workers stopped."""

    def __init__(self, results: list, what: str = "interrupted"):
        super().__init__(f"{what} after {sum(r is not None for r in results)} of {len(results)} tasks")
        self.results = results


class WorkerLost(Interrupted):
    """A pool worker died mid-run (killed, out of memory): like :class:`Interrupted`, ``results``
    holds what finished before it, ``None`` elsewhere; the other workers were stopped."""

    def __init__(self, results: list, why: str):
        super().__init__(results, f"a worker process died ({why})")


def _watch_parent(parent: int) -> None:
    """Pool initializer: end this worker when its parent is gone (``kill -9`` of the run leaves no
    orphans behind holding memory); the parent's death re-parents the worker, changing its ppid."""

    def watch():
        while os.getppid() == parent:
            threading.Event().wait(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="uavtrack-parent-watch", daemon=True).start()


def _init_worker(parent: int, plugin_names: tuple[str, ...]) -> None:
    """Pool initializer: watch the parent (:func:`_watch_parent`) and import the parent's plugins
    before any task builds a scenario; an import failure reaches the parent with its traceback
    from the first task (``plugins.check_worker``), not as a dead pool."""
    _watch_parent(parent)
    plugins.init_worker(plugin_names)


def chunk_size(policy: str) -> int:
    """Episodes per task for ``policy`` (its name, as ``split_params`` gives it): :data:`LARGE_CHUNK`
    for the policies of :data:`BATCH_FREE` and ``ppo:`` models, :data:`CHUNK` for every other."""
    return LARGE_CHUNK if policy in BATCH_FREE or policy.startswith("ppo:") else CHUNK


def chunks(seeds, size: int = CHUNK) -> list[list[int]]:
    """Split seeds into consecutive chunks of ``size``."""
    seeds = list(seeds)
    return [seeds[i : i + size] for i in range(0, len(seeds), size)]


def run_episodes(spec: EpisodeSpec, seeds, record_tracks: bool = True) -> dict:
    """``evaluation.run_episodes``, imported on first use: importing the backends (a command
    line's ``--help``) loads no compiled kernel."""
    from .evaluation import run_episodes as run

    return run(spec, seeds, record_tracks=record_tracks)


def _task(args):
    plugins.check_worker()
    spec, seeds, first = args
    return run_episodes(spec, seeds, record_tracks=first)


def run_tasks(
    tasks: list[tuple[EpisodeSpec, list[int], bool]],
    backend: str = "process",
    workers: int | None = None,
    progress=None,
    address: str | None = None,
) -> list[dict]:
    """Run ``(spec, seeds, record_tracks)`` tasks; results come back in task order.

    ``progress(n_done)`` is called as tasks finish (e.g. a tqdm update). ``address`` is for
    the ``ray`` backend only: ``None`` starts a local Ray with ``workers`` CPUs, ``"auto"``
    or ``"ray://host:port"`` connects to a running cluster (its own CPUs).
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; use one of {', '.join(BACKENDS)}")
    if address is not None and backend != "ray":
        raise ValueError(f"address={address!r} needs backend='ray', got backend={backend!r}")
    if backend == "ray":
        return run_tasks_ray(tasks, workers=workers, progress=progress, address=address)
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ValueError(f"workers must be an integer >= 1 (or None for all cores), got {workers!r}")
    workers = workers or os.cpu_count() or 1
    if backend == "serial" or workers == 1 or len(tasks) == 1:
        out: list[dict | None] = [None] * len(tasks)
        try:
            for i, t in enumerate(tasks):
                out[i] = run_episodes(t[0], t[1], record_tracks=t[2])
                if progress:
                    progress(1)
        except KeyboardInterrupt:
            raise Interrupted(out) from None
        return out
    # one BLAS thread per worker: the matrices are tiny and the cores are the workers'
    saved = {k: os.environ.get(k) for k in _THREAD_VARS}
    os.environ.update({k: "1" for k in _THREAD_VARS})
    try:
        ctx = mp.get_context("spawn")
        results: list[dict | None] = [None] * len(tasks)
        pool = ProcessPoolExecutor(
            max_workers=min(workers, len(tasks)),
            mp_context=ctx,
            initializer=_init_worker,
            initargs=(os.getpid(), plugins.loaded()),
        )
        try:
            futures = {pool.submit(_task, t): i for i, t in enumerate(tasks)}
            for f in as_completed(futures):
                results[futures[f]] = f.result()
                if progress:
                    progress(1)
        except BaseException as e:
            # Ctrl-C, a failing task or a dead worker: drop the queue and stop the workers now,
            # instead of waiting for every queued task (the pool's own exit would)
            _stop_pool(pool)
            if isinstance(e, KeyboardInterrupt):
                raise Interrupted(results) from None
            if isinstance(e, BrokenProcessPool):
                # what finished before the worker died is kept (the futures that completed)
                for f, i in futures.items():
                    if results[i] is None and f.done() and not f.cancelled() and f.exception() is None:
                        results[i] = f.result()
                raise WorkerLost(results, str(e) or "the pool broke") from None
            raise
        pool.shutdown(wait=True)
        return results
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _stop_pool(pool: ProcessPoolExecutor) -> None:
    """Cancel a pool's queued tasks and terminate its worker processes at once."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        if p.is_alive():
            p.terminate()
    for p in procs:
        p.join(timeout=5)


# -- Ray ----------------------------------------------------------------------------------
def _import_ray():
    try:
        import ray
    except ImportError as e:
        raise ImportError(
            "the ray backend needs Ray: pip install 'uavtrack[ray]' (or pip install -e '.[ray]' in a checkout)"
        ) from e
    return ray


def _writable(obj):
    """Copy the read-only numpy views that ``ray.get`` returns (same values, own memory)."""
    import numpy as np

    if isinstance(obj, np.ndarray):
        return np.array(obj, copy=True)
    if isinstance(obj, dict):
        return {k: _writable(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_writable(v) for v in obj]
    return obj


_ENV_SET: dict[str, str | None] = {}


def _set_env(key: str, value: str) -> None:
    """Set an environment variable for the Ray session; ``ray_shutdown`` restores it."""
    _ENV_SET.setdefault(key, os.environ.get(key))
    os.environ[key] = value


def _local_only(on: bool) -> None:
    """Keep a local Ray on the loopback address (127.0.0.1) instead of the host's network IP.

    Ray binds its local node to the reachable IP unless it thinks it runs on a laptop
    (``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``, read at import); set both the flag of this
    process and the variable its children (raylet, workers) read.
    """
    try:
        from ray._private import ray_constants
    except ImportError:  # another Ray layout: it picks its address itself
        return
    if on:
        _set_env("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
        _ENV_SET.setdefault("_cluster_flag", ray_constants.ENABLE_RAY_CLUSTER)
        ray_constants.ENABLE_RAY_CLUSTER = False
    elif "_cluster_flag" in _ENV_SET:
        ray_constants.ENABLE_RAY_CLUSTER = _ENV_SET.pop("_cluster_flag")


def ray_init(
    address: str | None = None, num_cpus: int | None = None, temp_dir: str | None = None, **kwargs
) -> str | None:
    """Start (``address=None``) or join a Ray instance quietly, without touching ``$HOME``.

    Returns the session directory it created (remove it after ``ray.shutdown()``), or None
    when it connected to a running cluster. A local start keeps its sockets and logs in
    ``temp_dir`` (default ``/tmp/ray_uavtrack_<pid>``: Ray needs a short path for its
    sockets) and uses ``num_cpus`` CPUs (default: all).
    """
    ray = _import_ray()
    if "RAY_USAGE_STATS_ENABLED" not in os.environ:
        _set_env("RAY_USAGE_STATS_ENABLED", "0")
    opts = dict(include_dashboard=False, log_to_driver=False, configure_logging=True, logging_level="warning")
    opts.update(kwargs)
    if address is None:
        temp_dir = temp_dir or os.path.join(tempfile.gettempdir(), f"ray_uavtrack_{os.getpid()}")
        os.makedirs(temp_dir, exist_ok=True)
        # a new local cluster turns token auth on and would save a fresh token in
        # ~/.ray/auth_token; give it a per-session token in the environment instead
        if not (
            os.environ.get("RAY_AUTH_TOKEN")
            or os.environ.get("RAY_AUTH_TOKEN_PATH")
            or os.path.exists(os.path.expanduser("~/.ray/auth_token"))
        ):
            _set_env("RAY_AUTH_TOKEN", secrets.token_hex(32))
        # Ray turns token auth on itself (and refreshes its config); only its notice is muted
        logging.getLogger("ray._private.authentication.authentication_token_setup").setLevel(logging.ERROR)
        for k in _THREAD_VARS:  # one BLAS thread per worker, as in the process pool
            _set_env(k, "1")
        _local_only(True)
        try:
            ray.init(num_cpus=num_cpus or os.cpu_count() or 1, _temp_dir=temp_dir, **opts)
        except BaseException:
            ray_shutdown(temp_dir, keep=True)
            raise
        return temp_dir
    runtime_env = {"env_vars": {k: "1" for k in _THREAD_VARS}}
    if address.startswith("ray://"):
        # Ray Client: the cluster's workers need this package; ship it with the job
        import baselines
        import uavtrack_env

        runtime_env["py_modules"] = [os.path.dirname(m.__file__) for m in (uavtrack_env, baselines)]
        opts.pop("include_dashboard", None)
    opts.setdefault("runtime_env", runtime_env)
    try:
        ray.init(address=address, **opts)
    except BaseException:
        ray_shutdown(None)
        raise
    return None


def ray_shutdown(session_dir: str | None, keep: bool = False) -> None:
    """Shut down the Ray this process started and remove its session directory."""
    ray = _import_ray()
    ray.shutdown()
    _local_only(False)
    while _ENV_SET:
        key, old = _ENV_SET.popitem()
        if old is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = old
    if session_dir and not keep:
        shutil.rmtree(session_dir, ignore_errors=True)


def _ray_task(args, plugin_names: tuple[str, ...]):
    """A Ray task: the parent's plugins first (once per worker process), then :func:`_task`."""
    plugins.init_worker(plugin_names)
    return _task(args)


class _CtrlC:
    """Within the block, Ctrl-C (SIGINT) only sets :attr:`hit`; the caller raises at a point of
    its choosing. Ray runs Python callbacks from C code, and a ``KeyboardInterrupt`` raised inside
    one is printed as "ignored" and lost, so a Ctrl-C that arrives at such a moment left the
    driver running to the end. A flag cannot be lost. Outside the main thread (where no handler
    can be set) the block changes nothing."""

    def __init__(self):
        self.hit = False
        self._previous = None

    def _handler(self, signum, frame):
        self.hit = True

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc):
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
        return False


#: Seconds ``ray.wait`` may block before the driver looks at a pending Ctrl-C.
_WAIT_S = 0.2


def run_tasks_ray(tasks, workers: int | None = None, progress=None, address: str | None = None) -> list[dict]:
    """The ``ray`` backend: one Ray task per ``(spec, seeds, record_tracks)`` chunk.

    Reuses a Ray that is already initialised in this process (and leaves it running, with
    this call's pending tasks cancelled on KeyboardInterrupt); otherwise starts or joins one
    and shuts it down before returning, also on errors and on KeyboardInterrupt.
    """
    ray = _import_ray()
    if not tasks:
        return []
    started = not ray.is_initialized()
    session = ray_init(address, num_cpus=workers) if started else None
    ok = False  # True also after Ctrl-C: session logs are kept for errors only
    refs: list = []
    results: list[dict | None] = [None] * len(tasks)
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(_ray_task)
        refs = [remote.remote(t, plugins.loaded()) for t in tasks]
        index = {ref: i for i, ref in enumerate(refs)}
        pending = list(refs)
        with _CtrlC() as ctrl_c:
            while pending:
                done, pending = ray.wait(pending, num_returns=1, timeout=_WAIT_S)
                for ref in done:
                    results[index[ref]] = _writable(ray.get(ref))
                    if progress:
                        progress(1)
                if ctrl_c.hit:
                    raise KeyboardInterrupt
        ok = True
        return results
    except KeyboardInterrupt:
        # a Ray this call started goes down whole below (its workers with it); force-cancelling
        # first can race a finishing task and abort the driver (Ray 2.60). On a shared Ray,
        # cancel what is left of ours.
        if not started:
            for ref in refs:
                try:
                    ray.cancel(ref)
                except Exception:  # already finished or gone
                    pass
        ok = True
        raise Interrupted(results) from None
    finally:
        if started:
            ray_shutdown(session, keep=not ok)
            if not ok and session:
                print(f"ray: session logs kept in {session}", file=sys.stderr)
