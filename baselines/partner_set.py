"""The partner-set pooling in plain torch: what SB3's ``PartnerSetExtractor`` and the RLlib
``PartnerSetModule`` both run, so the two trainers (and loading a trained model, which needs
no training code) share one definition of the features.

    h_k   = phi(partner_k)                          one small MLP shared by every slot
    pool  = [masked mean_k h_k, masked max_k h_k]   over the present slots only
    feat  = [own features, pool, n_partners / K]

(``baselines.extractor`` explains the design.) Only torch and ``uavtrack_env`` are imported here,
so the RLlib venv, which has no Stable-Baselines3, can use it.
"""

from __future__ import annotations

import torch
from torch import nn

from uavtrack_env.observations import OWN_DIM, PARTNER_DIM, obs_dim


def check_partner_set(max_partners, hidden) -> None:
    """``ValueError`` naming the value unless ``max_partners`` and ``hidden`` are integers >= 1."""
    if not isinstance(max_partners, int) or isinstance(max_partners, bool) or max_partners < 1:
        raise ValueError(f"max_partners={max_partners!r} must be an integer >= 1")
    if not isinstance(hidden, int) or isinstance(hidden, bool) or hidden < 1:
        raise ValueError(f"hidden={hidden!r} must be a positive integer")


def check_padded_shape(shape, max_partners: int) -> None:
    """``ValueError`` unless ``shape`` is the padded observation's ``(8 + 4 K,)``."""
    expected = (obs_dim(1, max_partners),)
    if tuple(shape) != expected:
        raise ValueError(
            f"observation space of shape {tuple(shape)} is not the padded "
            f"layout with max_partners={max_partners} (expected {expected}); build the env "
            f"with max_partners={max_partners}"
        )


def partner_encoder(hidden: int) -> nn.Sequential:
    """The per-partner MLP ``phi``: ``Linear(3, hidden), Tanh, Linear(hidden, hidden), Tanh``."""
    return nn.Sequential(nn.Linear(PARTNER_DIM, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh())


def features_dim(hidden: int) -> int:
    """Length of the pooled features: own block, mean and max of the encodings, the count."""
    return OWN_DIM + 2 * hidden + 1


def pool_partners(obs: torch.Tensor, max_partners: int, encoder: nn.Module) -> torch.Tensor:
    """``(M, 8 + 4K)`` padded observations -> ``(M, features_dim)`` features through ``encoder``."""
    K = max_partners
    own = obs[:, :OWN_DIM]
    blocks = obs[:, OWN_DIM : OWN_DIM + PARTNER_DIM * K].reshape(-1, K, PARTNER_DIM)
    present = (obs[:, OWN_DIM + PARTNER_DIM * K :] > 0.5).unsqueeze(-1)  # (M, K, 1)
    # absent slots are replaced before the encoder too: a NaN there must not reach the gradients
    h = encoder(torch.where(present, blocks, torch.zeros_like(blocks)))
    count = present.sum(dim=1).to(obs.dtype)  # (M, 1)
    mean = torch.where(present, h, torch.zeros_like(h)).sum(dim=1) / count.clamp(min=1.0)
    mx = torch.where(present, h, torch.full_like(h, -torch.inf)).amax(dim=1)
    mx = torch.where(count > 0, mx, torch.zeros_like(mx))  # a lone UAV: no partner to pool
    return torch.cat([own, mean, mx, count / K], dim=1)


class PartnerSet(nn.Module):
    """The pooling as a module: ``partner`` (the encoder) and ``max_partners`` K.

    Its state_dict keys (``partner.0.weight`` ...) are the ones of SB3's extractor, so the
    weights of one load into the other.
    """

    def __init__(self, max_partners: int, hidden: int = 32):
        check_partner_set(max_partners, hidden)
        super().__init__()
        self.max_partners = max_partners
        self.features_dim = features_dim(hidden)
        self.partner = partner_encoder(hidden)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """``(M, 8 + 4K)`` observations -> ``(M, features_dim)`` features."""
        return pool_partners(obs, self.max_partners, self.partner)
