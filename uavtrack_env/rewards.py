"""Team rewards computed from a World (one number per environment, shared by all UAVs).

- ``info_gain`` (default): the step change of ``log det`` of the position information,
  ``Y_pos = (P_pos)^-1`` (the inverse of the position block of the filter covariance).
  Summed over an episode it telescopes to the total information gathered, so it does not
  reward oscillating; it is negative on a step where prediction loses more than the scans add.
- ``fim_logdet``: ``log det J_N`` of the instantaneous position FIM at the UAVs' positions
  and the *estimated* target position: the paper's objective (SPEC §2).
- ``neg_position_error``: minus the estimate's position error in km. It uses the true
  target, so it is for ablations only: a deployed team cannot compute it.

Penalties (off by default): ``separation_penalty`` for each UAV pair closer than
``min_separation``, ``keepout_penalty`` for each UAV inside ``keepout_radius`` of the true
target. Everything is multiplied by ``reward_scale``.
"""

from __future__ import annotations

import numpy as np

from .models.filters import logdet_2x2, position_block
from .models.sensors import position_information, range_bearing


def position_information_logdet(P: np.ndarray, model) -> np.ndarray:
    """``log det (P_pos)^-1`` per env: the position information of the estimate."""
    return -logdet_2x2(position_block(P, model))


def team_reward(world, prev_info_logdet: np.ndarray) -> np.ndarray:
    """``(B,)`` team reward for the step the World has just taken."""
    sc = world.scenario
    if sc.reward == "info_gain":
        r = world.info_logdet - prev_info_logdet
    elif sc.reward == "fim_logdet":
        rr, th = range_bearing(world.uav_pos, world.estimate_xy)
        r = logdet_2x2(position_information(rr, th, sc.sigma_r, sc.sigma_theta).sum(axis=1))
    else:
        err = world.estimate_xy - world.target_xy
        r = -np.hypot(err[:, 0], err[:, 1]) / 1000.0
    if sc.min_separation > 0 and sc.n_uavs > 1:
        d = world.uav_pos[:, :, None, :] - world.uav_pos[:, None, :, :]
        close = np.triu(np.hypot(d[..., 0], d[..., 1]) < sc.min_separation, k=1)
        r = r - sc.separation_penalty * close.sum(axis=(1, 2))
    if sc.keepout_radius > 0:
        d = world.uav_pos - world.target_xy[:, None, :]
        r = r - sc.keepout_penalty * (np.hypot(d[..., 0], d[..., 1]) < sc.keepout_radius).sum(axis=1)
    return sc.reward_scale * r
