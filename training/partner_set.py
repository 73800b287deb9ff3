"""The partner-set pooling (moved to ``baselines.partner_set``, below both policies and training,
so that loading a model needs no training code); re-exported here for the RLlib module."""

from baselines.partner_set import (
    PartnerSet,
    check_padded_shape,
    check_partner_set,
    features_dim,
    partner_encoder,
    pool_partners,
)

__all__ = ["PartnerSet", "check_padded_shape", "check_partner_set", "features_dim", "partner_encoder", "pool_partners"]
