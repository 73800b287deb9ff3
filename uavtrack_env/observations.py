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

from .models.filters import logdet_2x2, position_block
from .models.kinematics import fraction_from_speed

LN10 = np.log(10.0)


def obs_dim(n_uavs: int) -> int:
    """Length of one agent's observation."""
    return 8 + 3 * (n_uavs - 1)


def state_dim(n_uavs: int) -> int:
    """Length of the global state."""
    return 5 * n_uavs + 5


def _uncertainty(world) -> np.ndarray:
    # log det P_pos / 4 = log of the geometric-mean position std [m]
    return logdet_2x2(position_block(world.P, world.model)) / (4.0 * LN10) / 4.0


def observe(world) -> np.ndarray:
    """``(B, N, obs_dim)`` float32 observations of every agent in every env."""
    sc = world.scenario
    B, N = world.num_envs, world.n_uavs
    rel = world.uav_pos - world.estimate_xy[:, None, :]  # target -> UAV
    r = np.hypot(rel[..., 0], rel[..., 1])
    phi = np.arctan2(rel[..., 1], rel[..., 0])
    los = phi + np.pi
    beta = world.uav_heading - los
    obs = np.empty((B, N, obs_dim(N)))
    obs[..., 0] = fraction_from_speed(world.uav_speed, sc.v_min, sc.v_max)
    obs[..., 1] = np.sin(beta)
    obs[..., 2] = np.cos(beta)
    obs[..., 3] = np.log10(np.maximum(r, 1.0) / 1000.0) / 3.0
    v_rel = world.estimate_vel[:, None, :] - world.uav_speed[..., None] * np.stack(
        [np.cos(world.uav_heading), np.sin(world.uav_heading)], axis=-1)
    c, s = np.cos(los), np.sin(los)
    obs[..., 4] = (v_rel[..., 0] * c + v_rel[..., 1] * s) / (2.0 * sc.v_max)
    obs[..., 5] = (-v_rel[..., 0] * s + v_rel[..., 1] * c) / (2.0 * sc.v_max)
    obs[..., 6] = _uncertainty(world)[:, None]
    obs[..., 7] = (world.t / sc.n_steps)[:, None]
    if N > 1:
        k = np.arange(1, N)
        partner = (np.arange(N)[:, None] + k[None, :]) % N  # (N, N-1)
        dphi = phi[:, partner] - phi[:, :, None]
        logratio = np.log(np.maximum(r[:, partner], 1.0) / np.maximum(r[:, :, None], 1.0))
        obs[..., 8::3] = np.sin(dphi)
        obs[..., 9::3] = np.cos(dphi)
        obs[..., 10::3] = logratio / 5.0
    return np.clip(obs, -1.0, 1.0).astype(np.float32)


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
