"""The PettingZoo ParallelEnv face: one World with B = 1.

Agents ``uav_0 ... uav_{N-1}`` act simultaneously; they share one team reward. Episodes
never terminate, they truncate at the scenario horizon. See ``observations`` for the
observation table, ``rewards`` for the rewards and ``actions`` for the action space.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from gymnasium.utils import EzPickle
from pettingzoo import ParallelEnv

from . import scenarios as _scenarios
from .actions import action_space, check_action
from .models.targets import truth_in_model_order
from .observations import Observer, global_state, obs_dim, state_dim
from .team import TeamInfo
from .world import World

_TRUTH_INDEX: dict[int, np.ndarray] = {}


def _truth_index(model) -> np.ndarray:
    # where the filter's states sit in the true state (by states per axis): a take() per step
    idx = _TRUTH_INDEX.get(model.order)
    if idx is None:
        idx = _TRUTH_INDEX[model.order] = truth_in_model_order(np.arange(6), model)
    return idx


def team_infos(world, b: int = 0, uav: int | None = None) -> dict:
    """``{"team": ..., "truth": ...}`` for env ``b`` of a World (unbatched arrays).

    ``"team"`` is env ``b``'s ``TeamPicture`` as a mapping field name -> array (a
    ``team.TeamInfo``: copied now, its arrays made on first read; the values of
    ``TeamPicture.of(world).env(b)``), the form PettingZoo infos take;
    ``TeamPicture.from_mapping`` turns a batched one back into the dataclass. ``"truth"`` is
    ``{"target": (n,)}``, the true state in the filter's ordering (a copy). ``uav``: on a network,
    UAV ``uav``'s own picture (``TeamInfo.of(world, b, uav)``); the truth is everyone's.
    """
    return {
        "team": TeamInfo.of(world, b, uav),
        "truth": {"target": world.truth[b].take(_truth_index(world.motion_model))},
    }


def record_env0(history: dict, world) -> None:
    """Append env 0's UAV, true-target and estimate positions to a render ``history`` (if started)."""
    if history:
        history["uav"].append(world.uav_pos[0].copy())
        history["truth"].append(world.target_xy[0].copy())
        history["estimate"].append(world.estimate_xy[0].copy())


