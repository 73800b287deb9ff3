"""The Stable-Baselines3 VecEnv face: one World with B = num_envs, parameter sharing.

Every (env, UAV) pair is one slot: slot ``b * N + i`` is UAV ``i`` of env ``b``, so one
shared policy network drives all UAVs (decentralised execution). Each slot gets the
team reward of its env. Envs truncate together at the horizon and auto-reset, with
``terminal_observation`` and ``TimeLimit.truncated`` in that step's infos.

The per-slot info dicts stay light (SB3 wants one dict per slot per step); the team
picture and the truth are batched arrays on ``team()`` and ``truth()``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from . import scenarios as _scenarios
from .actions import action_space, check_action_batch
from .observations import global_state, obs_dim, observe, state_dim
from .world import World


class UavTrackVecEnv(VecEnv):
    """``num_envs`` tracking problems stepped as one batch; ``num_envs * N`` SB3 slots.

    Args:
        num_envs: number of independent environments (B).
        scenario: preset name or ``Scenario``; ``**overrides`` change its fields.
        seed: if given, env ``b`` is seeded ``seed + b`` at the first reset, which makes
            its trajectory identical to ``parallel_env(...).reset(seed=seed + b)``.
        threads: CPU threads a step may use (the envs are split into that many slices).
            Every env is computed alone, so the numbers are identical for any value.
        render_mode: ``None`` or ``"rgb_array"`` (``render()`` returns a picture of env 0).
        max_cycles: decisions per episode (PettingZoo's name); sets the horizon.
    """

    def __init__(
        self,
        num_envs: int = 1,
        scenario="paper-2uav",
        seed: int | None = None,
        threads: int = 1,
        render_mode: str | None = None,
        max_cycles: int | None = None,
        **overrides,
    ):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(
                f"render_mode must be None or 'rgb_array' (SB3 shows that with render('human')), got {render_mode!r}"
            )
        #: ``"rgb_array"``: ``render()`` draws env 0 (what SB3's ``VecVideoRecorder`` records)
        self.render_mode = render_mode
        self._history: dict[str, list] = {}
        self._renderer = None
        self.scenario = _scenarios.with_max_cycles(
            _scenarios.get(scenario, **overrides), max_cycles, "horizon" in overrides
        )
        self.world = World(self.scenario, num_envs, threads=threads)
        self.n_worlds = int(num_envs)
        self.n_agents = self.scenario.n_uavs
        self.possible_agents = [f"uav_{i}" for i in range(self.n_agents)]
        self.state_space = spaces.Box(-1.0, 1.0, (state_dim(self.n_agents),), np.float32)
        super().__init__(
            self.n_worlds * self.n_agents,
            spaces.Box(-1.0, 1.0, (obs_dim(self.n_agents, self.scenario.max_partners),), np.float32),
            action_space(),
        )
        self._world_seeds: list[int] | None = None
        self._actions: np.ndarray | None = None
        if seed is not None:
            self.seed(seed)

    # -- SB3 API --------------------------------------------------------------------
    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed env ``b`` with ``seed + b`` at the next reset (all UAV slots of an env share it)."""
        if seed is None:
            seed = int(np.random.randint(0, np.iinfo(np.uint32).max, dtype=np.uint32))
        self._world_seeds = [int(seed) + b for b in range(self.n_worlds)]
        return [s for s in self._world_seeds for _ in range(self.n_agents)]

    def reset(self) -> np.ndarray:
        """Reset every env; returns ``(num_envs * N, obs_dim)`` observations."""
        self.world.reset(seeds=self._world_seeds)
        self._world_seeds = None
        self._reset_seeds()
        self._reset_options()
        self._start_history()
        return self._flat_obs()

    def step_async(self, actions: np.ndarray) -> None:
        """Store ``(num_envs * N, 2)`` actions (validated here, so a bad batch changes nothing)."""
        if not self.world.started.all():
            raise RuntimeError("step() called before reset(): call reset() first")
        self._actions = check_action_batch(actions, self.n_worlds, self.possible_agents)

    def step_wait(self):
        """Step all envs; returns ``(obs, rewards, dones, infos)`` with auto-reset."""
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async()")
        reward = self.world.act(self._actions, on_substep=self._record if self.render_mode else None)
        self._actions = None
        rewards = np.repeat(reward.astype(np.float32), self.n_agents)
        done = self.world.truncated
        dones = np.repeat(done, self.n_agents)
        obs = self._flat_obs()
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if done.any():
            for slot in np.flatnonzero(dones):
                infos[slot] = {"terminal_observation": obs[slot], "TimeLimit.truncated": True}
            self.world.reset(mask=done)
            if done[0]:
                self._start_history()
            obs = self._flat_obs()
        return obs, rewards, dones, infos

    # -- rendering (env 0) -------------------------------------------------------------
    def _start_history(self) -> None:
        if self.render_mode:
            self._history = {"uav": [], "truth": [], "estimate": []}
            self._record(self.world)

    def _record(self, world) -> None:
        if self._history:
            self._history["uav"].append(world.uav_pos[0].copy())
            self._history["truth"].append(world.target_xy[0].copy())
            self._history["estimate"].append(world.estimate_xy[0].copy())

    def get_images(self) -> Sequence[np.ndarray | None]:
        """One picture, of env 0 (its tracks since its last reset), as ``render()`` tiles it."""
        if self.render_mode != "rgb_array":
            import warnings

            warnings.warn("get_images() needs render_mode='rgb_array'", stacklevel=2)
            return [None]
        if not self.world.started[0]:
            raise RuntimeError("render() called before reset(): call reset() first")
        from .render import Renderer

        if self._renderer is None:
            self._renderer = Renderer(self.scenario)
        return [self._renderer.draw(self._history, self.world)]

    def close(self) -> None:
        """Release the render figure, if any."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        """The attribute of this (single, batched) env, once per selected slot."""
        return [getattr(self, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        """Set an attribute on the batched env (slots share it)."""
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        """Call a method of the batched env once per selected slot."""
        return [getattr(self, method_name)(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        """No slot is wrapped by a gymnasium wrapper."""
        return [False for _ in self._get_indices(indices)]

    # -- batched views -----------------------------------------------------------------
    def team(self) -> dict:
        """The team picture of every env as batched arrays (see ``World.team``)."""
        return self.world.team()

    def truth(self) -> dict:
        """``{"target": (num_envs, n)}`` true target states, for evaluation only."""
        return {"target": self.world.truth_state()}

    def state(self) -> np.ndarray:
        """``(num_envs, state_dim)`` global states for centralised critics."""
        return global_state(self.world)

    def _flat_obs(self) -> np.ndarray:
        return observe(self.world).reshape(self.num_envs, -1)
