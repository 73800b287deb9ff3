"""The TorchRL faces: a batched ``EnvBase`` over the one World, and flat infos for TorchRL's own
PettingZoo wrapper. Needs the ``[marl]`` extra (torchrl, tensordict); the core package never
imports this module by itself.

    import uavtrack_env
    env = uavtrack_env.torchrl_env(64, "approach-3", seed=0)   # batch_size (64,), group "uav"
    td = env.rollout(100)                                      # (64, 100) steps, no Python loop over envs

    from torchrl.envs import PettingZooWrapper
    from uavtrack_env.torchrl_face import flat_infos
    pz = PettingZooWrapper(flat_infos(uavtrack_env.parallel_env("paper-3uav")), return_state=True)

**Batched env** (:class:`UavTrackTorchRLEnv`, ``batch_size = (B,)``, N UAVs in one group
``"uav"``, the group name TorchRL's PettingZoo wrapper gives the agents ``uav_0 ... uav_{N-1}``,
so both faces read the same keys):

| key | shape, dtype | what |
|---|---|---|
| ``("uav", "observation")`` | ``(B, N, obs_dim)`` float32 | each UAV's observation (``observations.observe``) |
| ``("uav", "action")`` | ``(B, N, 2)`` float32 | ``[turn, speed]`` fractions in [-1, 1] (clipped, ``actions``) |
| ``("uav", "reward")`` | ``(B, N, 1)`` float32 | the env's team reward, the same for every UAV |
| ``("uav", "done" / "terminated" / "truncated")`` | ``(B, N, 1)`` bool | the env's flags for every UAV |
| ``"done"``, ``"terminated"``, ``"truncated"`` | ``(B, 1)`` bool | episodes never terminate; they truncate at the horizon |
| ``"state"`` | ``(B, state_dim)`` float32 | the global state for a centralised critic (``observations.global_state``) |
| ``("info", "team", field)`` | ``(B, ...)`` | the ``TeamPicture`` fields, batched (what the ParallelEnv's infos carry) |
| ``("info", "truth", "target")`` | ``(B, n)`` float64 | the true target state (evaluation and logging only) |
| ``("info", "position_error")`` | ``(B,)`` float64 | distance [m] from the fused estimate to the true target |

(``infos="scalars"``: ``"info"`` holds ``position_error`` and the team picture's per-env numbers
flat, ``("info", "track_age")`` and so on, what a logger averages; ``infos=False``: no ``"info"``.)

Float32 rewards are the team reward rounded once (as the SB3 VecEnv's are); the observations,
state and infos are the ParallelEnv's own numbers. Env ``b`` seeded ``s`` replays
``parallel_env(...).reset(seed=s + b)`` bit for bit, and a reset of done envs (TorchRL's
``"_reset"`` mask) continues their streams as ``parallel_env.reset()`` without a seed does.

**Why a wrapper for TorchRL's PettingZooWrapper**: it turns every info value into one tensor, and
our infos hold two nested dicts (``team``, ``truth``). :func:`flat_infos` wraps a ParallelEnv so
that its infos are flat (``"team.estimate"``, ``"truth.target"``, ...: tensordict's own
``flatten_keys`` separator, so ``unflatten_keys(".")`` gives the nesting back), and leaves the
ParallelEnv itself, and so its default PettingZoo infos, unchanged.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from pettingzoo.utils.wrappers import BaseParallelWrapper
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from . import scenarios as _scenarios
from .observations import Observer, global_state, obs_dim, state_dim
from .team import TeamPicture
from .vector import resolve_n_envs
from .world import World

#: the group holding every UAV (TorchRL's PettingZoo wrapper names ``uav_i`` agents' group so)
GROUP = "uav"
#: the separator of :func:`flat_infos`' keys (tensordict's ``flatten_keys`` default)
SEP = "."


def flatten_info(info: Mapping, prefix: str = "") -> dict:
    """One agent's info with nested dicts flattened: ``{"team": {"estimate": a}}`` -> ``{"team.estimate": a}``."""
    out = {}
    for key, value in info.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten_info(value, name + SEP))
        else:
            out[name] = value
    return out


