"""The smallest training runs the tests make, defined once for every test module that trains,
and the skip for where the training stack (torch, Stable-Baselines3) is not installed.

A change to the trainers' options (a renamed flag, a new required field) is then made here
once; each test adds only what its own assertions depend on (its horizon, checkpoint and
evaluation intervals).
"""

from __future__ import annotations

from importlib.util import find_spec

import pytest

#: ``training.train_ppo`` flags of a run of a few hundred timesteps: 2 envs, 32-step rollouts,
#: one epoch over 64-row batches, one hidden layer of 8 units, 2 evaluation episodes, no bar
PPO_FLAGS = [
    "--num-envs",
    "2",
    "--n-steps",
    "32",
    "--batch-size",
    "64",
    "--n-epochs",
    "1",
    "--net-arch",
    "8",
    "--eval-episodes",
    "2",
    "--no-progress",
]

#: ``TrainConfig`` fields of a mixed-team run: N = 2 and 3 side by side (2 envs each, so a
#: rollout is 2·2 + 2·3 = 10 UAV rows of 16 decisions), 3 partner slots, 20-decision episodes,
#: 960 timesteps in all, no evaluation or checkpoint on the way
PPO_MIXED = dict(
    scenario_mix="random-2uav,random-3uav",
    max_partners=3,
    features_extractor="partner_set",
    num_envs=4,
    n_steps=16,
    batch_size=80,
    n_epochs=2,
    net_arch=[16],
    total_timesteps=3 * 320,
    eval_every=0,
    checkpoint_every=0,
    progress=False,
    overrides={"horizon": 200.0},
)

#: ``training.train_rllib`` flags of a two-CPU run: 200-row batches in two minibatches, one
#: epoch, 8 hidden units, 2 envs per runner, 2 evaluation episodes, 20-decision episodes
RLLIB_FLAGS = [
    "--train-batch-size",
    "200",
    "--minibatch-size",
    "100",
    "--num-epochs",
    "1",
    "--net-arch",
    "8",
    "--num-envs-per-env-runner",
    "2",
    "--eval-episodes",
    "2",
    "--num-cpus",
    "2",
    "--set",
    "horizon=200",
]

#: the training stack, and which of it this interpreter lacks (``make test-newest``'s venv: all)
TRAINING_STACK = ("torch", "stable_baselines3")
MISSING = frozenset(m for m in TRAINING_STACK if find_spec(m) is None)


def skip_without_training_stack() -> None:
    """Skip the calling test (or fixture) where torch or Stable-Baselines3 is not installed.

    For tests that train in a subprocess, whose failure would otherwise be a bare exit code;
    ``make test-newest`` runs the suite in such a venv (tests/conftest.py).
    """
    if MISSING:
        pytest.skip(f"needs {' and '.join(sorted(MISSING))} (not installed in this venv)")


def backends_agree(tasks) -> list[dict]:
    """Run leaderboard ``tasks`` on the serial and the process backend (2 workers), assert every
    recorded series is equal bit for bit, and return the serial results."""
    import numpy as np

    from baselines import backends

    serial = backends.run_tasks(tasks, backend="serial")
    pooled = backends.run_tasks(tasks, backend="process", workers=2)
    for s, p in zip(serial, pooled):
        for k in s["series"]:
            np.testing.assert_array_equal(s["series"][k], p["series"][k], err_msg=k)
    return serial
