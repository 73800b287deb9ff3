"""The Ray backend (``pip install .[ray]``): identical records to the process pool on the same
seeds, the leaderboard's ``--backend ray``, and no Ray left behind (nor files in ``$HOME``)
after a run, an error or Ctrl-C.

Skipped where Ray is not installed; ``make test-ray`` (CI) installs the extras in their own
venv and sets ``UAVTRACK_REQUIRE_RAY=1``, which turns the skip into a failure.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

if os.environ.get("UAVTRACK_REQUIRE_RAY"):
    import ray
else:
    ray = pytest.importorskip(
        "ray",
        reason="the ray extra is not installed (pip install -e '.[ray]'; "
        "make test-ray runs these tests in their own venv)",
    )

from baselines import backends  # noqa: E402
from baselines.evaluation import EpisodeSpec  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray (2 CPUs) for the in-process tests; run_tasks reuses it."""
    session = backends.ray_init(num_cpus=2)
    yield session
    backends.ray_shutdown(session)
    assert not ray.is_initialized() and not os.path.exists(session)


def _tasks():
    seeds = list(range(12))
    tasks = []
    lossy = {"p_link": 0.5, "comm_range": 40e3, "comm_delay": 1}  # each UAV flying from its own filter
    cases = (("random", "paper-2uav", {}), ("feedback", "paper-3uav", {}), ("lgvf", "maneuver-2uav", {}))
    for pol, sc, net in (*cases, ("feedback", "paper-3uav", lossy)):
        spec = EpisodeSpec(pol, sc, overrides={"horizon": 40, **net})
        tasks += [(spec, c, k == 0) for k, c in enumerate(backends.chunks(seeds, 5))]
    return tasks


def _assert_same(a: list[dict], b: list[dict]):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x["seeds"] == y["seeds"]
        assert set(x["series"]) == set(y["series"])
        for k in x["series"]:
            np.testing.assert_array_equal(x["series"][k], y["series"][k])
        assert ("tracks" in x) == ("tracks" in y)
        for k in x.get("tracks", {}):
            np.testing.assert_array_equal(x["tracks"][k], y["tracks"][k])
        assert (x["n_state"], x["dt"]) == (y["n_state"], y["dt"])


def test_ray_records_equal_process_records(local_ray):
    tasks = _tasks()
    done = []
    on_ray = backends.run_tasks(tasks, backend="ray", progress=done.append)
    assert ray.is_initialized()  # an existing Ray is reused and left running
    assert len(done) == len(tasks)
    pooled = backends.run_tasks(tasks, backend="process", workers=2)
    _assert_same(on_ray, pooled)
    # the records own their memory (not read-only views into Ray's object store)
    assert all(r["series"]["pos_sq"].flags.writeable for r in on_ray)


def test_task_errors_propagate(local_ray):
    bad = [
        (EpisodeSpec("random", "paper-2uav", overrides={"horizon": 5}), [0], False),
        (EpisodeSpec("no-such-policy", "paper-2uav", overrides={"horizon": 5}), [1], False),
    ]
    with pytest.raises(ValueError, match="unknown policy"):
        backends.run_tasks(bad, backend="ray")


def test_bad_backend_arguments():
    with pytest.raises(ValueError, match="unknown backend"):
        backends.run_tasks([], backend="dask")
    with pytest.raises(ValueError, match="needs backend='ray'"):
        backends.run_tasks([], backend="process", address="auto")


def _env(home: Path) -> dict:
    home.mkdir(exist_ok=True)
    return {**os.environ, "HOME": str(home), "OMP_NUM_THREADS": "1"}


def _ray_processes(marker: str) -> list[int]:
    """Live processes whose command line names ``marker`` (this session's temp dir)."""
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
            if marker in cmd:
                pids.append(int(d.name))
    return pids


def _leaderboard(out: Path, home: Path, *extra):
    cmd = [
        sys.executable,
        "-m",
        "baselines.leaderboard",
        "--quick",
        "--episodes",
        "30",
        "--set",
        "horizon=60",
        "--policies",
        "feedback",
        "pursuit",
        "--out",
        str(out),
        "--no-progress",
        "--workers",
        "2",
        *extra,
    ]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300, env=_env(home))