class FlatInfoParallelEnv(BaseParallelWrapper):
    """A ParallelEnv whose per-agent infos are flat ``{name: array}`` dicts (see :func:`flatten_info`).

    Everything else (observations, rewards, flags, ``state()``, spaces, seeding) is the wrapped
    env's. The infos of all agents of one step are one shared dict, as the wrapped env's are.
    """

    def reset(self, seed: int | None = None, options: dict | None = None):
        """The wrapped env's reset, with flat infos."""
        obs, infos = self.env.reset(seed=seed, options=options)
        return obs, self._flat(infos)

    def step(self, actions: dict):
        """The wrapped env's step, with flat infos."""
        obs, rewards, terms, truncs, infos = self.env.step(actions)
        return obs, rewards, terms, truncs, self._flat(infos)

    @staticmethod
    def _flat(infos: dict) -> dict:
        # the agents share one info dict: flatten each distinct one once
        flat: dict[int, dict] = {}
        out = {}
        for agent, info in infos.items():
            if id(info) not in flat:
                flat[id(info)] = flatten_info(info)
            out[agent] = flat[id(info)]
        return out


def flat_infos(env) -> FlatInfoParallelEnv:
    """``env`` (a PettingZoo ParallelEnv) with flat, array-valued infos: what TorchRL's
    ``PettingZooWrapper`` can turn into specs (it fails on nested dicts with
    ``Could not infer dtype of dict``)."""
    if not hasattr(env, "possible_agents") or not callable(getattr(env, "step", None)):
        raise ValueError(f"flat_infos needs a PettingZoo ParallelEnv, got {type(env).__name__}")
    return FlatInfoParallelEnv(env)


def pettingzoo_env(scenario="paper-2uav", max_cycles: int | None = None, **kwargs):
    """TorchRL's own ``PettingZooWrapper`` over ``parallel_env(scenario)`` with flat infos and the
    global state (``return_state=True``); ``kwargs`` starting with ``torchrl_`` go to the wrapper
    (without the prefix, e.g. ``torchrl_device="cpu"``), the rest to the scenario."""
    from torchrl.envs import PettingZooWrapper

    from .parallel import UavTrackParallelEnv

    wrapper = {k.removeprefix("torchrl_"): kwargs.pop(k) for k in list(kwargs) if k.startswith("torchrl_")}
    wrapper.setdefault("return_state", True)
    return PettingZooWrapper(flat_infos(UavTrackParallelEnv(scenario, max_cycles=max_cycles, **kwargs)), **wrapper)


def _leaf_spec(example: np.ndarray, batch: tuple[int, ...], device):
    # one info array's spec: its shape after the batch dims, its own dtype (no rounding to float32)
    shape = (*batch, *np.shape(example)[len(batch) :])
    dtype = torch.from_numpy(np.asarray(example)).dtype
    if dtype == torch.bool:
        return Categorical(2, shape=shape, dtype=torch.bool, device=device)
    return Unbounded(shape=shape, dtype=dtype, device=device)


