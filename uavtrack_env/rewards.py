"""Team rewards computed from a World (one number per environment, shared by all UAVs).

- ``info_gain`` (default): the step change of ``log det`` of the position information,
  ``Y_pos = (P_pos)^-1`` (the inverse of the position block of the filter covariance).
  Summed over an episode it telescopes to the total information gathered, so it does not
  reward oscillating; it is negative on a step where prediction loses more than the scans add.
- ``fim_logdet``: ``log det J_N`` of the instantaneous position FIM at the UAVs' positions
  and the *estimated* target position: the paper's objective (docs/model.md §2).
- ``neg_position_error``: minus the estimate's position error in km. It uses the true
  target, so it is for ablations only: a deployed team cannot compute it.

Penalties (off by default): ``separation_penalty`` for each UAV pair closer than
``min_separation``, ``keepout_penalty`` for each UAV inside ``keepout_radius`` of the true
target. Everything is multiplied by ``reward_scale``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .models.sensors import information_entries

#: ``Scenario.reward`` -> the code compiled kernels branch on.
REWARD_CODES = {"info_gain": 0, "fim_logdet": 1, "neg_position_error": 2}


@njit(cache=True, error_model="numpy")
def info_logdet_one(P, pi, pj):
    """``log det (P_pos)^-1`` of one covariance (``-log`` of the position block's determinant)."""
    d = P[pi, pi] * P[pj, pj] - P[pi, pj] * P[pj, pi]
    return -np.log(max(d, 0.0))


@njit(cache=True, error_model="numpy")
def _info_logdet_batch(P, pi, pj, out):
    for b in range(P.shape[0]):
        out[b] = info_logdet_one(P[b], pi, pj)


def position_information_logdet(P: np.ndarray, model) -> np.ndarray:
    """``log det (P_pos)^-1`` per env ``(B,)``: the position information of the estimate."""
    P = np.ascontiguousarray(P, dtype=np.float64)
    out = np.empty(len(P))
    i, j = model.pos_idx
    _info_logdet_batch(P, i, j, out)
    return out


@njit(cache=True, error_model="numpy")
def reward_one(
    code,
    info_logdet,
    prev_info_logdet,
    x,
    pi,
    pj,
    uav,
    truth,
    a,
    inv_st2,
    min_separation,
    separation_penalty,
    keepout_radius,
    keepout_penalty,
    scale,
):
    """One env's team reward for the step just taken (``code`` from :data:`REWARD_CODES`).

    ``info_logdet``/``prev_info_logdet``: position information after/before the step;
    ``x`` the estimate, ``uav`` ``(N, 2)`` positions, ``truth`` ``(6,)`` the true target;
    ``a = 1/sigma_r^2``, ``inv_st2 = 1/sigma_theta^2``.
    """
    n = uav.shape[0]
    if code == 0:
        r = info_logdet - prev_info_logdet
    elif code == 1:
        j00 = j01 = j11 = 0.0
        for k in range(n):
            dx, dy = x[pi] - uav[k, 0], x[pj] - uav[k, 1]
            th = np.arctan2(dy, dx)
            i00, i01, i11 = information_entries(np.hypot(dx, dy), np.cos(th), np.sin(th), a, inv_st2)
            j00 += i00
            j01 += i01
            j11 += i11
        r = np.log(max(j00 * j11 - j01 * j01, 0.0))
    else:
        r = -np.hypot(x[pi] - truth[0], x[pj] - truth[3]) / 1000.0
    if min_separation > 0 and n > 1:
        close = 0
        for i in range(n):
            for j in range(i + 1, n):
                if np.hypot(uav[i, 0] - uav[j, 0], uav[i, 1] - uav[j, 1]) < min_separation:
                    close += 1
        r = r - separation_penalty * close
    if keepout_radius > 0:
        inside = 0
        for i in range(n):
            if np.hypot(uav[i, 0] - truth[0], uav[i, 1] - truth[3]) < keepout_radius:
                inside += 1
        r = r - keepout_penalty * inside
    return scale * r
