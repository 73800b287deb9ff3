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
from numba import njit

from .kinematics import wrap_scalar
from .sensors import information_entries, jacobian_entries, position_information
from .targets import MotionModel


def _swap(A: np.ndarray) -> np.ndarray:
    return np.swapaxes(A, -1, -2)


# The filter's linear algebra runs in small compiled loops, one env at a time: a batch of
# 4096 tiny 4x4/6x6 Cholesky factorisations through numpy costs more in temporaries and
# per-call overhead than in arithmetic, and a per-env loop also rounds identically whatever
# the batch size (env b of a batch replays a lone env bit for bit).
#
# ``dims`` is ``tuple(range(n))`` (see :func:`dims`): its length is part of its numba type,
# so each state size compiles its own kernels with constant loop bounds, which the compiler
# unrolls (2-3x faster than the same loops over a run-time n).


def dims(n: int) -> tuple:
    """The size token the kernels take for n x n matrices: ``tuple(range(n))``."""
    return tuple(range(int(n)))


@njit(cache=True, error_model="numpy")
def _chol_inverse(dims, A, out, L, Linv) -> bool:
    """``out = A^-1`` for one SPD matrix via ``A = L L^T`` (reads the symmetric part of A).

    Returns False, leaving ``out`` undefined, when a pivot is not positive.
    """
    n = len(dims)
    for j in range(n):
        d = A[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            return False
        L[j, j] = np.sqrt(d)
        # one division per pivot: the rest multiply by the reciprocal (divisions are the slow part)
        rinv = Linv[j, j] = 1.0 / L[j, j]
        for i in range(j + 1, n):
            v = 0.5 * (A[i, j] + A[j, i])
            for k in range(j):
                v -= L[i, k] * L[j, k]
            L[i, j] = v * rinv
    for i in range(n):  # L^-1, lower triangular
        for j in range(i):
            v = 0.0
            for k in range(j, i):
                v -= L[i, k] * Linv[k, j]
            Linv[i, j] = v * Linv[i, i]
    for i in range(n):  # A^-1 = L^-T L^-1, symmetric by construction
        for j in range(i, n):
            v = 0.0
            for k in range(j, n):
                v += Linv[k, i] * Linv[k, j]
            out[i, j] = v
            out[j, i] = v
    return True


@njit(cache=True, error_model="numpy")
def _repair_inverse(A, out):
    """Inverse of a matrix that rounding pushed off positive definiteness (eigenvalue floor)."""
    n = A.shape[0]
    w, V = np.linalg.eigh(0.5 * (A + A.T))
    floor = 1e-12 * np.abs(w).max() + 1e-300
    for k in range(n):
        w[k] = max(w[k], floor)
    for i in range(n):  # V diag(1/w) V^T, mirrored so the result is exactly symmetric
        for j in range(i, n):
            v = 0.0
            for k in range(n):
                v += V[i, k] * V[j, k] / w[k]
            out[i, j] = v
            out[j, i] = v


@njit(cache=True, error_model="numpy")
def spd_inverse_one(dims, A, out, L, Linv):
    """``out = A^-1`` for one SPD matrix (Cholesky; eigenvalue-floor repair if a pivot fails).

    ``dims``: the size token; ``L``, ``Linv``: ``(n, n)`` scratch.
    """
    if not _chol_inverse(dims, A, out, L, Linv):
        _repair_inverse(np.ascontiguousarray(A), out)


@njit(cache=True, error_model="numpy")
def _spd_inverse_batch(dims, A, out):
    n = len(dims)
    L = np.zeros((n, n))
    Linv = np.zeros((n, n))
    for b in range(A.shape[0]):
        spd_inverse_one(dims, A[b], out[b], L, Linv)


@njit(cache=True, error_model="numpy")
def predict_one(dims, x, P, F, Q, x_out, P_out, Y_out, L, Linv, FP):
    """One env's time update into ``(x_out, P_out, Y_out)``; ``L``, ``Linv``, ``FP``: ``(n, n)`` scratch."""
    n = len(dims)
    for i in range(n):
        v = 0.0
        for k in range(n):
            v += F[i, k] * x[k]
        x_out[i] = v
        for j in range(n):
            v = 0.0
            for k in range(n):
                v += F[i, k] * P[k, j]
            FP[i, j] = v
    for i in range(n):
        for j in range(i, n):
            v = Q[i, j]
            for k in range(n):
                v += FP[i, k] * F[j, k]
            P_out[i, j] = v
            P_out[j, i] = v
    spd_inverse_one(dims, P_out, Y_out, L, Linv)


@njit(cache=True, error_model="numpy")
def _predict_batch(dims, x, P, F, Q, x_out, P_out, Y_out):
    n = len(dims)
    L = np.zeros((n, n))
    Linv = np.zeros((n, n))
    FP = np.zeros((n, n))
    for b in range(x.shape[0]):
        predict_one(dims, x[b], P[b], F, Q, x_out[b], P_out[b], Y_out[b], L, Linv, FP)


def spd_inverse(A: np.ndarray) -> np.ndarray:
    """Inverse of a batch ``(..., n, n)`` of symmetric positive definite matrices via Cholesky.

    ``A = L L^T`` gives ``A^-1 = L^-T L^-1``, symmetric PSD by construction. A matrix
    that rounding pushed off positive definiteness is repaired by clipping its
    eigenvalues to a tiny positive floor relative to its largest one.
    """
    A = np.asarray(A, dtype=np.float64)
    flat = np.ascontiguousarray(A.reshape((-1,) + A.shape[-2:]))
    out = np.empty_like(flat)
    _spd_inverse_batch(dims(flat.shape[-1]), flat, out)
    return out.reshape(A.shape)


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
    """Time update: ``(x-, P-, Y-)`` from ``(x, P)`` with shapes ``(B, n)``, ``(B, n, n)``.

    ``x- = F x``, ``P- = F P F^T + Q`` (symmetric by construction), ``Y- = (P-)^-1``.
    """
    x = np.ascontiguousarray(x, dtype=np.float64)
    P = np.ascontiguousarray(P, dtype=np.float64)
    x_pred, P_pred, Y_pred = np.empty_like(x), np.empty_like(P), np.empty_like(P)
    _predict_batch(dims(model.dim), x, P, model.F, model.Q, x_pred, P_pred, Y_pred)
    return x_pred, P_pred, Y_pred


def _embed_pos(mat22: np.ndarray, model: MotionModel) -> np.ndarray:
    """``(B, n, n)`` state-space matrix holding ``(B, 2, 2)`` in its position block."""
    B, n = mat22.shape[0], model.dim
    i, j = model.pos_idx
    M = np.zeros((B, n, n))
    M[:, i, i], M[:, i, j] = mat22[:, 0, 0], mat22[:, 0, 1]
    M[:, j, i], M[:, j, j] = mat22[:, 1, 0], mat22[:, 1, 1]
    return M


@njit(cache=True, error_model="numpy")
def fuse_one(dims, x_pred, Y_pred, uav, z, use, pi, pj, a, inv_st2, min_range, x_out, Y_out, P_out, L, Linv):
    """One env's measurement update (see :func:`fuse`); ``L``, ``Linv``: ``(n, n)`` scratch."""
    n = len(dims)
    px, py = x_pred[pi], x_pred[pj]
    j00 = j01 = j11 = g0 = g1 = 0.0
    for k in range(uav.shape[0]):
        if not use[k]:
            continue
        dx, dy = px - uav[k, 0], py - uav[k, 1]
        r = np.sqrt(dx * dx + dy * dy)  # not hypot: its overflow guard is moot at these scales and slow
        if not r > min_range:
            continue
        th = np.arctan2(dy, dx)
        c, s = dx / r, dy / r  # cos and sin of th, without the trigonometry
        i00, i01, i11 = information_entries(r, c, s, a, inv_st2)
        j00 += i00
        j01 += i01
        j11 += i11
        h00, h01, h10, h11 = jacobian_entries(r, c, s)
        nr = (z[k, 0] - r) * a
        nt = wrap_scalar(z[k, 1] - th) * inv_st2
        g0 += h00 * nr + h10 * nt
        g1 += h01 * nr + h11 * nt
    for i in range(n):
        for j in range(i, n):
            v = 0.5 * (Y_pred[i, j] + Y_pred[j, i])
            Y_out[i, j] = v
            Y_out[j, i] = v
    Y_out[pi, pi] += j00
    Y_out[pj, pj] += j11
    Y_out[pi, pj] += j01
    Y_out[pj, pi] += j01
    spd_inverse_one(dims, Y_out, P_out, L, Linv)
    for i in range(n):
        x_out[i] = x_pred[i] + P_out[i, pi] * g0 + P_out[i, pj] * g1


@njit(cache=True, error_model="numpy")
def _fuse_batch(dims, x_pred, Y_pred, uav, z, use, pi, pj, a, inv_st2, min_range, x_out, Y_out, P_out):
    n = len(dims)
    L = np.zeros((n, n))
    Linv = np.zeros((n, n))
    for b in range(x_pred.shape[0]):
        fuse_one(dims, x_pred[b], Y_pred[b], uav[b], z[b], use[b], pi, pj, a, inv_st2, min_range,
                 x_out[b], Y_out[b], P_out[b], L, Linv)


def fuse(x_pred: np.ndarray, Y_pred: np.ndarray, uav_xy: np.ndarray, z: np.ndarray,
         use: np.ndarray, model: MotionModel, sigma_r: float, sigma_theta: float,
         min_fuse_range: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Measurement update fusing all UAVs' scans in information form (SPEC §1.4).

    Per env, every used scan i adds ``H_i^T R^-1 H_i`` to the position block of ``Y-`` and
    ``H_i^T R^-1 nu_i`` to the gradient ``g`` (``H_i`` at the predicted target, bearing
    innovation wrapped); then ``P = Y^-1`` (Cholesky) and ``x = x- + P g``.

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
    x_pred = np.ascontiguousarray(x_pred, dtype=np.float64)
    Y_pred = np.ascontiguousarray(Y_pred, dtype=np.float64)
    x, Y, P = np.empty_like(x_pred), np.empty_like(Y_pred), np.empty_like(Y_pred)
    _fuse_batch(dims(model.dim), x_pred, Y_pred, np.ascontiguousarray(uav_xy, dtype=np.float64),
                np.ascontiguousarray(z, dtype=np.float64), np.ascontiguousarray(use, dtype=np.bool_),
                i, j, 1.0 / sigma_r**2, 1.0 / sigma_theta**2, max(min_fuse_range, 0.0), x, Y, P)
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
    Y = _embed_pos(J, model)
    vi, vj = model.vel_idx
    Y[:, vi, vi] = Y[:, vj, vj] = 1.0 / vel_std**2
    if model.order == 3:
        Y[:, 2, 2] = Y[:, 5, 5] = 1.0 / acc_std**2
    return x, Y, spd_inverse(Y)
