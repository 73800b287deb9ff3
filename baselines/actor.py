"""The deterministic action of a trained SB3 policy in float32 numba kernels (:class:`FastActor`).

SB3's ``predict`` costs a few hundred µs per call on a handful of rows (tensor conversion,
distribution objects, torch dispatch). For the deterministic action of the architectures
uavtrack trains (a flatten or ``partner_set`` features extractor, a Linear / Tanh / ReLU policy
MLP, a Gaussian mean head) :class:`FastActor` recomputes the same mean in float32 numba kernels
from weights copied once, equal to ``predict``'s up to float32 rounding (not bit for bit: the
sums run in another order); any other architecture, and sampling, still go through ``predict``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from uavtrack_env.observations import OWN_DIM, PARTNER_DIM, obs_dim

#: torch activation modules the kernel knows, by class name -> its code in the layer table
_ACTIVATIONS = {"Tanh": 1, "ReLU": 2}


def _layer_table(seq):
    """An ``nn.Sequential`` of Linear layers, each optionally followed by one known activation,
    packed for :func:`_dense_chain`: ``(params, meta)`` with meta rows ``(n_in, n_out,
    activation, offset)`` and, at ``offset``, ``W^T`` (n_in x n_out) then the bias. ``None`` for
    any other module, so that the caller falls back to SB3 rather than guess."""
    from torch import nn

    if type(seq) is not nn.Sequential:
        return None
    layers = []
    for m in seq:
        if type(m) is nn.Linear:
            w = m.weight.detach().cpu().numpy().astype(np.float32)
            b = (
                m.bias.detach().cpu().numpy().astype(np.float32)
                if m.bias is not None
                else np.zeros(w.shape[0], np.float32)
            )
            layers.append([w, b, 0])
        elif (
            type(m).__module__.startswith("torch.nn")
            and type(m).__name__ in _ACTIVATIONS
            and layers
            and layers[-1][2] == 0
        ):
            layers[-1][2] = _ACTIVATIONS[type(m).__name__]
        else:
            return None
    params, meta, off = [], [], 0
    for w, b, act in layers:
        n_out, n_in = w.shape
        params += [np.ascontiguousarray(w.T).ravel(), b]
        meta.append((n_in, n_out, act, off))
        off += n_in * n_out + n_out
    return (np.concatenate(params) if params else np.zeros(0, np.float32)), np.array(meta, np.int64).reshape(-1, 4)


@njit(cache=True, inline="always")
def _tanh(x):
    """float32 tanh as the ratio of two polynomials (Eigen's and MLAS's fit; within ~5e-7 of
    tanh): plain arithmetic, so a loop over it vectorises, where libm's ``tanhf`` is a scalar
    call (three quarters of the forward's time at N = 4)."""
    x = min(max(x, np.float32(-7.9053111)), np.float32(7.9053111))
    x2 = x * x
    p = x2 * np.float32(-2.76076847742355e-16) + np.float32(2.00018790482477e-13)
    p = x2 * p + np.float32(-8.60467152213735e-11)
    p = x2 * p + np.float32(5.12229709037114e-08)
    p = x2 * p + np.float32(1.48572235717979e-05)
    p = x2 * p + np.float32(6.37261928875436e-04)
    p = x2 * p + np.float32(4.89352455891786e-03)
    q = x2 * np.float32(1.19825839466702e-06) + np.float32(1.18534705686654e-04)
    q = x2 * q + np.float32(2.26843463243900e-03)
    q = x2 * q + np.float32(4.89352518554385e-03)
    return x * p / q


@njit(cache=True)
def _dense_chain(x, params, meta):
    """``(M, n)`` float32 rows through the packed layers of :func:`_layer_table`."""
    h = x
    for layer in range(meta.shape[0]):
        n_in, n_out, act, off = meta[layer, 0], meta[layer, 1], meta[layer, 2], meta[layer, 3]
        out = np.empty((h.shape[0], n_out), np.float32)
        w = params[off : off + n_in * n_out].reshape(n_in, n_out)
        b = params[off + n_in * n_out : off + n_in * n_out + n_out]
        for m in range(h.shape[0]):
            acc = b.copy()  # a local row: the loop over j vectorises (no aliasing with out)
            for i in range(n_in):
                v = h[m, i]
                for j in range(n_out):
                    acc[j] += v * w[i, j]
            if act == 1:
                for j in range(n_out):
                    acc[j] = _tanh(acc[j])
            elif act == 2:
                for j in range(n_out):
                    acc[j] = max(acc[j], np.float32(0.0))
            out[m] = acc
        h = out
    return h


@njit(cache=True)
def _partner_set(x, K, params, meta):
    """``baselines.extractor.PartnerSetExtractor.forward`` on ``(M, 8 + 4K)`` float32 rows: the
    encoder runs on the present slots only (absent ones, whatever they hold, never enter)."""
    M = x.shape[0]
    flags = OWN_DIM + PARTNER_DIM * K
    H = meta[meta.shape[0] - 1, 1]
    n = 0
    for m in range(M):
        for k in range(K):
            if x[m, flags + k] > 0.5:
                n += 1
    blocks = np.empty((n, PARTNER_DIM), np.float32)
    n = 0
    for m in range(M):
        for k in range(K):
            if x[m, flags + k] > 0.5:
                for c in range(PARTNER_DIM):
                    blocks[n, c] = x[m, OWN_DIM + PARTNER_DIM * k + c]
                n += 1
    h = _dense_chain(blocks, params, meta)
    feat = np.empty((M, OWN_DIM + 2 * H + 1), np.float32)
    n = 0
    for m in range(M):
        for c in range(OWN_DIM):
            feat[m, c] = x[m, c]
        count = 0
        for j in range(H):
            feat[m, OWN_DIM + j] = 0.0
            feat[m, OWN_DIM + H + j] = -np.inf
        for k in range(K):  # slot order, as torch's sum over the slot axis
            if x[m, flags + k] > 0.5:
                for j in range(H):
                    feat[m, OWN_DIM + j] += h[n, j]
                    feat[m, OWN_DIM + H + j] = max(feat[m, OWN_DIM + H + j], h[n, j])
                n += 1
                count += 1
        for j in range(H):
            feat[m, OWN_DIM + j] /= np.float32(max(count, 1))
            if count == 0:  # a lone UAV: no partner to pool
                feat[m, OWN_DIM + H + j] = 0.0
        feat[m, OWN_DIM + 2 * H] = np.float32(count) / np.float32(K)
    return feat


@njit(cache=True)
def _clipped(a, low, high):
    for m in range(a.shape[0]):
        for j in range(a.shape[1]):
            a[m, j] = min(max(a[m, j], low[j]), high[j])
    return a


class FastActor:
    """The deterministic action of an SB3 ``ActorCriticPolicy`` without torch (numba kernels).

    ``features -> mlp_extractor.policy_net -> action_net`` in float32, then clipped to the Box
    action space's bounds as SB3's ``predict`` does when ``squash_output`` is off. The weights
    are copied when the actor is built: a model trained further afterwards needs a new actor.
    Build with :meth:`from_sb3`, which returns ``None`` for an architecture it does not
    reproduce exactly.
    """

    def __init__(self, partners: int, partner_table, table, low, high, obs_dim_: int):
        self.partners = int(partners)  # K of the partner-set extractor; 0: a flatten extractor
        self.partner_table = partner_table
        self.table = table
        self.low, self.high = low, high
        self.obs_dim = int(obs_dim_)

    @classmethod
    def from_sb3(cls, policy) -> FastActor | None:
        """The actor for an SB3 policy object, or ``None`` if its architecture is not one it knows."""
        from gymnasium import spaces
        from stable_baselines3.common.distributions import DiagGaussianDistribution
        from stable_baselines3.common.policies import ActorCriticPolicy
        from stable_baselines3.common.torch_layers import FlattenExtractor, MlpExtractor
        from torch import nn

        # exact types only: a subclass may override any step of the forward pass
        if type(policy) is not ActorCriticPolicy or policy.squash_output:
            return None
        if type(policy.action_dist) is not DiagGaussianDistribution or type(policy.mlp_extractor) is not MlpExtractor:
            return None
        obs_space, act_space = policy.observation_space, policy.action_space
        if not (
            type(obs_space) is spaces.Box
            and len(obs_space.shape) == 1
            and type(act_space) is spaces.Box
            and len(act_space.shape) == 1
        ):
            return None
        if type(policy.action_net) is not nn.Linear:
            return None
        # the policy MLP then the mean head (no activation) as one layer table
        table = _layer_table(nn.Sequential(*policy.mlp_extractor.policy_net, policy.action_net))
        from .extractor import PartnerSetExtractor

        fe = policy.pi_features_extractor
        K, partner_table = 0, (np.zeros(0, np.float32), np.zeros((0, 4), np.int64))
        if type(fe) is PartnerSetExtractor:
            K = getattr(fe, "max_partners", None)
            partner_table = _layer_table(getattr(fe, "partner", None))
            if (
                not isinstance(K, int)
                or K < 1
                or partner_table is None
                or len(partner_table[1]) == 0
                or obs_space.shape[0] != obs_dim(1, K)
                or partner_table[1][0, 0] != PARTNER_DIM
            ):
                return None
        elif type(fe) is not FlattenExtractor:
            return None
        if table is None:
            return None
        low = np.ascontiguousarray(act_space.low, np.float32)
        high = np.ascontiguousarray(act_space.high, np.float32)
        return cls(K, partner_table, table, low, high, obs_space.shape[0])

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """``(M, obs_dim)`` observations -> ``(M, act_dim)`` float32 clipped mean actions."""
        x = np.ascontiguousarray(obs, dtype=np.float32)  # SB3's preprocessing of a Box observation
        if x.ndim != 2 or x.shape[1] != self.obs_dim:
            raise ValueError(f"observations of shape {x.shape} for an actor that expects (M, {self.obs_dim})")
        if self.partners:
            x = _partner_set(x, self.partners, *self.partner_table)
        return _clipped(_dense_chain(x, *self.table), self.low, self.high)
