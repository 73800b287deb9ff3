"""The Stable-Baselines3 VecEnv face: one World of ``n_envs`` envs, parameter sharing.

Every (env, UAV) pair is one slot: slot ``b * N + i`` is UAV ``i`` of env ``b``, so one
shared policy network drives all UAVs (decentralised execution). Each slot gets the
team reward of its env. Envs truncate together at the horizon and auto-reset, with
``terminal_observation`` and ``TimeLimit.truncated`` in that step's infos.

Two counts, two names: ``n_envs`` is B, the envs (independent tracking problems), and
``n_slots`` is B·N, the rows SB3 sees. SB3's own attribute ``num_envs`` is the slot count, as
SB3 needs it; the ``num_envs=`` keyword of ``vector_env(...)`` is the older name of ``n_envs``.

The per-slot info dicts stay light (SB3 wants one dict per slot per step); the team
picture and the truth are batched arrays on ``team()`` and ``truth()``. A slot with nothing
to report (every slot but those whose episode just ended) gets :data:`NO_INFO`, one shared
empty dict that refuses writes: SB3 only reads the infos of such slots (``.get``, ``in``,
``copy()``; its wrappers write only into the infos that hold a ``terminal_observation``, which
are fresh dicts), and building B·N empty dicts a step cost a tenth of a 4096-env step.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from . import scenarios as _scenarios
from .actions import action_space, check_action_batch
from .observations import Observer, global_state, obs_dim, state_dim
from .parallel import record_env0
from .team import TeamPicture
from .world import World


def resolve_n_envs(n_envs: int | None, num_envs: int | None, default: int = 1) -> int:
    """The env count from ``n_envs`` or its older keyword ``num_envs`` (give at most one)."""
    if n_envs is not None and num_envs is not None:
        raise ValueError(f"give n_envs or its older name num_envs, not both (got {n_envs!r} and {num_envs!r})")
    name, value = ("num_envs", num_envs) if n_envs is None and num_envs is not None else ("n_envs", n_envs)
    if value is None:
        return default
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


class _NoInfo(dict):
    """An empty info dict that refuses writes (:data:`NO_INFO`, shared by every quiet slot)."""

    __slots__ = ()

    def _refuse(self, *args, **kwargs):
        raise TypeError(
            "this slot's info is NO_INFO, one empty dict shared by every slot with nothing to report, "
            "and read-only: copy it first (info = dict(info)) to add entries"
        )

    __setitem__ = __delitem__ = __ior__ = update = setdefault = pop = popitem = clear = _refuse

    def __repr__(self) -> str:
        return "{}"

    # a copy, a deep copy or an unpickled one is a plain dict of its own, free to write
    def __copy__(self) -> dict:
        return {}

    def __deepcopy__(self, memo) -> dict:
        return {}

    def __reduce__(self):
        return dict, ()


#: The info of a slot with nothing to report this step: an empty, read-only ``dict`` (its
#: ``copy()`` is a plain, writable one), the same object in every such slot and every step.
NO_INFO = _NoInfo()


class SlotVecEnv(VecEnv):
    """What the batched SB3 faces share: Worlds whose (env, UAV) pairs are the slots.

    A subclass builds its Worlds and calls :meth:`_init_slots`. Envs are counted across the
    Worlds (``n_envs`` of them; env ``b`` of the batch); slots run World after World, env after
    env, UAV after UAV (``n_slots`` of them, SB3's ``num_envs``). With a seed, env ``b`` starts
    its next episode from ``seed + b``, whichever World holds it.
    """

    worlds: list[World]

    def _init_slots(self, worlds: list[World], observation_space: spaces.Box) -> None:
        self.worlds = list(worlds)
        # World k holds envs _env0[k]:_env0[k + 1] of the batch and slots _slot0[k]:_slot0[k + 1]
        self._env0 = np.concatenate([[0], np.cumsum([w.n_envs for w in self.worlds])]).astype(int)
        self._slot0 = np.concatenate([[0], np.cumsum([w.n_envs * w.n_uavs for w in self.worlds])]).astype(int)
        self._env0.flags.writeable = self._slot0.flags.writeable = False
        #: B, the envs of the batch
        self.n_envs = int(self._env0[-1])
        #: per slot: the env of the batch it belongs to and its UAV index in that env
        self.slot_env = np.concatenate(
            [e0 + np.repeat(np.arange(w.n_envs), w.n_uavs) for e0, w in zip(self._env0, self.worlds)]
        )
        self.slot_uav = np.concatenate([np.tile(np.arange(w.n_uavs), w.n_envs) for w in self.worlds])
        super().__init__(len(self.slot_env), observation_space, action_space())
        self._env_seeds: list[int] | None = None
        self._actions: np.ndarray | None = None

    @property
    def n_slots(self) -> int:
        """The slots, one per (env, UAV) pair: what SB3 counts as ``num_envs``."""
        return self.num_envs

    @property
    def env_offsets(self) -> np.ndarray:
        """``(len(worlds) + 1,)`` int, read-only: World ``k`` holds envs ``env_offsets[k]:env_offsets[k + 1]``
        of the batch (so with a seed, its first env starts from ``seed + env_offsets[k]``)."""
        return self._env0

    @property
    def slot_offsets(self) -> np.ndarray:
        """``(len(worlds) + 1,)`` int, read-only: World ``k`` owns slots ``slot_offsets[k]:slot_offsets[k + 1]``
        (its ``n_envs * N`` rows of the observation, action, reward and done arrays)."""
        return self._slot0

    @property
    def n_worlds(self) -> int:
        """The older name of :attr:`n_envs` (it counts envs, not ``World`` objects)."""
        return self.n_envs

    # -- SB3 API --------------------------------------------------------------------
    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed env ``b`` with ``seed + b`` at the next reset; returns each slot's seed (its env's)."""
        if seed is None:
            seed = int(np.random.randint(0, np.iinfo(np.uint32).max, dtype=np.uint32))
        self._env_seeds = [int(seed) + b for b in range(self.n_envs)]
        return [self._env_seeds[b] for b in self.slot_env]

    def _reset_worlds(self) -> None:
        # new episodes in every World; the seeds of seed() serve one reset only
        seeds, self._env_seeds = self._env_seeds, None
        for k, w in enumerate(self.worlds):
            w.reset(seeds=None if seeds is None else seeds[self._env0[k] : self._env0[k + 1]])
        self._reset_seeds()
        self._reset_options()

    def _quiet_infos(self) -> list[dict[str, Any]]:
        # one list a step (callers may keep it), every entry the shared NO_INFO
        return [NO_INFO] * self.n_slots

    @staticmethod
    def _mark_truncated(infos: list[dict[str, Any]], obs: np.ndarray, slots) -> None:
        # SB3's auto-reset convention: the finished episode's last observation rides in the infos
        for slot in slots:
            infos[slot] = {"terminal_observation": obs[slot], "TimeLimit.truncated": True}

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


class UavTrackVecEnv(SlotVecEnv):
    """``n_envs`` tracking problems stepped as one batch; ``n_slots = n_envs * N`` SB3 slots.

    Args:
        n_envs: number of independent environments (B); ``num_envs=`` is its older keyword.
        scenario: preset name or ``Scenario``; ``**overrides`` change its fields.
        seed: if given, env ``b`` is seeded ``seed + b`` at the first reset, which makes
            its trajectory identical to ``parallel_env(...).reset(seed=seed + b)``.
        threads: CPU threads a step may use (the envs are split into that many slices).
            Every env is computed alone, so the numbers are identical for any value. ``None``
            (the default): ``world.auto_threads(n_envs)``, one thread below 2048 envs.
        render_mode: ``None`` or ``"rgb_array"`` (``render()`` returns a picture of env 0).
        max_cycles: decisions per episode (PettingZoo's name); sets the horizon.
    """

    def __init__(
        self,
        n_envs: int | None = None,
        scenario="paper-2uav",
        seed: int | None = None,
        threads: int | None = None,
        render_mode: str | None = None,
        max_cycles: int | None = None,
        *,
        num_envs: int | None = None,
        **overrides,
    ):
        n_envs = resolve_n_envs(n_envs, num_envs)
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
        self.world = World(self.scenario, n_envs, threads=threads)
        #: N, the UAVs of each env (PettingZoo's word)
        self.n_agents = self.scenario.n_uavs
        self.possible_agents = [f"uav_{i}" for i in range(self.n_agents)]
        self.state_space = spaces.Box(-1.0, 1.0, (state_dim(self.n_agents),), np.float32)
        obs_space = spaces.Box(-1.0, 1.0, (obs_dim(self.n_agents, self.scenario.max_partners),), np.float32)
        self._init_slots([self.world], obs_space)
        self._observer = Observer(self.world)
        if seed is not None:
            self.seed(seed)

    # -- SB3 API --------------------------------------------------------------------
    def reset(self) -> np.ndarray:
        """Reset every env; returns ``(n_slots, obs_dim)`` observations."""
        self._reset_worlds()
        self._start_history()
        return self._flat_obs()

    def step_async(self, actions: np.ndarray) -> None:
        """Store ``(n_slots, 2)`` actions (validated here, so a bad batch changes nothing)."""
        if not self.world.started.all():
            raise RuntimeError("step() called before reset(): call reset() first")
        self._actions = check_action_batch(actions, self.n_envs, self.possible_agents)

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
        infos = self._quiet_infos()
        if done.any():
            self._mark_truncated(infos, obs, np.flatnonzero(dones))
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
        record_env0(self._history, world)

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

    # -- batched views -----------------------------------------------------------------
    def team(self, uav: int | None = None) -> TeamPicture:
        """The team picture of every env as batched arrays (a ``TeamPicture``; see ``World.team``):
        on a network (``Scenario.networked``) ``uav=i`` gives UAV ``i``'s own picture, and the
        default the fused reference one."""
        return TeamPicture.of(self.world, uav)

    def truth(self) -> dict:
        """``{"target": (n_envs, n)}`` true target states, for evaluation only."""
        return {"target": self.world.truth_state()}

    def state(self) -> np.ndarray:
        """``(n_envs, state_dim)`` global states for centralised critics."""
        return global_state(self.world)

    def _flat_obs(self) -> np.ndarray:
        # a new array each step, as SB3's own VecEnvs hand out (a caller may keep the last
        # one): allocating it costs ~1 us, the compiled observe writes it in place
        return self._observer().reshape(self.n_slots, -1)
