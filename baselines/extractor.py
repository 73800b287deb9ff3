"""A features extractor for the padded observation that does not depend on partner order.

The padded observation (``uavtrack_env.observations``, ``max_partners = K``) is the own block
(8 entries), K partner slots of 3 entries and K presence flags. :class:`PartnerSetExtractor`
treats the partners as a *set*:

    h_k   = phi(partner_k)                          one small MLP shared by every slot
    pool  = [masked mean_k h_k, masked max_k h_k]   over the present slots only
    feat  = [own features, pool, n_partners / K]

Mean and max are symmetric functions, so permuting the partner slots (blocks and flags
together) leaves ``feat`` unchanged up to the rounding of the mean's sum; absent slots go
through ``torch.where``, so whatever values they hold (even NaN) have no influence. The
partner count keeps the team size visible, which the mean alone would hide. SB3's
``net_arch`` MLPs (policy and value heads) run on ``feat``.

A deep-set pooling rather than attention: each partner block is already relative to the
UAV (bearing separation and range ratio seen from the target), the teams are a handful of
UAVs, and the pooled form costs one small matrix product per decision. Attention over
partners would have to earn its cost in RMSE, which has not been measured.

The computation itself lives in ``baselines.partner_set`` (plain torch, no SB3), which the RLlib
module (``training.rllib_module``) runs too. This module sits below both policies and training:
loading a trained model (``baselines.model_zip``) rebuilds it without importing ``training``.

    policy_kwargs = {"features_extractor_class": PartnerSetExtractor,
                     "features_extractor_kwargs": {"max_partners": 3}, "net_arch": [64, 64]}
"""

from __future__ import annotations

import gymnasium as gym
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

from .partner_set import check_padded_shape, check_partner_set, features_dim, partner_encoder, pool_partners


class PartnerSetExtractor(BaseFeaturesExtractor):
    """Own features joined with a masked, symmetric pooling of per-partner encodings.

    Args:
        observation_space: ``Box((8 + 4 max_partners,))``, the padded layout.
        max_partners: partner slots K of that layout.
        hidden: width of the shared partner encoder (two layers).
    """

    def __init__(self, observation_space: gym.spaces.Box, max_partners: int, hidden: int = 32):
        check_partner_set(max_partners, hidden)
        check_padded_shape(observation_space.shape, max_partners)
        super().__init__(observation_space, features_dim(hidden))
        self.max_partners = max_partners
        # the attribute name fixes the state_dict keys (features_extractor.partner.*) that saved
        # models and baselines.actor.FastActor read: keep it
        self.partner = partner_encoder(hidden)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """``(M, 8 + 4K)`` observations -> ``(M, features_dim)`` features."""
        return pool_partners(obs, self.max_partners, self.partner)


def policy_kwargs(max_partners: int, hidden: int = 32, net_arch=(64, 64), **extra) -> dict:
    """SB3 ``policy_kwargs`` for a PPO ``MlpPolicy`` on the padded layout with this extractor."""
    return {
        "features_extractor_class": PartnerSetExtractor,
        "features_extractor_kwargs": {"max_partners": int(max_partners), "hidden": int(hidden)},
        "net_arch": list(net_arch),
        **extra,
    }
