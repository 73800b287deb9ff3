"""The arrival corridor of the benchmark's approach rule (docs/model.md §4.4), scored from the truth.

UAV ``i`` of a team that started at range ``r_i(0)`` from the *true* target keeps the rule while

    r_i(t) <= c_i(t) = max(R_a, (1 + s) r_i(0) - kappa v (t - t_g)^+)

``R_a`` the arrival radius (``Scenario.arrival_radius``; 0 = no rule), ``s`` the slack
(``arrival_slack``) a triangulating turn may open the range by, ``t_g`` the grace before the
corridor starts to close (``arrival_grace``), ``kappa`` the fraction of the cruise speed ``v`` it
then closes at (``arrival_closing``). ``baselines.tasks`` argues the numbers from what the
paper's laws fly. The evaluation scores the rule; the reward reads it only through
``arrival_penalty`` (per UAV, step and km outside the corridor), a training signal.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def corridor_one(r0, t, radius, slack, grace, closing, v_cruise):
    """``c(t)`` [m] for one UAV that started at range ``r0`` [m], at time ``t`` [s]."""
    late = t - grace
    if late < 0.0:
        late = 0.0
    c = (1.0 + slack) * r0 - closing * v_cruise * late
    return c if c > radius else radius


def corridor(r0: np.ndarray, t, scenario) -> np.ndarray:
    """``c_i(t)`` [m] for start ranges ``r0`` (any shape) at times ``t`` (broadcast against ``r0``)."""
    sc = scenario
    late = np.maximum(np.asarray(t, dtype=np.float64) - sc.arrival_grace, 0.0)
    c = (1.0 + sc.arrival_slack) * np.asarray(r0, dtype=np.float64) - sc.arrival_closing * sc.v_cruise * late
    return np.maximum(c, sc.arrival_radius)


def ranges(uav_pos: np.ndarray, target_xy: np.ndarray) -> np.ndarray:
    """``(B, N)`` ranges [m] of the UAVs ``(B, N, 2)`` to the targets ``(B, 2)``."""
    d = np.asarray(uav_pos, dtype=np.float64) - np.asarray(target_xy, dtype=np.float64)[:, None, :]
    return np.sqrt((d**2).sum(axis=-1))
