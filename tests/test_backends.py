"""Backends: Ctrl-C cancels the queue, stops the workers at once and keeps what finished."""

from __future__ import annotations

import multiprocessing as mp
import os
import time

import pytest

from baselines import backends
from baselines.evaluation import EpisodeSpec


def _tasks(n, horizon=40):
    spec = EpisodeSpec("random", "paper-2uav", overrides={"horizon": horizon})
    return [(spec, [i, i + 100], False) for i in range(n)]


def _interrupt_after(n, when=None):
    calls = []

    def progress(k):
        calls.append(k)
        if len(calls) >= n:
            if when is not None:
                when.append(time.perf_counter())
            raise KeyboardInterrupt  # what Ctrl-C does inside the progress bar's update

    return progress


def test_process_backend_interrupt_keeps_finished_and_stops_workers():
    tasks = _tasks(2) + _tasks(10, horizon=30_000)  # the long ones would take minutes together
    interrupted = []
    with pytest.raises(backends.Interrupted) as info:
        backends.run_tasks(tasks, backend="process", workers=2, progress=_interrupt_after(1, interrupted))
    # from Ctrl-C to the return: the workers' start-up (and a cold numba cache) comes before it
    wall = time.perf_counter() - interrupted[0]
    res = info.value.results
    assert len(res) == len(tasks) and isinstance(info.value, KeyboardInterrupt)
    done = [r for r in res if r is not None]
    assert 1 <= len(done) < len(tasks)
    assert all(r["seeds"] == t[1] for r, t in zip(res, tasks) if r is not None)
    assert wall < 10.0, wall  # not the long tasks' run time (each ~20 s of stepping here)
    time.sleep(0.2)
    assert not [p for p in mp.active_children() if p.is_alive()]  # the pool's workers are gone


def test_serial_backend_interrupt_keeps_finished():
    with pytest.raises(backends.Interrupted) as info:
        backends.run_tasks(_tasks(3), backend="serial", progress=_interrupt_after(2))
    assert [r is not None for r in info.value.results] == [True, True, False]


def test_worker_errors_propagate_and_workers_are_validated():
    bad = [(EpisodeSpec("nosuch", "paper-2uav", overrides={"horizon": 5}), [0], False)] + _tasks(3)
    with pytest.raises(ValueError, match="unknown policy"):
        backends.run_tasks(bad, backend="process", workers=2)
    for w in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="workers must be an integer"):
            backends.run_tasks(_tasks(1), workers=w)


def test_ctrl_c_during_the_ray_wait_loop_is_a_flag_not_an_exception():
    """``backends._CtrlC``: inside, SIGINT sets ``hit`` (it cannot be lost inside a callback);
    outside, the previous handler is back; off the main thread it changes nothing."""
    import signal
    import threading

    before = signal.getsignal(signal.SIGINT)
    with backends._CtrlC() as ctrl_c:
        assert not ctrl_c.hit
        os.kill(os.getpid(), signal.SIGINT)  # no KeyboardInterrupt here
        for _ in range(100):  # Python runs the handler at its next check, at once in practice
            if ctrl_c.hit:
                break
            time.sleep(0.01)
        assert ctrl_c.hit
    assert signal.getsignal(signal.SIGINT) is before
    seen = []
    t = threading.Thread(target=lambda: seen.append(backends._CtrlC().__enter__()._previous))
    t.start()
    t.join()
    assert seen == [None] and signal.getsignal(signal.SIGINT) is before
