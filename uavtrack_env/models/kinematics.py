"""UAV point-mass kinematics at constant altitude (SPEC §1.1, paper §2.2).

Every function works on arrays with any leading batch shape, typically ``(B, N)``
for B environments of N UAVs.

    x += Ts v cos(psi),   y += Ts v sin(psi),   psi += Ts omega,
    |omega| <= omega_max,  v in [v_min, v_max]

The paper commands heading directly; here a bounded turn rate is integrated,
as a real autopilot would fly it.
"""

from __future__ import annotations

import numpy as np
from numba import njit, vectorize


def _wrap(a):
    w = np.pi - (np.pi - a) % (2.0 * np.pi)
    # the modulo can round up to exactly 2 pi (e.g. for a just above pi), which gives -pi
    if w <= -np.pi:
        w += 2.0 * np.pi
    return w


#: scalar form for compiled kernels
wrap_scalar = njit(cache=True)(_wrap)
_wrap_ufunc = vectorize(["float64(float64)"], cache=True)(_wrap)


def wrap_angle(a):
    """Wrap angles to (-pi, pi] (elementwise; one compiled formula shared with the kernels)."""
    return _wrap_ufunc(np.asarray(a, dtype=np.float64))


def clip(a, lo: float, hi: float):
    """``np.clip`` for hot paths: the same values (NaN propagates) with far less call overhead."""
    return np.minimum(np.maximum(a, lo), hi)


def speed_from_fraction(frac, v_min: float, v_max: float):
    """Map a speed fraction in [-1, 1] onto [v_min, v_max] (-1 -> v_min, +1 -> v_max)."""
    return v_min + 0.5 * (clip(frac, -1.0, 1.0) + 1.0) * (v_max - v_min)


def fraction_from_speed(speed, v_min: float, v_max: float):
    """Inverse of :func:`speed_from_fraction`, clipped to [-1, 1]."""
    if v_max == v_min:
        return np.zeros_like(np.asarray(speed, dtype=np.float64))
    return clip(2.0 * (np.asarray(speed) - v_min) / (v_max - v_min) - 1.0, -1.0, 1.0)


def turn_fraction_for_heading(psi_cmd, psi, dt: float, omega_max: float):
    """Turn-rate fraction that steers heading ``psi`` toward ``psi_cmd`` in one step.

    ``omega = clip(wrap(psi_cmd - psi) / dt, -omega_max, omega_max)`` (SPEC §1.1),
    returned as ``omega / omega_max`` in [-1, 1].
    """
    return clip(wrap_angle(np.asarray(psi_cmd) - psi) / (dt * omega_max), -1.0, 1.0)


def step(pos, heading, turn_frac, speed_frac, dt: float, omega_max: float,
         v_min: float, v_max: float):
    """Advance UAVs one step of ``dt``.

    Args:
        pos: ``(..., 2)`` positions [m]; heading: ``(...)`` [rad].
        turn_frac, speed_frac: ``(...)`` commands in [-1, 1] (clipped here).
    Returns:
        ``(pos, heading, speed)``: the speed flown this step from the speed
        command, the position after flying it along the old heading (explicit
        Euler, as in SPEC §1.1), and the heading after the turn.
    """
    speed = speed_from_fraction(speed_frac, v_min, v_max)
    new_pos = np.empty_like(pos)
    new_pos[..., 0] = pos[..., 0] + dt * speed * np.cos(heading)
    new_pos[..., 1] = pos[..., 1] + dt * speed * np.sin(heading)
    omega = clip(turn_frac, -1.0, 1.0) * omega_max
    return new_pos, wrap_angle(heading + dt * omega), speed
