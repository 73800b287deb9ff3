"""UAV point-mass kinematics at constant altitude (docs/model.md §1.1, paper §2.2).

Every function works on arrays with any leading batch shape, typically ``(B, N)``
for B environments of N UAVs.

    x += Ts v cos(psi),   y += Ts v sin(psi),   psi += Ts omega,
    |omega| <= omega_max,  v in [v_min, v_max]

The paper commands heading directly; here a bounded turn rate is integrated,
as a real autopilot would fly it.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit, vectorize
from numpy.typing import ArrayLike


def _wrap(a):
    if -np.pi < a <= np.pi:
        return a
    # an angle once around (nearly every other one) skips the slow modulo; the shift by
    # 2 pi is exact there (Sterbenz: |a| <= 4 pi), so nothing is rounded
    w = a - 2.0 * np.pi if a > 0.0 else a + 2.0 * np.pi
    if -np.pi < w <= np.pi:
        return w
    w = np.pi - (np.pi - a) % (2.0 * np.pi)
    # the modulo can round up to exactly 2 pi (e.g. for a just above pi), which gives -pi
    if w <= -np.pi:
        w += 2.0 * np.pi
    return w


#: scalar form for compiled kernels
wrap_scalar = njit(cache=True)(_wrap)
_wrap_ufunc = vectorize(["float64(float64)"], cache=True)(_wrap)


def wrap_angle(a: ArrayLike) -> np.ndarray:
    """Wrap angles to (-pi, pi] (elementwise; one compiled formula shared with the kernels)."""
    return _wrap_ufunc(np.asarray(a, dtype=np.float64))


def clip(a: ArrayLike, lo: float, hi: float) -> np.ndarray:
    """``np.clip`` for hot paths: the same values (NaN propagates) with far less call overhead."""
    return np.minimum(np.maximum(a, lo), hi)


@njit(cache=True, error_model="numpy")
def clip_scalar(a, lo, hi):
    """Scalar clip for compiled kernels (NaN passes through, as with :func:`clip`)."""
    if a < lo:
        return lo
    if a > hi:
        return hi
    return a


@njit(cache=True, error_model="numpy")
def _speed(frac, v_min, v_max):
    return v_min + 0.5 * (clip_scalar(frac, -1.0, 1.0) + 1.0) * (v_max - v_min)


_speed_ufunc = vectorize(["float64(float64, float64, float64)"], cache=True)(_speed)


def speed_from_fraction(frac: ArrayLike, v_min: float, v_max: float) -> np.ndarray:
    """Map a speed fraction in [-1, 1] onto [v_min, v_max] (-1 -> v_min, +1 -> v_max)."""
    return _speed_ufunc(np.asarray(frac, dtype=np.float64), float(v_min), float(v_max))


@njit(cache=True, error_model="numpy")
def fraction_from_speed_scalar(speed, v_min, v_max):
    """Scalar :func:`fraction_from_speed` for compiled kernels (0 when ``v_max == v_min``)."""
    if v_max == v_min:
        return 0.0
    return clip_scalar(2.0 * (speed - v_min) / (v_max - v_min) - 1.0, -1.0, 1.0)


_fraction_ufunc = vectorize(["float64(float64, float64, float64)"], cache=True)(fraction_from_speed_scalar.py_func)


def fraction_from_speed(speed: ArrayLike, v_min: float, v_max: float) -> np.ndarray:
    """Inverse of :func:`speed_from_fraction`, clipped to [-1, 1] (0 everywhere when ``v_max == v_min``)."""
    return _fraction_ufunc(np.asarray(speed, dtype=np.float64), float(v_min), float(v_max))


def turn_fraction_for_heading(psi_cmd: ArrayLike, psi: ArrayLike, dt: float, omega_max: float) -> np.ndarray:
    """Turn-rate fraction that steers heading ``psi`` toward ``psi_cmd`` in one step.

    ``omega = clip(wrap(psi_cmd - psi) / dt, -omega_max, omega_max)`` (docs/model.md §1.1),
    returned as ``omega / omega_max`` in [-1, 1].
    """
    return clip(wrap_angle(np.asarray(psi_cmd) - psi) / (dt * omega_max), -1.0, 1.0)


class UavLimits(NamedTuple):
    """The airframe's constants a step reads: ``dt`` [s], the turn-rate limit ``omega_max``
    [rad/s] and the speed range ``v_min``, ``v_max`` [m/s] (the Scenario fields of those names)."""

    dt: float
    omega_max: float
    v_min: float
    v_max: float


@njit(cache=True, error_model="numpy")
def uav_step_one(x, y, psi, turn_frac, speed_frac, limits):
    """One UAV, one step: ``(x, y, psi, speed)`` after it, within the :class:`UavLimits`
    ``limits`` (the formula :func:`step` batches)."""
    dt, omega_max = limits.dt, limits.omega_max
    speed = _speed(speed_frac, limits.v_min, limits.v_max)
    return (
        x + dt * speed * np.cos(psi),
        y + dt * speed * np.sin(psi),
        wrap_scalar(psi + dt * (clip_scalar(turn_frac, -1.0, 1.0) * omega_max)),
        speed,
    )


@njit(cache=True, error_model="numpy")
def _step_flat(pos, heading, turn, speed_frac, limits, out):
    pos_out, heading_out, speed_out = out
    for k in range(heading.shape[0]):
        pos_out[k, 0], pos_out[k, 1], heading_out[k], speed_out[k] = uav_step_one(
            pos[k, 0], pos[k, 1], heading[k], turn[k], speed_frac[k], limits
        )


def step(
    pos: ArrayLike,
    heading: ArrayLike,
    turn_frac: ArrayLike,
    speed_frac: ArrayLike,
    *,
    dt: float,
    omega_max: float,
    v_min: float,
    v_max: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Advance UAVs one step of ``dt``.

    Args:
        pos: ``(..., 2)`` positions [m]; heading: ``(...)`` [rad].
        turn_frac, speed_frac: ``(...)`` commands in [-1, 1] (clipped here).
    Returns:
        ``(pos, heading, speed)``: the speed flown this step from the speed
        command, the position after flying it along the old heading (explicit
        Euler, as in docs/model.md §1.1), and the heading after the turn.
    """
    heading = np.asarray(heading, dtype=np.float64)
    shape = heading.shape

    def flat(a):
        return np.ascontiguousarray(np.broadcast_to(np.asarray(a, dtype=np.float64), shape)).reshape(-1)

    pos_flat = np.ascontiguousarray(np.broadcast_to(np.asarray(pos, dtype=np.float64), shape + (2,))).reshape(-1, 2)
    pos_out, heading_out, speed_out = np.empty((heading.size, 2)), np.empty(heading.size), np.empty(heading.size)
    _step_flat(
        pos_flat,
        flat(heading),
        flat(turn_frac),
        flat(speed_frac),
        UavLimits(float(dt), float(omega_max), float(v_min), float(v_max)),
        (pos_out, heading_out, speed_out),
    )
    return pos_out.reshape(shape + (2,)), heading_out.reshape(shape), speed_out.reshape(shape)
