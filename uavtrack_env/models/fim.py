"""Fisher information of a UAV team's range/bearing scans and its optimal geometry (docs/model.md §2).

The instantaneous position FIM of N UAVs is ``J_N = sum_i H_i^T R^-1 H_i``. With
``a = 1/sigma_r^2`` and ``b_i = 1/(sigma_theta r_i)^2``:

    det J_N = N a sum_i b_i + sum_{i<j} (a - b_i)(a - b_j) sin^2(delta_ij)

where ``delta_ij`` is the angle at the target between UAVs i and j. Far from the
target ``b_i << a`` and the ``sin^2`` terms dominate, so spreading the bearings
(triangulation) pays more than closing the range.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import ArrayLike

from .kinematics import wrap_angle
from .sensors import position_information, range_bearing


def _as_xy(uav_xy, target_xy):
    uav_xy = np.asarray(uav_xy, dtype=np.float64)
    target_xy = np.asarray(target_xy, dtype=np.float64)
    if uav_xy.ndim < 2 or uav_xy.shape[-1] != 2:
        raise ValueError(f"uav_xy must have shape (..., N, 2), got {uav_xy.shape}")
    if target_xy.shape[-1:] != (2,):
        raise ValueError(f"target_xy must have shape (..., 2), got {target_xy.shape}")
    return uav_xy, target_xy


def position_fim(
    uav_xy: ArrayLike,
    target_xy: ArrayLike,
    sigma_r: float = 10.0,
    sigma_theta: float = np.deg2rad(0.1),
    *,
    sensor: str = "range_bearing",
    params: dict | None = None,
) -> np.ndarray:
    """Position Fisher information ``(..., 2, 2)`` of UAVs ``(..., N, 2)`` on a target ``(..., 2)``:
    the sum of each scan's information from ``sensors.SENSOR_TABLE`` entry ``sensor`` (its FIM
    contribution; ``params`` its parameters by name)."""
    uav_xy, target_xy = _as_xy(uav_xy, target_xy)
    r, th = range_bearing(uav_xy, target_xy)
    return position_information(r, th, sigma_r, sigma_theta, sensor=sensor, params=params).sum(axis=-3)


def _bearing_from_target(ux, uy, tx, ty):
    # written once for numpy arrays and, compiled, for the kernels' scalars; numpy's and
    # numba's arctan2 may round differently, so each path keeps its own numbers
    return np.arctan2(uy - ty, ux - tx)


#: Scalar form for compiled kernels: ``bearing_from_target_scalar(ux, uy, tx, ty)`` is the
#: bearing of a UAV at ``(ux, uy)`` seen from a target at ``(tx, ty)``, in (-pi, pi].
bearing_from_target_scalar = njit(cache=True, error_model="numpy")(_bearing_from_target)


def bearings_from_target(uav_xy: ArrayLike, target_xy: ArrayLike) -> np.ndarray:
    """Bearing ``phi_i`` of each UAV seen from the target, ``(..., N)`` in (-pi, pi]."""
    uav_xy, target_xy = _as_xy(uav_xy, target_xy)
    return _bearing_from_target(uav_xy[..., 0], uav_xy[..., 1], target_xy[..., None, 0], target_xy[..., None, 1])


def bearing_separations(uav_xy: ArrayLike, target_xy: ArrayLike) -> np.ndarray:
    """Angles ``delta_ij`` in [0, pi] at the target between UAVs i and j, ``(..., N, N)``."""
    phi = bearings_from_target(uav_xy, target_xy)
    return np.abs(wrap_angle(phi[..., :, None] - phi[..., None, :]))


def det_fim_closed_form(
    uav_xy: ArrayLike, target_xy: ArrayLike, sigma_r: float = 10.0, sigma_theta: float = np.deg2rad(0.1)
) -> np.ndarray:
    """``det J_N`` by the closed form of docs/model.md §2 (``(...)``)."""
    uav_xy, target_xy = _as_xy(uav_xy, target_xy)
    r, _ = range_bearing(uav_xy, target_xy)
    n = r.shape[-1]
    a = 1.0 / sigma_r**2
    b = 1.0 / (sigma_theta * r) ** 2
    sin2 = np.sin(bearing_separations(uav_xy, target_xy)) ** 2
    pair = (a - b)[..., :, None] * (a - b)[..., None, :] * sin2
    return n * a * b.sum(axis=-1) + 0.5 * pair.sum(axis=(-1, -2))


def geometry_residual(phi: ArrayLike) -> np.ndarray:
    """``|sum_i exp(2j phi_i)| / N`` in [0, 1]: zero exactly at the equal-range optima.

    ``sum_{i<j} sin^2(phi_i - phi_j) = (N^2 - |sum_i e^{2j phi_i}|^2) / 4``.
    """
    phi = np.asarray(phi, dtype=np.float64)
    return np.abs(np.exp(2j * phi).sum(axis=-1)) / phi.shape[-1]


def optimal_bearings(n: int, layout: str = "fan", center: float = 0.0) -> np.ndarray:
    """Bearings (from the target) of an optimal placement of ``n`` UAVs at equal range.

    ``"fan"``: ``phi_i = center + (i - (n-1)/2) pi / n``, optimal for any n >= 1
    (n = 2: 90 deg apart; n = 3: 60/120 deg). ``"paired"`` (even n >= 4): the fan of
    n/2 slots with each slot taken twice, UAV i in slot ``i mod n/2``; for n = 4 this is
    the paper's two pairs 90 deg apart (delta_13 = delta_24 = 0).
    """
    if not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    if layout == "fan":
        return wrap_angle(center + (np.arange(n) - (n - 1) / 2.0) * np.pi / n)
    if layout == "paired":
        if n < 4 or n % 2:
            raise ValueError(f"layout 'paired' needs an even n >= 4, got n={n}")
        half = optimal_bearings(n // 2, "fan", center)
        return half[np.arange(n) % (n // 2)]
    raise ValueError(f"unknown layout {layout!r}; use 'fan' or 'paired'")
