"""Mixed team sizes in one SB3 VecEnv: several Worlds of different N stepped side by side.

    venv = uavtrack_env.mixed_vector_env({"random-2uav": 8, "random-3uav": 8, "random-4uav": 8}, seed=0)

Each entry of the mix is one World (its own scenario and ``n_envs``); every World uses the
same padded observation (``max_partners`` slots, default: the largest team's ``N - 1``), so one
shared network sees one observation space. Slots are laid out World after World, env after
env, UAV after UAV: env ``b`` (counted across the whole mix) owns the next ``N_b`` slots.

Replay: with ``seed``, env ``b`` is seeded ``seed + b`` at the first reset, and its trajectory is
the one ``parallel_env(scenario_b, max_partners=K).reset(seed=seed + b)`` gives, bit for bit
(each World steps each env alone with the same kernel). Every World truncates and auto-resets
on its own horizon, as ``vector_env`` does.

Each env counts ``N`` slots, so a mix with equal env counts gives larger teams more of the
samples (a 2/3/4 mix is 2/9, 3/9, 4/9 of the slots); weight the env counts to change that.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces

from . import scenarios as _scenarios
from .actions import ACTION_DIM
from .observations import obs_dim, observe
from .team import TeamPicture
from .vector import SlotVecEnv
from .world import World


def parse_mix(text: str) -> list[tuple[str, float]]:
    """``"random-2uav:1,random-3uav:2"`` -> ``[("random-2uav", 1.0), ("random-3uav", 2.0)]``.

    The weight after ``:`` is optional (default 1). Names are checked against the presets.
    """
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f"scenario mix must be a non-empty 'name[:weight],...' string, got {text!r}")
    out = []
    for item in text.split(","):
        name, _, w = item.strip().partition(":")
        _scenarios.get(name)  # unknown names raise with the closest presets
        try:
            weight = float(w) if w else 1.0
        except ValueError:
            raise ValueError(f"scenario mix weight of {name!r} must be a number, got {w!r}") from None
        if not (np.isfinite(weight) and weight > 0):
            raise ValueError(f"scenario mix weight of {name!r} must be a positive number, got {w!r}")
        out.append((name, weight))
    names = [n for n, _ in out]
    if len(set(names)) != len(names):
        raise ValueError(f"scenario mix lists a scenario twice: {text!r}")
    return out


def split_envs(weights: Sequence[float], total: int) -> list[int]:
    """``total`` envs split in proportion to ``weights`` (largest remainder; at least one each)."""
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim != 1 or len(w) == 0 or not (np.isfinite(w).all() and (w > 0).all()):
        raise ValueError(f"weights must be positive numbers, got {list(weights)!r}")
    if not isinstance(total, (int, np.integer)) or total < len(w):
        raise ValueError(f"num_envs={total!r} must be an integer >= the {len(w)} scenarios of the mix")
    # one env each first, the rest by largest remainder: no scenario of the mix is dropped
    share = (total - len(w)) * w / w.sum()
    counts = np.floor(share).astype(int)
    order = np.argsort(-(share - counts), kind="stable")
    counts[order[: total - len(w) - counts.sum()]] += 1
    return [int(c) + 1 for c in counts]


class MixedVecEnv(SlotVecEnv):
    """Worlds of different team sizes as one SB3 VecEnv with the padded observation.

    Args:
        mix: ``{name: n_envs}`` or ``[(scenario, n_envs), ...]``; a scenario is a preset
            name or a ``Scenario`` (pairs for those: a Scenario is not hashable). Each entry
            becomes one World.
        seed: if given, env ``b`` of the whole mix is seeded ``seed + b`` at the first reset.
        max_partners: partner slots of the padded observation; default the largest ``N - 1``
            of the mix.
        threads: CPU threads each World's step may use (the same numbers for any value).
        **overrides: Scenario fields applied to every scenario of the mix.

    ``n_envs`` counts the envs of the whole mix, ``n_slots`` (SB3's ``num_envs``) their UAVs;
    ``worlds[k]`` holds envs ``env_offsets[k]:env_offsets[k + 1]`` and slots
    ``slot_offsets[k]:slot_offsets[k + 1]``.
    """

    render_mode = None

    def __init__(self, mix, seed: int | None = None, max_partners: int | None = None, threads: int = 1, **overrides):
        entries = list(mix.items()) if isinstance(mix, Mapping) else list(mix)
        if not entries:
            raise ValueError("mix must name at least one scenario")
        for e in entries:
            if not (isinstance(e, (tuple, list)) and len(e) == 2):
                raise ValueError(f"mix entries must be (scenario, n_envs) pairs, got {e!r}")
        base = [_scenarios.get(sc, **overrides) for sc, _ in entries]
        if max_partners is None:
            max_partners = max(sc.n_uavs for sc in base) - 1
        # Scenario validation names a max_partners too small for one of the teams
        self.scenarios = [_scenarios.get(sc, max_partners=max_partners) for sc in base]
        self.max_partners = int(max_partners)
        worlds = [World(sc, n, threads=threads) for sc, (_, n) in zip(self.scenarios, entries)]
        dim = obs_dim(max(w.n_uavs for w in worlds), self.max_partners)
        self._init_slots(worlds, spaces.Box(-1.0, 1.0, (dim,), np.float32))
        self._obs = np.empty((self.n_slots, dim), dtype=np.float32)
        if seed is not None:
            self.seed(seed)

    # -- SB3 API --------------------------------------------------------------------
    def reset(self) -> np.ndarray:
        """Reset every env; returns ``(n_slots, obs_dim)`` padded observations."""
        self._reset_worlds()
        for k in range(len(self.worlds)):
            self._observe(k)
        return self._obs.copy()

    def step_async(self, actions: np.ndarray) -> None:
        """Store ``(n_slots, 2)`` actions, one per slot (validated here, so a bad batch changes nothing)."""
        self._actions = self._check_actions(actions)

    def step_wait(self):
        """Step every World; returns ``(obs, rewards, dones, infos)`` with per-World auto-reset."""
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async()")
        actions, self._actions = self._actions, None
        rewards = np.empty(self.n_slots, dtype=np.float32)
        dones = np.zeros(self.n_slots, dtype=bool)
        finished = []
        for k, w in enumerate(self.worlds):
            s0, s1 = self._slot0[k], self._slot0[k + 1]
            reward = w.act(actions[s0:s1].reshape(w.n_envs, w.n_uavs, ACTION_DIM))
            rewards[s0:s1] = np.repeat(reward.astype(np.float32), w.n_uavs)
            done = w.truncated
            dones[s0:s1] = np.repeat(done, w.n_uavs)
            self._observe(k)
            if done.any():
                finished.append((k, done.copy()))
        obs = self._obs.copy()
        infos: list[dict[str, Any]] = [{} for _ in range(self.n_slots)]
        for k, done in finished:
            self._mark_truncated(
                infos, obs, np.flatnonzero(dones[self._slot0[k] : self._slot0[k + 1]]) + self._slot0[k]
            )
            self.worlds[k].reset(mask=done)
            self._observe(k)
        if finished:
            obs = self._obs.copy()
        return obs, rewards, dones, infos

    def _check_actions(self, actions) -> np.ndarray:
        try:
            a = np.asarray(actions, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"actions must be a numeric array of shape ({self.n_slots}, 2)") from None
        if a.shape != (self.n_slots, ACTION_DIM):
            raise ValueError(f"actions must have shape ({self.n_slots}, 2) = (slots, 2), got {a.shape}")
        bad = ~np.isfinite(a).all(axis=1)
        if bad.any():
            slot = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"action for env {self.slot_env[slot]}, uav_{self.slot_uav[slot]} (slot {slot}) "
                f"must be finite, got {a[slot].tolist()}"
            )
        return a

    def _observe(self, k: int) -> None:
        w = self.worlds[k]
        view = self._obs[self._slot0[k] : self._slot0[k + 1]].reshape(w.n_envs, w.n_uavs, -1)
        observe(w, self.max_partners, out=view)

    def close(self) -> None:
        """Nothing to release."""

    # -- batched views -----------------------------------------------------------------
    def env_of(self, b: int) -> tuple[int, int]:
        """``(world index, env index in that World)`` of env ``b`` of the mix."""
        if not 0 <= b < self.n_envs:
            raise ValueError(f"env index {b!r} outside [0, {self.n_envs})")
        k = int(np.searchsorted(self._env0, b, side="right") - 1)
        return k, int(b - self._env0[k])

    def team(self) -> list[TeamPicture]:
        """The team picture of each World (a ``TeamPicture`` each; see ``World.team``), in mix order."""
        return [TeamPicture.of(w) for w in self.worlds]

    def truth(self) -> list[dict]:
        """``{"target": (n_envs_k, n)}`` true target states of each World, for evaluation only."""
        return [{"target": w.truth_state()} for w in self.worlds]
