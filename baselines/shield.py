"""A keep-out shield: the last layer of a policy that keeps every UAV out of a radius about the
*estimated* target, whatever the layers before it command.

A learned policy trained with a keep-out penalty keeps the benchmark's 15 km rule in most
episodes, not all (a penalty makes a violation costly, never impossible; see
``baselines/models/ppo_general.md``). The shield makes it a property of the flown policy
instead: at every env step, a UAV that is inside ``radius`` of the team's estimate and still
closing (relative to the target's estimated velocity) turns away from the line of sight at its
full rate, on the side it already points to, until the range opens; its speed command is kept. A UAV outside the radius, or inside it and opening, flies what the policy
commands. It reads only the team picture (never the truth), so a team could fly it.

Choosing the radius (docs/model.md §4.4): a UAV that crosses ``radius`` flying straight at the
target turns through 90° on a circle of radius ``v / omega_max`` (2.5 km at the team's top
speed of 130 m/s and 3°/s), so its range falls by at most that much more, plus what the target
covers in the turn (6 m/s for 30 s, 0.2 km) and the estimate's error (tens of metres once the
geometry has formed). ``radius = standoff + v_max / omega_max + 1 km`` is :func:`shield_radius`:
18.5 km for the 15 km rule on the paper's team.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from uavtrack_env.models.kinematics import wrap_scalar


def shield_radius(scenario, standoff: float, margin: float = 1000.0) -> float:
    """The radius [m] at which the shield must act to keep ``standoff`` for ``scenario``'s team:
    the standoff plus one full-speed turn radius plus ``margin`` (the module doc)."""
    return float(standoff + scenario.v_max / scenario.omega_max + margin)


def check_radius(radius) -> float:
    """``radius`` as a float, refused (naming it) unless it is a finite number of metres >= 0 (0: off)."""
    if isinstance(radius, bool) or not isinstance(radius, (int, float)) or not (np.isfinite(radius) and radius >= 0):
        raise ValueError(f"keepout_shield must be a radius in metres, a finite number >= 0 (0: off), got {radius!r}")
    return float(radius)


def keepout_shield(
    actions: np.ndarray,
    uav_states: np.ndarray,
    target_xy: np.ndarray,
    target_vel: np.ndarray,
    radius: float,
    scenario,
) -> np.ndarray:
    """``actions (B, N, 2)`` with a full turn away from the line of sight for every UAV inside
    ``radius`` of ``target_xy (B, 2)`` whose range is closing.

    The range closes at ``c = v cos(beta) - v_t . u``: ``beta`` the UAV's heading off the line of
    sight ``u``, ``v`` its speed, ``v_t (B, 2)`` the target's velocity, so a target coming toward
    the UAV moves the heading where closing stops past 90°. The turn is on the side the UAV
    already points to (the shorter way out) and lasts while ``c > 0``: after it the policy's
    next command, however it turns, starts from an opening range. Returns a new array; the
    speed commands and every other UAV's actions are unchanged.
    """
    check_radius(radius)
    out = np.array(actions, dtype=float, copy=True)
    if radius == 0:
        return out
    est = np.concatenate([np.asarray(target_xy, dtype=float), np.asarray(target_vel, dtype=float)], axis=-1)
    _shield_batch(out, np.asarray(uav_states, dtype=float), est, _XY_VEL, float(radius))
    return out


#: where :func:`keepout_shield` puts x, y, vx, vy in the estimate it hands the kernel
_XY_VEL = np.arange(4, dtype=np.int64)


def shield_estimate(
    actions: np.ndarray, uav_states: np.ndarray, estimate: np.ndarray, *, idx, radius: float
) -> np.ndarray:
    """:func:`keepout_shield` reading the target's position and velocity straight from a filter
    state ``estimate (B, n)`` at ``idx = (x, y, vx, vy)`` (what a policy's team picture holds):
    the same actions, without the copies that picking the columns out first would make."""
    check_radius(radius)
    out = np.array(actions, dtype=float, copy=True)
    if radius:
        _shield_batch(out, uav_states, estimate, idx, float(radius))
    return out


@njit(cache=True, error_model="numpy")
def _shield_batch(out, uav_states, est, idx, radius):
    # in place on out (B, N, 2): one UAV at a time, the formulas of keepout_shield's docstring;
    # compiled because in numpy the shield was half a learned policy's decision (two dozen
    # temporaries for a few UAVs)
    for b in range(out.shape[0]):
        tx, ty, tvx, tvy = est[b, idx[0]], est[b, idx[1]], est[b, idx[2]], est[b, idx[3]]
        for i in range(out.shape[1]):
            dx, dy = tx - uav_states[b, i, 0], ty - uav_states[b, i, 1]
            los = np.arctan2(dy, dx)
            speed = uav_states[b, i, 3] if uav_states[b, i, 3] > 1e-9 else 1e-9
            beta = wrap_scalar(uav_states[b, i, 2] - los)  # 0: flying at the target
            toward = -(tvx * np.cos(los) + tvy * np.sin(los))  # v_t . (-u)
            if np.hypot(dx, dy) < radius and speed * np.cos(beta) + toward > 0.0:
                # full turn away from the line of sight, on the side the UAV points to (beta = 0: left)
                out[b, i, 0] = 1.0 if beta >= 0.0 else -1.0
