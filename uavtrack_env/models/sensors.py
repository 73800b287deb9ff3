"""Range/bearing sensors on every UAV (docs/model.md §1.3, paper §2.4).

    z_i = [r_i, theta_i] + v_i,   r_i = |p_t - p_i|,
    theta_i = atan2(y_t - y_i, x_t - x_i),   v_i ~ N(0, diag(sigma_r^2, sigma_theta^2))

Arrays carry batch axes first: UAV positions ``(B, N, 2)``, target positions ``(B, 2)``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import rng as _rng
from .kinematics import wrap_scalar

#: Ranges below this [m] are clamped in Jacobians: the bearing derivative is 1/r.
RANGE_EPS = 1e-6
#: Offsets of the measurement-noise and detection draws inside a step's random block, and
#: the largest team they serve (aliases of the layout in ``models.rng``, which owns it).
NOISE_STREAM = _rng.SCAN_STREAM
DETECT_STREAM = _rng.DETECT_STREAM
MAX_UAVS = _rng.MAX_UAVS


def range_bearing(uav_xy: np.ndarray, target_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free ``(r, theta)`` of the target seen from each UAV, each ``(..., N)``."""
    d = target_xy[..., None, :] - uav_xy
    return np.hypot(d[..., 0], d[..., 1]), np.arctan2(d[..., 1], d[..., 0])


@njit(cache=True, error_model="numpy")
def information_entries(r, c, s, a, inv_st2):
    """``(j00, j01, j11)`` of one scan's ``H^T R^-1 H = a u u^T + b n n^T`` (scalars).

    ``u = (c, s)`` is the line of sight, ``n = (-s, c)``, ``a = 1/sigma_r^2`` and
    ``b = inv_st2 / r^2`` with ``inv_st2 = 1/sigma_theta^2`` (range clamped at RANGE_EPS).
    """
    rr = max(r, RANGE_EPS)
    b = inv_st2 / (rr * rr)
    return a * c * c + b * s * s, (a - b) * c * s, a * s * s + b * c * c


@njit(cache=True, error_model="numpy")
def jacobian_entries(r, c, s):
    """``d[r, theta]/d[x_t, y_t]`` of one scan as ``(h00, h01, h10, h11)``: rows ``u``, ``n / r``."""
    rr = max(r, RANGE_EPS)
    return c, s, -s / rr, c / rr


@njit(cache=True, error_model="numpy")
def _information_flat(r, th, a, inv_st2, out):
    for k in range(r.shape[0]):
        j00, j01, j11 = information_entries(r[k], np.cos(th[k]), np.sin(th[k]), a, inv_st2)
        out[k, 0, 0], out[k, 0, 1], out[k, 1, 0], out[k, 1, 1] = j00, j01, j01, j11


@njit(cache=True, error_model="numpy")
def _jacobian_flat(r, th, out):
    for k in range(r.shape[0]):
        h = jacobian_entries(r[k], np.cos(th[k]), np.sin(th[k]))
        out[k, 0, 0], out[k, 0, 1], out[k, 1, 0], out[k, 1, 1] = h


def position_information(r: np.ndarray, theta: np.ndarray, sigma_r: float, sigma_theta: float) -> np.ndarray:
    """Per-UAV position information ``H^T R^-1 H`` as ``(..., N, 2, 2)``.

    With ``u = (cos theta, sin theta)`` and ``n = (-sin theta, cos theta)``, the
    Jacobian rows are ``u`` (range) and ``n / r`` (bearing), so
    ``H^T R^-1 H = a u u^T + b n n^T`` with ``a = 1/sigma_r^2``, ``b = 1/(sigma_theta r)^2``.
    """
    r, theta = np.broadcast_arrays(np.asarray(r, dtype=np.float64), np.asarray(theta, dtype=np.float64))
    out = np.empty((r.size, 2, 2))
    _information_flat(
        np.ascontiguousarray(r).reshape(-1),
        np.ascontiguousarray(theta).reshape(-1),
        1.0 / sigma_r**2,
        1.0 / sigma_theta**2,
        out,
    )
    return out.reshape(r.shape + (2, 2))


def jacobian_position(r: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """``d[r, theta]/d[x_t, y_t]`` as ``(..., N, 2, 2)`` (range clamped at RANGE_EPS)."""
    r, theta = np.broadcast_arrays(np.asarray(r, dtype=np.float64), np.asarray(theta, dtype=np.float64))
    out = np.empty((r.size, 2, 2))
    _jacobian_flat(np.ascontiguousarray(r).reshape(-1), np.ascontiguousarray(theta).reshape(-1), out)
    return out.reshape(r.shape + (2, 2))


@njit(cache=True, error_model="numpy")
def measure_one(key, counter, uav, tx, ty, sigma_r, sigma_theta, max_range, p_detect, z, detected, noise):
    """One env's scans of the target at ``(tx, ty)`` by UAVs ``uav`` ``(N, 2)``, into ``z``, ``detected``.

    ``noise``: ``(2 N,)`` scratch for the normals. The formula :func:`measure` batches.
    """
    n = uav.shape[0]
    _rng.normal_into(key, counter + np.uint64(NOISE_STREAM), noise)
    for k in range(n):
        dx, dy = tx - uav[k, 0], ty - uav[k, 1]
        r = np.sqrt(dx * dx + dy * dy)  # not hypot: its overflow guard is moot at these scales and slow
        z[k, 0] = r + sigma_r * noise[2 * k]
        z[k, 1] = wrap_scalar(np.arctan2(dy, dx) + sigma_theta * noise[2 * k + 1])
        detected[k] = r <= max_range
        if p_detect < 1.0 and not _rng.uniform_one(key, counter + np.uint64(DETECT_STREAM), k) < p_detect:
            detected[k] = False


@njit(cache=True, error_model="numpy")
def _measure_batch(keys, counter, uav, target, sigma_r, sigma_theta, max_range, p_detect, z, detected):
    noise = np.empty(2 * uav.shape[1])
    for b in range(uav.shape[0]):
        measure_one(
            keys[b],
            counter[b],
            uav[b],
            target[b, 0],
            target[b, 1],
            sigma_r,
            sigma_theta,
            max_range,
            p_detect,
            z[b],
            detected[b],
            noise,
        )


def measure(
    keys: np.ndarray,
    counter: np.ndarray,
    uav_xy: np.ndarray,
    target_xy: np.ndarray,
    sigma_r: float,
    sigma_theta: float,
    max_range: float = np.inf,
    p_detect: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Noisy scans of the true target by every UAV.

    Returns:
        ``z`` ``(B, N, 2)`` as [range, bearing] (bearing wrapped), and ``detected``
        ``(B, N)``: False where the target is beyond ``max_range`` or the scan
        missed (probability ``1 - p_detect``). Undetected rows carry no information
        and must be ignored by the filter.
    """
    B, N = uav_xy.shape[:2]
    z = np.empty((B, N, 2))
    detected = np.empty((B, N), dtype=np.bool_)
    _measure_batch(
        np.ascontiguousarray(keys, dtype=np.uint64),
        np.ascontiguousarray(np.broadcast_to(np.asarray(counter, dtype=np.uint64), (B,))),
        np.ascontiguousarray(uav_xy, dtype=np.float64),
        np.ascontiguousarray(target_xy, dtype=np.float64),
        float(sigma_r),
        float(sigma_theta),
        float(max_range),
        float(p_detect),
        z,
        detected,
    )
    return z, detected
