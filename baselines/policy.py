"""The one interface every policy implements, scripted or learned.

A policy decides for a whole batch of envs at once from the *team picture*
(``uavtrack_env.team.TeamPicture``, what ``World.team()`` gives: ``uav_states (B, N, 4)`` as
[x, y, heading, speed], ``estimate (B, n)``, ``covariance (B, n, n)``, ``delta (B, N, N)``,
``time (B,)`` and the track status) and, for learned policies, the observations
``(B, N, obs_dim)``. It returns actions ``(B, N, 2)`` in [-1, 1]. Scripted policies never read
the truth. Here ``B`` counts envs, ``N`` UAVs and ``n`` the filter's states.

    policy = baselines.make_policy("feedback", env)
    policy.reset(seed)
    actions = policy.act(observations, infos)        # PettingZoo dicts (B = 1)
    actions = policy.act_batch(team, observations)   # batched arrays
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Self

import numpy as np

from uavtrack_env.models.kinematics import clip, fraction_from_speed, turn_fraction_for_heading
from uavtrack_env.team import TeamPicture

from .shield import shield_estimate


def picture_of(info: dict) -> TeamPicture:
    """The batched (B = 1) ``TeamPicture`` of one agent's PettingZoo ``info`` (its ``"team"``)."""
    return TeamPicture.from_mapping({k: np.asarray(v)[None] for k, v in info["team"].items()})


class Policy:
    """Base class: subclasses implement :meth:`decide`; timing and adapters live here.

    Args:
        scenario: the env's Scenario (limits, dt, N).
        model: the filter's MotionModel (state ordering of the estimate).
    """

    name = "policy"
    #: learned policies read the observations; scripted ones only the team picture
    uses_observations = False
    #: set by decide() when it returned a held decision (not timed as a decision)
    held = False
    #: radius [m] of the keep-out shield applied after every decision (0: none; baselines.shield)
    keepout_shield = 0.0
    #: whether decide() reads the team picture; False for a policy that decides each agent's
    #: action from that agent's observation alone, which on a network is already the agent's own
    #: (``make_policy`` then flies it as it is, not as one copy per UAV)
    reads_team = True

    def __init__(self, scenario, model):
        self.scenario = scenario
        #: the filter's MotionModel: the state ordering of ``estimate``
        self.motion_model = model
        # where the shield reads the target's x, y, vx, vy in the estimate
        self._shield_idx = np.array(tuple(model.pos_idx) + tuple(model.vel_idx), dtype=np.int64)
        #: N, the UAVs of the team
        self.n_uavs = scenario.n_uavs
        self._latency_s: list[float] = []
        self.rng = np.random.default_rng()

    @classmethod
    def from_env(cls, env, **params) -> Self:
        """Build for a ParallelEnv, a VecEnv or a World (anything with ``.scenario`` and a
        ``.motion_model``, or a ``.world`` that has one)."""
        src = env.world if hasattr(env, "world") else env
        return cls(env.scenario, src.motion_model, **params)

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode (clears any plan; reseeds stochastic policies)."""
        self.rng = np.random.default_rng(seed)

    def decide(self, team: TeamPicture, obs: np.ndarray | None) -> np.ndarray:
        """``(B, N, 2)`` actions from the batched team picture (and observations)."""
        raise NotImplementedError(
            f"{type(self).__module__}.{type(self).__qualname__} does not define decide(team, obs): "
            "a Policy subclass must (see baselines/policy.py)"
        )

    def act_batch(self, team: TeamPicture | Mapping, obs: np.ndarray | None = None) -> np.ndarray:
        """Timed :meth:`decide`; one latency sample per call (one team decision per env).

        ``team`` is a :class:`~uavtrack_env.team.TeamPicture`; a dict with its field names (the
        picture's older form) is converted first, so ``decide`` always gets the dataclass.
        """
        if not isinstance(team, TeamPicture):
            team = TeamPicture.from_mapping(team)
        self.held = False
        t0 = time.perf_counter()
        a = self.decide(team, obs)
        if self.keepout_shield:  # every step, held decisions too: the shield is not a decision
            a = shield_estimate(a, team.uav_states, team.estimate, idx=self._shield_idx, radius=self.keepout_shield)
        if not self.held:  # a call that only repeats a held decision is not a decision
            self._latency_s.append((time.perf_counter() - t0) / team.uav_states.shape[0])
        return clip(a, -1.0, 1.0)

    def act(self, observations: dict, infos: dict) -> dict:
        """PettingZoo adapter: per-agent dicts in, per-agent actions out (B = 1)."""
        agents = list(observations)
        team = picture_of(infos[agents[0]])
        obs = np.stack([observations[a] for a in agents])[None]
        a = self.act_batch(team, obs)[0].astype(np.float32)
        return {agent: a[int(agent.split("_")[1])] for agent in agents}

    def median_latency_us(self) -> float:
        """Median wall time of one team decision [µs] (NaN before the first)."""
        return float(np.median(self._latency_s) * 1e6) if self._latency_s else float("nan")

    # -- helpers for scripted policies ------------------------------------------------
    def estimate_xy(self, team: TeamPicture) -> np.ndarray:
        """``(B, 2)`` estimated target position."""
        i, j = self.motion_model.pos_idx
        return team.estimate[:, [i, j]]

    def estimate_vel(self, team: TeamPicture) -> np.ndarray:
        """``(B, 2)`` estimated target velocity."""
        i, j = self.motion_model.vel_idx
        return team.estimate[:, [i, j]]

    def command(self, team: TeamPicture, heading_cmd: np.ndarray, speed_cmd=None) -> np.ndarray:
        """Heading ``(B, N)`` [rad] and speed ``(B, N)`` [m/s] commands -> ``(B, N, 2)`` actions.

        The heading becomes a turn rate through the limit of docs/model.md §1.1; speed defaults
        to cruise.
        """
        sc = self.scenario
        turn = turn_fraction_for_heading(heading_cmd, team.uav_states[..., 2], sc.dt, sc.omega_max)
        if speed_cmd is None:
            frac = self._cruise_fraction(sc)
        else:
            frac = fraction_from_speed(speed_cmd, sc.v_min, sc.v_max)
            if np.shape(frac) != turn.shape:
                raise ValueError(f"speed command of shape {np.shape(frac)} for headings of shape {turn.shape}")
        # filling one array costs far less than np.stack on (B, N) inputs
        out = np.empty(turn.shape + (2,))
        out[..., 0] = turn
        out[..., 1] = frac
        return out

    def _cruise_fraction(self, sc):
        # the speed fraction of v_cruise, kept while the scenario's speeds stay the same
        key = (sc.v_cruise, sc.v_min, sc.v_max)
        cached = getattr(self, "_cruise_frac", None)
        if cached is None or cached[0] != key:
            cached = self._cruise_frac = (key, fraction_from_speed(sc.v_cruise, sc.v_min, sc.v_max))
        return cached[1]
