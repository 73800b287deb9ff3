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

    policy_kwargs = {"features_extractor_class": PartnerSetExtractor,
                     "features_extractor_kwargs": {"max_partners": 3}, "net_arch": [64, 64]}
"""

from __future__ import annotations

import gymnasium as gym
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from uavtrack_env.observations import OWN_DIM, PARTNER_DIM, obs_dim


class PartnerSetExtractor(BaseFeaturesExtractor):
    """Own features joined with a masked, symmetric pooling of per-partner encodings.

    Args:
        observation_space: ``Box((8 + 4 max_partners,))``, the padded layout.
        max_partners: partner slots K of that layout.
        hidden: width of the shared partner encoder (two layers).
    """

    def __init__(self, observation_space: gym.spaces.Box, max_partners: int, hidden: int = 32):
        if not isinstance(max_partners, int) or isinstance(max_partners, bool) or max_partners < 1:
            raise ValueError(f"max_partners={max_partners!r} must be an integer >= 1")
        if not isinstance(hidden, int) or isinstance(hidden, bool) or hidden < 1:
            raise ValueError(f"hidden={hidden!r} must be a positive integer")
        expected = (obs_dim(1, max_partners),)
        if tuple(observation_space.shape) != expected:
            raise ValueError(
                f"observation space of shape {tuple(observation_space.shape)} is not the padded "
                f"layout with max_partners={max_partners} (expected {expected}); build the env "
                f"with max_partners={max_partners}"
            )
        super().__init__(observation_space, OWN_DIM + 2 * hidden + 1)
        self.max_partners = max_partners
        self.partner = nn.Sequential(nn.Linear(PARTNER_DIM, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh())

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """``(M, 8 + 4K)`` observations -> ``(M, features_dim)`` features."""
        K = self.max_partners
        own = obs[:, :OWN_DIM]
        blocks = obs[:, OWN_DIM : OWN_DIM + PARTNER_DIM * K].reshape(-1, K, PARTNER_DIM)
        present = (obs[:, OWN_DIM + PARTNER_DIM * K :] > 0.5).unsqueeze(-1)  # (M, K, 1)
        # absent slots are replaced before the encoder too: a NaN there must not reach the gradients
        h = self.partner(torch.where(present, blocks, torch.zeros_like(blocks)))
        count = present.sum(dim=1).to(obs.dtype)  # (M, 1)
        mean = torch.where(present, h, torch.zeros_like(h)).sum(dim=1) / count.clamp(min=1.0)
        mx = torch.where(present, h, torch.full_like(h, -torch.inf)).amax(dim=1)
        mx = torch.where(count > 0, mx, torch.zeros_like(mx))  # a lone UAV: no partner to pool
        return torch.cat([own, mean, mx, count / K], dim=1)


def policy_kwargs(max_partners: int, hidden: int = 32, net_arch=(64, 64), **extra) -> dict:
    """SB3 ``policy_kwargs`` for a PPO ``MlpPolicy`` on the padded layout with this extractor."""
    return {
        "features_extractor_class": PartnerSetExtractor,
        "features_extractor_kwargs": {"max_partners": int(max_partners), "hidden": int(hidden)},
        "net_arch": list(net_arch),
        **extra,
    }
