"""An RLlib RLModule (torch, new API stack) built like SB3's ``MlpPolicy`` with the partner-set
extractor, so the two trainers train the same network:

    features = PartnerSet(obs)                  training.partner_set, shared by policy and value
    mean     = Linear(MLP_pi(features))         net_arch tanh layers, then the action layer
    value    = Linear(MLP_vf(features))
    log_std  = one free parameter per action    state-independent, starts at log_std_init

The action distribution is RLlib's ``TorchDiagGaussian`` on ``[mean, log_std]``. Weights start
as SB3 starts them (orthogonal: gain sqrt 2 for the extractor and the hidden layers, 0.01 for the
action layer, 1 for the value layer; zero biases), and the extractor is shared by the policy and
the value function, as SB3's default ``share_features_extractor=True``. With
``features_extractor=""`` the features are the flat observation.

``model_config`` (a dict): ``max_partners``, ``hidden`` (partner encoder width), ``net_arch``,
``log_std_init``, ``features_extractor``.
"""

from __future__ import annotations

import math

import torch
from ray.rllib.core.columns import Columns
from ray.rllib.core.rl_module.apis.value_function_api import ValueFunctionAPI
from ray.rllib.core.rl_module.torch import TorchRLModule
from torch import nn

from .partner_set import PartnerSet, check_padded_shape

#: model_config keys and their defaults
DEFAULTS = {"max_partners": 0, "hidden": 32, "net_arch": [64, 64], "log_std_init": -0.5, "features_extractor": ""}


def _mlp(n_in: int, sizes) -> tuple[nn.Sequential, int]:
    layers = []
    for n in sizes:
        layers += [nn.Linear(n_in, n), nn.Tanh()]
        n_in = n
    return nn.Sequential(*layers), n_in


def _ortho(module: nn.Module, gain: float) -> None:
    for m in module.modules():
        if isinstance(m, nn.Linear):
            nn.init.orthogonal_(m.weight, gain=gain)
            nn.init.zeros_(m.bias)


class PartnerSetModule(TorchRLModule, ValueFunctionAPI):
    """Policy and value networks on the (padded) observation; see the module docstring."""

    def setup(self):
        """Build the layers from ``model_config`` (called by RLlib's constructor)."""
        # RLlib adds keys of its own (e.g. vf_share_layers): only DEFAULTS' keys are read
        given = self.model_config or {}
        cfg = {k: given.get(k, v) for k, v in DEFAULTS.items()}
        obs_len = self.observation_space.shape[0]
        if cfg["features_extractor"] == "partner_set":
            check_padded_shape(self.observation_space.shape, cfg["max_partners"])
            self.features = PartnerSet(cfg["max_partners"], cfg["hidden"])
            n_feat = self.features.features_dim
        elif cfg["features_extractor"] == "":
            self.features = nn.Identity()
            n_feat = obs_len
        else:
            raise ValueError(f"features_extractor must be '' or 'partner_set', got {cfg['features_extractor']!r}")
        n_act = self.action_space.shape[0]
        self.pi_net, n_pi = _mlp(n_feat, cfg["net_arch"])
        self.vf_net, n_vf = _mlp(n_feat, cfg["net_arch"])
        self.action_net = nn.Linear(n_pi, n_act)
        self.value_net = nn.Linear(n_vf, 1)
        self.log_std = nn.Parameter(torch.full((n_act,), float(cfg["log_std_init"])))
        for part, gain in (
            (self.features, math.sqrt(2)),
            (self.pi_net, math.sqrt(2)),
            (self.vf_net, math.sqrt(2)),
            (self.action_net, 0.01),
            (self.value_net, 1.0),
        ):
            _ortho(part, gain)

    def _dist_inputs(self, features: torch.Tensor) -> torch.Tensor:
        mean = self.action_net(self.pi_net(features))
        return torch.cat([mean, self.log_std.expand_as(mean)], dim=-1)

    def _forward(self, batch, **kwargs):
        """Inference and exploration: the Gaussian's ``[mean, log_std]``."""
        return {Columns.ACTION_DIST_INPUTS: self._dist_inputs(self.features(batch[Columns.OBS]))}

    def _forward_train(self, batch, **kwargs):
        """Training: also the features, which ``compute_values`` reuses."""
        feats = self.features(batch[Columns.OBS])
        return {Columns.ACTION_DIST_INPUTS: self._dist_inputs(feats), Columns.EMBEDDINGS: feats}

    def compute_values(self, batch, embeddings=None):
        """``(M,)`` state values (from the training forward's features when given)."""
        feats = self.features(batch[Columns.OBS]) if embeddings is None else embeddings
        return self.value_net(self.vf_net(feats)).squeeze(-1)


def sb3_style_learner():
    """RLlib's PPO torch Learner with SB3's two remaining habits (``--sb3-update``): advantages
    standardised per minibatch (RLlib: once over the whole batch) and Adam with ``eps=1e-5``
    (RLlib: torch's 1e-8). A function, so that RLlib's learner classes load only when asked."""
    from ray.rllib.algorithms.ppo.torch.ppo_torch_learner import PPOTorchLearner
    from ray.rllib.evaluation.postprocessing import Postprocessing

    class SB3StylePPOLearner(PPOTorchLearner):
        """PPO with SB3's per-minibatch advantage standardisation and Adam eps."""

        def configure_optimizers_for_module(self, module_id, config=None):
            """One Adam (eps 1e-5) over the module's parameters, at the configured lr."""
            params = self.get_parameters(self._module[module_id])
            self.register_optimizer(
                module_id=module_id,
                optimizer=torch.optim.Adam(params, eps=1e-5),
                params=params,
                lr_or_lr_schedule=config.lr,
            )

        def compute_loss_for_module(self, *, module_id, config, batch, fwd_out):
            """The PPO loss on this minibatch's advantages standardised over its valid rows."""
            adv = batch[Postprocessing.ADVANTAGES]
            valid = batch[Columns.LOSS_MASK] if Columns.LOSS_MASK in batch else torch.ones_like(adv, dtype=torch.bool)
            a = adv[valid]
            # SB3: (adv - mean) / (std + 1e-8), torch's unbiased std
            std_adv = (adv - a.mean()) / (a.std() + 1e-8) if a.numel() > 1 else adv
            batch = {**batch, Postprocessing.ADVANTAGES: std_adv}
            return super().compute_loss_for_module(module_id=module_id, config=config, batch=batch, fwd_out=fwd_out)

    return SB3StylePPOLearner
