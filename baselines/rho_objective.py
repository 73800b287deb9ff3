"""RHO's planning objective and its exact gradient, compiled (docs/model.md §3.3; :mod:`baselines.rho`).

One call of :func:`objective_batch` evaluates every env of a stacked solve: the planned path at
Ts resolution (docs/model.md §1.1), the covariance recursion over the ``Np`` planning points, the
closing cone, and, if asked, the reverse-mode gradient of all of it. It is the numpy
implementation that ``RecedingHorizon.objective`` carried before, loop for loop (the tests keep
that implementation as their oracle), without the Python per-planning-step loop and the
hundreds of small temporaries it made per evaluation.

The information of one planned scan, and its derivative, come from the scenario's sensor entry
(``sensors.SENSOR_TABLE``, its ``plan_information`` and ``plan_information_vjp``), carried in a
:class:`PlanSensor` record: the built-in ``range_bearing`` is inlined
(``sensors.planning_information`` and ``sensors.planning_information_vjp``), any other entry is
called through its address, as the filter does.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from uavtrack_env.models import sensors
from uavtrack_env.models.sensors import (
    as_plan_information,
    as_plan_information_vjp,
    planning_information,
    planning_information_vjp,
)


class PlanSensor(NamedTuple):
    """The sensor RHO plans with (docs/model.md §3.3), as :func:`objective_batch` reads it:
    ``inline`` (the built-in range_bearing, whose pair is inlined), ``funcs`` ``(4,)`` int64 the
    entry points of the entry's ``plan_information`` and ``plan_information_vjp``
    (``sensors.planning_functions``), its parameter array ``params``, and the scenario's
    ``a = 1/sigma_r^2``, ``inv_st2 = 1/sigma_theta^2``."""

    inline: bool
    funcs: np.ndarray
    params: np.ndarray
    a: float
    inv_st2: float


def plan_sensor(scenario) -> tuple[PlanSensor, object]:
    """The :class:`PlanSensor` of ``scenario``'s sensor entry and what keeps its compiled functions
    alive (hold it as long as the record); ``ValueError`` naming the sensor where its entry gives
    no planning pair (``sensors.planning_functions``)."""
    snapshot = sensors.planning_functions(scenario.sensor)
    entry = sensors.SENSOR_TABLE[scenario.sensor]
    record = PlanSensor(
        entry.code == sensors.RANGE_BEARING,
        snapshot.addresses,
        entry.param_values(scenario.sensor_params, "sensor"),
        1.0 / scenario.sigma_r**2,
        1.0 / scenario.sigma_theta**2,
    )
    return record, snapshot


@njit(cache=True, error_model="numpy")
def plan_path(u, pos0, psi0, m, aw, dv, pts, psi, cpsi, spsi):
    """Fill ``pts (N, Np, 2)`` (positions at the planning points), ``psi (N, Np m)`` (step headings)
    and their ``cos``, ``sin`` for one env's plan ``u (N, Np)``: docs/model.md §1.1 at Ts
    resolution, summed in the order of the numpy path's cumulative sums; ``cos``, ``sin`` are exact
    at each segment's start and rotated by the segment's turn in between (~1e-15 relative)."""
    N, Np = u.shape
    for i in range(N):
        turned = 0.0
        x = 0.0
        y = 0.0
        for j in range(Np):
            # within a segment the heading turns by aw u_j a step: rotate (cos, sin) by it rather
            # than call cos and sin at every step (they were two thirds of an evaluation)
            v = u[i, j]
            hd = psi0[i] + aw * turned
            ck, sk = np.cos(hd), np.sin(hd)
            cd, sd = np.cos(aw * v), np.sin(aw * v)
            for r in range(m):
                k = j * m + r
                psi[i, k] = psi0[i] + aw * turned
                cpsi[i, k], spsi[i, k] = ck, sk
                x += dv * ck
                y += dv * sk
                ck, sk = ck * cd - sk * sd, sk * cd + ck * sd
                turned += v
            pts[i, j, 0] = pos0[i, 0] + x
            pts[i, j, 1] = pos0[i, 1] + y


@njit(cache=True, error_model="numpy")
def path_batch(u, pos0, psi0, m, aw, dv, pts, psi):
    """:func:`plan_path` for every env: ``u (B, N, k)``, ``pos0 (B, N, 2)``, ``psi0 (B, N)`` into
    ``pts (B, N, k, 2)`` and ``psi (B, N, k m)``."""
    B, N, k = u.shape
    cpsi = np.empty((N, k * m))
    spsi = np.empty((N, k * m))
    for b in range(B):
        plan_path(u[b], pos0[b], psi0[b], m, aw, dv, pts[b], psi[b], cpsi, spsi)


@njit(cache=True, error_model="numpy")
def fly_segment(cmd, pos, psi, m, aw, dv):
    """One planning segment of a rollout: the turn fractions ``cmd (B, N)`` clipped to [-1, 1] as
    ``np.clip`` does (NaN passes), held for ``m`` steps from ``pos (B, N, 2)``, ``psi (B, N)``.

    Returns ``(u, pos', psi')``, new arrays, in the arithmetic of :func:`plan_path` for a
    one-segment plan followed by ``psi' = psi_{m-1} + aw u``, the rollouts' update.
    """
    B, N = cmd.shape
    u = np.empty((B, N, 1))
    pts = np.empty((B, N, 1, 2))
    steps = np.empty((N, m))
    cpsi = np.empty((N, m))
    spsi = np.empty((N, m))
    psi_out = np.empty((B, N))
    for b in range(B):
        for i in range(N):
            v = cmd[b, i]
            if v > 1.0:
                v = 1.0
            elif v < -1.0:
                v = -1.0
            u[b, i, 0] = v
        plan_path(u[b], pos[b], psi[b], m, aw, dv, pts[b], steps, cpsi, spsi)
        for i in range(N):
            psi_out[b, i] = steps[i, m - 1] + aw * u[b, i, 0]
    u, pos_out = u[:, :, 0].copy(), pts[:, :, 0, :].copy()
    return u, pos_out, psi_out


@njit(cache=True, error_model="numpy")
def _matmul(X, Y, out):
    # out = X @ Y for the small n x n blocks of the recursion (a BLAS call costs more than the sum)
    n, k, p = X.shape[0], X.shape[1], Y.shape[1]
    for r in range(n):
        for q in range(p):
            acc = 0.0
            for i in range(k):
                acc += X[r, i] * Y[i, q]
            out[r, q] = acc


@njit(cache=True, error_model="numpy")
def _add_direct(Pbar, P, p0, p1):
    # d(-log det V)/dP = -E V^-1 E^T, V = E^T P E; 2 x 2 inverse by Cayley-Hamilton
    v00, v01, v10, v11 = P[p0, p0], P[p0, p1], P[p1, p0], P[p1, p1]
    det = v00 * v11 - v01 * v10
    Pbar[p0, p0] -= v11 / det
    Pbar[p0, p1] += v01 / det
    Pbar[p1, p0] += v10 / det
    Pbar[p1, p1] -= v00 / det


@njit(cache=True, error_model="numpy")
def objective_batch(u, pos0, psi0, target, P0, F, Q, p0, p1, m, aw, dv, sensor, s0, cw, cc, want_grad, f, info, pen, g):
    """RHO's objective for every env of a stacked solve, and its gradient if ``want_grad``.

    Inputs per env ``b``: plans ``u (B, N, Np)``, UAV starts ``pos0 (B, N, 2)``, ``psi0 (B, N)``,
    predicted targets ``target (B, Np, 2)``, covariances ``P0 (B, n, n)``; the m-step model ``F``,
    ``Q``; position indices ``p0, p1``; ``m`` steps a segment, ``aw = Ts omega_max``, ``dv = Ts v``;
    the sensor, a :class:`PlanSensor` (the information of a planned scan and its derivative); the
    clamp ``s0 = min_range^2``; the closing cone's weight ``cw`` and edge ``cc``. Writes ``f``, ``info``, ``pen`` ``(B,)`` and, if
    ``want_grad``, ``g = df/du (B, N, Np)``. The formulas are those of
    ``RecedingHorizon.objective``'s docstring (covariance form with 2 x 2 solves, exact reverse sweep).
    """
    B, N, Np = u.shape
    n = F.shape[0]
    M = Np * m
    a, c, params = sensor.a, sensor.inv_st2, sensor.params
    plan_info = as_plan_information(sensor.funcs[0], sensor.funcs[1])
    plan_vjp = as_plan_information_vjp(sensor.funcs[2], sensor.funcs[3])
    pts = np.empty((N, Np, 2))
    psi = np.empty((N, M))
    cpsi = np.empty((N, M))
    spsi = np.empty((N, M))
    d = np.empty((N, Np, 2))
    s = np.empty((N, Np))
    se = np.empty((N, Np))
    J = np.empty((Np, 3))
    Ps = np.empty((Np, n, n))
    KTs = np.empty((Np, n, 2))
    P = np.empty((n, n))
    FP = np.empty((n, n))
    Mm = np.empty((n, n))
    Pbar = np.empty((n, n))
    A = np.empty((n, n))
    AT = np.empty((n, n))
    FT = np.ascontiguousarray(F.T)
    PA = np.empty((n, n))
    Jbar = np.empty((Np, 3))
    ch = np.empty((N, Np))
    sh = np.empty((N, Np))
    opening = np.empty((N, Np))
    cb = np.empty((N, Np))
    gp = np.empty((N, Np, 2))
    dpsi = np.empty((N, Np))
    for b in range(B):
        plan_path(u[b], pos0[b], psi0[b], m, aw, dv, pts, psi, cpsi, spsi)
        for j in range(Np):
            J[j, 0] = 0.0
            J[j, 1] = 0.0
            J[j, 2] = 0.0
            for i in range(N):
                d0 = target[b, j, 0] - pts[i, j, 0]
                d1 = target[b, j, 1] - pts[i, j, 1]
                d[i, j, 0], d[i, j, 1] = d0, d1
                s[i, j] = d0 * d0 + d1 * d1
                se[i, j] = max(s[i, j], s0)
                if sensor.inline:
                    j00, j01, j11 = planning_information(d0, d1, s[i, j], se[i, j], a, c)
                else:
                    j00, j01, j11 = plan_info(d0, d1, s[i, j], se[i, j], a, c, params)
                J[j, 0] += j00
                J[j, 1] += j01
                J[j, 2] += j11
        # forward: P_{j+1} = M - K T K^T, M = F P F^T + Q, K = M E, T = (I + J W)^-1 J, W = E^T M E
        P[:, :] = P0[b]
        tot = 0.0
        for j in range(Np):
            _matmul(F, P, FP)
            _matmul(FP, FT, Mm)
            Mm += Q
            w00, w01, w10, w11 = Mm[p0, p0], Mm[p0, p1], Mm[p1, p0], Mm[p1, p1]
            j00, j01, j11 = J[j, 0], J[j, 1], J[j, 2]
            s00 = 1.0 + j00 * w00 + j01 * w10
            s01 = j00 * w01 + j01 * w11
            s10 = j01 * w00 + j11 * w10
            s11 = 1.0 + j01 * w01 + j11 * w11
            detS = s00 * s11 - s01 * s10
            detW = w00 * w11 - w01 * w10
            # T = (tr S I - S) J / det S (Cayley-Hamilton)
            t00 = (s11 * j00 - s01 * j01) / detS
            t01 = (s11 * j01 - s01 * j11) / detS
            t10 = (-s10 * j00 + s00 * j01) / detS
            t11 = (-s10 * j01 + s00 * j11) / detS
            for r in range(n):
                k0, k1 = Mm[r, p0], Mm[r, p1]
                KTs[j, r, 0] = k0 * t00 + k1 * t10
                KTs[j, r, 1] = k0 * t01 + k1 * t11
            for r in range(n):
                for q in range(n):
                    P[r, q] = Mm[r, q] - (KTs[j, r, 0] * Mm[q, p0] + KTs[j, r, 1] * Mm[q, p1])
            Ps[j] = P
            tot += np.log(detS / detW)
        # the closing cone at the planning points
        penalty = 0.0
        for i in range(N):
            for j in range(Np):
                hp = psi[i, j * m + m - 1] + aw * u[b, i, j]
                ch[i, j], sh[i, j] = np.cos(hp), np.sin(hp)
                rho = np.sqrt(se[i, j])
                cb[i, j] = (ch[i, j] * d[i, j, 0] + sh[i, j] * d[i, j, 1]) / rho
                opening[i, j] = max(cc - cb[i, j], 0.0)
                penalty += opening[i, j] * opening[i, j]
        info[b] = tot
        pen[b] = cw * penalty
        f[b] = tot - cw * penalty
        if not want_grad:
            continue

        # reverse sweep, Pbar = df/dP_j
        Pbar[:, :] = 0.0
        _add_direct(Pbar, Ps[Np - 1], p0, p1)
        for j in range(Np - 1, -1, -1):
            # Jbar_j = -PE^T Pbar PE, PE = P_j E (symmetrised)
            x00 = x01 = x10 = x11 = 0.0
            for r in range(n):
                e0, e1 = Ps[j, r, p0], Ps[j, r, p1]
                for q in range(n):
                    pb = Pbar[r, q]
                    f0, f1 = Ps[j, q, p0], Ps[j, q, p1]
                    x00 += e0 * pb * f0
                    x01 += e0 * pb * f1
                    x10 += e1 * pb * f0
                    x11 += e1 * pb * f1
            Jbar[j, 0] = -x00
            Jbar[j, 1] = -0.5 * (x01 + x10)
            Jbar[j, 2] = -x11
            if j > 0:
                # A = P_j M_j^-1 = I - K T E^T; Pbar <- F^T A^T Pbar A F + direct term of P_{j-1}
                for r in range(n):
                    for q in range(n):
                        A[r, q] = 1.0 if r == q else 0.0
                    A[r, p0] -= KTs[j, r, 0]
                    A[r, p1] -= KTs[j, r, 1]
                AT[:, :] = A.T
                _matmul(Pbar, A, PA)
                _matmul(AT, PA, Mm)
                _matmul(Mm, F, FP)
                _matmul(FT, FP, Pbar)
                _add_direct(Pbar, Ps[j - 1], p0, p1)
        # df/dp at the planning points (d = target - p), and df/dpsi at the points (the cone)
        for i in range(N):
            for j in range(Np):
                d0, d1 = d[i, j, 0], d[i, j, 1]
                jb00, jb01, jb11 = Jbar[j, 0], Jbar[j, 1], Jbar[j, 2]
                if sensor.inline:
                    g0, g1 = planning_information_vjp(d0, d1, s[i, j], se[i, j], s0, a, c, jb00, jb01, jb11)
                else:
                    g0, g1 = plan_vjp(d0, d1, s[i, j], se[i, j], s0, a, c, jb00, jb01, jb11, params)
                rho = np.sqrt(se[i, j])
                dcb = 2.0 * cw * opening[i, j]  # df/dcos(beta)
                dpsi[i, j] = dcb * (ch[i, j] * d1 - sh[i, j] * d0) / rho
                clamp = cb[i, j] / (rho * rho) if s[i, j] > s0 else 0.0
                gp[i, j, 0] = -g0 - dcb * (ch[i, j] / rho - clamp * d0)
                gp[i, j, 1] = -g1 - dcb * (sh[i, j] / rho - clamp * d1)
        # df/dpsi_k = Ts v sum_{points after step k} gp . (-sin, cos); psi_k moves with the
        # segments before step k, psi at point J with segments 0..J
        for i in range(N):
            G0 = 0.0
            G1 = 0.0
            later = 0.0  # sum of dpsi over the points J >= j (u_j turns every later point by aw m)
            for j in range(Np - 1, -1, -1):
                later += dpsi[i, j]
                g[b, i, j] = aw * m * later
            # w_k = df/dpsi_k, walked backwards; u_j turns step k by aw min(max(k - m j, 0), m)
            wsum = 0.0  # sum over steps k >= (j + 1) m of w_k
            for j in range(Np - 1, -1, -1):
                G0 += gp[i, j, 0]
                G1 += gp[i, j, 1]
                inside = 0.0  # sum_{k in segment j} w_k (k - m j)
                wseg = 0.0
                for k in range(j * m, j * m + m):
                    wk = dv * (G1 * cpsi[i, k] - G0 * spsi[i, k])
                    inside += wk * (k - j * m)
                    wseg += wk
                g[b, i, j] += aw * (inside + m * wsum)
                wsum += wseg
