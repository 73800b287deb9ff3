"""Track management around the information filter (docs/model.md §6): the first estimate, the
validation gate, initiation from the scans, the iterated update, the restart after repeated
gating and the windowed NIS test, each acting only where the prior is wide compared with the
scan or after a coast, so that the nominal case runs exactly the plain update of
``models/information_filter.py``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from .information_filter import (
    Estimate,
    Scans,
    batch_scan_args,
    cartesian_innovation,
    component_residual,
    dims,
    embed_position,
    filter_scratch,
    info_update_one,
    scan_components,
    scan_jacobian,
    scan_weights,
    spd_inverse,
)
from .sensors import BEARING_COMPONENT, MIXED, RANGE_COMPONENT, position_information, sensor_entry, team_sensors
from .targets import MotionModel

# -- track management (docs/model.md §6) ---------------------------------------------------------
#
# The update above is what the paper's nominal case needs. Off it (sensing that starts late or
# is sparse), the prior a scan meets can be kilometres wide, and one update linearised at its
# mean moves the estimate far with a covariance that believes it. ``track_update_one`` wraps
# the update with the steps a tracker adds, each acting only where the prior is *wide*, or after
# a coast, so that the nominal case runs exactly the plain update.

#: One env's track status, a record of int64 counters (``World.track_status`` is a ``(B,)`` array
#: of them; :func:`track_update_one` updates a row in place, field by name): ``age`` steps since
#: the track (re)started, ``since`` steps since a fused scan, ``gated`` gated scans, ``reinit``
#: (re)initialisations (converted updates plus restarts), ``gated_run`` consecutive all-gated
#: steps, ``iterated`` iterated updates, ``guarded`` guarded steps, ``head`` the NIS window's next
#: slot, ``inconsistent`` passes of the windowed NIS test still needed to clear the flag (0:
#: consistent). A record, not columns: numba reads and writes a field of a row in place, as it
#: did a column, and the bytes are those of the int64 columns this once was.
TRACK_STATUS = np.dtype(
    [
        (name, np.int64)
        for name in ("age", "since", "gated", "reinit", "gated_run", "iterated", "guarded", "head", "inconsistent")
    ]
)


def track_status(n_envs: int) -> np.ndarray:
    """``(n_envs,)`` zeroed :data:`TRACK_STATUS` records (a new track's status)."""
    return np.zeros(int(n_envs), dtype=TRACK_STATUS)


def status_columns(status: np.ndarray) -> np.ndarray:
    """``(..., len(TRACK_STATUS.names))`` int64 view of :data:`TRACK_STATUS` records, one column a
    field in declaration order (for copying many rows or fields at once)."""
    if status.dtype != TRACK_STATUS:
        raise TypeError(f"want TRACK_STATUS records, got dtype {status.dtype}")
    return status.view(np.int64).reshape(status.shape + (len(TRACK_STATUS.names),))


class TrackParams(NamedTuple):
    """The track-management options :func:`track_update_one` takes (:func:`track_params` builds
    it from the ``Scenario.track_*`` options; every field a float, so one compiled type serves all).

    ``init_index``: ``eta`` above which a scan initiates (the converted update); ``iterate_index``:
    ``eta`` (and ``kappa``) above which the update is gated and iterated; ``iterations``: its
    Gauss-Newton passes; ``gate_d2``: the validation gate as a chi-square(2) threshold (a
    two-component scan's); ``gate_coast``: gate from this step since the last fused scan;
    ``reinit_gated``: restart after this many all-gated steps in a row; ``nis_z``: the windowed
    NIS test's level as a standard normal quantile; ``vel_std``, ``acc_std``: a restart's motion
    prior [m/s, m/s^2]; ``gate_d1``: the same gate as a chi-square(1) threshold, a one-component
    scan's (last, so that the fields before it keep their places).
    """

    init_index: float
    iterate_index: float
    iterations: float
    gate_d2: float
    gate_coast: float
    reinit_gated: float
    nis_z: float
    vel_std: float
    acc_std: float
    gate_d1: float


class TrackState(NamedTuple):
    """One env's track bookkeeping, updated in place: ``status`` one :data:`TRACK_STATUS` record
    (a row of ``World.track_status``) and ``nis`` ``(W, 2)``, the windowed NIS test's (NIS, dof)
    of the last W scan steps."""

    status: np.ndarray
    nis: np.ndarray


def track_params(
    *,
    init_index: float,
    iterate_index: float,
    iterations: int,
    gate: float,
    gate_coast: int,
    reinit_gated: int,
    nis_level: float,
    vel_std: float,
    acc_std: float,
) -> TrackParams:
    """The :class:`TrackParams` :func:`track_update_one` takes (see ``Scenario.track_*`` for each option).

    ``gate`` is a probability, stored as the chi-square(2) threshold ``-2 ln(1 - gate)`` (inf for 1)
    and the chi-square(1) one ``Phi^-1((1 + gate) / 2)^2`` (a one-component scan's);
    ``nis_level`` as its standard normal quantile (for the Wilson-Hilferty bound).
    """
    from statistics import NormalDist

    gate_d2 = np.inf if gate >= 1.0 else -2.0 * np.log1p(-gate)
    gate_d1 = np.inf if gate >= 1.0 else NormalDist().inv_cdf(0.5 + 0.5 * gate) ** 2
    values = (init_index, iterate_index, iterations, gate_d2, gate_coast, reinit_gated)
    tail = (NormalDist().inv_cdf(nis_level), vel_std, acc_std, gate_d1)
    # float64 rounding of every field, as the float array these options once travelled in had
    return TrackParams(*(float(np.float64(v)) for v in (*values, *tail)))


@njit(cache=True, error_model="numpy")
def prior_spread(P, pi, pj) -> float:
    """``lambda_max`` of the 2x2 position block of ``P`` [m^2] (closed form)."""
    p00, p01, p11 = P[pi, pi], 0.5 * (P[pi, pj] + P[pj, pi]), P[pj, pj]
    h = 0.5 * (p00 - p11)
    return 0.5 * (p00 + p11) + np.sqrt(h * h + p01 * p01)


@njit(cache=True, error_model="numpy")
def nonlinearity_index(lam, r, sigma_r, min_range) -> float:
    """``eta = lambda_max(P-_pos) / (r sigma_r)``: twice the range curvature over the prior, in sigma_r.

    A range ``r(p)`` bends by ``|d_perp|^2 / (2 r)`` over an offset ``d``, so over the prior's
    spread the linearised range errs by about ``eta / 2`` standard deviations of the scan.
    ``r`` is the measured range, floored at ``min_range`` and ``sigma_r``.
    """
    return lam / (max(r, min_range, sigma_r) * sigma_r)


@njit(cache=True, error_model="numpy")
def bearing_nonlinearity_index(lam, r, sigma_theta, min_range) -> float:
    """``eta = lambda_max(P-_pos) / (r^2 sigma_theta)``: a bearing's curvature over the prior, in sigma_theta.

    A bearing ``atan2`` from range ``r`` bends by ``d_u d_n / r^2`` over an offset ``d`` (along and
    across the line of sight), at most ``|d|^2 / (2 r^2)``: over the prior's spread the
    linearised bearing errs by about ``eta / 2`` standard deviations of the scan, the same
    reading as :func:`nonlinearity_index`'s. A bearing-only scan measures no range, so ``r`` is
    the predicted one (floored at ``min_range``).
    """
    rr = max(r, min_range, 1e-6)
    return lam / (rr * rr * sigma_theta)


@njit(cache=True, error_model="numpy")
def curvature_index(r, a, inv_st2) -> float:
    """``kappa = r sigma_theta^2 / sigma_r``: a scan's own bearing spread against its range accuracy.

    A scan places the target on an arc of radius ``r`` about ``r sigma_theta`` wide; over one
    cross-range sigma the arc leaves its tangent by ``r sigma_theta^2 / 2``, ``kappa / 2``
    standard deviations of the range. The converted update (and the first estimate) use the
    tangent at the measured point, so above ``kappa ~ 1`` they misplace the intersection of
    several scans by far more than the information they claim (docs/model.md §6). ``a = 1/sigma_r^2``,
    ``inv_st2 = 1/sigma_theta^2`` as in :class:`ScanModel`.
    """
    return r * np.sqrt(a) / inv_st2


@njit(cache=True, error_model="numpy", inline="always")
def refine_one(dims, prior, x_start, scans, sm, passes, post, scratch):
    """Gauss-Newton passes of the linearised update from ``x_start``; returns ``(nis, n_fused, dof)``.

    Each pass is :func:`info_update_one` linearised at ``x_lin`` (against the prior, an
    :class:`Estimate` whose ``x`` and ``Y`` it reads, on the :class:`Scans` ``scans``), then
    ``x_lin <- x``; it stops after ``passes`` or once a pass moves the position by under 1 mm.
    ``x_start = prior.x`` with one pass is the EKF update; from the converted update's result it
    corrects the tangent-at-the-measurement error (:func:`curvature_index`). ``x_start`` may
    alias ``post.x``, the :class:`Estimate` written.
    """
    pi, pj = sm.pi, sm.pj
    x_out = post.x
    x_lin = scratch.x_lin
    for i in range(len(dims)):
        x_lin[i] = x_start[i]
    nis, used, dof = 0.0, 0, 0
    for it in range(passes):
        nis, used, dof = info_update_one(dims, prior, x_lin, scans, sm, False, post, scratch)
        dx, dy = x_out[pi] - x_lin[pi], x_out[pj] - x_lin[pj]
        for i in range(len(dims)):
            x_lin[i] = x_out[i]
        if used == 0 or dx * dx + dy * dy < 1e-6:
            break
    return nis, used, dof


@njit(cache=True, error_model="numpy")
def max_curvature_index(z, use, sm) -> float:
    """The largest :func:`curvature_index` over one env's used (range, bearing) scans above
    ``min_range`` (0 if none: a one-component scan has no measured arc to bend)."""
    kappa = 0.0
    for k in range(z.shape[0]):
        if use[k] and z[k, 0] > sm.min_range and scan_components(sm, k)[1] >= 0:
            kappa = max(kappa, curvature_index(z[k, 0], sm.a, sm.inv_st2))
    return kappa


@njit(cache=True, error_model="numpy")
def gate_distance(P, sm, d0, d1, r, c, s) -> float:
    """One scan's ``d^2 = delta^T (P_pos + J^-1)^-1 delta`` for a Cartesian innovation
    ``delta = (d0, d1)`` from a target at range ``r`` along the line of sight ``(c, s)``; ``P`` the
    prior covariance, whose position block and the scan weights (``pi``, ``pj``, ``a``,
    ``inv_st2``) the ``ScanModel`` ``sm`` gives.

    ``J^-1 = sigma_r^2 u u^T + (r sigma_theta)^2 n n^T`` is the scan's own position covariance
    (``u = (c, s)`` the line of sight, ``n`` its normal). For a linearised scan, ``delta = nu_r u +
    r nu_theta n`` is its polar innovation mapped through ``H^-1``, and ``d^2`` equals
    ``nu^T (H P H^T + R)^-1 nu``; for a converted scan ``delta = p_i - x-_pos``. A consistent
    filter gives ``d^2 ~ chi-square(2)``.
    """
    pi, pj = sm.pi, sm.pj
    vr, vt = 1.0 / sm.a, r * r / sm.inv_st2
    s00 = P[pi, pi] + vr * c * c + vt * s * s
    s01 = 0.5 * (P[pi, pj] + P[pj, pi]) + (vr - vt) * c * s
    s11 = P[pj, pj] + vr * s * s + vt * c * c
    det = s00 * s11 - s01 * s01
    return (s11 * d0 * d0 - 2.0 * s01 * d0 * d1 + s00 * d1 * d1) / det


@njit(cache=True, error_model="numpy")
def component_gate_distance(P, pi, pj, v, h0, h1, w) -> float:
    """One one-component scan's ``d^2 = nu^2 / (h P_pos h^T + 1/w)``: its residual ``v`` about the
    prior, its Jacobian row ``h = (h0, h1)`` and noise weight ``w = 1/sigma^2``; a consistent
    filter gives ``d^2 ~ chi-square(1)``."""
    s = P[pi, pi] * h0 * h0 + (P[pi, pj] + P[pj, pi]) * h0 * h1 + P[pj, pj] * h1 * h1 + 1.0 / w
    return v * v / s


@njit(cache=True, error_model="numpy", inline="always")
def component_prior_gate(uav, zk, x_pred, P, sm, k, code) -> tuple[float, float]:
    """``(r, d^2)`` of one one-component scan ``zk`` (scan ``k``, component ``code``) from ``uav`` against the
    prior ``x_pred``, ``P``: the predicted range and :func:`component_gate_distance` of the
    residual about the prior (``d^2`` 0 where ``r`` is not above ``min_range``: not tested)."""
    pi, pj = sm.pi, sm.pj
    dx, dy = x_pred[pi] - uav[0], x_pred[pj] - uav[1]
    r = np.sqrt(dx * dx + dy * dy)
    if not r > sm.min_range:
        return r, 0.0
    h0, h1, _, _ = scan_jacobian(sm, k, r, dx / r, dy / r)
    w, _ = scan_weights(sm, k, r)
    v = component_residual(code, zk[0], r, np.arctan2(dy, dx))
    return r, component_gate_distance(P, pi, pj, v, h0, h1, w)


@njit(cache=True, error_model="numpy")
def chi2_upper(dof, zq) -> float:
    """Wilson-Hilferty ``chi-square_dof`` quantile at the normal quantile ``zq``.

    Within 3 % of the exact quantile at the 99.9 % level for dof >= 2, within 0.5 % from dof 20
    (the windowed test's usual range).
    """
    h = 2.0 / (9.0 * dof)
    v = 1.0 - h + zq * np.sqrt(h)
    return dof * v * v * v


@njit(cache=True, error_model="numpy")
def track_update_one(dims, prior, scans, sm, tp, track, post, scratch):
    """One env's scan update with track management, and its track status; returns ``n_fused``.

    ``prior``: the prediction, an :class:`Estimate` (its ``x`` and ``Y`` may be overwritten, by a
    restart); ``scans``: the env's :class:`Scans`; ``sm``: the :class:`ScanModel`; ``tp``: the
    :class:`TrackParams`; ``track``: the env's :class:`TrackState`, updated in place; ``post``: the
    :class:`Estimate` written; ``scratch``: a :class:`FilterScratch`.

    Per step, with ``lambda = lambda_max(P-_pos)`` and each detecting scan's
    ``eta_i = lambda / (r_i sigma_r)`` (:func:`nonlinearity_index`), ``eta = max_i eta_i``:

    1. *Guard.* Nothing below acts unless ``eta > tp.iterate_index`` or this step is the
       ``tp.gate_coast``-th or later since the last fused scan; otherwise this is exactly
       :func:`fuse_one` (the paper's update). After a coast alone, steps 2 and 4 act and the
       update is the single EKF pass.
    2. *Validation gate.* Scan i with ``d_i^2 > -2 ln(1 - P_gate)`` (:func:`gate_distance`,
       innovation about the prior) is counted as gated and not fused.
    3. *Update.* ``eta > tp.init_index``: the converted-measurement update (initiation from the
       scans, :func:`info_update_one` with ``converted``); else ``tp.iterations``
       Gauss-Newton passes ``x_lin <- x`` of the linearised update (the iterated EKF; stops when a
       pass moves the position by under 1 mm); one pass is the EKF.
    4. *Re-initialisation.* After ``tp.reinit_gated`` consecutive steps in which every detecting
       scan was gated, the track restarts from this step's scans as a reset does: position
       ``(sum J_i)^-1 sum J_i p_i`` with information ``sum J_i``, velocity ``N(0, vel_std^2 I)``
       (Singer acceleration ``N(0, acc_std^2 I)``).
    5. *Bent scans.* A converted update or a restart whose scans have a
       :func:`curvature_index` above ``tp.iterate_index`` (large bearing noise) starts
       ``tp.iterations`` Gauss-Newton passes (:func:`refine_one`) on the same scans and
       prior, counted as iterated: the tangents at the measured points would otherwise fix
       the position where no range arc passes, with a covariance that believes it.

    Status (the :data:`TRACK_STATUS` record ``track.status``, fields by name): steps since (re)start, steps since a fused scan,
    gated scans, (re)initialisations (converted updates plus restarts), iterated updates,
    guarded steps, and the windowed NIS test: ``nis_buf`` ``(W, 2)`` keeps (NIS, dof) of the
    last W steps with a scan (gated scans enter with their ``d_i^2``); the track is flagged
    inconsistent when their sum exceeds the chi-square(sum dof) quantile at the normal quantile
    ``tp.nis_z`` (:func:`chi2_upper`), and stays flagged until the test has passed on W
    steps with scans in a row (``status.inconsistent`` counts the passes still needed; 0 is
    consistent): the flag clears only on a window that holds none of the innovations that failed
    it. A restart clears it.

    """
    x_pred, P_pred, Y_pred = prior
    uav, z, use = scans
    status, nis_buf = track
    x_out, P_out, Y_out = post
    n = len(dims)
    N = uav.shape[0]
    pi, pj, a, inv_st2, min_range = sm.pi, sm.pj, sm.a, sm.inv_st2, sm.min_range
    use2 = scratch.use2
    sigma_r = 1.0 / np.sqrt(a)
    lam = prior_spread(P_pred, pi, pj)
    eta = 0.0
    n_det = 0
    n_two = 0  # detecting (range, bearing) scans: only these fix a point (convert, restart)
    # every scan's components are the team's entry's, except in a mixed team (read per scan there:
    # kept off the one-entry path, where a per-scan lookup cost ~5 % of the update, measured)
    mixed = sm.sensor == MIXED
    c0, c1 = scan_components(sm, 0)  # c1 < 0: a one-component scan, no converted point, 1 dof
    for k in range(N):
        if use[k]:
            n_det += 1
            if mixed:
                c0, c1 = scan_components(sm, k)
            n_two += c1 >= 0
            if c1 < 0 and c0 == BEARING_COMPONENT:  # no measured range: the bearing's curvature at the predicted one
                dx, dy = x_pred[pi] - uav[k, 0], x_pred[pj] - uav[k, 1]
                eta_k = bearing_nonlinearity_index(lam, np.sqrt(dx * dx + dy * dy), 1.0 / np.sqrt(inv_st2), min_range)
                eta = max(eta, eta_k)
            elif c0 == RANGE_COMPONENT:
                eta = max(eta, nonlinearity_index(lam, z[k, 0], sigma_r, min_range))
    status.age += 1
    guarded = n_det > 0 and (eta > tp.iterate_index or status.since + 1 >= tp.gate_coast)
    extra_nis = 0.0
    n_gated = gated_dof = 0
    if not guarded:
        nis, used, dof = info_update_one(dims, prior, x_pred, scans, sm, False, post, scratch)  # fuse_one's update
    else:
        status.guarded += 1
        gated = Scans(uav, z, use2)  # the scans that pass the gate (use2, filled below)
        converted = eta > tp.init_index and n_two > 0  # one component fixes no point to convert
        n_tested = 0
        for k in range(N):
            use2[k] = use[k]
            if not use[k]:
                continue
            if mixed:
                c0, c1 = scan_components(sm, k)
            if c1 < 0:
                r, d2 = component_prior_gate(uav[k], z[k], x_pred, P_pred, sm, k, c0)
                gate_d2 = tp.gate_d1
            else:
                r, c, s, d0, d1 = cartesian_innovation(uav[k], z[k], x_pred[pi], x_pred[pj], converted)
                d2 = gate_distance(P_pred, sm, d0, d1, r, c, s) if r > min_range else 0.0
                gate_d2 = tp.gate_d2
            if not r > min_range:
                continue
            n_tested += 1
            if not d2 <= gate_d2:
                use2[k] = False
                n_gated += 1
                gated_dof += 1 if c1 < 0 else 2
                extra_nis += d2 if np.isfinite(d2) else 1e300
        status.gated += n_gated
        restart = False
        if n_tested > 0 and n_gated == n_tested:
            status.gated_run += 1
            if status.gated_run >= tp.reinit_gated:
                restart = True
        elif n_tested > 0:
            status.gated_run = 0
        if restart and n_two == 0:
            restart = False  # one step's one-component scans fix no point to restart from: coast
        if restart:
            for k in range(N):
                if use[k] and z[k, 0] > min_range and scan_components(sm, k)[1] >= 0:
                    break
            else:
                restart = False  # no scan to restart from (all inside min_range): coast instead
        if restart:
            # the restart's scans (use2, the gate's mask no longer needed): every detecting one,
            # but in a mixed team its (range, bearing) ones alone, since a one-component scan
            # linearised at the discarded prior (zeroed below) would place nothing
            for k in range(N):
                use2[k] = use[k] and (not mixed or scan_components(sm, k)[1] >= 0)
            # the prior is discarded: position from the scans alone, motion from the reset's prior
            for i in range(n):
                x_pred[i] = 0.0
                for j in range(n):
                    Y_pred[i, j] = 0.0
            # the state's order per axis (2: [p, v], 3: [p, v, a]) is the distance between x and y
            for d in range(1, pj - pi):
                std = tp.vel_std if d == 1 else tp.acc_std
                for q in (pi + d, pj + d):
                    Y_pred[q, q] = 1.0 / std**2
            nis, used, dof = info_update_one(dims, prior, x_pred, gated, sm, True, post, scratch)
            if max_curvature_index(z, use2, sm) > tp.iterate_index:
                refine_one(dims, prior, x_out, gated, sm, int(tp.iterations), post, scratch)
                status.iterated += 1
            status.reinit += 1
            status.age = 0
            status.gated_run = 0
            status.head = 0
            status.inconsistent = 0  # a new track: nothing of the old one's verdict carries over
            for w in range(nis_buf.shape[0]):
                nis_buf[w, 0] = nis_buf[w, 1] = 0.0
            # a restart's "innovation" is against no prior: it says nothing about consistency
            nis, extra_nis, n_gated, gated_dof = 0.0, 0.0, 0, 0
        elif converted:
            nis, used, dof = info_update_one(dims, prior, x_pred, gated, sm, True, post, scratch)
            if used > 0:
                status.reinit += 1
                if max_curvature_index(z, use2, sm) > tp.iterate_index:
                    nis, used, dof = refine_one(dims, prior, x_out, gated, sm, int(tp.iterations), post, scratch)
                    status.iterated += 1
        else:
            # after a mere coast the prior is narrow and the iterations would not move the estimate
            passes = int(tp.iterations) if eta > tp.iterate_index else 1
            nis, used, dof = refine_one(dims, prior, x_pred, gated, sm, passes, post, scratch)
            if passes > 1 and used > 0:
                status.iterated += 1
    status.since = 0 if used > 0 else status.since + 1
    if used + n_gated > 0:
        W = nis_buf.shape[0]
        h = status.head
        nis_buf[h, 0] = nis + extra_nis
        nis_buf[h, 1] = float(dof + gated_dof)  # a scan's components: its dof
        status.head = (h + 1) % W
        tot = dof = 0.0
        for w in range(W):
            tot += nis_buf[w, 0]
            dof += nis_buf[w, 1]
        if tot > chi2_upper(dof, tp.nis_z):
            status.inconsistent = W  # W passing tests in a row to clear: a window none of it failed
        elif status.inconsistent > 0:
            status.inconsistent -= 1
    return used


@njit(cache=True, error_model="numpy")
def _track_update_batch(dims, prior, scans, sm, tp, track, post):
    # the records hold (B, ...) arrays; each env's rows go to track_update_one as its records
    scratch = filter_scratch(len(dims), scans.uav.shape[1])
    for b in range(prior.x.shape[0]):
        track_update_one(
            dims,
            Estimate(prior.x[b], prior.P[b], prior.Y[b]),
            Scans(scans.uav[b], scans.z[b], scans.use[b]),
            sm,
            tp,
            TrackState(track.status[b], track.nis[b]),
            Estimate(post.x[b], post.P[b], post.Y[b]),
            scratch,
        )


def track_update(
    x_pred: np.ndarray,
    P_pred: np.ndarray,
    Y_pred: np.ndarray,
    *,
    uav_xy: np.ndarray,
    z: np.ndarray,
    use: np.ndarray,
    model: MotionModel,
    sigma_r: float,
    sigma_theta: float,
    params: TrackParams,
    status: np.ndarray,
    nis_buf: np.ndarray,
    min_fuse_range: float = 0.0,
    sensor: str = "range_bearing",
    sensor_params: dict | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Batched :func:`track_update_one` of the prediction ``(x_pred, P_pred, Y_pred)``: ``(x, Y, P)``
    after the update; ``status`` ``(B,)`` :data:`TRACK_STATUS` records and ``nis_buf`` ``(B, W, 2)`` are updated in
    place (the prior arrays are not touched).

    ``uav_xy``, ``z``, ``use``: the scans as :func:`~uavtrack_env.models.information_filter.fuse`
    takes them; ``params``: the :class:`TrackParams` (``Scenario.track_params()``); ``sensor``,
    ``sensor_params``: the ``sensors.SENSOR_TABLE`` entry and its parameters.
    """
    if not isinstance(params, TrackParams):
        raise TypeError(f"params must be a TrackParams (tracking.track_params), got {type(params).__name__}")
    status = np.asarray(status)
    if status.dtype != TRACK_STATUS or status.ndim != 1 or not status.flags.writeable:
        raise ValueError(
            f"status must be a writeable (B,) array of TRACK_STATUS records (tracking.track_status(B)), "
            f"got {status.dtype}{status.shape}"
        )
    x_pred = np.array(x_pred, dtype=np.float64)
    Y_pred = np.array(Y_pred, dtype=np.float64)
    P_pred = np.ascontiguousarray(P_pred, dtype=np.float64)
    x, Y, P = np.empty_like(x_pred), np.empty_like(Y_pred), np.empty_like(Y_pred)
    scan_kw = dict(sigma_r=sigma_r, sigma_theta=sigma_theta, min_fuse_range=min_fuse_range, sensor=sensor)
    scans, sm = batch_scan_args(uav_xy, z, use, model=model, **scan_kw, params=sensor_params)
    _track_update_batch(
        dims(model.dim),
        Estimate(x_pred, P_pred, Y_pred),
        scans,
        sm,
        TrackParams(*(float(v) for v in params)),
        TrackState(status, nis_buf),
        Estimate(x, P, Y),
    )
    return x, Y, P


def initialise(
    uav_xy: np.ndarray,
    z: np.ndarray,
    use: np.ndarray,
    *,
    model: MotionModel,
    sigma_r: float,
    sigma_theta: float,
    vel_std: float,
    acc_std: float,
    fallback_xy: np.ndarray,
    fallback_std: float,
    iterate_index: float = np.inf,
    iterations: int = 5,
    min_fuse_range: float = 0.0,
    sensor: str = "range_bearing",
    sensor_params: dict | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First estimate from the first scan (docs/model.md §1.4, chosen; §6 for the refinement).

    Each detecting UAV's scan converts to a Cartesian point ``p_i`` with information
    ``J_i = H_i^T R^-1 H_i`` (evaluated at the measurement). The fused position is
    ``(sum J_i)^-1 sum J_i p_i`` with information ``sum J_i``; velocity has prior
    ``N(0, vel_std^2 I)`` and (Singer) acceleration ``N(0, acc_std^2 I)``. An env
    where no UAV detected the target starts from an external cue
    ``N(fallback_xy, fallback_std^2 I)`` instead.

    Where a scan's :func:`curvature_index` exceeds ``iterate_index`` (large bearing noise:
    the tangents at the measured points cross far from where the range arcs do), the fused
    point only starts up to ``iterations`` Gauss-Newton passes on all the scans
    (:func:`refine_one`, no position prior): the maximum-likelihood position, with the
    information taken there. The default ``inf`` (and the paper's sensor, ``kappa ~ 0.03``)
    leaves the closed form untouched.

    ``sensor``, ``sensor_params``: the ``sensors.SENSOR_TABLE`` entry whose information ``J_i``
    is. A sensor whose one scan fixes no point (``initiates=False``) starts every env from the
    cue, except a bearing-only one (components ``("bearing",)``), whose detecting UAVs'
    bearings are intersected where they cross clearly (:func:`intersect_bearings`). A range-only
    team starts from the cue: two range circles cross at two mirror points, and at the presets'
    ranges (~100 km) over baselines of km the circles of any number of UAVs are near tangent
    across the line of sight, so a trilateration fixes the cross-range position no better than
    the cue while its linearised covariance is no guide to its error.

    Returns ``(x, Y, P)``.
    """
    B, N = uav_xy.shape[:2]
    names = team_sensors(sensor, N)
    if len(set(names)) > 1:
        return _initialise_mixed(
            uav_xy, z, use, names, model=model, sigma_r=sigma_r, sigma_theta=sigma_theta, vel_std=vel_std,
            acc_std=acc_std, fallback_xy=fallback_xy, fallback_std=fallback_std, iterate_index=iterate_index,
            iterations=iterations, min_fuse_range=min_fuse_range,
        )  # fmt: skip
    sensor = names[0]
    entry = sensor_entry(sensor)
    detected = np.asarray(use, dtype=bool)
    w = detected.astype(np.float64) if entry.options["initiates"] else np.zeros((B, N))
    use = w > 0  # one scan that fixes no point starts nothing: the cue (or the intersection below)
    if entry.options["initiates"]:
        pts = uav_xy + z[..., 0:1] * np.stack([np.cos(z[..., 1]), np.sin(z[..., 1])], axis=-1)
        Ji = (
            position_information(
                np.abs(z[..., 0]), z[..., 1], sigma_r, sigma_theta, sensor=sensor, params=sensor_params
            )
            * w[..., None, None]
        )
    else:
        pts, Ji = np.zeros((B, N, 2)), np.zeros((B, N, 2, 2))
    x, Y, P = _initial_estimate(
        pts, Ji, w, model=model, vel_std=vel_std, acc_std=acc_std, fallback_xy=fallback_xy, fallback_std=fallback_std
    )
    kappa = np.where(use & (z[..., 0] > min_fuse_range), np.abs(z[..., 0]) * sigma_theta**2 / sigma_r, 0.0)
    scan_kw = dict(sigma_r=sigma_r, sigma_theta=sigma_theta, min_fuse_range=min_fuse_range, sensor=sensor)
    _refine_bent(x, Y, P, kappa > iterate_index, uav_xy, z, use, model, iterations, scan_kw, sensor_params)
    if entry.options["components"] == ("bearing",):
        hit, xb, Yb, Pb = intersect_bearings(
            uav_xy, z, detected, model=model, motion_prior=Y, iterations=iterations, **scan_kw, params=sensor_params
        )
        x[hit], Y[hit], P[hit] = xb[hit], Yb[hit], Pb[hit]
    return x, Y, P


def _initial_estimate(pts, Ji, w, *, model, vel_std, acc_std, fallback_xy, fallback_std):
    # the closed form of initialise's docstring: (sum J_i)^-1 sum J_i p_i over the scans weighted w,
    # the cue where an env has none, and the motion prior
    B = pts.shape[0]
    J = Ji.sum(axis=1)
    rhs = np.einsum("bnij,bnj->bi", Ji, pts)
    none = w.sum(axis=1) == 0
    if none.any():
        J[none] = np.eye(2) / fallback_std**2
        rhs[none] = fallback_xy[none] / fallback_std**2
    J = 0.5 * (J + np.swapaxes(J, -1, -2))
    pos = np.linalg.solve(J, rhs[..., None])[..., 0]
    n = model.dim
    i, j = model.pos_idx
    x = np.zeros((B, n))
    x[:, i], x[:, j] = pos[:, 0], pos[:, 1]
    Y = embed_position(J, model)
    for d in range(1, model.order):  # velocity, then (Singer) acceleration
        std = vel_std if d == 1 else acc_std
        Y[:, i + d, i + d] = Y[:, j + d, j + d] = 1.0 / std**2
    P = spd_inverse(Y)
    return x, Y, P


def _refine_bent(x, Y, P, bent_scans, uav_xy, z, use, model, iterations, scan_kw, params):
    # initialise's refinement, in place: envs with a bent scan (bent_scans (B, N)) get Gauss-Newton
    # passes on their scans `use` from the closed form, with the motion prior only
    bent = np.flatnonzero(bent_scans.any(axis=1))
    if not bent.size:
        return
    n = model.dim
    i, j = model.pos_idx
    Y0 = Y[bent].copy()
    Y0[:, [i, j]] = 0.0
    Y0[:, :, [i, j]] = 0.0  # the motion prior only: the scans alone place the target
    xb, Yb, Pb = np.empty((bent.size, n)), np.empty_like(Y0), np.empty_like(Y0)
    scans, sm = batch_scan_args(uav_xy[bent], z[bent], use[bent], model=model, **scan_kw, params=params)
    _refine_batch(dims(n), Estimate(x[bent], Y0, Y0), scans, sm, int(iterations), Estimate(xb, Pb, Yb))
    x[bent], Y[bent], P[bent] = xb, Yb, Pb


def _initialise_mixed(uav_xy, z, use, names, **kw):
    """:func:`initialise` of a team whose UAVs fly different entries (``names``, one per UAV; each
    its defaults): the closed form from the detecting UAVs whose scans fix a point
    (``initiates``), their bent scans refined with every detecting scan; an env where none of
    those detects starts from the intersection of its UAVs' bearings where one crosses clearly
    (each UAV's bearing component, :func:`intersect_bearings`), else from the cue."""
    B, N = uav_xy.shape[:2]
    sigma_r, sigma_theta, min_fuse_range = kw["sigma_r"], kw["sigma_theta"], kw["min_fuse_range"]
    entries = [sensor_entry(name) for name in names]
    detected = np.asarray(use, dtype=bool)
    fixes = np.array([e.options["initiates"] for e in entries])  # (N,) a scan of this UAV fixes a point
    w = (detected & fixes).astype(np.float64)
    pts, Ji = np.zeros((B, N, 2)), np.zeros((B, N, 2, 2))
    for name in dict.fromkeys(n for n, f in zip(names, fixes) if f):
        k = np.array([n == name for n in names])
        r, th = np.abs(z[:, k, 0]), z[:, k, 1]
        pts[:, k] = uav_xy[:, k] + r[..., None] * np.stack([np.cos(th), np.sin(th)], axis=-1)
        Ji[:, k] = position_information(r, th, sigma_r, sigma_theta, sensor=name) * w[:, k, None, None]
    motion = {f: kw[f] for f in ("model", "vel_std", "acc_std", "fallback_xy", "fallback_std")}
    x, Y, P = _initial_estimate(pts, Ji, w, **motion)
    with np.errstate(invalid="ignore"):
        kappa = np.where((w > 0) & (z[..., 0] > min_fuse_range), np.abs(z[..., 0]) * sigma_theta**2 / sigma_r, 0.0)
    scan_kw = dict(sigma_r=sigma_r, sigma_theta=sigma_theta, min_fuse_range=min_fuse_range, sensor=names)
    # the bent envs' passes run on every detecting scan of an env that has a point to start from
    refine_use = detected & (w.sum(axis=1) > 0)[:, None]
    _refine_bent(
        x, Y, P, kappa > kw["iterate_index"], uav_xy, z, refine_use, kw["model"], kw["iterations"], scan_kw, None
    )
    column = [e.options["components"].index("bearing") if "bearing" in e.options["components"] else -1 for e in entries]
    has_bearing = np.array([c >= 0 for c in column])
    none = w.sum(axis=1) == 0
    if none.any() and has_bearing.sum() >= 2:
        zb = np.stack([z[:, k, c] if c >= 0 else np.full(B, np.nan) for k, c in enumerate(column)], axis=1)[..., None]
        hit, xb, Yb, Pb = intersect_bearings(
            uav_xy, zb, detected & has_bearing, model=kw["model"], motion_prior=Y, iterations=kw["iterations"],
            sigma_r=sigma_r, sigma_theta=sigma_theta, min_fuse_range=min_fuse_range,
        )  # fmt: skip
        hit &= none
        x[hit], Y[hit], P[hit] = xb[hit], Yb[hit], Pb[hit]
    return x, Y, P


#: The largest bearing nonlinearity index (:func:`bearing_nonlinearity_index`) of its own spread
#: at which a bearing intersection starts a track (:func:`intersect_bearings`) **(chosen)**: 1,
#: the filter's own ``track_iterate_index`` default, below which it trusts one linearised update
INTERSECTION_INDEX = 1.0
#: The level of the chi-square test (one degree of freedom a bearing) that the intersection's
#: bearing residuals pass before it starts a track **(chosen)**: the filter's own gate default
INTERSECTION_FIT_LEVEL = 0.999


def intersect_bearings(
    uav_xy: np.ndarray,
    z: np.ndarray,
    use: np.ndarray,
    *,
    model: MotionModel,
    motion_prior: np.ndarray,
    sigma_r: float,
    sigma_theta: float,
    min_fuse_range: float = 0.0,
    iterations: int = 5,
    sensor: str = "bearing_only",
    params: dict | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The least-squares intersection of each env's bearings ``z`` ``(B, N, 1)`` from ``uav_xy``
    (the scans ``use``), with its linearised covariance: ``(hit, x, Y, P)``, ``hit`` ``(B,)``
    True where it starts a track (docs/model.md §6).

    The pseudo-linear solution ``(sum n_i n_i^T)^-1 sum n_i n_i^T p_i`` (``n_i`` the normal of
    bearing i, each line weighted alike) starts ``iterations`` Gauss-Newton passes on the
    bearings with no position prior (:func:`refine_one`; the motion blocks of ``motion_prior``,
    ``(B, n, n)``, are kept): the maximum-likelihood point, with information
    ``sum_i n_i n_i^T / (sigma_theta r_i)^2`` taken there (the linearised least-squares
    covariance). It is used where at least two UAVs detect, the point lies ahead of every
    detecting UAV beyond ``min_fuse_range``, its lines of sight explain the bearings (the
    residuals' ``sum (nu_i / sigma_theta)^2`` within the chi-square bound of
    :data:`INTERSECTION_FIT_LEVEL`, one degree of freedom a bearing: a Gauss-Newton run that
    went astray is refused), and its own spread is linear enough for the filter:
    ``lambda_max(P_pos) / (r_min^2 sigma_theta) <= INTERSECTION_INDEX`` (the bearing nonlinearity
    index of the intersection, ``r_min`` the nearest detecting UAV's range). For two UAVs at equal
    range with bearings ``gamma`` apart that index is ``sigma_theta / (1 - |cos gamma|)``, so the
    rule asks ``gamma >= arccos(1 - sigma_theta) ~ sqrt(2 sigma_theta)``: 3.4 deg at the paper's
    0.1 deg noise, 24 deg at 5 deg, a separation below which the crossing's depth is too
    uncertain for its linearised covariance to describe it (near-parallel lines, one detection,
    or lines crossing behind a UAV start from the cue instead).
    """
    from statistics import NormalDist

    B, N = uav_xy.shape[:2]
    use = np.asarray(use, dtype=bool) & np.isfinite(z[..., 0])
    b = np.where(use, z[..., 0], 0.0)
    nrm = np.stack([-np.sin(b), np.cos(b)], axis=-1) * use[..., None]
    A = np.einsum("bni,bnj->bij", nrm, nrm)
    rhs = np.einsum("bni,bnj,bnj->bi", nrm, nrm, uav_xy)
    det = A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] ** 2
    ok = (use.sum(axis=1) >= 2) & (det > 1e-12)  # unit normals: det = sum sin^2 of the pairs' angles
    n = model.dim
    i, j = model.pos_idx
    start = np.zeros((B, n))
    safe = np.where(ok[:, None, None], A, np.eye(2))
    start[:, [i, j]] = np.linalg.solve(safe, np.where(ok[:, None], rhs, 0.0)[..., None])[..., 0]
    Y0 = np.array(motion_prior, dtype=np.float64)
    Y0[:, [i, j]] = 0.0
    Y0[:, :, [i, j]] = 0.0  # the motion prior only: the bearings alone place the target
    x, Y, P = start.copy(), np.empty_like(Y0), np.empty_like(Y0)
    rows = np.flatnonzero(ok)
    if rows.size:
        scan_kw = dict(sigma_r=sigma_r, sigma_theta=sigma_theta, min_fuse_range=min_fuse_range, sensor=sensor)
        scans, sm = batch_scan_args(uav_xy[rows], z[rows], use[rows], model=model, **scan_kw, params=params)
        xb, Yb, Pb = np.empty((rows.size, n)), np.empty((rows.size, n, n)), np.empty((rows.size, n, n))
        prior = Estimate(start[rows], Y0[rows], Y0[rows])
        _refine_batch(dims(n), prior, scans, sm, max(int(iterations), 1), Estimate(xb, Pb, Yb))
        x[rows], Y[rows], P[rows] = xb, Yb, Pb
    d = x[:, None, [i, j]] - uav_xy  # UAV to the intersection
    r = np.hypot(d[..., 0], d[..., 1])
    ahead = np.einsum("bni,bni->bn", d, np.stack([np.cos(b), np.sin(b)], axis=-1)) > 0.0
    ok &= np.where(use, ahead & (r > min_fuse_range), True).all(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        lam = np.linalg.eigvalsh(np.where(ok[:, None, None], P[:, [i, j]][:, :, [i, j]], np.eye(2)))[:, -1]
        r_min = np.where(use, r, np.inf).min(axis=1)
        index = lam / (np.maximum(r_min, max(min_fuse_range, 1e-6)) ** 2 * sigma_theta)
    # the fit must explain its own bearings: Gauss-Newton can run away along near-parallel lines
    # (or lines a half-turn off) to a point whose lines of sight miss the scans by tens of degrees
    # while its last linearised covariance still looks tight, so a chi-square test of the residuals
    with np.errstate(invalid="ignore"):
        miss = np.angle(np.exp(1j * (b - np.arctan2(d[..., 1], d[..., 0])))) / sigma_theta
    zq = NormalDist().inv_cdf(INTERSECTION_FIT_LEVEL)
    bound = np.array([chi2_upper(float(max(k, 1)), zq) for k in use.sum(axis=1)])  # Wilson-Hilferty, as the NIS test
    fit = np.where(use, miss**2, 0.0).sum(axis=1) <= bound
    hit = ok & np.isfinite(x).all(axis=1) & (index <= INTERSECTION_INDEX) & fit
    return hit, x, Y, P


@njit(cache=True, error_model="numpy")
def _refine_batch(dims, prior, scans, sm, passes, post):
    # the records hold (B, ...) arrays; each env's rows go to refine_one as its records
    scratch = filter_scratch(len(dims), scans.uav.shape[1])
    for b in range(prior.x.shape[0]):
        env_prior = Estimate(prior.x[b], prior.Y[b], prior.Y[b])  # the prior's P is unread
        env_post = Estimate(post.x[b], post.P[b], post.Y[b])
        refine_one(
            dims, env_prior, env_prior.x, Scans(scans.uav[b], scans.z[b], scans.use[b]), sm, passes, env_post, scratch
        )
