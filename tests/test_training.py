"""PPO training: a subprocess smoke run, --resume, seeding, and the model on the leaderboard."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--num-envs", "2", "--n-steps", "32", "--batch-size", "64", "--n-epochs", "1", "--net-arch", "8",
        "--eval-episodes", "2", "--no-progress", "--set", "horizon=200"]


def _train(out, steps, *extra):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "training.train_ppo", "--out", str(out), "--total-timesteps", str(steps),
           *TINY, *extra]
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("ppo")
    r = _train(out, 256, "--checkpoint-every", "128", "--eval-every", "128")
    assert r.returncode == 0, r.stderr
    return out, r


def test_smoke_run_writes_model_checkpoints_logs(trained):
    out, r = trained
    assert (out / "final_model.zip").exists() and (out / "best_model.zip").exists()
    assert json.loads((out / "final_model.json").read_text())["action_repeat"] == 10
    ckpts = sorted(p.name for p in (out / "checkpoints").glob("ppo_*_steps.zip"))
    assert "ppo_128_steps.zip" in ckpts and "ppo_256_steps.zip" in ckpts
    assert list((out / "tb").rglob("events.out.tfevents.*"))
    best = json.loads((out / "best.json").read_text())
    assert best["trials"] == 2 and np.isfinite(best["pos_rmse_mean"])
    assert "timesteps/s" in r.stdout


def test_resume_continues_step_count(trained, tmp_path):
    out, _ = trained
    import shutil

    run = tmp_path / "run"
    shutil.copytree(out, run)
    r = _train(run, 384, "--resume", "--checkpoint-every", "128", "--eval-every", "0")
    assert r.returncode == 0, r.stderr
    assert "resuming from" in r.stderr and "at 256 timesteps" in r.stderr
    from stable_baselines3 import PPO

    assert PPO.load(run / "final_model.zip", device="cpu").num_timesteps == 384
    assert (run / "checkpoints" / "ppo_384_steps.zip").exists()


def test_same_seed_same_first_update(tmp_path):
    from stable_baselines3 import PPO

    params = []
    for name in ("a", "b", "c"):
        seed = "1" if name != "c" else "2"
        r = _train(tmp_path / name, 64, "--seed", seed, "--eval-every", "0", "--checkpoint-every", "1000")
        assert r.returncode == 0, r.stderr
        m = PPO.load(tmp_path / name / "final_model.zip", device="cpu")
        params.append(np.concatenate([p.detach().numpy().ravel() for p in m.policy.parameters()]))
    np.testing.assert_array_equal(params[0], params[1])
    assert not np.allclose(params[0], params[2])


def test_model_ranks_on_leaderboard(trained, tmp_path):
    out, _ = trained
    from baselines import leaderboard

    summary = leaderboard.main(["--policies", f"ppo:{out / 'final_model.zip'}", "pursuit", "--episodes", "2",
                                "--set", "horizon=60", "--scenarios", "paper-2uav", "--out", str(tmp_path),
                                "--workers", "1", "--no-progress"])
    rows = summary["paper-2uav"]
    assert set(rows) == {"ppo:final_model", "pursuit"}
    assert np.isfinite(rows["ppo:final_model"]["pos_rmse_mean"])
    assert "ppo:final_model" in (tmp_path / "leaderboard.md").read_text()


def test_bad_config_raises():
    from training.config import TrainConfig

    with pytest.raises(ValueError, match="did you mean.*sigma_r"):
        TrainConfig(overrides={"sigma_rr": 1.0})
    with pytest.raises(ValueError, match="num_envs"):
        TrainConfig(num_envs=0)
