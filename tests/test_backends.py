"""Backends: Ctrl-C cancels the queue, stops the workers at once and keeps what finished."""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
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


class _StandInRay:
    """The few calls ``run_tasks_ray`` makes of a Ray that is already running (so the run neither
    starts nor stops one), finishing one task per ``wait``. With ``ctrl_c_at`` a Ctrl-C arrives
    inside that ``wait`` call and, as inside Ray's C callbacks, a ``KeyboardInterrupt`` raised
    there is swallowed: only a handler that records it lets the driver see it."""

    def __init__(self, ctrl_c_at=None):
        self.ctrl_c_at, self.waits, self.cancelled = ctrl_c_at, 0, []

    def is_initialized(self):
        return True

    def remote(self, **options):
        # ray.remote(**options)(function) -> an object whose .remote(...) submits a call: here a ref
        task = type("Task", (), {"remote": staticmethod(lambda task, plugin_names: ("ref", tuple(task[1])))})
        return lambda function: task

    def wait(self, pending, num_returns, timeout):
        import signal

        self.waits += 1
        if self.waits == self.ctrl_c_at:
            try:
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.2)  # Python runs the handler at its next check, at once in practice
            except KeyboardInterrupt:  # what Ray does with one raised inside a callback: lost
                pass
        return pending[:1], pending[1:]

    def get(self, ref):
        return {"seeds": list(ref[1])}

    def cancel(self, ref):
        self.cancelled.append(ref)


def test_ctrl_c_inside_the_ray_wait_loop_stops_the_run_with_what_finished(monkeypatch):
    """A Ctrl-C that arrives while Ray holds the thread (where an exception would be lost)
    still stops ``run_tasks_ray``: ``Interrupted`` carries the finished chunks, the rest of this
    call's tasks are cancelled on the shared Ray, and the previous SIGINT handler is back."""
    import signal

    fake = _StandInRay(ctrl_c_at=2)
    monkeypatch.setitem(sys.modules, "ray", fake)
    tasks = _tasks(4)
    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(backends.Interrupted) as e:
        backends.run_tasks_ray(tasks)
    assert [r["seeds"] if r else None for r in e.value.results] == [[0, 100], [1, 101], None, None]
    assert len(fake.cancelled) == 4  # every ref of this call (finished ones are a no-op in Ray)
    assert signal.getsignal(signal.SIGINT) is before
    assert fake.waits == 2  # stopped at the wait the Ctrl-C came in, not run to the end


def test_the_ray_wait_loop_runs_off_the_main_thread_without_touching_sigint(monkeypatch):
    """Off the main thread no handler can be set: the run goes through, SIGINT's handler unchanged."""
    import signal
    import threading

    monkeypatch.setitem(sys.modules, "ray", _StandInRay())
    before, out = signal.getsignal(signal.SIGINT), []
    t = threading.Thread(target=lambda: out.append(backends.run_tasks_ray(_tasks(3))))
    t.start()
    t.join()
    assert [r["seeds"] for r in out[0]] == [[0, 100], [1, 101], [2, 102]]
    assert signal.getsignal(signal.SIGINT) is before


def _children(pid: int) -> list[int]:
    """Live processes whose parent is ``pid`` (from /proc)."""
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = open(f"/proc/{d}/stat").read()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d))
    return out


def _alive(pid: int) -> bool:
    try:
        state = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads /proc")
