"""An RLlib checkpoint as a team policy: ``rllib:<checkpoint>`` (``pip install .[rllib]``).

A run of ``training.train_rllib`` trains one RLModule, ``shared``, that maps one UAV's
observation to its action. ``<checkpoint>`` is an algorithm checkpoint directory (e.g.
``runs/rllib/checkpoint`` or ``runs/rllib/checkpoints/iter_0100``), the run directory itself
(its ``checkpoint/``), or an RLModule checkpoint directory. Only the module is loaded (no
Ray cluster starts); it decides for all ``B * N`` UAVs of a batch in one forward pass with
the deterministic (mean) action. The decision interval (the training ``action_repeat``)
comes from the ``uavtrack_config.json`` saved in the checkpoint; the policy holds each
decision that many simulation steps itself, so it runs on any scenario at ``action_repeat = 1``.

A module trained on the padded observation (``max_partners = K`` in that config, e.g. a
``--scenario-mix`` run, whose module RLlib names ``default_policy``) flies any team of
``N <= K + 1`` UAVs: the policy pads the env's observation itself.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .learned import LearnedPolicy

MODULE_ID = "shared"
#: module ids a checkpoint may hold, searched in this order (``default_policy``: RLlib's single-agent id)
MODULE_IDS = (MODULE_ID, "default_policy")
CONFIG_NAME = "uavtrack_config.json"


def module_dir(path: str | Path, module_id: str | None = None) -> Path:
    """The RLModule directory inside an algorithm checkpoint (or ``path`` if it is one);
    ``module_id`` None tries :data:`MODULE_IDS`."""
    p = Path(path)
    if (p / "checkpoint").is_dir() and not (p / "learner_group").is_dir():
        p = p / "checkpoint"  # a run directory
    ids = MODULE_IDS if module_id is None else (module_id,)
    for mid in ids:
        cands = [p / "learner_group" / "learner" / "rl_module" / mid, p / "rl_module" / mid, p / mid]
        for c in cands:
            if (c / "class_and_ctor_args.pkl").exists() and not (c / mid).is_dir():
                return c
    if (p / "class_and_ctor_args.pkl").exists() and not any((p / mid).is_dir() for mid in ids):
        return p
    raise ValueError(
        f"no RLlib module {' or '.join(map(repr, ids))} found in checkpoint {str(path)!r} "
        f"(expected {p / 'learner_group' / 'learner' / 'rl_module' / ids[0]})"
    )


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


class RLlibPolicy(LearnedPolicy):
    """An RLlib RLModule (new API stack) as a team policy (decentralised: one row per UAV).

    Args:
        path: the checkpoint (see the module docstring). ``rl_module``: an in-memory
            module instead.
        decision_interval: simulation steps per decision; default from the saved config,
            divided by the scenario's own ``action_repeat``.
        deterministic: use the mean action (default) or sample.
    """

    name = "rllib"
    network = "RLlib module"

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
        self.deterministic = deterministic
        saved = checkpoint_config(path) if path else {}
        space = getattr(self.module, "observation_space", None)
        self._set_layout(
            scenario,
            saved.get("action_repeat", 1),
            decision_interval,
            saved.get("max_partners") or getattr(scenario, "max_partners", None),
            None if space is None else space.shape,
        )
        self._dist_cls = self.module.get_inference_action_dist_cls()

    def reset(self, seed: int | None = None) -> None:
        """Forget the held action; reseed sampling."""
        super().reset(seed)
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

    def forward(self, obs: np.ndarray) -> np.ndarray:
        """The module's action for ``(M, obs_dim)`` observations (:meth:`actions`)."""
        return self.actions(obs)