def test_leaderboard_backend_ray_same_numbers_and_clean(tmp_path):
    home = tmp_path / "home"
    r = _leaderboard(tmp_path / "ray", home, "--backend", "ray")
    assert r.returncode == 0, r.stderr
    p = _leaderboard(tmp_path / "process", home, "--backend", "process")
    assert p.returncode == 0, p.stderr
    a = json.loads((tmp_path / "ray" / "leaderboard.json").read_text())
    b = json.loads((tmp_path / "process" / "leaderboard.json").read_text())
    assert a["config"]["backend"] == "ray"
    assert a["episodes"] == b["episodes"]  # every per-episode record, every seed

    def strip(rec):
        return {
            sc: {pol: {k: v for k, v in row.items() if k != "latency_us"} for pol, row in rows.items()}
            for sc, rows in rec["summary"].items()
        }

    assert strip(a) == strip(b)
    assert "ray backend" in (tmp_path / "ray" / "leaderboard.md").read_text()
    # nothing in $HOME (no ~/.ray, no ~/ray_results), no session dir or process left
    assert not (home / ".ray").exists() and not (home / "ray_results").exists()
    assert "--address needs --backend ray" in _leaderboard(tmp_path / "x", home, "--address", "auto").stderr


_SCRIPT = textwrap.dedent("""
    import os, sys, time
    from baselines import backends
    from baselines.evaluation import EpisodeSpec
    if __name__ == "__main__":
        mode = sys.argv[1]
        print("session", os.path.join("/tmp", f"ray_uavtrack_{os.getpid()}"), flush=True)
        if mode == "error":
            tasks = [(EpisodeSpec("no-such-policy", "paper-2uav", overrides={"horizon": 5}), [0], False)]
        else:  # long enough to be interrupted while it runs
            spec = EpisodeSpec("random", "paper-2uav", overrides={"horizon": 1500})
            tasks = [(spec, [s], False) for s in range(400)]
        try:
            backends.run_tasks(tasks, backend="ray", workers=2,
                               progress=lambda n: print("progress", flush=True))
        except ValueError as e:
            import ray
            print("raised ValueError initialized", ray.is_initialized(), flush=True)  # Ray's error is one
            sys.exit(3)
""")


def _spawn(tmp_path, mode):
    script = tmp_path / "run_ray.py"
    script.write_text(_SCRIPT)
    return subprocess.Popen(
        [sys.executable, str(script), mode],
        cwd=ROOT,
        env=_env(tmp_path / "home"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_gone(marker: str, timeout: float = 20.0) -> list[int]:
    t0 = time.time()
    while time.time() - t0 < timeout:
        left = _ray_processes(marker)
        if not left:
            return []
        time.sleep(0.5)
    return _ray_processes(marker)


def test_error_shuts_ray_down(tmp_path):
    proc = _spawn(tmp_path, "error")
    out, err = proc.communicate(timeout=180)
    assert proc.returncode == 3, err
    assert "raised ValueError initialized False" in out
    session = out.split()[1]
    assert "session logs kept in" in err  # for the post-mortem
    assert _wait_gone(session) == []
    assert not (tmp_path / "home" / ".ray").exists()
    shutil.rmtree(session, ignore_errors=True)


def test_ctrl_c_shuts_ray_down(tmp_path):
    proc = _spawn(tmp_path, "interrupt")
    session = proc.stdout.readline().split()[1]
    # wait until the tasks run (first result back), then Ctrl-C
    line = proc.stdout.readline()
    assert line.startswith("progress"), proc.stderr.read()
    assert _ray_processes(session)  # Ray's processes are up
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    # backends.Interrupted is the KeyboardInterrupt that carries the finished results
    assert proc.returncode != 0 and ("KeyboardInterrupt" in err or "backends.Interrupted" in err), err
    assert _wait_gone(session) == [], "Ray processes left after Ctrl-C"
    assert not os.path.exists(session)  # a Ctrl-C is no error: no logs kept