def test_a_killed_worker_keeps_what_finished():
    """kill -9 of one pool worker: the finished tasks come back in ``WorkerLost`` (an
    ``Interrupted``), the other worker is stopped, no traceback of BrokenProcessPool."""
    import signal

    tasks = _tasks(2) + _tasks(6, horizon=30_000)
    killed = []

    def progress(k):
        if not killed:  # the first short task finished: kill a worker busy with a long one
            victim = next(p for p in mp.active_children() if p.is_alive())
            os.kill(victim.pid, signal.SIGKILL)
            killed.append(victim.pid)

    with pytest.raises(backends.WorkerLost, match="a worker process died") as info:
        backends.run_tasks(tasks, backend="process", workers=2, progress=progress)
    res = info.value.results
    assert isinstance(info.value, backends.Interrupted) and killed
    assert 1 <= sum(r is not None for r in res) < len(tasks)
    assert all(r["seeds"] == t[1] for r, t in zip(res, tasks) if r is not None)
    time.sleep(0.2)
    assert not [p for p in mp.active_children() if p.is_alive()]


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads /proc")
def test_workers_exit_when_the_run_is_killed(tmp_path):
    """kill -9 of the process that owns the pool: its workers notice the new parent and exit
    (within a second or two once imported), instead of running their tasks on under PID 1."""
    import signal
    import subprocess
    import sys

    # a policy that takes 20 ms a decision: a task runs ~10 min, so a worker that outlives its
    # parent by the deadline below can only be one the watch did not stop (however slow the
    # machine is to import, which delays the watch's start)
    (tmp_path / "sleepy.py").write_text(
        "import time\nimport numpy as np\nfrom baselines.policy import Policy\n"
        "class Sleepy(Policy):\n"
        "    def decide(self, team, obs):\n"
        "        time.sleep(0.02)\n"
        "        return np.zeros((len(team.estimate), self.n_uavs, 2))\n"
    )
    script = (
        "import sys\n"
        f"sys.path.insert(0, {str(tmp_path)!r})\n"
        "from baselines import backends\n"
        "from baselines.evaluation import EpisodeSpec\n"
        "spec = EpisodeSpec('sleepy:Sleepy', 'paper-2uav', overrides={'horizon': 30000})\n"
        "backends.run_tasks([(spec, [i], False) for i in range(4)], backend='process', workers=2)\n"
    )
    run = subprocess.Popen([sys.executable, "-c", script], cwd=os.path.dirname(os.path.dirname(__file__)))
    try:
        workers = []
        for _ in range(200):  # wait for the two spawned workers (and the resource tracker)
            workers = [p for p in _children(run.pid) if "spawn_main" in open(f"/proc/{p}/cmdline").read()]
            if len(workers) >= 2:
                break
            time.sleep(0.1)
        assert len(workers) >= 2, workers
        time.sleep(1.0)  # the workers are stepping episodes
        os.kill(run.pid, signal.SIGKILL)
        run.wait()
        deadline = time.time() + 60.0
        while time.time() < deadline and any(_alive(p) for p in workers):
            time.sleep(0.1)
        assert not any(_alive(p) for p in workers), [p for p in workers if _alive(p)]
    finally:
        run.kill()
        for p in workers:
            if _alive(p):
                os.kill(p, signal.SIGKILL)


@pytest.mark.parametrize("policy", [*backends.BATCH_FREE, "ppo:baselines/models/ppo_general.zip"])
def test_batch_free_policies_give_the_same_numbers_in_any_batch(policy):
    """What lets :func:`backends.chunk_size` give these policies larger batches: the seeds run
    as one batch and as batches of one give the same series to the last bit (the lone-env runs
    are the oracle)."""
    import numpy as np

    from baselines.evaluation import run_episodes

    if policy.startswith("ppo:"):
        pytest.importorskip("stable_baselines3")
    assert backends.chunk_size(policy) == backends.LARGE_CHUNK
    spec = EpisodeSpec(policy, "paper-3uav", overrides={"horizon": 60, "p_detect": 0.8})
    batch = run_episodes(spec, [7, 8, 9], record_tracks=False)["series"]
    alone = [run_episodes(spec, [s], record_tracks=False)["series"] for s in (7, 8, 9)]
    for key, v in batch.items():
        assert np.array_equal(v, np.concatenate([a[key] for a in alone])), key


def test_batch_dependent_policies_keep_the_default_chunk():
    assert backends.chunk_size("rho") == backends.chunk_size("random") == backends.CHUNK
    assert backends.chunk_size("mypkg.mod:MyPolicy") == backends.CHUNK
    assert [len(c) for c in backends.chunks(range(230), backends.chunk_size("lgvf"))] == [100, 100, 30]
