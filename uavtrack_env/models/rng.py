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

Stream layout
-------------
Every number an env draws is named by its key and a draw index, so two consumers
that used the same index would see the same number. The indices are therefore
laid out once, here:

* **Steps.** Step ``t`` (counting from 1) of an episode owns the indices
  ``t * STEP_STRIDE + 1 ... (t + 1) * STEP_STRIDE`` of the episode key; the scans at
  a reset use the block of ``t = 0``. Inside a block each consumer owns one stream of
  :data:`STREAMS`, ``name -> (offset, size)``: draw ``k < size`` of a stream is index
  ``t * STEP_STRIDE + offset + k + 1``. ``"truth"``: the true target's process noise
  (2 axes times at most 3 states, 6 of its 16 draws for the Singer model); ``"scan"``:
  range and bearing noise, 2 per UAV; ``"detect"``: one detection uniform per UAV.
  A stream's size counts uniforms: a normal costs one (Box-Muller on pairs, and every
  stream draws an even number of normals). :func:`check_streams` proves at import
  that the streams are disjoint and end inside the stride; the scan and detect
  streams fix :data:`MAX_UAVS`, the largest team a step can serve.
* **Resets.** The start of an episode draws one block of :func:`reset_draws` normals
  from a second key, ``derive_keys(episode key, RESET_SALT)``, so resets never share
  a number with steps. :func:`reset_layout` slices that block: start positions,
  start headings, the target's start position, the cue.
* **Links.** A lossy network (``models.links``) draws from a third key,
  ``derive_keys(episode key, links.LINK_SALT)``: draw ``i N + j`` after ``step * N**2`` decides
  the message UAV ``j`` sends UAV ``i`` at that step, so links never share a number with steps or
  resets, and a perfect network draws nothing.

The offsets are frozen, not tidy: moving one changes every trajectory, every seeded
test and every published result. The compiled kernels read these constants when
numba compiles them, and numba's own cache does not notice a change in another
module; the package's import-time check (``uavtrack_env/numba_cache.py``) does: an
edit here drops the package's numba cache, so it costs one recompile. Only a cache
kept elsewhere (``NUMBA_CACHE_DIR``) is left to you to clear.
"""

from __future__ import annotations

import numpy as np
from numba import njit, vectorize

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S11 = (np.uint64(s) for s in (30, 27, 31, 11))
_TWO53 = 1.0 / 9007199254740992.0  # 2**-53

#: Draws reserved for one simulation step of one env; every stream ends inside it.
STEP_STRIDE = 1 << 12
#: The largest team a step's block can serve (the scan stream takes 2 draws per UAV).
MAX_UAVS = 1016
#: One step's streams, ``name -> (offset, size)`` in draws (see the module docstring).
STREAMS = {
    "truth": (0, 16),
    "scan": (16, 2 * MAX_UAVS),
    "detect": (2048, MAX_UAVS),
}
#: Offsets of the streams inside a step's block (the kernels add them to the step's counter).
TRUTH_STREAM = STREAMS["truth"][0]
SCAN_STREAM = STREAMS["scan"][0]
DETECT_STREAM = STREAMS["detect"][0]
#: Salt of the reset key: ``derive_keys(episode key, RESET_SALT)`` draws the start of an episode.
RESET_SALT = 0x5EED
#: The reset block, in order: (name, draws per UAV, fixed draws).
_RESET_BLOCKS = (("start_xy", 2, 0), ("start_heading", 1, 0), ("target_xy", 0, 2), ("cue_xy", 0, 2))


def check_streams(streams: dict, stride: int = STEP_STRIDE) -> None:
    """Raise ``ValueError`` unless the ``name -> (offset, size)`` streams are disjoint and fit in ``stride``."""
    spans = []
    for name, span in streams.items():
        if not (isinstance(span, tuple) and len(span) == 2 and all(isinstance(v, int) for v in span)):
            raise ValueError(f"stream {name!r}: expected an (offset, size) pair of ints, got {span!r}")
        offset, size = span
        if offset < 0 or size < 1:
            raise ValueError(f"stream {name!r}: offset {offset} must be >= 0 and size {size} >= 1")
        if offset + size > stride:
            raise ValueError(f"stream {name!r} ends at draw {offset + size}, past the step stride {stride}")
        spans.append((offset, size, name))
    spans.sort()
    for (o1, s1, n1), (o2, _, n2) in zip(spans, spans[1:]):
        if o1 + s1 > o2:
            raise ValueError(f"streams {n1!r} [{o1}, {o1 + s1}) and {n2!r} [{o2}, ...) overlap")


def _check_team_size(n_uavs) -> None:
    if not isinstance(n_uavs, (int, np.integer)) or isinstance(n_uavs, bool) or not 1 <= n_uavs <= MAX_UAVS:
        raise ValueError(f"n_uavs={n_uavs!r} must be an integer in [1, {MAX_UAVS}]")


def reset_layout(n_uavs: int) -> dict[str, slice]:
    """Where each quantity sits in the reset block of :func:`reset_draws` normals (N = ``n_uavs``).

    ``"start_xy"``: ``[0, 2N)`` (UAV i's x, y at ``2i, 2i + 1``); ``"start_heading"``:
    ``[2N, 3N)``; ``"target_xy"``: ``[3N, 3N + 2)``; ``"cue_xy"``: ``[3N + 2, 3N + 4)``.
    """
    _check_team_size(n_uavs)
    out, start = {}, 0
    for name, per_uav, fixed in _RESET_BLOCKS:
        stop = start + per_uav * int(n_uavs) + fixed
        out[name] = slice(start, stop)
        start = stop
    return out


def reset_draws(n_uavs: int) -> int:
    """Normals drawn at a reset of an env with ``n_uavs`` UAVs (``3 N + 4``)."""
    return reset_layout(n_uavs)["cue_xy"].stop


check_streams(STREAMS)
if STREAMS["scan"][1] < 2 * MAX_UAVS or STREAMS["detect"][1] < MAX_UAVS:
    raise ValueError(f"the scan and detect streams must serve MAX_UAVS={MAX_UAVS} UAVs: {STREAMS}")


def _splitmix(z):
    # the SplitMix64 finaliser, on uint64 (wrap-around arithmetic is intended); written
    # once and compiled twice below, for the kernels' scalars and for arrays
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


_mix1 = njit(cache=True, error_model="numpy")(_splitmix)
_mix = vectorize(["uint64(uint64)"], cache=True)(_splitmix)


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
def derive_key_one(key, salt):
    """:func:`derive_keys` of one key and salt (uint64 scalars), in compiled code."""
    return _mix1(_mix1(key ^ _M2) + salt * _GOLDEN)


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