class UavTrackParallelEnv(ParallelEnv, EzPickle):
    """Cooperative multi-UAV target tracking as a PettingZoo parallel environment.

    Args:
        scenario: a preset name (``uavtrack_env.scenarios.names()``) or a ``Scenario``.
        render_mode: ``None``, ``"rgb_array"`` or ``"human"``.
        max_cycles: PettingZoo's usual episode length, in decisions (``step`` calls): sets
            ``horizon = max_cycles * action_repeat * dt``. ``None`` keeps the scenario's horizon.
        **overrides: Scenario fields to change (validated: unknown names raise with the
            closest valid ones).
    """

    metadata = {
        "name": "uavtrack_v0",
        "render_modes": ["human", "rgb_array"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(
        self, scenario="paper-2uav", render_mode: str | None = None, max_cycles: int | None = None, **overrides
    ):
        EzPickle.__init__(self, scenario, render_mode, max_cycles, **overrides)
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.scenario = _scenarios.with_max_cycles(
            _scenarios.get(scenario, **overrides), max_cycles, "horizon" in overrides
        )
        self.render_mode = render_mode
        self.world = World(self.scenario, num_envs=1)
        self._observe = Observer(self.world)
        self._n_steps = self.scenario.n_steps
        n = self.scenario.n_uavs
        self.possible_agents = [f"uav_{i}" for i in range(n)]
        self._agent_set = frozenset(self.possible_agents)
        self.agents: list[str] = []
        self._obs_space = spaces.Box(-1.0, 1.0, (obs_dim(n, self.scenario.max_partners),), np.float32)
        self._act_space = action_space()
        self.state_space = spaces.Box(-1.0, 1.0, (state_dim(n),), np.float32)
        self.observation_spaces = {a: self._obs_space for a in self.possible_agents}
        self.action_spaces = {a: self._act_space for a in self.possible_agents}
        self._history: dict[str, list] = {}
        self._renderer = None

    # -- copies: deepcopy and pickle keep an episode in flight --------------------------------
    def __getstate__(self) -> dict:
        """The constructor's arguments (EzPickle) plus the episode in flight (``World.snapshot``),
        so a copy or an unpickled env continues the episode bit for bit instead of starting un-reset."""
        return {
            "ezpickle": EzPickle.__getstate__(self),
            "world": self.world.snapshot(),
            "agents": list(self.agents),
            "history": {k: [a.copy() for a in v] for k, v in self._history.items()},
        }

    def __setstate__(self, state: dict) -> None:
        """Rebuild from the constructor's arguments, then load the episode (see ``__getstate__``)."""
        EzPickle.__setstate__(self, state["ezpickle"])
        self.world.restore(state["world"])
        self.agents = list(state["agents"])
        self._history = {k: list(v) for k, v in state["history"].items()}

    def observation_space(self, agent: str) -> spaces.Box:
        """The observation space of ``agent`` (the same Box for every UAV)."""
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Box:
        """``Box(-1, 1, (2,), float32)``: [turn-rate fraction, speed fraction]."""
        return self._act_space

    # -- episode ------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        """Start an episode; ``seed`` fixes every random draw of it."""
        self.world.reset(seeds=None if seed is None else [seed])
        self.agents = list(self.possible_agents)
        self._history = {"uav": [], "truth": [], "estimate": []}
        self._record(self.world)
        return self._observations(), self._infos()

    def step(self, actions: dict) -> tuple[dict, dict, dict, dict, dict]:
        """Apply one action per live agent (clipped to [-1, 1]); see ``actions.check_action``."""
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        if not isinstance(actions, dict):
            raise ValueError(f"actions must be a dict {{agent: action}}, got {type(actions).__name__}")
        # agents never leave before the horizon, so the live ones are all of them: one set test
        if actions.keys() != self._agent_set:
            unknown = [k for k in actions if k not in self.agents]
            if unknown:
                raise ValueError(f"unknown agent key {unknown[0]!r} in actions; live agents: {self.agents}")
            missing = [a for a in self.agents if a not in actions]
            if missing:
                raise ValueError(f"missing action for agent {missing[0]!r}; every live agent must act")
        act = self._action_array(actions)
        record = self._record if self.render_mode is not None else None
        reward = float(self.world.act(act, on_substep=record)[0])
        truncated = int(self.world.t[0]) >= self._n_steps
        obs = self._observations()
        infos = self._infos()
        agents = self.agents
        rewards = dict.fromkeys(agents, reward)
        terminations = dict.fromkeys(agents, False)
        truncations = dict.fromkeys(agents, truncated)
        if truncated:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terminations, truncations, infos

    def _action_array(self, actions: dict) -> np.ndarray:
        # fast path for well-formed input; the per-agent checks name the culprit otherwise
        try:
            act = np.array([actions[a] for a in self.possible_agents])
        except (TypeError, ValueError):
            act = None
        if (
            act is None
            or act.dtype.kind not in "iuf"
            or act.shape != (len(self.possible_agents), 2)
            or not np.isfinite(act).all()
        ):
            act = np.stack([check_action(a, actions[a]) for a in self.possible_agents])
        return act[None].astype(np.float64)

    def state(self) -> np.ndarray:
        """Global state for centralised critics (see ``observations.global_state``)."""
        self._require_reset("state")
        return global_state(self.world)[0]

    def _require_reset(self, what: str) -> None:
        # before the first reset the World holds placeholders, not an episode
        if not self.world.started[0]:
            raise RuntimeError(f"{what}() called before reset(): call reset() first")

    def _observations(self) -> dict:
        # rows of a fresh array each step: an observation kept across steps never changes
        return dict(zip(self.possible_agents, self._observe()[0]))

    def _infos(self) -> dict:
        # one info for every agent on a perfect network (the team's picture is everyone's); on a
        # network each agent's own (docs/model.md §8.4)
        if self.world.network is None:
            return dict.fromkeys(self.possible_agents, team_infos(self.world))
        return {a: team_infos(self.world, 0, i) for i, a in enumerate(self.possible_agents)}

    def _record(self, world) -> None:
        record_env0(self._history, world)

    # -- rendering ----------------------------------------------------------------
    def render(self) -> np.ndarray | None:
        """``rgb_array``: an ``(H, W, 3)`` uint8 picture; ``human``: draws in a window."""
        if self.render_mode is None:
            import warnings

            warnings.warn(
                "render() called without a render_mode; pass render_mode='rgb_array' or 'human'", stacklevel=2
            )
            return None
        self._require_reset("render")
        from .render import Renderer

        if self._renderer is None:
            self._renderer = Renderer(self.scenario, human=self.render_mode == "human")
        return self._renderer.draw(self._history, self.world)

    def close(self) -> None:
        """Close the render window, if any."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
