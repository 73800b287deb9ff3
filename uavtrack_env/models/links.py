"""The radio links between the UAVs: which message reaches whom (docs/model.md §8.1).

Every step each UAV broadcasts one message: its scan (its position, the measurement and whether
it detected) and its own state (position, heading, speed). The message UAV ``j`` sends UAV ``i``
at step ``k`` is delivered if and only if

    |p_i(k) - p_j(k)| <= comm_range   and   u_ijk < p_link,

and it arrives ``comm_delay`` steps later. ``u_ijk`` is draw ``i N + j`` of step ``k`` in the
env's link stream: a counter-based stream (``models.rng``) of its own key, derived from the
episode key with :data:`LINK_SALT`, so a lossy network takes no number from the truth, the scans
or the resets (every other draw is the one a perfect network sees), and env ``b`` of a batch
sees the links a lone env seeded alike sees. The draws are independent over pairs, directions
and steps (a Bernoulli erasure channel); the range test is symmetric.

With ``p_link = 1`` no draw is taken (every ``u < 1``); with ``comm_range = inf`` every pair is
in range.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import rng

#: Salt of the link stream's key: ``rng.derive_keys(episode key, LINK_SALT)``
LINK_SALT = 0x11A4


@njit(cache=True, error_model="numpy")
def link_key(key):
    """The link stream's key of an env's episode key (``rng.derive_keys(key, LINK_SALT)``, one env)."""
    return rng.derive_key_one(key, np.uint64(LINK_SALT))


@njit(cache=True, error_model="numpy")
def deliver_one(lkey, step, uav, comm_range, p_link, out) -> int:
    """Fill ``out`` ``(N, N)`` bool: ``out[i, j]`` True where UAV ``i`` gets UAV ``j``'s message of
    step ``step`` (``uav`` ``(N, 2)`` the positions it was sent from; the diagonal is True, a
    UAV's own scan); returns the messages delivered between distinct UAVs."""
    N = uav.shape[0]
    counter = np.uint64(step) * np.uint64(N * N)
    r2 = comm_range * comm_range
    n = 0
    for i in range(N):
        out[i, i] = True
        for j in range(N):
            if j == i:
                continue
            dx, dy = uav[i, 0] - uav[j, 0], uav[i, 1] - uav[j, 1]
            ok = dx * dx + dy * dy <= r2
            if ok and p_link < 1.0:
                ok = rng.uniform_one(lkey, counter, i * N + j) < p_link
            out[i, j] = ok
            n += ok
    return n


def deliveries(keys: np.ndarray, step: int, uav: np.ndarray, *, comm_range: float, p_link: float) -> np.ndarray:
    """``(B, N, N)`` bool, :func:`deliver_one` of every env (``keys`` ``(B,)`` episode keys,
    ``uav`` ``(B, N, 2)``): the links of step ``step`` as the World's step draws them."""
    keys = np.ascontiguousarray(keys, dtype=np.uint64)
    uav = np.ascontiguousarray(uav, dtype=np.float64)
    out = np.empty(uav.shape[:2] + (uav.shape[1],), dtype=bool)
    for b in range(len(keys)):
        deliver_one(np.uint64(link_key(keys[b])), int(step), uav[b], float(comm_range), float(p_link), out[b])
    return out
