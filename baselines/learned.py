"""Learned policies behind the same Policy interface: ``ppo:<model.zip>``.

A model trained by ``training.train_ppo`` is one shared network mapping one UAV's
observation to its action. Its decision interval (the training ``action_repeat``) is read
from the ``<model>.json`` config saved beside the zip; the policy holds each decision for
that many simulation steps itself, so it runs on any scenario at ``action_repeat = 1``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .policy import Policy


def model_config(path: str | Path) -> dict:
    """The training config saved beside a model zip (``{}`` if there is none)."""
    p = Path(path)
    for cand in (p.with_suffix(".json"), p.parent / "config.json"):
        if cand.exists():
            return json.loads(cand.read_text())
    return {}


class PPOPolicy(Policy):
    """A Stable-Baselines3 PPO model as a team policy (decentralised: one call per UAV).

    Args:
        path: the model zip. ``sb3_model``: an in-memory model instead (evaluation callbacks).
        decision_interval: simulation steps per decision; default from the saved config,
            divided by the scenario's own ``action_repeat``.
        deterministic: use the mean action (default) or sample.
    """

    name = "ppo"
    uses_observations = True

    def __init__(self, scenario, model, path: str | None = None, sb3_model=None,
                 decision_interval: int | None = None, deterministic: bool = True):
        super().__init__(scenario, model)
        if sb3_model is None:
            if path is None or not Path(path).exists():
                raise ValueError(f"PPO model file not found: {path!r}")
            from stable_baselines3 import PPO

            sb3_model = PPO.load(path, device="cpu")
        self.sb3 = sb3_model
        if decision_interval is None:
            trained = int(model_config(path).get("action_repeat", 1)) if path else 1
            decision_interval = max(1, trained // scenario.action_repeat)
        self.interval = int(decision_interval)
        self.deterministic = deterministic
        expected = self.sb3.observation_space.shape
        from uavtrack_env.observations import obs_dim

        if expected != (obs_dim(scenario.n_uavs),):
            raise ValueError(f"model expects observations of shape {expected}, but scenario "
                             f"{scenario.name!r} with {scenario.n_uavs} UAVs gives ({obs_dim(scenario.n_uavs)},)")
        self._last = None
        self._calls = 0

    def reset(self, seed: int | None = None) -> None:
        """Forget the held action."""
        super().reset(seed)
        self._last, self._calls = None, 0

    def decide(self, team: dict, obs: np.ndarray | None) -> np.ndarray:
        """Re-decide every ``decision_interval`` calls, hold the action in between."""
        if obs is None:
            raise ValueError("PPOPolicy needs the observations (policy.uses_observations is True)")
        if self._last is None or self._last.shape[0] != obs.shape[0] or self._calls % self.interval == 0:
            B, N, d = obs.shape
            act, _ = self.sb3.predict(obs.reshape(B * N, d), deterministic=self.deterministic)
            self._last = np.asarray(act, dtype=np.float64).reshape(B, N, 2)
        else:
            self.held = True
        self._calls += 1
        return self._last
