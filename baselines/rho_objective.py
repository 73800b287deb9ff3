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
called through its address, as the filter does. A mixed team (``Scenario.sensor`` one entry per
UAV) carries one row of addresses and parameters per UAV, and each UAV's scans are planned with
its own entry's pair; a uniform team keeps the one row and the code path it always had.

The kernels take their constants and outputs as records (:class:`PlanFlight`, :class:`PlanModel`,
:class:`PlanContext`, :class:`ObjectiveOut`, :class:`PlanPath`). Called from Python, a record goes
in as a plain tuple of its fields in order and is named inside: numba types a NamedTuple argument
in Python (~1 us a record, a call; an evaluation at B = 1 is ~12 us), a plain tuple in C. A
NamedTuple is accepted too.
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
from uavtrack_env.variants import borrow


class PlanSensor(NamedTuple):
    """The sensors RHO plans with (docs/model.md §3.3), as :func:`objective_batch` reads them:
    ``inline`` (every UAV carries the built-in range_bearing, whose pair is inlined), ``funcs``
    ``(K, 4)`` int64 the entry points of an entry's ``plan_information`` and
    ``plan_information_vjp`` (``sensors.planning_functions``) and ``params`` ``(K, P)`` its
    parameter array (zero-padded to the longest), one row for the whole team (``K = 1``) or one
    per UAV (``K = N``, a mixed team; the kernel reads row ``i`` for UAV ``i`` unchecked), and the
    scenario's ``a = 1/sigma_r^2``, ``inv_st2 = 1/sigma_theta^2``."""

    inline: bool
    funcs: np.ndarray
    params: np.ndarray
    a: float
    inv_st2: float


class PlanFlight(NamedTuple):
    """How a plan is flown (docs/model.md §1.1 at Ts resolution): ``m`` simulator steps a planning
    segment, ``aw = Ts omega_max`` [rad] the turn of one step at full rate, ``dv = Ts v_cruise`` [m]
    the distance of one step."""

    m: int
    aw: float
    dv: float


class PlanPath(NamedTuple):
    """One env's planned path as :func:`plan_path` writes it: ``pts (N, Np, 2)`` [m] the positions
    at the planning points, ``psi (N, Np m)`` [rad] the step headings, ``cpsi``, ``spsi`` their
    ``cos``, ``sin``."""

    pts: np.ndarray
    psi: np.ndarray
    cpsi: np.ndarray
    spsi: np.ndarray


class PlanModel(NamedTuple):
    """What :func:`objective_batch` plans with, fixed for a policy: the m-step motion model ``F``,
    ``Q`` ``(n, n)``; ``p0``, ``p1`` the indices of the target's position in the state; ``flight``
    a :class:`PlanFlight`; ``sensor`` a :class:`PlanSensor`; ``s0 = min_range^2`` [m^2] the range
    clamp; the closing cone's weight ``closing_weight`` (per unit ``(closing_cos - cos beta)^2`` and
    planning point) and edge ``closing_cos``. From Python the nested records are plain tuples too."""

    F: np.ndarray
    Q: np.ndarray
    p0: int
    p1: int
    flight: PlanFlight
    sensor: PlanSensor
    s0: float
    closing_weight: float
    closing_cos: float


class PlanContext(NamedTuple):
    """What one solve plans from (``RecedingHorizon.context``), per env ``b``: UAV starts
    ``pos0 (B, N, 2)`` [m] and ``psi0 (B, N)`` [rad], the predicted target ``target (B, Np, 2)`` [m]
    at the planning points, the covariance ``P0 (B, n, n)``."""

    pos0: np.ndarray
    psi0: np.ndarray
    target: np.ndarray
    P0: np.ndarray


class ObjectiveOut(NamedTuple):
    """Where :func:`objective_batch` writes: the objective ``f``, its information part ``info`` and
    the closing cone's penalty ``pen`` [nats] ``(B,)``, and ``g = df/du (B, N, Np)`` (any shape
    when no gradient is asked)."""

    f: np.ndarray
    info: np.ndarray
    pen: np.ndarray
    g: np.ndarray


def plan_sensor(scenario) -> tuple[PlanSensor, object]:
    """The :class:`PlanSensor` of ``scenario``'s sensor (one entry for the team, or one per UAV:
    ``sensor_params`` must then be empty and each entry plans with its declared defaults) and what
    keeps the compiled functions alive (hold it as long as the record); ``ValueError`` naming the
    sensor where an entry gives no planning pair (``sensors.planning_functions``)."""
    if isinstance(scenario.sensor, str):
        names, given = (scenario.sensor,), scenario.sensor_params
    else:
        names, given = tuple(scenario.sensor), {}
        if scenario.sensor_params:
            raise ValueError(
                f"sensor_params={scenario.sensor_params!r} with a sensor per UAV ({list(names)!r}): "
                "each UAV's entry plans with its declared defaults"
            )
        if len(set(names)) == 1:
            names = names[:1]  # one name repeated is the uniform team
    snapshots, rows = [], []
    for k, name in enumerate(names):
        try:
            snapshots.append(sensors.planning_functions(name))
        except ValueError as e:
            raise ValueError(f"{e} (UAV {k} of the sensors {list(names)!r})" if len(names) > 1 else str(e)) from None
        rows.append(sensors.SENSOR_TABLE[name].param_values(given, "sensor"))
    params = np.zeros((len(rows), max(len(p) for p in rows)))
    for k, p in enumerate(rows):
        params[k, : len(p)] = p
    record = PlanSensor(
        all(sensors.SENSOR_TABLE[name].code == sensors.RANGE_BEARING for name in names),
        np.ascontiguousarray(np.stack([s.addresses for s in snapshots])),
        params,
        1.0 / scenario.sigma_r**2,
        1.0 / scenario.sigma_theta**2,
    )
    return record, tuple(snapshots)


