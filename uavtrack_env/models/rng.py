"""Counter-based random numbers, one independent stream per environment.

Why not one ``numpy.random.Generator`` per environment? Drawing from B generators
needs a Python loop over the batch on every step. A counter-based generator turns
``(key of env b, draw index)`` into a number with a few vectorised integer
operations, so a batch of 4096 envs draws in one call, and env ``b`` of a batch
sees exactly the numbers a single env with the same seed sees. That is what
makes the vector env and the PettingZoo env produce identical trajectories.

The mixer is SplitMix64 (Steele, Lea, Flood 2014): ``mix(key + n * golden)``,
a full-period generator that passes BigCrush. Keys come from
``numpy.random.SeedSequence`` so nearby seeds give unrelated streams.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S11 = (np.uint64(s) for s in (30, 27, 31, 11))
_TWO53 = 1.0 / 9007199254740992.0  # 2**-53

#: Draws reserved for one simulation step of one env; every stream offset is below it.
STEP_STRIDE = 1 << 12


def _mix(z: np.ndarray) -> np.ndarray:
    """SplitMix64 finaliser on uint64 arrays (wrap-around arithmetic is intended)."""
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


def keys_from_seeds(seeds) -> np.ndarray:
    """One 64-bit stream key per seed (``None`` draws fresh OS entropy)."""
    out = np.empty(len(seeds), dtype=np.uint64)
    for i, s in enumerate(seeds):
        out[i] = np.random.SeedSequence(s).generate_state(1, dtype=np.uint64)[0]
    return out


def derive_keys(keys: np.ndarray, salt: np.ndarray | int) -> np.ndarray:
    """New keys from old ones and a salt (e.g. the episode index), vectorised."""
    with np.errstate(over="ignore"):
        return _mix(_mix(keys ^ _M2) + np.asarray(salt, dtype=np.uint64) * _GOLDEN)


@njit(cache=True, error_model="numpy")
def _mix1(z):
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@njit(cache=True, error_model="numpy")
def uniform_one(key, counter, k):
    """Draw ``k`` after ``counter`` of one key (the scalar form the batched calls and kernels share)."""
    z = _mix1(key + (counter + np.uint64(k) + np.uint64(1)) * _GOLDEN)
    return np.float64(z >> _S11) * _TWO53


@njit(cache=True, error_model="numpy")
def normal_into(key, counter, out):
    """Fill ``out`` with standard normals: Box-Muller on ``2 * ceil(n/2)`` uniforms, cosines first."""
    n = out.shape[0]
    m = (n + 1) // 2
    for k in range(m):
        rad = np.sqrt(-2.0 * np.log1p(-uniform_one(key, counter, k)))  # 1 - u in (0, 1]: finite log
        ang = 2.0 * np.pi * uniform_one(key, counter, m + k)
        out[k] = rad * np.cos(ang)
        if m + k < n:
            out[m + k] = rad * np.sin(ang)


@njit(cache=True, error_model="numpy")
def _uniform_batch(keys, counter, out):
    for b in range(out.shape[0]):
        for k in range(out.shape[1]):
            out[b, k] = uniform_one(keys[b], counter[b], k)


@njit(cache=True, error_model="numpy")
def _normal_batch(keys, counter, out):
    for b in range(out.shape[0]):
        normal_into(keys[b], counter[b], out[b])


def _counters(counter, shape) -> np.ndarray:
    c = np.asarray(counter, dtype=np.uint64)
    return c if c.shape == shape and c.flags.c_contiguous else np.ascontiguousarray(np.broadcast_to(c, shape))


def uniform(keys: np.ndarray, counter: np.ndarray, n: int) -> np.ndarray:
    """``(B, n)`` uniforms in [0, 1) for draw indices ``counter[b] + 0..n-1`` of each key.

    Draw ``k`` of key ``K`` is ``mix(K + (counter + k + 1) * golden) >> 11`` scaled by 2^-53.
    """
    keys = np.ascontiguousarray(keys, dtype=np.uint64)
    out = np.empty((len(keys), n))
    _uniform_batch(keys, _counters(counter, keys.shape), out)
    return out


def normal(keys: np.ndarray, counter: np.ndarray, n: int) -> np.ndarray:
    """``(B, n)`` standard normals: Box-Muller on ``2 * ceil(n/2)`` uniforms, cosines first."""
    keys = np.ascontiguousarray(keys, dtype=np.uint64)
    out = np.empty((len(keys), n))
    _normal_batch(keys, _counters(counter, keys.shape), out)
    return out
