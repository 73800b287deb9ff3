"""An RLlib checkpoint as a team policy: ``rllib:<checkpoint>`` (``pip install .[rllib]``).

A run of ``training.train_rllib`` trains one RLModule, ``shared``, that maps one UAV's
observation to its action. ``<checkpoint>`` is an algorithm checkpoint directory (e.g.
``runs/rllib/checkpoint`` or ``runs/rllib/checkpoints/iter_0100``), the run directory itself
(its ``checkpoint/``), or an RLModule checkpoint directory. Only the module is loaded (no
Ray cluster starts); it decides for all ``B * N`` UAVs of a batch in one forward pass with
the deterministic (mean) action. The decision interval (the training ``action_repeat``)
comes from the ``uavtrack_config.json`` saved in the checkpoint; the policy holds each
decision that many simulation steps itself, so it runs on any scenario at ``action_repeat = 1``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from uavtrack_env.team import TeamPicture

from .policy import Policy

MODULE_ID = "shared"
CONFIG_NAME = "uavtrack_config.json"


def module_dir(path: str | Path, module_id: str = MODULE_ID) -> Path:
    """The RLModule directory inside an algorithm checkpoint (or ``path`` if it is one)."""
    p = Path(path)
    if (p / "checkpoint").is_dir() and not (p / "learner_group").is_dir():
        p = p / "checkpoint"  # a run directory
    cands = [p / "learner_group" / "learner" / "rl_module" / module_id, p / "rl_module" / module_id, p / module_id, p]
    for c in cands:
        if (c / "class_and_ctor_args.pkl").exists() and not (c / module_id).is_dir():
            return c
    raise ValueError(f"no RLlib module {module_id!r} found in checkpoint {str(path)!r} (expected {cands[0]})")


def checkpoint_config(path: str | Path) -> dict:
    """The uavtrack config saved with a checkpoint (searched upwards; ``{}`` if none)."""
    p = Path(path).resolve()
    for d in (p, p / "checkpoint", *p.parents):
        if (d / CONFIG_NAME).exists():
            return json.loads((d / CONFIG_NAME).read_text())
    return {}


def check_checkpoint(path: str | Path) -> None:
    """Raise ``ValueError`` before any work if ``path`` is no usable checkpoint."""
    if not Path(path).exists():
        raise ValueError(f"RLlib checkpoint not found: {str(path)!r}")
    try:
        import ray.rllib  # noqa: F401
    except ImportError as e:
        raise ValueError("rllib: policies need RLlib: pip install 'uavtrack[rllib]'") from e
    module_dir(path)


class RLlibPolicy(Policy):
    """An RLlib RLModule (new API stack) as a team policy (decentralised: one row per UAV).

    Args:
        path: the checkpoint (see the module docstring). ``rl_module``: an in-memory
            module instead.
        decision_interval: simulation steps per decision; default from the saved config,
            divided by the scenario's own ``action_repeat``.
        deterministic: use the mean action (default) or sample.
    """

    name = "rllib"
    uses_observations = True

    def __init__(
        self,
        scenario,
        model,
        path: str | None = None,
        rl_module=None,
        decision_interval: int | None = None,
        deterministic: bool = True,
    ):
        super().__init__(scenario, model)
        import torch

        if rl_module is None:
            if path is None:
                raise ValueError("RLlibPolicy needs a checkpoint path or an rl_module")
            check_checkpoint(path)
            from ray.rllib.core.rl_module.rl_module import RLModule

            rl_module = RLModule.from_checkpoint(str(module_dir(path).resolve()))
        self.module = rl_module
        if hasattr(self.module, "eval"):
            self.module.eval()
        self._torch = torch
        if decision_interval is None:
            trained = int(checkpoint_config(path).get("action_repeat", 1)) if path else 1
            decision_interval = max(1, trained // scenario.action_repeat)
        self.interval = int(decision_interval)
        self.deterministic = deterministic
        from uavtrack_env.observations import obs_dim

        space = getattr(self.module, "observation_space", None)
        expected = tuple(space.shape) if space is not None else None
        if expected is not None and expected != (obs_dim(scenario.n_uavs),):
            raise ValueError(
                f"RLlib module expects observations of shape {expected}, but scenario "
                f"{scenario.name!r} with {scenario.n_uavs} UAVs gives ({obs_dim(scenario.n_uavs)},)"
            )
        self._dist_cls = self.module.get_inference_action_dist_cls()
        self._last = None
        self._calls = 0

    def reset(self, seed: int | None = None) -> None:
        """Forget the held action; reseed sampling."""
        super().reset(seed)
        self._last, self._calls = None, 0
        if seed is not None and not self.deterministic:
            self._torch.manual_seed(int(seed))

    def actions(self, obs: np.ndarray) -> np.ndarray:
        """``(M, obs_dim)`` observations -> ``(M, 2)`` actions in one forward pass."""
        from ray.rllib.core import Columns

        torch = self._torch
        with torch.no_grad():
            out = self.module.forward_inference({Columns.OBS: torch.from_numpy(np.ascontiguousarray(obs, np.float32))})
            dist = self._dist_cls.from_logits(out[Columns.ACTION_DIST_INPUTS])
            if self.deterministic:
                act = dist.to_deterministic().sample()
            else:
                act = dist.sample()
        return act.cpu().numpy().astype(np.float64)

    def decide(self, team: TeamPicture, obs: np.ndarray | None) -> np.ndarray:
        """Re-decide every ``decision_interval`` calls, hold the action in between."""
        if obs is None:
            raise ValueError("RLlibPolicy needs the observations (policy.uses_observations is True)")
        if self._last is None or self._last.shape[0] != obs.shape[0] or self._calls % self.interval == 0:
            B, N, d = obs.shape
            self._last = self.actions(obs.reshape(B * N, d)).reshape(B, N, 2)
        else:
            self.held = True
        self._calls += 1
        return self._last