class UavTrackTorchRLEnv(EnvBase):
    """``n_envs`` tracking problems as one TorchRL env of ``batch_size (n_envs,)`` (keys: module docstring).

    Args:
        n_envs: the envs B (default 1).
        scenario: a preset name or a ``Scenario``; ``**overrides`` change its fields.
        seed: if given, env ``b``'s first episode is seeded ``seed + b`` (as :meth:`set_seed` does).
        threads: CPU threads a step may use; the numbers are the same for any value.
        max_cycles: decisions per episode (PettingZoo's name); sets the horizon.
        device: where the tensors are put (the World computes on the CPU).
        infos: ``True``: the ``"info"`` entries of the module docstring; ``"scalars"``: only the
            per-env numbers, flat (``("info", "position_error")``, ``("info", "track_age")``, ...:
            the team picture's ``(B,)`` fields; what a logger averages, as BenchMARL's does);
            ``False``: none (a learner that reads only observations, rewards and state skips
            their copies).
    """

    batch_locked = True

    def __init__(
        self,
        n_envs: int | None = None,
        scenario="paper-2uav",
        seed: int | None = None,
        threads: int = 1,
        max_cycles: int | None = None,
        *,
        device="cpu",
        infos: bool | str = True,
        **overrides,
    ):
        B = resolve_n_envs(n_envs, None)
        if infos not in INFO_MODES or not isinstance(infos, (bool, str)):
            raise ValueError(f"infos must be one of {INFO_MODES}, got {infos!r}")
        if seed is not None:
            _check_seed(seed)
        self.scenario = _scenarios.with_max_cycles(
            _scenarios.get(scenario, **overrides), max_cycles, "horizon" in overrides
        )
        self.world = World(self.scenario, B, threads=threads)
        super().__init__(device=device, batch_size=torch.Size([B]))
        #: N, the UAVs of each env; their PettingZoo names, in the group's order
        self.n_agents = N = self.scenario.n_uavs
        self.possible_agents = [f"uav_{i}" for i in range(N)]
        self.with_infos = infos
        self._observer = Observer(self.world)
        self._group_batch = torch.Size([B, N])
        self._unchecked = self.device.type == "cpu" and hasattr(TensorDict, "_new_unsafe")
        # per env, the seed its next reset uses (None: continue its stream)
        self._pending: list[int | None] = [None] * B
        self._make_specs()
        if seed is not None:
            self._set_seed(seed)

    @property
    def n_envs(self) -> int:
        """B, the envs of the batch."""
        return self.world.n_envs

    def _make_specs(self) -> None:
        B, N, sc, dev = self.n_envs, self.n_agents, self.scenario, self.device
        f32 = torch.float32
        obs = Bounded(-1.0, 1.0, (B, N, obs_dim(N, sc.max_partners)), dtype=f32, device=dev)
        observation = {
            GROUP: Composite(observation=obs, shape=(B, N), device=dev),
            "state": Bounded(-1.0, 1.0, (B, state_dim(N)), dtype=f32, device=dev),
        }
        if self.with_infos:
            # the shapes and dtypes of the placeholders a World holds before its first reset
            observation["info"] = _tree_spec(self._info_arrays(), B, dev)
        self.full_observation_spec = Composite(observation, shape=(B,), device=dev)
        act = Bounded(-1.0, 1.0, (B, N, 2), dtype=f32, device=dev)
        self.full_action_spec = Composite({GROUP: Composite(action=act, shape=(B, N))}, shape=(B,), device=dev)
        rew = Unbounded((B, N, 1), dtype=f32, device=dev)
        self.full_reward_spec = Composite({GROUP: Composite(reward=rew, shape=(B, N))}, shape=(B,), device=dev)

        def flags(shape):
            return {k: Categorical(2, shape=shape, dtype=torch.bool, device=dev) for k in _FLAGS}

        self.full_done_spec = Composite(
            {**flags((B, 1)), GROUP: Composite(flags((B, N, 1)), shape=(B, N))}, shape=(B,), device=dev
        )

    # -- TorchRL API --------------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        """Env ``b``'s next reset is seeded ``seed + b``; ``None`` drops seeds not yet used."""
        if seed is None:
            self._pending = [None] * self.n_envs
            return
        _check_seed(seed)
        self._pending = [int(seed) + b for b in range(self.n_envs)]

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = _reset_mask(tensordict, self.n_envs)
        seeded = mask & np.array([s is not None for s in self._pending])
        if seeded.any():
            self.world.reset(seeds=[self._pending[b] for b in np.flatnonzero(seeded)], mask=seeded)
            for b in np.flatnonzero(seeded):
                self._pending[b] = None
        if (mask & ~seeded).any():
            self.world.reset(mask=mask & ~seeded)
        return self._output(reward=None)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        done = self.world.truncated & self.world.started
        if done.any():
            b = int(np.flatnonzero(done)[0])
            raise RuntimeError(
                f"step() on env {b}, whose episode ended: reset the done envs first "
                "(env.reset(td) with its '_reset' mask, or rollout / step_and_maybe_reset)"
            )
        action = tensordict.get((GROUP, "action"))
        act = action.detach().to("cpu").numpy().astype(np.float64)
        reward = self.world.act(act)
        return self._output(reward=reward)

    def _output(self, reward: np.ndarray | None) -> TensorDictBase:
        B, N = self.n_envs, self.n_agents
        done_np = self.world.truncated
        done = torch.from_numpy(done_np[:, None])  # a new array: truncated is computed per call
        never = torch.zeros_like(done)
        # per UAV: the env's flags and reward repeated, as new arrays (np.repeat copies)
        done_uav = torch.from_numpy(np.repeat(done_np, N).reshape(B, N, 1))
        group = {
            "observation": torch.from_numpy(self._observer()),
            "done": done_uav,
            "terminated": torch.zeros_like(done_uav),
            "truncated": done_uav.clone(),
        }
        if reward is not None:
            group["reward"] = torch.from_numpy(np.repeat(reward.astype(np.float32), N).reshape(B, N, 1))
        out = {
            GROUP: self._tensordict(group, self._group_batch),
            "state": torch.from_numpy(global_state(self.world)),
            "done": done,
            "terminated": never,
            "truncated": done.clone(),
        }
        if self.with_infos:
            # nested dicts of tensors: the constructor nests them itself (from_dict looks up an
            # import spec per value, which doubled the whole step at B = 1)
            out["info"] = _as_tensors(self._info_arrays())
        return self._tensordict(out, self.batch_size)

    def _tensordict(self, source: dict, batch_size: torch.Size) -> TensorDictBase:
        # TensorDict(...) validates every value's shape and device, and was half of a B = 1
        # step. On a CPU env every value above is a new CPU tensor built with its spec's shape
        # (check_env_specs, tested, checks them), so the unchecked constructor TorchRL's own
        # gym-like envs use is safe; on another device the checked one also moves them there.
        if self._unchecked:
            return TensorDict._new_unsafe(source, batch_size=batch_size, device=self.device)
        return TensorDict(source, batch_size=batch_size, device=self.device)

    def _info_arrays(self) -> dict:
        # the ParallelEnv's infos, batched, plus the one number a logger plots first
        team = TeamPicture.of(self.world)
        truth = self.world.truth_state()
        i, j = self.world.motion_model.pos_idx
        error = np.hypot(team.estimate[:, i] - truth[:, i], team.estimate[:, j] - truth[:, j])
        if self.with_infos == "scalars":
            return {"position_error": error, **{k: v for k, v in team.items() if np.ndim(v) == 1}}
        return {"team": dict(team.items()), "truth": {"target": truth}, "position_error": error}

    # -- batched views, as on the SB3 VecEnv ------------------------------------------------
    def team(self) -> TeamPicture:
        """The team picture of every env as batched arrays (see ``World.team``)."""
        return TeamPicture.of(self.world)

    def state(self) -> np.ndarray:
        """``(n_envs, state_dim)`` global states for centralised critics."""
        return global_state(self.world)


