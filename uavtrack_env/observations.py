"""Egocentric observations and the global state, computed from a World for all envs at once.

Per-agent observation (float32, every entry in [-1, 1]; N UAVs, ``3 (N - 1) + 8`` entries):

| index            | entry                                   | scaling                                   |
|------------------|-----------------------------------------|-------------------------------------------|
| 0                | own speed                               | (v - v_min)/(v_max - v_min) * 2 - 1       |
| 1, 2             | sin, cos of heading relative to the LOS | beta = psi - theta (0: flying at target)  |
| 3                | estimated range to the target           | log10(r / 1 km) / 3, clipped              |
| 4, 5             | target velocity relative to the UAV     | radial, cross-LOS, / (2 v_max)            |
| 6                | position uncertainty of the estimate    | log10(sqrt(sqrt(det P_pos)) / 1 m) / 4    |
| 7                | time fraction                           | t / horizon, in [0, 1]                    |
| 8 + 3k, +1, +2   | k-th partner (UAV i+1+k mod N): sin, cos of the signed bearing separation phi_j - phi_i; range ratio log(r_j / r_i) / 5, clipped |

``phi`` are bearings seen from the estimated target; the separation is signed (sin and
cos) so a shared policy can tell its partners apart by side. Partners are listed in
cyclic index order, so "partner 0" is always the same neighbour.

Global state for a centralised critic (``5 N + 5`` entries in [-1, 1]): per UAV its
position relative to the estimated target / 200 km (2), sin/cos heading (2), speed as
above (1); then the estimate's velocity / v_max (2), its position uncertainty as above,
the time fraction, and the number of UAVs detecting the target / N.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .models.kinematics import fraction_from_speed

LN10 = np.log(10.0)


def obs_dim(n_uavs: int) -> int:
    """Length of one agent's observation."""
    return 8 + 3 * (n_uavs - 1)


def state_dim(n_uavs: int) -> int:
    """Length of the global state."""
    return 5 * n_uavs + 5


def _uncertainty_of(info_logdet):
    # log det P_pos / 4 = log of the geometric-mean position std [m]; the World keeps
    # -log det P_pos (the position information) up to date for the reward
    return -info_logdet / (4.0 * LN10) / 4.0


_uncertainty_scalar = njit(cache=True)(_uncertainty_of)  # the same formula inside the kernel


def _uncertainty(world) -> np.ndarray:
    return _uncertainty_of(world.info_logdet)


@njit(cache=True)
def _clip1(v):
    return min(1.0, max(-1.0, v))


@njit(cache=True)
def _observe_batch(uav, heading, speed, x, idx, info_logdet, t, n_steps, v_min, v_max, out):
    # one env and UAV at a time: a dozen scalars each, where numpy would make ~40 temporaries;
    # idx: where x, y, vx, vy sit in the filter state
    B, N = heading.shape
    span = v_max - v_min
    r = np.empty(N)
    phi = np.empty(N)
    for b in range(B):
        ex, ey, evx, evy = x[b, idx[0]], x[b, idx[1]], x[b, idx[2]], x[b, idx[3]]
        unc = _uncertainty_scalar(info_logdet[b])
        tfrac = t[b] / n_steps
        for i in range(N):
            dx, dy = uav[b, i, 0] - ex, uav[b, i, 1] - ey  # target -> UAV
            r[i] = np.hypot(dx, dy)
            phi[i] = np.arctan2(dy, dx)
        for i in range(N):
            los = phi[i] + np.pi
            beta = heading[b, i] - los
            o = out[b, i]
            o[0] = _clip1(2.0 * (speed[b, i] - v_min) / span - 1.0) if span > 0 else 0.0
            o[1] = np.sin(beta)
            o[2] = np.cos(beta)
            o[3] = _clip1(np.log10(max(r[i], 1.0) / 1000.0) / 3.0)
            vx = evx - speed[b, i] * np.cos(heading[b, i])
            vy = evy - speed[b, i] * np.sin(heading[b, i])
            c, s = np.cos(los), np.sin(los)
            o[4] = _clip1((vx * c + vy * s) / (2.0 * v_max))
            o[5] = _clip1((-vx * s + vy * c) / (2.0 * v_max))
            o[6] = _clip1(unc)
            o[7] = _clip1(tfrac)
            for k in range(1, N):
                j = (i + k) % N
                d = phi[j] - phi[i]
                base = 8 + 3 * (k - 1)
                o[base] = np.sin(d)
                o[base + 1] = np.cos(d)
                o[base + 2] = _clip1(np.log(max(r[j], 1.0) / max(r[i], 1.0)) / 5.0)


def observe(world) -> np.ndarray:
    """``(B, N, obs_dim)`` float32 observations of every agent in every env (table above)."""
    sc = world.scenario
    B, N = world.num_envs, world.n_uavs
    out = np.empty((B, N, obs_dim(N)), dtype=np.float32)
    m = world.model
    _observe_batch(world.uav_pos, world.uav_heading, world.uav_speed, world.x,
                   np.array(m.pos_idx + m.vel_idx, dtype=np.int64), world.info_logdet, world.t, float(sc.n_steps),
                   float(sc.v_min), float(sc.v_max), out)
    return out


def global_state(world) -> np.ndarray:
    """``(B, state_dim)`` float32 global state (whole team and fused estimate)."""
    sc = world.scenario
    B, N = world.num_envs, world.n_uavs
    rel = (world.uav_pos - world.estimate_xy[:, None, :]) / 200_000.0
    per_uav = np.concatenate([
        rel,
        np.sin(world.uav_heading)[..., None],
        np.cos(world.uav_heading)[..., None],
        fraction_from_speed(world.uav_speed, sc.v_min, sc.v_max)[..., None],
    ], axis=-1).reshape(B, 5 * N)
    tail = np.stack([
        world.estimate_vel[:, 0] / sc.v_max,
        world.estimate_vel[:, 1] / sc.v_max,
        _uncertainty(world),
        world.t / sc.n_steps,
        world.detected.sum(axis=1) / N,
    ], axis=-1)
    return np.clip(np.concatenate([per_uav, tail], axis=1), -1.0, 1.0).astype(np.float32)
