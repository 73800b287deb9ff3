"""A keep-out shield: the last layer of a policy that keeps every UAV out of a radius about the
*estimated* target, whatever the layers before it command.

A learned policy trained with a keep-out penalty keeps the benchmark's 15 km rule in most
episodes, not all (a penalty makes a violation costly, never impossible; see
``baselines/models/ppo_general.md``). The shield makes it a property of the flown policy
instead: at every env step, a UAV that is inside ``radius`` of the team's estimate and still
closing (its heading within 90° of the line of sight) is turned, at up to its full turn rate,
toward the nearer tangent heading, the smallest change that stops the closing; its speed
command is kept. A UAV outside the radius, or inside it and opening, flies what the policy
commands. It reads only the team picture (never the truth), so a team could fly it.

Choosing the radius (docs/model.md §4.4): a UAV that crosses ``radius`` flying straight at the
target turns through 90° on a circle of radius ``v / omega_max`` (2.1 km at the paper's 110 m/s
and 3°/s), so its range falls by at most that much more, plus what the target covers in the
turn (6 m/s for 30 s, 0.2 km) and the estimate's error (tens of metres once the geometry has
formed). ``radius = standoff + v_max / omega_max + 1 km`` is :func:`shield_radius`; on the paper's
team that is 18.1 km for the 15 km rule.
"""

from __future__ import annotations

import numpy as np

from uavtrack_env.models.kinematics import turn_fraction_for_heading, wrap_angle


def shield_radius(scenario, standoff: float, margin: float = 1000.0) -> float:
    """The radius [m] at which the shield must act to keep ``standoff`` for ``scenario``'s team:
    the standoff plus one full-speed turn radius plus ``margin`` (the module doc)."""
    return float(standoff + scenario.v_max / scenario.omega_max + margin)


def check_radius(radius) -> float:
    """``radius`` as a float, refused (naming it) unless it is a finite number of metres >= 0 (0: off)."""
    if isinstance(radius, bool) or not isinstance(radius, (int, float)) or not (np.isfinite(radius) and radius >= 0):
        raise ValueError(f"keepout_shield must be a radius in metres, a finite number >= 0 (0: off), got {radius!r}")
    return float(radius)


def keepout_shield(actions: np.ndarray, uav_states: np.ndarray, target_xy: np.ndarray, radius: float, scenario):
    """``actions (B, N, 2)`` with the turn command of every UAV inside ``radius`` of
    ``target_xy (B, 2)`` and closing replaced by the turn toward the nearer tangent heading.

    ``uav_states (B, N, 4)`` as in the team picture (x, y, heading, speed). Returns a new array;
    the speed commands and every other UAV's actions are unchanged.
    """
    check_radius(radius)
    out = np.array(actions, dtype=float, copy=True)
    if radius == 0:
        return out
    dx = target_xy[:, None, 0] - uav_states[..., 0]
    dy = target_xy[:, None, 1] - uav_states[..., 1]
    los = np.arctan2(dy, dx)
    beta = wrap_angle(uav_states[..., 2] - los)  # 0: flying at the target
    act = (np.hypot(dx, dy) < radius) & (np.cos(beta) > 0.0)
    if act.any():
        # the tangent on the side the UAV already points to (beta = 0 picks the left one)
        tangent = los + np.where(beta >= 0.0, 0.5 * np.pi, -0.5 * np.pi)
        turn = turn_fraction_for_heading(tangent, uav_states[..., 2], scenario.dt, scenario.omega_max)
        out[..., 0] = np.where(act, turn, out[..., 0])
    return out
