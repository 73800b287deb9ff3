"""Learned policies behind the same Policy interface: ``ppo:<model.zip>``.

A model trained by ``training.train_ppo`` is one shared network mapping one UAV's
observation to its action. Its decision interval (the training ``action_repeat``) is read
from the ``<model>.json`` config saved beside the zip; the policy holds each decision for
that many simulation steps itself, so it runs on any scenario at ``action_repeat = 1``.

The zip is loaded without unpickling (``baselines.model_zip``); the deterministic action runs
in numba kernels where the architecture allows (``baselines.actor.FastActor``).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from uavtrack_env.observations import obs_dim, pad_observations
from uavtrack_env.team import TeamPicture

from .actor import FastActor
from .model_zip import (
    MAX_LAYER_WIDTH,
    MAX_LAYERS,
    load_ppo,
    model_config,
    policy_kwargs_from_config,
    resolve_model,
    safe_custom_objects,
)
from .policy import Policy
from .shield import check_radius

__all__ = [
    "LearnedPolicy",
    "PPOPolicy",
    # the loader's names, re-exported: training.config, train_ppo and callbacks load zips through them
    "MAX_LAYERS",
    "MAX_LAYER_WIDTH",
    "load_ppo",
    "model_config",
    "policy_kwargs_from_config",
    "resolve_model",
    "safe_custom_objects",
]


class LearnedPolicy(Policy):
    """What every trained network flown as a team policy shares (:class:`PPOPolicy`,
    ``learned_rllib.RLlibPolicy``): the decision interval from the training config, the
    observation layout checked against the network's input before any episode, and
    :meth:`decide`, which pads the env's own layout when the network reads the padded one and
    holds each decision for the interval. A subclass loads its network, calls
    :meth:`_set_layout` and implements :meth:`forward`.
    """

    uses_observations = True
    #: each row of the batch from that agent's observation only (decide reads no picture)
    reads_team = False
    #: how error messages name the network
    network = "model"

    def _set_layout(self, scenario, trained_action_repeat: int, decision_interval, max_partners, expected) -> None:
        """Set the interval (default: the trained one over the scenario's ``action_repeat``) and
        the partner slots; ``ValueError`` if the team or the network's input ``expected`` does
        not fit them."""
        if decision_interval is None:
            decision_interval = max(1, int(trained_action_repeat) // scenario.action_repeat)
        self.interval = int(decision_interval)
        #: partner slots of the network's padded observation (None: the unpadded layout of one N)
        self.max_partners = max_partners
        N = scenario.n_uavs
        if max_partners is not None and N - 1 > max_partners:
            raise ValueError(
                f"{self.network} has max_partners={max_partners} partner slots: it flies teams of up to "
                f"{max_partners + 1} UAVs, but scenario {scenario.name!r} has {N} UAVs"
            )
        if expected is not None and tuple(expected) != (obs_dim(N, max_partners),):
            raise ValueError(
                f"{self.network} expects observations of shape {tuple(expected)}, but scenario "
                f"{scenario.name!r} with {N} UAVs gives ({obs_dim(N, max_partners)},)"
            )
        self._last = None
        self._calls = 0

    def reset(self, seed: int | None = None) -> None:
        """Forget the held action."""
        super().reset(seed)
        self._last, self._calls = None, 0

    def forward(self, obs: np.ndarray) -> np.ndarray:
        """``(M, obs_dim)`` observations in the network's layout -> ``(M, 2)`` actions."""
        raise NotImplementedError

    def decide(self, team: TeamPicture, obs: np.ndarray | None) -> np.ndarray:
        """Re-decide every ``decision_interval`` calls, hold the action in between."""
        if obs is None:
            raise ValueError(f"{type(self).__name__} needs the observations (policy.uses_observations is True)")
        if self._last is None or self._last.shape[0] != obs.shape[0] or self._calls % self.interval == 0:
            if self.max_partners is not None and obs.shape[-1] == obs_dim(obs.shape[-2]):
                obs = pad_observations(obs, self.max_partners)  # the env's own layout: pad it here
            B, N, d = obs.shape
            self._last = np.asarray(self.forward(obs.reshape(B * N, d)), dtype=np.float64).reshape(B, N, 2)
        else:
            self.held = True
        self._calls += 1
        return self._last


class PPOPolicy(LearnedPolicy):
    """A Stable-Baselines3 PPO model as a team policy (decentralised: one call per UAV).

    Args:
        path: the model zip. ``sb3_model``: an in-memory model instead (evaluation callbacks).
        decision_interval: simulation steps per decision; default from the saved config,
            divided by the scenario's own ``action_repeat``.
        deterministic: use the mean action (default) or sample.
        fast: compute the mean action with :class:`FastActor` (default) when the model's
            architecture allows; ``False`` always calls SB3's ``predict``.

    A model trained on the padded observation (``max_partners = K`` in its config) flies any
    team of ``N <= K + 1`` UAVs: it takes the padded layout as given or pads the unpadded one
    (``observations.pad_observations``), so the env needs no ``max_partners`` of its own.
    """

    name = "ppo"

    def __init__(
        self,
        scenario,
        model,
        path: str | None = None,
        sb3_model=None,
        decision_interval: int | None = None,
        deterministic: bool = True,
        fast: bool = True,
    ):
        super().__init__(scenario, model)
        if not isinstance(fast, bool):
            raise ValueError(f"fast={fast!r} must be True or False")
        if not isinstance(deterministic, bool):
            raise ValueError(f"deterministic={deterministic!r} must be true or false")
        if decision_interval is not None and (
            isinstance(decision_interval, bool) or not isinstance(decision_interval, int) or decision_interval < 1
        ):
            raise ValueError(f"decision_interval={decision_interval!r} must be an integer >= 1 (simulation steps)")
        if sb3_model is None:
            if path is None:
                raise ValueError("PPOPolicy needs a model path (ppo:<model.zip>) or sb3_model")
            sb3_model = load_ppo(path)
        self.sb3 = sb3_model
        self.deterministic = deterministic
        saved = model_config(path) if path else {}
        # a shield the model's card argues for flies by default; [keepout_shield=0] turns it off
        self.keepout_shield = check_radius(saved.get("keepout_shield", 0.0))
        if path and not saved and decision_interval is None:
            warnings.warn(
                f"model {path} has no training config beside it ({Path(path).with_suffix('.json').name} or "
                "config.json): assuming it decides every simulation step (action_repeat 1); if it was "
                f"trained otherwise, give ppo:{path}[decision_interval=N]",
                UserWarning,
                stacklevel=2,
            )
        # partner slots from the config, else the extractor, else the scenario's own layout
        max_partners = (
            saved.get("max_partners")
            or getattr(self.sb3.policy.features_extractor, "max_partners", None)
            or getattr(scenario, "max_partners", None)
        )
        self._set_layout(
            scenario, saved.get("action_repeat", 1), decision_interval, max_partners, self.sb3.observation_space.shape
        )
        #: the numba forward of the mean action (None: SB3's predict decides every time)
        self.fast_actor = FastActor.from_sb3(self.sb3.policy) if fast else None

    def forward(self, obs: np.ndarray) -> np.ndarray:
        """The mean action through :class:`FastActor` where it applies, else SB3's ``predict``."""
        if (obs.shape[-1],) != self.sb3.observation_space.shape:
            raise ValueError(
                f"observations of shape {obs.shape} for a model that expects {self.sb3.observation_space.shape} per UAV"
            )
        if self.deterministic and self.fast_actor is not None:
            return self.fast_actor(obs)
        return self.sb3.predict(obs, deterministic=self.deterministic)[0]
