"""Batched extended information filter fusing every UAV's scan (SPEC §1.4, paper §2.5).

Information matrix ``Y = P^-1`` and information state ``y = Y x``:

    predict:  P- = F Y^-1 F^T + Q,   Y- = (P-)^-1,   x- = F x
    update :  Y  = Y- + sum_i H_i^T R^-1 H_i
              y  = Y- x- + sum_i H_i^T R^-1 (nu_i + H_i x-),   nu_i = wrap(z_i - h(p_i, x-))

Fusion is the plain sum over UAVs. The state is kept as ``(x, P, Y)``: the update
solves ``Y x = y`` as ``x = x- + P sum_i H_i^T R^-1 nu_i`` (the same thing, with the
already factored ``P``). Inverses go through a Cholesky factor, so ``P`` and ``Y``
come out symmetric positive definite by construction.
"""

from __future__ import annotations

import numpy as np

from .kinematics import wrap_angle
from .sensors import jacobian_position, position_information, range_bearing
from .targets import MotionModel


def _swap(A: np.ndarray) -> np.ndarray:
    return np.swapaxes(A, -1, -2)


def spd_inverse(A: np.ndarray) -> np.ndarray:
    """Inverse of a batch of symmetric positive definite matrices through Cholesky.

    ``A = L L^T`` gives ``A^-1 = L^-T L^-1``, symmetric PSD by construction. A matrix
    that rounding pushed off positive definiteness is repaired by clipping its
    eigenvalues to a tiny positive floor relative to its largest one.
    """
    A = 0.5 * (A + _swap(A))
    try:
        L = np.linalg.cholesky(A)
    except np.linalg.LinAlgError:
        w, V = np.linalg.eigh(A)
        w = np.maximum(w, 1e-12 * np.abs(w).max(axis=-1, keepdims=True) + 1e-300)
        L = np.linalg.cholesky((V * w[..., None, :]) @ _swap(V))
    eye = np.broadcast_to(np.eye(A.shape[-1]), A.shape)
    Linv = np.linalg.solve(L, eye)
    return _swap(Linv) @ Linv


def logdet_2x2(M: np.ndarray) -> np.ndarray:
    """``log det`` of ``(..., 2, 2)`` matrices (``-inf`` where singular)."""
    d = M[..., 0, 0] * M[..., 1, 1] - M[..., 0, 1] * M[..., 1, 0]
    with np.errstate(divide="ignore"):
        return np.log(np.maximum(d, 0.0))


def position_block(P: np.ndarray, model: MotionModel) -> np.ndarray:
    """The ``(..., 2, 2)`` position block of a state covariance."""
    i, j = model.pos_idx
    return P[..., [i, j], :][..., :, [i, j]]


