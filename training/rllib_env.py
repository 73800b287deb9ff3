"""The batched mixed-N core as a gymnasium ``VectorEnv`` for RLlib's single-agent EnvRunner.

    env = SlotVectorEnv({"random-2uav": 8, "random-3uav": 8, "random-4uav": 8}, max_partners=5)
    obs, _ = env.reset(seed=0)          # (n_slots, 8 + 4K): one row per UAV slot

RLlib steps a ``gym.vector.VectorEnv`` whose sub-envs are independent; here every UAV slot of a
``uavtrack_env.mixed_vector_env`` is one such "env" (parameter sharing, decentralised
execution, the slot layout of ``uavtrack_env.mixed``), so RLlib samples ``n_slots`` agent
steps per batched World step instead of stepping B = 1 envs one by one. RLlib registers it with
``gym_env_vectorize_mode="vector_entry_point"``.

Episodes: RLlib's sampler uses gymnasium's NEXT_STEP autoreset: the step that ends an episode
returns its last observation with ``truncated`` set, and the *next* ``step`` call returns the
first observation of the new episode (reward 0, action ignored), which RLlib records as a
reset. The envs of one World share their clock (they start together and have one horizon), so
a World truncates as a whole; on the following call that World is only reset, never stepped,
while the other Worlds step. A World's reset draws from its own env streams only, so the
trajectory of env ``b`` is the one ``mixed_vector_env`` (and ``parallel_env(...).reset(seed=
seed + b)``) gives, bit for bit: the deferred reset changes when it is shown, not what it is.

Rewards: each slot gets its env's team reward, as in ``mixed_vector_env``. With
``normalize_reward`` they are divided by the running standard deviation of the per-slot
discounted return and clipped to ``±clip_reward``, the recipe of SB3's ``VecNormalize(norm_obs=
False, norm_reward=True)``; the reset calls (no real step) leave the statistics alone.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.vector.utils import batch_space

import uavtrack_env
from uavtrack_env.actions import ACTION_DIM
from uavtrack_env.observations import observe


class RunningReturnScale:
    """Running variance of discounted returns (parallel Welford), as SB3's ``RunningMeanStd``.

    ``count`` starts at ``1e-4`` with mean 0 and variance 1, like SB3's, so the first scale
    is the one SB3 uses and the two normalisers see the same numbers.
    """

    def __init__(self, gamma: float, clip: float = 10.0, epsilon: float = 1e-8):
        self.gamma, self.clip, self.epsilon = float(gamma), float(clip), float(epsilon)
        self.mean, self.var, self.count = 0.0, 1.0, 1e-4

    def update(self, x: np.ndarray) -> None:
        """Fold a batch of returns into the statistics."""
        x = np.asarray(x, dtype=np.float64)
        if x.size == 0:
            return
        b_mean, b_var, b_count = float(x.mean()), float(x.var()), x.size
        delta, total = b_mean - self.mean, self.count + b_count
        m2 = self.var * self.count + b_var * b_count + delta**2 * self.count * b_count / total
        self.mean, self.var, self.count = self.mean + delta * b_count / total, m2 / total, total

    def scale(self, reward: np.ndarray) -> np.ndarray:
        """``reward / sqrt(var + eps)``, clipped to ``±clip``."""
        return np.clip(reward / np.sqrt(self.var + self.epsilon), -self.clip, self.clip)

    def state(self) -> dict:
        """The statistics as plain numbers (what a checkpoint stores)."""
        return {"mean": self.mean, "var": self.var, "count": self.count}

    def load(self, state: dict) -> None:
        """Restore :meth:`state`."""
        self.mean, self.var, self.count = float(state["mean"]), float(state["var"]), float(state["count"])


class SlotVectorEnv(gym.vector.VectorEnv):
    """UAV slots of Worlds of several team sizes as one gymnasium vector env (see the module doc).

    Args:
        mix: ``{scenario: n_envs}`` or pairs, as ``uavtrack_env.mixed_vector_env`` takes.
        max_partners: partner slots of the padded observation (default: the largest N - 1).
        normalize_reward: scale rewards by the running return deviation (SB3's VecNormalize).
        gamma: discount of that running return.
        clip_reward: clip of the scaled reward.
        rllib_seed: the training config's seed. RLlib resets env runner ``w`` with ``seed=rllib_seed
            + w``; env ``b`` of that runner then starts from ``rllib_seed + w * n_envs + b``, so no
            two runners share an episode (runner 0, the driver, gets ``seed + b`` as in SB3).
        **overrides: Scenario fields for every scenario of the mix.

    ``num_envs`` is the slot count. Without ``rllib_seed``, ``reset(seed=s)`` seeds env ``b`` of the
    mix ``s + b``.
    """

    metadata = {"autoreset_mode": gym.vector.AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        mix,
        max_partners: int | None = None,
        normalize_reward: bool = False,
        gamma: float = 0.99,
        clip_reward: float = 10.0,
        rllib_seed: int | None = None,
        **overrides,
    ):
        self.base = uavtrack_env.mixed_vector_env(mix, max_partners=max_partners, **overrides)
        self.rllib_seed = rllib_seed
        self.worlds = self.base.worlds
        self.max_partners = self.base.max_partners
        self.num_envs = self.base.n_slots
        self.single_observation_space = self.base.observation_space
        self.single_action_space = self.base.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._slot0 = self.base.slot_offsets
        self._obs = np.zeros((self.num_envs, self.single_observation_space.shape[0]), np.float32)
        self._pending = np.zeros(len(self.worlds), dtype=bool)  # Worlds whose reset is shown next call
        self.reward_scale = RunningReturnScale(gamma, clip_reward) if normalize_reward else None
        self._returns = np.zeros(self.num_envs)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """New episodes everywhere; ``seed`` seeds env ``b`` with ``seed + b`` (see ``rllib_seed``)."""
        if seed is not None:
            seed = int(seed)
            if self.rllib_seed is not None:
                seed = self.rllib_seed + (seed - self.rllib_seed) * self.base.n_envs
            self.base.seed(seed)
        self._obs[:] = self.base.reset()
        self._pending[:] = False
        self._returns[:] = 0.0
        return self._obs.copy(), {}

    def step(self, actions):
        """``(n_slots, 2)`` actions -> ``(obs, rewards, terminated, truncated, infos)``."""
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != (self.num_envs, ACTION_DIM):
            raise ValueError(f"actions must have shape ({self.num_envs}, 2) = (slots, 2), got {a.shape}")
        rewards = np.zeros(self.num_envs, dtype=np.float32)
        truncated = np.zeros(self.num_envs, dtype=bool)
        stepped = np.zeros(self.num_envs, dtype=bool)
        for k, w in enumerate(self.worlds):
            s0, s1 = self._slot0[k], self._slot0[k + 1]
            view = self._obs[s0:s1].reshape(w.n_envs, w.n_uavs, -1)
            if self._pending[k]:
                # the step after a truncation: only show the new episode (NEXT_STEP autoreset)
                w.reset(mask=w.truncated)
                self._pending[k] = False
                observe(w, self.max_partners, out=view)
                continue
            reward = w.act(np.ascontiguousarray(a[s0:s1].reshape(w.n_envs, w.n_uavs, ACTION_DIM)))
            rewards[s0:s1] = np.repeat(reward.astype(np.float32), w.n_uavs)
            stepped[s0:s1] = True
            observe(w, self.max_partners, out=view)
            done = w.truncated
            if done.any():
                if not done.all():  # the World keeps one clock for its envs
                    raise RuntimeError(
                        f"world {k}: envs {np.flatnonzero(~done).tolist()} did not truncate with the rest"
                    )
                truncated[s0:s1] = True
                self._pending[k] = True
        if self.reward_scale is not None:
            self._returns[stepped] = self._returns[stepped] * self.reward_scale.gamma + rewards[stepped]
            self.reward_scale.update(self._returns[stepped])
            rewards = np.where(stepped, self.reward_scale.scale(rewards), 0.0).astype(np.float32)
            self._returns[truncated] = 0.0
        return self._obs.copy(), rewards, np.zeros(self.num_envs, dtype=bool), truncated, {}
