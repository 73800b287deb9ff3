"""The extended information filter fusing every UAV's scan (docs/model.md §1.4, paper §2.5).

Information matrix ``Y = P^-1`` and information state ``y = Y x``:

    predict:  P- = F Y^-1 F^T + Q,   Y- = (P-)^-1,   x- = F x
    update :  Y  = Y- + sum_i H_i^T R^-1 H_i
              y  = Y- x- + sum_i H_i^T R^-1 (nu_i + H_i x-),   nu_i = wrap(z_i - h(p_i, x-))

Fusion is the plain sum over UAVs. The state is kept as ``(x, P, Y)``: the update
solves ``Y x = y`` as ``x = x- + P sum_i H_i^T R^-1 nu_i`` (the same thing, with the
already factored ``P``). Inverses go through a Cholesky factor, so ``P`` and ``Y``
come out symmetric positive definite by construction.

The World's step runs this update through ``tracking.track_update_one`` (docs/model.md §6), which
adds, only where the prior is wide compared with the scan or after a coast, a validation gate,
initiation from the scans (a converted-measurement update), an iterated update and a restart
after repeated gating, and keeps each env's track status. This module is the filter (predict,
update, the SPD inverses, the scan model); ``models/tracking.py`` is the track management.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit, types

from .kinematics import wrap_scalar
from .sensors import (
    BEARING_COMPONENT,
    MIXED,
    RANGE_BEARING,
    RANGE_COMPONENT,
    as_component_codes,
    as_information,
    as_jacobian,
    as_weights,
    information_entries,
    jacobian_entries,
    sensor_entry,
    sensor_functions,
    team_sensor_params,
    uav_row,
)
from .targets import MotionModel

# The filter's linear algebra runs in small compiled loops, one env at a time: a batch of
# 4096 tiny 4x4/6x6 Cholesky factorisations through numpy costs more in temporaries and
# per-call overhead than in arithmetic, and a per-env loop also rounds identically whatever
# the batch size (env b of a batch replays a lone env bit for bit).
#
# The per-env steps that take records (``predict_one``, ``info_update_one``, ``fuse_one``) are
# inlined by numba itself (``inline="always"``): called through LLVM, their record arguments
# cost ~10 % of a step (measured), inlined they cost nothing and the step is ~9 % faster than
# with the positional arguments they replaced. The numbers are the same bit for bit.
#
# ``dims`` is ``tuple(range(n))`` (see :func:`dims`): its length is part of its numba type,
# so each state size compiles its own kernels with constant loop bounds, which the compiler
# unrolls (2-3x faster than the same loops over a run-time n).


def dims(n: int) -> tuple:
    """The size token the kernels take for n x n matrices: ``tuple(range(n))``."""
    return tuple(range(int(n)))


class ScanModel(NamedTuple):
    """The measurement constants every update takes (one record instead of eight arguments).

    ``pi``, ``pj``: indices of x and y in the state; ``a = 1/sigma_r^2``,
    ``inv_st2 = 1/sigma_theta^2`` (the scan's information weights); ``min_range``: scans from a
    UAV closer than this to the target are not fused (the zero-range guard); ``sensor``: the
    scenario's entry of ``sensors.SENSOR_TABLE`` (its code), ``funcs`` the table's information
    and Jacobian entry points (``sensors.sensor_functions``) and ``params`` the entry's parameter
    array: :func:`scan_information` and :func:`scan_jacobian` read them. A team whose UAVs fly
    different entries has ``sensor = sensors.MIXED`` and ``params`` its per-UAV table followed by
    its entries' parameters (``sensors.team_sensor_params``): scan ``k`` then reads UAV ``k``'s
    entry and slice (:func:`uav_sensor`).
    """

    pi: int
    pj: int
    a: float
    inv_st2: float
    min_range: float
    sensor: int
    funcs: np.ndarray
    params: np.ndarray


#: The record's numba type as the step kernel builds it (the entry points read-only), for
#: signatures that carry it (``rewards.RewardContext``)
SCAN_MODEL_TYPE = types.NamedTuple(
    [types.int64, types.int64, types.float64, types.float64, types.float64, types.int64]
    + [types.Array(types.int64, 2, "C", readonly=True), types.float64[::1]],
    ScanModel,
)


class LinearMotion(NamedTuple):
    """The filter's motion over one step, as :func:`predict_one` takes it: ``x' = F x + w``,
    ``w ~ N(0, Q)`` (``F``, ``Q`` ``(n, n)``)."""

    F: np.ndarray
    Q: np.ndarray


class Estimate(NamedTuple):
    """One env's filter state as the per-env updates (:func:`info_update_one`,
    ``tracking.track_update_one``) read it (the prior) or write it (the posterior): state ``x``
    ``(n,)``, covariance ``P`` and information ``Y`` ``(n, n)``."""

    x: np.ndarray
    P: np.ndarray
    Y: np.ndarray


class Scans(NamedTuple):
    """One env's scans: sensor positions ``uav`` ``(N, 2)``, measurements ``z`` ``(N, d)`` and
    ``use`` ``(N,)`` bool, the scans to fuse (the detections)."""

    uav: np.ndarray
    z: np.ndarray
    use: np.ndarray


class FilterScratch(NamedTuple):
    """Work arrays of one env's filter step, allocated once per kernel call (:func:`filter_scratch`).

    ``L``, ``Linv``, ``FP``: ``(n, n)``; ``x_lin``: ``(n,)`` the iterated update's linearisation
    point; ``use2``: ``(N,)`` bool, the scans that pass the gate.
    """

    L: np.ndarray
    Linv: np.ndarray
    FP: np.ndarray
    x_lin: np.ndarray
    use2: np.ndarray


def scan_model(
    model: MotionModel,
    sigma_r: float,
    sigma_theta: float,
    min_fuse_range: float,
    *,
    sensor: str = "range_bearing",
    params: dict | None = None,
) -> ScanModel:
    """The :class:`ScanModel` of a motion model and sensor (``min_fuse_range`` floored at 0;
    ``sensor`` an entry of ``sensors.SENSOR_TABLE``, ``params`` its parameters by name, or a
    sequence of one entry per UAV, each flying its defaults)."""
    i, j = model.pos_idx
    names = (sensor,) if isinstance(sensor, str) else tuple(sensor)
    values = team_sensor_params(names, params)
    code = sensor_entry(names[0]).code if len(set(names)) == 1 else MIXED
    return ScanModel(
        int(i),
        int(j),
        1.0 / sigma_r**2,
        1.0 / sigma_theta**2,
        max(float(min_fuse_range), 0.0),
        code,
        sensor_functions(),
        values,
    )


@njit(cache=True, error_model="numpy", inline="always")
def uav_sensor(sm, k):
    """``(code, params)``: the sensor entry scan ``k`` of the :class:`ScanModel` ``sm`` reads, and
    that entry's parameter array (the team's, unless ``sm.sensor`` is ``sensors.MIXED``)."""
    code, start, stop = sm.sensor, 0, len(sm.params)
    if code == MIXED:
        code, start, stop, _ = uav_row(sm.params, k)
    return code, sm.params[start:stop]


@njit(cache=True, error_model="numpy", inline="always")
def scan_information(sm, k, r, c, s):
    """``(j00, j01, j11)``: scan ``k``'s position information ``H^T R^-1 H`` from its sensor entry
    (the scenario's, ``sm.sensor``, or UAV ``k``'s in a mixed team, :func:`uav_sensor`), the
    target at range ``r`` along the line of sight ``(c, s)``.

    The built-in ``range_bearing`` (code 0) of a one-entry team is inlined: it runs on every scan
    of every step, and an indirect call would keep the compiler from folding it into the update;
    any other entry, and every entry of a mixed team, is called through its address (the numbers
    of both paths are the entry's own). A mixed team's lookup is scalar reads before that one
    call: a call of its own in these inlined functions slowed the one-entry update by a sixth
    (measured), though never taken there."""
    if sm.sensor == RANGE_BEARING:
        return information_entries(r, c, s, sm.a, sm.inv_st2)
    code, params = uav_sensor(sm, k)
    return as_information(sm.funcs[code, 0], sm.funcs[code, 1])(r, c, s, sm.a, sm.inv_st2, params)


@njit(cache=True, error_model="numpy", inline="always")
def scan_jacobian(sm, k, r, c, s):
    """``(h00, h01, h10, h11)``: scan ``k``'s Jacobian rows from its sensor entry (inlined for a
    one-entry ``range_bearing`` team, as :func:`scan_information`)."""
    if sm.sensor == RANGE_BEARING:
        return jacobian_entries(r, c, s)
    code, params = uav_sensor(sm, k)
    return as_jacobian(sm.funcs[code, 2], sm.funcs[code, 3])(r, c, s, params)


@njit(cache=True, error_model="numpy", inline="always")
def scan_weights(sm, k, r):
    """``(w0, w1)``: the diagonal of scan ``k``'s ``R^-1`` at range ``r`` from its sensor entry
    (for a one-entry ``range_bearing`` team, inlined, ``(a, inv_st2)``)."""
    if sm.sensor == RANGE_BEARING:
        return sm.a, sm.inv_st2
    code, params = uav_sensor(sm, k)
    return as_weights(sm.funcs[code, 4], sm.funcs[code, 5])(r, sm.a, sm.inv_st2, params)


@njit(cache=True, error_model="numpy", inline="always")
def scan_components(sm, k):
    """``(c0, c1)``: the component code of each row of scan ``k`` (``sensors``: range 0, bearing 1,
    -1 past the entry's ``dim``), from its entry's declared ``components`` (inlined as ``(0, 1)``
    for a one-entry ``range_bearing`` team)."""
    if sm.sensor == RANGE_BEARING:
        return RANGE_COMPONENT, BEARING_COMPONENT
    code, params = uav_sensor(sm, k)
    return as_component_codes(sm.funcs[code, 6], sm.funcs[code, 7])(params)


@njit(cache=True, error_model="numpy", inline="always")
def component_residual(code, z, r, th):
    """One scan row's residual ``z - h`` by its component ``code``: against the range ``r`` (range,
    0) or the bearing ``th``, wrapped to (-pi, pi] (bearing, 1)."""
    if code == RANGE_COMPONENT:
        return z - r
    return wrap_scalar(z - th)


@njit(cache=True)
def filter_scratch(n, n_uavs):
    """A :class:`FilterScratch` for ``n`` states and ``n_uavs`` scans."""
    return FilterScratch(np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, n)), np.empty(n), np.empty(n_uavs, np.bool_))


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


@njit(cache=True, error_model="numpy", inline="always")
def predict_one(dims, est, motion, out, scratch):
    """One env's time update of the :class:`Estimate` ``est`` (its ``Y`` is not read) by the
    :class:`LinearMotion` ``motion`` into the :class:`Estimate` ``out`` (``scratch``: a
    :class:`FilterScratch`)::

        x- = F x,   P- = F P F^T + Q,   Y- = (P-)^-1
    """
    n = len(dims)
    x, P, F, Q = est.x, est.P, motion.F, motion.Q
    x_out, P_out, Y_out = out.x, out.P, out.Y
    FP = scratch.FP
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
    spd_inverse_one(dims, P_out, Y_out, scratch.L, scratch.Linv)


@njit(cache=True, error_model="numpy")
def _predict_batch(dims, est, motion, out):
    # the records hold (B, ...) arrays; each env's rows go to predict_one as its records
    scratch = filter_scratch(len(dims), 0)
    for b in range(est.x.shape[0]):
        predict_one(
            dims, Estimate(est.x[b], est.P[b], est.P[b]), motion, Estimate(out.x[b], out.P[b], out.Y[b]), scratch
        )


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


@njit(cache=True, error_model="numpy")
def position_logdet_one(P, pi, pj):
    """``log det`` of the 2x2 block ``(pi, pj)`` of one matrix (``-inf`` where it is singular)."""
    d = P[pi, pi] * P[pj, pj] - P[pi, pj] * P[pj, pi]
    return np.log(max(d, 0.0))


@njit(cache=True, error_model="numpy")
def _logdet_2x2_batch(M, out):
    for b in range(M.shape[0]):
        out[b] = position_logdet_one(M[b], 0, 1)


def logdet_2x2(M: np.ndarray) -> np.ndarray:
    """``log det`` of ``(..., 2, 2)`` matrices (``-inf`` where singular): :func:`position_logdet_one`."""
    M = np.asarray(M, dtype=np.float64)
    flat = np.ascontiguousarray(M.reshape((-1, 2, 2)))
    out = np.empty(len(flat))
    _logdet_2x2_batch(flat, out)
    return out.reshape(M.shape[:-2])[()]  # [()]: a scalar for one matrix, as numpy's own log gives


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
    est, out = Estimate(x, P, P), Estimate(x_pred, P_pred, Y_pred)  # the input's Y is unread
    _predict_batch(dims(model.dim), est, LinearMotion(model.F, model.Q), out)
    return x_pred, P_pred, Y_pred


def embed_position(mat22: np.ndarray, model: MotionModel) -> np.ndarray:
    """``(B, n, n)`` state-space matrix holding ``(B, 2, 2)`` in its position block."""
    B, n = mat22.shape[0], model.dim
    i, j = model.pos_idx
    M = np.zeros((B, n, n))
    M[:, i, i], M[:, i, j] = mat22[:, 0, 0], mat22[:, 0, 1]
    M[:, j, i], M[:, j, j] = mat22[:, 1, 0], mat22[:, 1, 1]
    return M


@njit(cache=True, error_model="numpy")
def converted_offset(uav, z, px, py):
    """``(cos b, sin b, p - (px, py))`` for one scan ``z = (r, b)`` from ``uav``, ``p = uav + r (cos b, sin b)``."""
    c, s = np.cos(z[1]), np.sin(z[1])
    return c, s, uav[0] + z[0] * c - px, uav[1] + z[0] * s - py


@njit(cache=True, error_model="numpy")
def cartesian_innovation(uav, z, px, py, converted):
    """``(r, cos, sin, d0, d1)`` of one scan ``z = (r, b)`` from ``uav`` against the target at ``(px, py)``.

    Converted: ``r`` the measured range and ``d = p - (px, py)`` the converted point's offset
    (:func:`converted_offset`). Linearised: ``r`` the predicted range, and ``d`` the range and
    bearing innovation turned into metres along and across the line of sight,
    ``d = nu_r u + r wrap(nu_b) n``. (The caller skips scans with ``r`` not above its
    ``min_range``, so a zero range's NaN is never used.)
    """
    if converted:
        c, s, d0, d1 = converted_offset(uav, z, px, py)
        return z[0], c, s, d0, d1
    dx, dy = px - uav[0], py - uav[1]
    r = np.sqrt(dx * dx + dy * dy)
    c, s = dx / r, dy / r
    vr, vt = z[0] - r, r * wrap_scalar(z[1] - np.arctan2(dy, dx))
    return r, c, s, vr * c - vt * s, vr * s + vt * c


@njit(cache=True, error_model="numpy", inline="always")
def info_update_one(dims, prior, x_lin, scans, sm, converted, post, scratch):
    """One env's information-form scan update, linearised at ``x_lin``; returns ``(nis, n_fused, dof)``.

    ``prior``: the prediction ``x-``, ``Y-`` (an :class:`Estimate`; its ``P`` is not read);
    ``scans``: the env's :class:`Scans`; ``sm``: the :class:`ScanModel`; ``post``: the
    :class:`Estimate` written; ``scratch``: a :class:`FilterScratch` (``L``, ``Linv`` used).

    Linearised (``converted`` False), each used scan i with ``H_i`` and ``h_i`` taken at ``x_lin``::

        nu_i = wrap(z_i - h_i(x_lin)) + H_i (x_lin - x-)            (the innovation about x-)
        Y    = Y- + sum_i H_i^T R^-1 H_i,   x = x- + Y^-1 sum_i H_i^T R^-1 nu_i

    ``x_lin = x-`` is the EKF update; iterating ``x_lin <- x`` is Gauss-Newton on the same
    scans (the iterated EKF). Converted (``converted`` True), each scan becomes the point
    ``p_i = uav_i + r_i (cos b_i, sin b_i)`` with information ``J_i = H_i^T R^-1 H_i`` taken at
    the *measurement*, a linear observation of the position::

        Y = Y- + sum_i E J_i E^T,   x = x- + Y^-1 sum_i E J_i (p_i - E^T x-)

    (``E`` embeds the position block), which with a wide prior is the reset's initiation from
    the scan. ``nis`` is the scans' joint normalised innovation squared
    ``nu^T (H P- H^T + R)^-1 nu = sum_i nu_i^T R^-1 nu_i - g^T P g`` (Woodbury, ``g`` the summed
    gradient), with ``dof`` degrees of freedom (the fused scans' components). Scans whose range (predicted at ``x_lin``,
    or measured when converted) is not above ``min_range`` are skipped.

    The residual is read by component (:func:`scan_components`): a (range, bearing) scan's two
    rows are the inlined loop below; a one-component scan's one row is
    ``nu_i = z_i[0] - h_i(x_lin) + H_i (x_lin - x-)`` of its component (:func:`component_residual`,
    a bearing wrapped) with the entry's Jacobian row 0 and weight ``w0`` (its row 1 is zero). A
    one-component scan fixes no point, so ``converted`` is read only for (range, bearing) scans:
    a one-component update is always the linearised one.
    """
    n = len(dims)
    x_pred, Y_pred = prior.x, prior.Y
    uav, z, use = scans
    x_out, P_out, Y_out = post
    pi, pj, min_range = sm.pi, sm.pj, sm.min_range
    j00 = j01 = j11 = g0 = g1 = quad = 0.0
    used = dof = 0
    ox, oy = x_lin[pi] - x_pred[pi], x_lin[pj] - x_pred[pj]
    mixed = sm.sensor == MIXED  # each scan its own entry's components (else the team's, read once)
    c0, c1 = scan_components(sm, 0)
    for k in range(uav.shape[0]):
        if not use[k]:
            continue
        if mixed:
            c0, c1 = scan_components(sm, k)
        if c1 < 0:  # a one-component scan: its row 0 is the component c0
            dx, dy = x_lin[pi] - uav[k, 0], x_lin[pj] - uav[k, 1]
            r = np.sqrt(dx * dx + dy * dy)
            if not r > min_range:
                continue
            c, s = dx / r, dy / r
            i00, i01, i11 = scan_information(sm, k, r, c, s)
            h00, h01, _, _ = scan_jacobian(sm, k, r, c, s)
            w0, _ = scan_weights(sm, k, r)
            v = component_residual(c0, z[k, 0], r, np.arctan2(dy, dx)) + (h00 * ox + h01 * oy)
            nv = v * w0
            g0 += h00 * nv
            g1 += h01 * nv
            quad += v * nv
        elif converted:
            r = z[k, 0]
            if not r > min_range:
                continue
            c, s, d0, d1 = converted_offset(uav[k], z[k], x_pred[pi], x_pred[pj])
            i00, i01, i11 = scan_information(sm, k, r, c, s)
            e0 = i00 * d0 + i01 * d1
            e1 = i01 * d0 + i11 * d1
            g0 += e0
            g1 += e1
            quad += d0 * e0 + d1 * e1
        else:
            dx, dy = x_lin[pi] - uav[k, 0], x_lin[pj] - uav[k, 1]
            r = np.sqrt(dx * dx + dy * dy)  # not hypot: its overflow guard is moot at these scales and slow
            if not r > min_range:
                continue
            th = np.arctan2(dy, dx)
            c, s = dx / r, dy / r  # cos and sin of th, without the trigonometry
            i00, i01, i11 = scan_information(sm, k, r, c, s)
            h00, h01, h10, h11 = scan_jacobian(sm, k, r, c, s)
            # the offset terms are exact zeros for the EKF (x_lin = x-), which leaves its numbers unchanged
            vr = z[k, 0] - r + (h00 * ox + h01 * oy)
            vt = wrap_scalar(z[k, 1] - th) + (h10 * ox + h11 * oy)
            w0, w1 = scan_weights(sm, k, r)
            nr = vr * w0
            nt = vt * w1
            g0 += h00 * nr + h10 * nt
            g1 += h01 * nr + h11 * nt
            quad += vr * nr + vt * nt
        j00 += i00
        j01 += i01
        j11 += i11
        used += 1
        dof += 1 if c1 < 0 else 2
    for i in range(n):
        for j in range(i, n):
            v = 0.5 * (Y_pred[i, j] + Y_pred[j, i])
            Y_out[i, j] = v
            Y_out[j, i] = v
    Y_out[pi, pi] += j00
    Y_out[pj, pj] += j11
    Y_out[pi, pj] += j01
    Y_out[pj, pi] += j01
    spd_inverse_one(dims, Y_out, P_out, scratch.L, scratch.Linv)
    for i in range(n):
        x_out[i] = x_pred[i] + P_out[i, pi] * g0 + P_out[i, pj] * g1
    nis = quad - (g0 * (P_out[pi, pi] * g0 + P_out[pi, pj] * g1) + g1 * (P_out[pj, pi] * g0 + P_out[pj, pj] * g1))
    return nis, used, dof


@njit(cache=True, error_model="numpy", inline="always")
def fuse_one(dims, prior, scans, sm, post, scratch):
    """One env's EKF measurement update (see :func:`fuse`) of the :class:`Estimate` ``prior`` (its
    ``P`` is not read) by the :class:`Scans` ``scans`` into ``post``: :func:`info_update_one`
    linearised at the prediction; returns ``(nis, n_fused)``."""
    nis, used, _ = info_update_one(dims, prior, prior.x, scans, sm, False, post, scratch)
    return nis, used


def batch_scan_args(uav_xy, z, use, *, model, sigma_r, sigma_theta, min_fuse_range, sensor, params) -> tuple:
    """The batched updates' scan inputs as their kernels take them: ``(Scans, ScanModel)``, the
    :class:`Scans` of ``(B, ...)`` arrays."""
    scans = Scans(
        np.ascontiguousarray(uav_xy, dtype=np.float64),
        np.ascontiguousarray(z, dtype=np.float64),
        np.ascontiguousarray(use, dtype=np.bool_),
    )
    return scans, scan_model(model, sigma_r, sigma_theta, min_fuse_range, sensor=sensor, params=params)


@njit(cache=True, error_model="numpy")
def _fuse_batch(dims, prior, scans, sm, post):
    # the records hold (B, ...) arrays; each env's rows go to info_update_one as its records
    scratch = filter_scratch(len(dims), 0)
    for b in range(prior.x.shape[0]):
        env_prior = Estimate(prior.x[b], prior.Y[b], prior.Y[b])  # the prior's P is unread
        env_scans = Scans(scans.uav[b], scans.z[b], scans.use[b])
        env_post = Estimate(post.x[b], post.P[b], post.Y[b])
        info_update_one(dims, env_prior, env_prior.x, env_scans, sm, False, env_post, scratch)  # fuse_one's update


def fuse(
    x_pred: np.ndarray,
    Y_pred: np.ndarray,
    *,
    uav_xy: np.ndarray,
    z: np.ndarray,
    use: np.ndarray,
    model: MotionModel,
    sigma_r: float,
    sigma_theta: float,
    min_fuse_range: float = 0.0,
    sensor: str = "range_bearing",
    sensor_params: dict | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Measurement update fusing all UAVs' scans in information form (docs/model.md §1.4).

    Per env, every used scan i adds ``H_i^T R^-1 H_i`` to the position block of ``Y-`` and
    ``H_i^T R^-1 nu_i`` to the gradient ``g`` (``H_i`` at the predicted target, bearing
    innovation wrapped); then ``P = Y^-1`` (Cholesky) and ``x = x- + P g``.

    Args:
        x_pred, Y_pred: predicted state ``(B, n)`` and information ``(B, n, n)``.
        uav_xy: ``(B, N, 2)`` sensor positions; z: ``(B, N, dim)`` scans, the entry's components
            (``range_bearing``: [range, bearing]).
        use: ``(B, N)`` bool, scans to fuse (detections).
        min_fuse_range: scans from a UAV closer than this to the *predicted* target
            are skipped: the bearing Jacobian grows as ``1/r`` and the linearisation
            is meaningless over the target (the zero-range guard).
        sensor, sensor_params: the ``sensors.SENSOR_TABLE`` entry (its information and
            Jacobian) and its parameters by name.
    Returns:
        ``(x, Y, P)`` after the update.
    """
    x_pred = np.ascontiguousarray(x_pred, dtype=np.float64)
    Y_pred = np.ascontiguousarray(Y_pred, dtype=np.float64)
    x, Y, P = np.empty_like(x_pred), np.empty_like(Y_pred), np.empty_like(Y_pred)
    scan_kw = dict(sigma_r=sigma_r, sigma_theta=sigma_theta, min_fuse_range=min_fuse_range, sensor=sensor)
    scans, sm = batch_scan_args(uav_xy, z, use, model=model, **scan_kw, params=sensor_params)
    _fuse_batch(dims(model.dim), Estimate(x_pred, Y_pred, Y_pred), scans, sm, Estimate(x, P, Y))
    return x, Y, P
