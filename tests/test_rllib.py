"""RLlib training (``pip install .[rllib]``): a two-iteration subprocess smoke run writes
checkpoints, ``--resume`` continues it, and the checkpoint evaluates as ``rllib:<checkpoint>``
(batched, deterministic, decisions held for the trained ``action_repeat``) on the leaderboard.

Skipped where RLlib is not installed; ``make test-ray`` (CI) installs the extras in their own
venv and sets ``UAVTRACK_REQUIRE_RAY=1``, which turns the skip into a failure.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from tiny import RLLIB_FLAGS

if os.environ.get("UAVTRACK_REQUIRE_RAY"):
    import ray.rllib  # noqa: F401
else:
    pytest.importorskip(
        "ray.rllib",
        reason="the rllib extra is not installed (pip install -e '.[rllib]'; "
        "make test-ray runs these tests in their own venv)",
    )

import baselines  # noqa: E402
import uavtrack_env  # noqa: E402
from baselines import backends  # noqa: E402
from baselines.evaluation import EpisodeSpec  # noqa: E402
from uavtrack_env.observations import observe  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _train(out: Path, iterations: int, *extra):
    home = out.parent / "home"
    home.mkdir(exist_ok=True)
    env = {**os.environ, "HOME": str(home), "OMP_NUM_THREADS": "1"}
    cmd = [
        sys.executable,
        "-m",
        "training.train_rllib",
        "--out",
        str(out),
        "--iterations",
        str(iterations),
        *RLLIB_FLAGS,
        *extra,
    ]
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)


def test_env_under_rllibs_gymnasium():
    """The env passes PettingZoo's API test under the gymnasium RLlib pins, and in RLlib's wrapper."""
    import gymnasium
    from pettingzoo.test import parallel_api_test
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    parallel_api_test(uavtrack_env.parallel_env("paper-3uav", horizon=30), num_cycles=40)
    env = ParallelPettingZooEnv(uavtrack_env.parallel_env("paper-2uav", horizon=20, action_repeat=10))
    obs, _ = env.reset(seed=1)
    assert set(obs) == {"uav_0", "uav_1"} and env.observation_space["uav_0"].shape == (11,)
    _, rew, _, trunc, _ = env.step({a: np.zeros(2, np.float32) for a in obs})
    assert set(rew) == set(obs) and not trunc["__all__"]
    _, _, _, trunc, _ = env.step({a: np.zeros(2, np.float32) for a in obs})
    assert trunc["__all__"]
    assert int(gymnasium.__version__.split(".")[0]) == 1


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("rllib") / "run"
    r = _train(out, 2, "--checkpoint-every", "1")
    assert r.returncode == 0, r.stderr[-4000:]
    return out, r


def test_smoke_run_writes_checkpoints_and_logs(trained):
    out, r = trained
    ckpt = out / "checkpoint"
    assert (ckpt / "rllib_checkpoint.json").exists()
    assert (ckpt / "learner_group" / "learner" / "rl_module" / "shared").is_dir()
    cfg = json.loads((ckpt / "uavtrack_config.json").read_text())
    assert cfg["action_repeat"] == 10 and cfg["iteration"] == 2
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["iter_0001", "iter_0002"]
    rows = [json.loads(line) for line in (out / "progress.jsonl").read_text().splitlines()]
    assert [row["iteration"] for row in rows] == [1, 2]
    assert rows[-1]["env_steps"] == 400 and np.isfinite(rows[-1]["episode_return_mean"])
    assert np.isfinite(json.loads((out / "eval.json").read_text())["pos_rmse_mean"])
    assert "s/iteration" in r.stdout and "pos RMSE" in r.stdout
    # Ray's trial logs went under --out, nothing into $HOME
    home = out.parent / "home"
    assert not (home / "ray_results").exists() and not (home / ".ray").exists()
    assert (out / "ray_results").is_dir()


def test_resume_continues_iterations(trained, tmp_path):
    out, _ = trained
    run = tmp_path / "run"
    shutil.copytree(out, run)
    r = _train(run, 3, "--resume", "--checkpoint-every", "10", "--eval-episodes", "0")
    assert r.returncode == 0, r.stderr[-4000:]
    assert "resuming from" in r.stderr and "at iteration 2" in r.stderr
    rows = [json.loads(line) for line in (run / "progress.jsonl").read_text().splitlines()]
    assert [row["iteration"] for row in rows] == [1, 2, 3]
    assert rows[-1]["env_steps"] == 600  # the sample counter continued
    assert json.loads((run / "checkpoint" / "uavtrack_config.json").read_text())["iteration"] == 3


def test_policy_batched_deterministic_and_held(trained):
    out, _ = trained
    env = uavtrack_env.vector_env(3, "paper-2uav", seed=0)
    for spec in (f"rllib:{out / 'checkpoint'}", f"rllib:{out}", f"rllib:{out / 'checkpoints' / 'iter_0001'}"):
        pol = baselines.make_policy(spec, env)
        assert pol.interval == 10 and pol.uses_observations
    import ray

    assert not ray.is_initialized()  # loading a module starts no Ray
    pol = baselines.make_policy(f"rllib:{out}", env)
    world = env.world
    obs = observe(world)
    team = world.team()
    a = pol.act_batch(team, obs)
    assert a.shape == (3, 2, 2) and np.all(np.abs(a) <= 1)
    # one forward pass for all B * N rows == row by row, and repeatable
    rows = np.concatenate([pol.actions(obs.reshape(6, -1)[i : i + 1]) for i in range(6)]).reshape(3, 2, 2)
    np.testing.assert_allclose(np.clip(rows, -1, 1), a, rtol=1e-6, atol=1e-7)
    pol.reset(0)
    np.testing.assert_array_equal(pol.act_batch(team, obs), a)
    # the decision is held for action_repeat = 10 calls
    for _ in range(9):
        np.testing.assert_array_equal(pol.act_batch(team, obs * 0.5), a)
        assert pol.held
    assert not np.array_equal(pol.act_batch(team, obs * 0.5), a)
    with pytest.raises(ValueError, match="expects observations of shape"):
        baselines.make_policy(f"rllib:{out}", uavtrack_env.vector_env(1, "paper-3uav"))
    with pytest.raises(ValueError, match="checkpoint not found"):
        baselines.make_policy("rllib:/no/such/checkpoint", env)


def test_checkpoint_on_the_leaderboard(trained, tmp_path):
    out, _ = trained
    spec = EpisodeSpec(f"rllib:{out / 'checkpoint'}", "paper-2uav", overrides={"horizon": 100})
    tasks = [(spec, c, k == 0) for k, c in enumerate(backends.chunks(range(6), 3))]
    serial = backends.run_tasks(tasks, backend="serial")
    pooled = backends.run_tasks(tasks, backend="process", workers=2)
    for s, p in zip(serial, pooled):
        for k in s["series"]:
            np.testing.assert_array_equal(s["series"][k], p["series"][k])
    cmd = [
        sys.executable,
        "-m",
        "baselines.leaderboard",
        "--quick",
        "--episodes",
        "3",
        "--set",
        "horizon=100",
        "--policies",
        "feedback",
        f"rllib:{out}",
        "--out",
        str(tmp_path / "lb"),
        "--no-progress",
        "--workers",
        "2",
    ]
    r = subprocess.run(
        cmd,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "HOME": str(tmp_path), "OMP_NUM_THREADS": "1"},
    )
    assert r.returncode == 0, r.stderr[-4000:]
    assert f"| rllib:{out.name} |" in (tmp_path / "lb" / "leaderboard.md").read_text()
    rec = json.loads((tmp_path / "lb" / "leaderboard.json").read_text())
    # --quick is the approach-2 task, on the benchmark's held-out evaluation seeds
    assert [e["seed"] for e in rec["episodes"]["approach-2"][f"rllib:{out.name}"]] == [200000, 200001, 200002]