_FLAGS = ("done", "terminated", "truncated")
#: the values of ``infos=``
INFO_MODES = (True, "scalars", False)


def _tree_spec(tree: dict, B: int, device) -> Composite:
    # nested dicts of (B, ...) arrays -> the Composite of their shapes and dtypes
    return Composite(
        {k: _tree_spec(v, B, device) if isinstance(v, dict) else _leaf_spec(v, (B,), device) for k, v in tree.items()},
        shape=(B,),
        device=device,
    )


def _as_tensors(tree: dict) -> dict:
    return {
        k: _as_tensors(v) if isinstance(v, dict) else torch.from_numpy(np.ascontiguousarray(v)) for k, v in tree.items()
    }


def _check_seed(seed) -> None:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer or None, got {seed!r}")


def _reset_mask(tensordict: TensorDictBase | None, n_envs: int) -> np.ndarray:
    """``(n_envs,)`` bool: the envs a reset restarts (all, unless TorchRL's ``"_reset"`` says which)."""
    if tensordict is None:
        return np.ones(n_envs, dtype=bool)
    for key in ("_reset", (GROUP, "_reset")):
        flag = tensordict.get(key, None)
        if flag is not None:
            # the group's flag is per UAV; the UAVs of one env are reset together
            return flag.reshape(n_envs, -1).any(dim=-1).to("cpu").numpy()
    return np.ones(n_envs, dtype=bool)


__all__ = ["UavTrackTorchRLEnv", "FlatInfoParallelEnv", "flat_infos", "flatten_info", "pettingzoo_env", "GROUP"]
