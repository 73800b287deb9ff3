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


def uniform(keys: np.ndarray, counter: np.ndarray, n: int) -> np.ndarray:
    """``(B, n)`` uniforms in [0, 1) for draw indices ``counter[b] + 0..n-1`` of each key."""
    idx = np.asarray(counter, dtype=np.uint64)[:, None] + np.arange(n, dtype=np.uint64)
    with np.errstate(over="ignore"):
        z = _mix(keys[:, None] + (idx + np.uint64(1)) * _GOLDEN)
    return (z >> _S11).astype(np.float64) * _TWO53


def normal(keys: np.ndarray, counter: np.ndarray, n: int) -> np.ndarray:
    """``(B, n)`` standard normals (Box-Muller on ``2 * ceil(n/2)`` uniforms)."""
    m = (n + 1) // 2
    u = uniform(keys, counter, 2 * m)
    rad = np.sqrt(-2.0 * np.log1p(-u[:, :m]))  # 1 - u lies in (0, 1], so the log is finite
    ang = 2.0 * np.pi * u[:, m:]
    return np.concatenate([rad * np.cos(ang), rad * np.sin(ang)], axis=1)[:, :n]