def predict(x: np.ndarray, P: np.ndarray, model: MotionModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Time update: ``(x-, P-, Y-)`` from ``(x, P)`` with shapes ``(B, n)``, ``(B, n, n)``."""
    F = model.F
    # a stacked matrix-vector product per env: ``x @ F.T`` is one BLAS gemm whose rounding
    # depends on the batch size, which broke "env b of a batch replays a single env"
    x_pred = (F @ x[..., None])[..., 0]
    P_pred = F @ P @ F.T + model.Q
    return x_pred, P_pred, spd_inverse(P_pred)


def _embed_pos(vec2: np.ndarray, mat22: np.ndarray, model: MotionModel):
    """Place position-space vectors/matrices into the full state space."""
    B, n = vec2.shape[0], model.dim
    i, j = model.pos_idx
    v = np.zeros((B, n))
    v[:, i], v[:, j] = vec2[:, 0], vec2[:, 1]
    M = np.zeros((B, n, n))
    M[:, i, i], M[:, i, j] = mat22[:, 0, 0], mat22[:, 0, 1]
    M[:, j, i], M[:, j, j] = mat22[:, 1, 0], mat22[:, 1, 1]
    return v, M


def fuse(x_pred: np.ndarray, Y_pred: np.ndarray, uav_xy: np.ndarray, z: np.ndarray,
         use: np.ndarray, model: MotionModel, sigma_r: float, sigma_theta: float,
         min_fuse_range: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Measurement update fusing all UAVs' scans in information form.

    Args:
        x_pred, Y_pred: predicted state ``(B, n)`` and information ``(B, n, n)``.
        uav_xy: ``(B, N, 2)`` sensor positions; z: ``(B, N, 2)`` [range, bearing] scans.
        use: ``(B, N)`` bool, scans to fuse (detections).
        min_fuse_range: scans from a UAV closer than this to the *predicted* target
            are skipped: the bearing Jacobian grows as ``1/r`` and the linearisation
            is meaningless over the target (the zero-range guard).
    Returns:
        ``(x, Y, P)`` after the update.
    """
    i, j = model.pos_idx
    pos = np.stack([x_pred[:, i], x_pred[:, j]], axis=-1)
    r_hat, th_hat = range_bearing(uav_xy, pos)
    w = (use & (r_hat > max(min_fuse_range, 0.0))).astype(np.float64)
    J = position_information(r_hat, th_hat, sigma_r, sigma_theta) * w[..., None, None]
    H = jacobian_position(r_hat, th_hat)
    nu_r = (z[..., 0] - r_hat) / sigma_r**2 * w
    nu_t = wrap_angle(z[..., 1] - th_hat) / sigma_theta**2 * w
    # sum_i H_i^T R^-1 nu_i in position space
    g = H[..., 0, :] * nu_r[..., None] + H[..., 1, :] * nu_t[..., None]
    g_full, J_full = _embed_pos(g.sum(axis=1), J.sum(axis=1), model)
    Y = Y_pred + J_full
    Y = 0.5 * (Y + _swap(Y))
    P = spd_inverse(Y)
    x = x_pred + np.einsum("bij,bj->bi", P, g_full)
    return x, Y, P


def initialise(uav_xy: np.ndarray, z: np.ndarray, use: np.ndarray, model: MotionModel,
               sigma_r: float, sigma_theta: float, vel_std: float, acc_std: float,
               fallback_xy: np.ndarray, fallback_std: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First estimate from the first scan (SPEC §1.4, chosen).

    Each detecting UAV's scan converts to a Cartesian point ``p_i`` with information
    ``J_i = H_i^T R^-1 H_i`` (evaluated at the measurement). The fused position is
    ``(sum J_i)^-1 sum J_i p_i`` with information ``sum J_i``; velocity has prior
    ``N(0, vel_std^2 I)`` and (Singer) acceleration ``N(0, acc_std^2 I)``. An env
    where no UAV detected the target starts from an external cue
    ``N(fallback_xy, fallback_std^2 I)`` instead.

    Returns ``(x, Y, P)``.
    """
    B, N = uav_xy.shape[:2]
    w = use.astype(np.float64)
    pts = uav_xy + z[..., 0:1] * np.stack([np.cos(z[..., 1]), np.sin(z[..., 1])], axis=-1)
    Ji = position_information(np.abs(z[..., 0]), z[..., 1], sigma_r, sigma_theta) * w[..., None, None]
    J = Ji.sum(axis=1)
    rhs = np.einsum("bnij,bnj->bi", Ji, pts)
    none = w.sum(axis=1) == 0
    if none.any():
        J[none] = np.eye(2) / fallback_std**2
        rhs[none] = fallback_xy[none] / fallback_std**2
    J = 0.5 * (J + _swap(J))
    pos = np.linalg.solve(J, rhs[..., None])[..., 0]
    n = model.dim
    i, j = model.pos_idx
    x = np.zeros((B, n))
    x[:, i], x[:, j] = pos[:, 0], pos[:, 1]
    _, Y = _embed_pos(pos, J, model)
    vi, vj = model.vel_idx
    Y[:, vi, vi] = Y[:, vj, vj] = 1.0 / vel_std**2
    if model.order == 3:
        Y[:, 2, 2] = Y[:, 5, 5] = 1.0 / acc_std**2
    return x, Y, spd_inverse(Y)
