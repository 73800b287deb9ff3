"""The partner-set features extractor for SB3 (defined in ``baselines.extractor``, below both
policies and training, so that loading a model needs no training code)."""

from baselines.extractor import PartnerSetExtractor, policy_kwargs

__all__ = ["PartnerSetExtractor", "policy_kwargs"]