# inlined: called, it took references to its records' arrays at every env (fly_segment ~10 %
# slower, measured); inlined, the records cost nothing
@njit(cache=True, error_model="numpy", inline="always")
def plan_path(u, pos0, psi0, flight, path):
    """Fill ``path``, a :class:`PlanPath`, for one env's plan ``u (N, Np)`` from ``pos0 (N, 2)``,
    ``psi0 (N,)`` flown as ``flight`` (a :class:`PlanFlight`): docs/model.md §1.1 at Ts
    resolution, summed in the order of the numpy path's cumulative sums; ``cos``, ``sin`` are exact
    at each segment's start and rotated by the segment's turn in between (~1e-15 relative)."""
    m, aw, dv = flight.m, flight.aw, flight.dv
    pts, psi, cpsi, spsi = path.pts, path.psi, path.cpsi, path.spsi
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
def path_batch(u, pos0, psi0, flight, pts, psi):
    """:func:`plan_path` for every env: ``u (B, N, k)``, ``pos0 (B, N, 2)``, ``psi0 (B, N)`` flown as
    ``flight`` (a :class:`PlanFlight`) into ``pts (B, N, k, 2)`` and ``psi (B, N, k m)``."""
    flight = PlanFlight(*flight)
    B, N, k = u.shape
    cpsi = np.empty((N, k * flight.m))
    spsi = np.empty((N, k * flight.m))
    for b in range(B):
        plan_path(u[b], pos0[b], psi0[b], flight, PlanPath(pts[b], psi[b], cpsi, spsi))


@njit(cache=True, error_model="numpy")
def fly_segment(cmd, pos, psi, flight):
    """One planning segment of a rollout: the turn fractions ``cmd (B, N)`` clipped to [-1, 1] as
    ``np.clip`` does (NaN passes), held for ``m`` steps from ``pos (B, N, 2)``, ``psi (B, N)``
    (``flight``, a :class:`PlanFlight`, gives ``m``, ``aw``, ``dv``).

    Returns ``(u, pos', psi')``, new arrays, in the arithmetic of :func:`plan_path` for a
    one-segment plan followed by ``psi' = psi_{m-1} + aw u``, the rollouts' update.
    """
    flight = PlanFlight(*flight)
    m, aw = flight.m, flight.aw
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
        plan_path(u[b], pos[b], psi[b], flight, PlanPath(pts[b], steps, cpsi, spsi))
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
def objective_batch(u, ctx, model, want_grad, out):
    """RHO's objective for every env of a stacked solve, and its gradient if ``want_grad``.

    Plans ``u (B, N, Np)`` from ``ctx``, a :class:`PlanContext` (UAV starts, predicted targets,
    covariances), with ``model``, a :class:`PlanModel` (the m-step motion model, the flight, the
    sensor, whose :class:`PlanSensor` gives the information of a planned scan and its derivative
    for the team or for each UAV, the range clamp and the closing cone). Writes ``f``, ``info``, ``pen`` ``(B,)`` of ``out``, an
    :class:`ObjectiveOut`, and, if ``want_grad``, its ``g = df/du (B, N, Np)``. The formulas are
    those of ``RecedingHorizon.objective``'s docstring (covariance form with 2 x 2 solves, exact
    reverse sweep).
    """
    ctx, model, out = PlanContext(*ctx), PlanModel(*model), ObjectiveOut(*out)
    flight, sensor = PlanFlight(*model.flight), PlanSensor(*model.sensor)
    pos0, psi0, target, P0 = ctx.pos0, ctx.psi0, ctx.target, ctx.P0
    F, Q, p0, p1, s0 = model.F, model.Q, model.p0, model.p1, model.s0
    m, aw, dv = flight.m, flight.aw, flight.dv
    cw, cc = model.closing_weight, model.closing_cos
    f, info, pen, g = out.f, out.info, out.pen, out.g
    B, N, Np = u.shape
    n = F.shape[0]
    M = Np * m
    a, c, funcs, rows = sensor.a, sensor.inv_st2, sensor.funcs, sensor.params
    K = funcs.shape[0]
    # K is 1 or N (plan_sensor, RecedingHorizon check it: no check here, where a raise measurably
    # slowed every call). A uniform team casts its pair once; a mixed team casts UAV i's row at
    # each use (a cast is a struct of two pointers, free next to the call)
    # borrowed rows: the caller holds the record's arrays for the call, and a view that holds a
    # reference costs its count at every call of the entry
    params = borrow(rows[0])
    plan_info = as_plan_information(funcs[0, 0], funcs[0, 1])
    plan_vjp = as_plan_information_vjp(funcs[0, 2], funcs[0, 3])
    per_uav = K > 1 and not sensor.inline
    path = PlanPath(np.empty((N, Np, 2)), np.empty((N, M)), np.empty((N, M)), np.empty((N, M)))
    pts, psi, cpsi, spsi = path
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
        plan_path(u[b], pos0[b], psi0[b], flight, path)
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
                elif per_uav:
                    own = as_plan_information(funcs[i, 0], funcs[i, 1])
                    j00, j01, j11 = own(d0, d1, s[i, j], se[i, j], a, c, borrow(rows[i]))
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
                elif per_uav:
                    own_vjp = as_plan_information_vjp(funcs[i, 2], funcs[i, 3])
                    g0, g1 = own_vjp(d0, d1, s[i, j], se[i, j], s0, a, c, jb00, jb01, jb11, borrow(rows[i]))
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
