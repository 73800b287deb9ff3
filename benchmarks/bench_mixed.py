"""SB3 PPO throughput on the mixed-N env (N = 2, 3, 4 side by side) at several batch sizes.

For each ``num_envs`` (split evenly over random-2uav, random-3uav, random-4uav; padded
observation with 3 partner slots, ``action_repeat`` 10): the env alone (random actions,
slot-steps per second), then one PPO rollout + update of ``n_steps`` decisions per slot with
the partner-set extractor, after a warm-up ``learn``, split into rollout and update time.
The update scales the minibatch with the rollout (``batch_size = rollout / minibatches``) so
every batch size does the same number of SGD steps. ``torch.set_num_threads(1)`` as in training.

    python benchmarks/bench_mixed.py [--envs 16 64 256] [--n-steps 150] [--minibatches 8]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def _split(n):
    from uavtrack_env.mixed import split_envs

    return dict(zip(("random-2uav", "random-3uav", "random-4uav"), split_envs([1, 1, 1], n)))


def env_rate(num_envs: int, steps: int = 50) -> float:
    """Slot-steps (SB3 timesteps) per second of the mixed env alone."""
    import uavtrack_env

    venv = uavtrack_env.mixed_vector_env(_split(num_envs), seed=0, action_repeat=10)
    venv.reset()
    acts = np.random.default_rng(0).uniform(-1, 1, (steps, venv.num_envs, 2))
    venv.step(acts[0])
    t0 = time.perf_counter()
    for a in acts:
        venv.step(a)
    return steps * venv.num_envs / (time.perf_counter() - t0)


def ppo_rate(num_envs: int, n_steps: int, minibatches: int, n_epochs: int = 10) -> dict:
    """One timed PPO iteration (rollout + update) after a warm-up one."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    import uavtrack_env
    from training.extractor import policy_kwargs

    class RolloutClock(BaseCallback):
        def _on_rollout_start(self):
            self.t0 = time.perf_counter()

        def _on_rollout_end(self):
            self.rollout_s = time.perf_counter() - self.t0

        def _on_step(self):
            return True

    torch.set_num_threads(1)
    base = uavtrack_env.mixed_vector_env(_split(num_envs), seed=0, action_repeat=10)
    env = VecNormalize(VecMonitor(base), norm_obs=False, norm_reward=True)
    rollout = n_steps * base.num_envs
    model = PPO(
        "MlpPolicy",
        env,
        n_steps=n_steps,
        batch_size=max(2, rollout // minibatches),
        n_epochs=n_epochs,
        policy_kwargs=policy_kwargs(base.max_partners),
        seed=0,
        device="cpu",
        verbose=0,
    )
    model.learn(rollout)  # warm-up: compilation, first allocations
    clock = RolloutClock()
    t0 = time.perf_counter()
    model.learn(rollout, reset_num_timesteps=False, callback=clock)
    wall = time.perf_counter() - t0
    return {
        "num_envs": num_envs,
        "slots": base.num_envs,
        "timesteps": rollout,
        "wall_s": wall,
        "rollout_s": clock.rollout_s,
        "update_s": wall - clock.rollout_s,
        "timesteps_per_s": rollout / wall,
    }


def main(argv=None) -> None:
    """Print one JSON line per batch size."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", type=int, nargs="+", default=[16, 64, 256])
    p.add_argument("--n-steps", type=int, default=150)
    p.add_argument("--minibatches", type=int, default=8)
    a = p.parse_args(argv)
    for n in a.envs:
        row = {"env_slot_steps_per_s": env_rate(n), **ppo_rate(n, a.n_steps, a.minibatches)}
        print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in row.items()}), flush=True)


if __name__ == "__main__":
    main()
