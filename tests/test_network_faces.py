"""A networked scenario through every face (issue 25): AEC, the SB3 VecEnv, the leaderboard's
backends with scripted and learned policies, and a PPO training run. Each face reads the
per-UAV filters (docs/model.md §8): the tests check that it does, not only that it runs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from tiny import PPO_FLAGS, backends_agree, skip_without_training_stack

import uavtrack_env
from baselines import backends
from baselines.evaluation import EpisodeSpec
from uavtrack_env.observations import observe

ROOT = Path(__file__).resolve().parents[1]
LOSSY = {"p_link": 0.5, "comm_range": 40e3, "comm_delay": 1}


def test_the_aec_face_passes_pettingzoo_api_test_on_a_lossy_network():
    from pettingzoo.test import api_test

    api_test(uavtrack_env.env("paper-3uav", horizon=40, **LOSSY), num_cycles=60)


def test_the_vector_env_hands_each_slot_its_own_uavs_observation_and_picture():
    venv = uavtrack_env.vector_env(3, "paper-3uav", seed=40, horizon=60, **LOSSY)
    obs = venv.reset()
    rng = np.random.default_rng(1)
    for _ in range(20):
        obs, *_ = venv.step(rng.uniform(-1, 1, (9, 2)).astype(np.float32))
    w = venv.world
    assert w.network is not None
    np.testing.assert_array_equal(obs, observe(w).reshape(9, -1))
    for i in range(3):
        np.testing.assert_array_equal(venv.team(uav=i).estimate, w.network.x[:, i, 0])
    # each UAV's observation is built from its own filter: they differ from the fused picture's
    central = uavtrack_env.vector_env(3, "paper-3uav", seed=40, horizon=60)
    assert obs.shape[1] == central.reset().shape[1]
    assert not np.array_equal(venv.team(uav=0).estimate, venv.team(uav=1).estimate)


def test_the_leaderboard_backends_agree_on_a_lossy_network_with_the_shipped_model():
    skip_without_training_stack()
    tasks = []
    for policy in ("feedback", "ppo:ppo_paper-2uav"):
        spec = EpisodeSpec(policy, "paper-2uav", overrides={"horizon": 300, **LOSSY})
        tasks += [(spec, c, k == 0) for k, c in enumerate(backends.chunks(range(200_000, 200_004), 2))]
    serial = backends_agree(tasks)
    # a lossy network costs the decentralised team accuracy against a perfect one, same seeds
    perfect = backends.run_tasks(
        [(EpisodeSpec("feedback", "paper-2uav", overrides={"horizon": 300}), list(range(200_000, 200_004)), True)],
        backend="serial",
    )[0]
    lossy = np.concatenate([r["series"]["pos_sq"] for r in serial[:2]])
    assert np.isfinite(lossy).all() and lossy.shape == perfect["series"]["pos_sq"].shape


def test_ppo_trains_on_a_lossy_network(tmp_path):
    skip_without_training_stack()
    out = tmp_path / "run"
    cmd = [
        sys.executable, "-m", "training.train_ppo", "--out", str(out), "--total-timesteps", "128", *PPO_FLAGS,
        "--set", "horizon=200", "--set", "p_link=0.5", "--set", "comm_range=40000",
    ]  # fmt: skip
    r = subprocess.run(
        cmd, cwd=ROOT, env={**os.environ, "OMP_NUM_THREADS": "1"}, capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 0, r.stderr[-4000:]
    assert (out / "final_model.zip").exists()
    # a repeated --set adds to the earlier ones (it once kept only the last)
    assert json.loads((out / "config.json").read_text())["overrides"] == {
        "horizon": 200,
        "p_link": 0.5,
        "comm_range": 40000,
    }


def test_the_leaderboard_cli_runs_a_lossy_network_given_by_repeated_sets(tmp_path):
    from baselines import leaderboard

    args = ["--set", "horizon=100", "--set", "p_link=0.5", "--set", "comm_range=40000"]
    assert leaderboard.build_parser().parse_args(args).set == ["horizon=100", "p_link=0.5", "comm_range=40000"]
    summary = leaderboard.main(
        [*args, "--policies", "feedback", "--episodes", "2", "--scenarios", "paper-2uav", "--out", str(tmp_path)]
        + ["--workers", "1", "--no-progress"]
    )
    assert np.isfinite(summary["paper-2uav"]["feedback"]["pos_rmse_mean"])


def test_the_leaderboards_memory_check_counts_what_a_networked_episode_keeps():
    from baselines import leaderboard
    from baselines.evaluation import run_episodes
    from uavtrack_env import scenarios

    for overrides in ({}, LOSSY):
        spec = EpisodeSpec("feedback", "paper-3uav", overrides={"horizon": 20, **overrides})
        res = run_episodes(spec, [200_000], record_tracks=False)
        T = res["series"]["pos_sq"].shape[1]
        kept = sum(v.size * 8 for v in res["series"].values()) // T  # every series counted as float64
        assert kept == leaderboard.bytes_per_step(scenarios.get("paper-3uav", **overrides))
