"""Tracking metrics of docs/model.md §4, on batched per-step arrays.

Per step and trial: squared position/velocity errors, the filter's entropy
``H = ½ ln((2πe)^n det P)``, the NEES ``eᵀ P⁻¹ e``, the true bearing separations and the
posterior Cramér–Rao bound of the flown trajectory. Over M trials: RMSE(t), time means,
time to formation, PCRLB efficiency, average NEES against its 95 % χ² band. On a network (each
UAV its own filter): the disagreement between the UAVs' estimates, the share of messages
delivered, and an episode's network record (``baselines.evaluation`` says which filter each
series reads there).
"""

from __future__ import annotations

import math
from functools import cache
from typing import NamedTuple

import numpy as np
from numba import njit
from scipy import stats

from uavtrack_env import rules
from uavtrack_env.models import information_filter
from uavtrack_env.models.fim import bearing_separations, optimal_bearings
from uavtrack_env.models.information_filter import Estimate, LinearMotion, Scans
from uavtrack_env.models.sensors import SENSOR_TABLE, sensor_functions


def entropy(P: np.ndarray) -> np.ndarray:
    """Differential entropy ``½ ln((2πe)^n det P)`` of Gaussian covariances ``(..., n, n)``."""
    n = P.shape[-1]
    _, logdet = np.linalg.slogdet(P)
    return 0.5 * (n * np.log(2.0 * np.pi * np.e) + logdet)


def nees(err: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Normalised estimation error squared ``eᵀ P⁻¹ e`` for ``(..., n)`` errors."""
    return np.einsum("...i,...i->...", err, np.linalg.solve(P, err[..., None])[..., 0])


def nees_band(n_trials: int, dim: int, level: float = 0.95) -> tuple[float, float]:
    """Two-sided χ² band of the NEES averaged over ``n_trials`` consistent trials."""
    lo, hi = stats.chi2.ppf([(1 - level) / 2, (1 + level) / 2], n_trials * dim)
    return float(lo / n_trials), float(hi / n_trials)


def rmse(sq_err: np.ndarray) -> np.ndarray:
    """RMSE over trials (axis 0) of squared errors ``(M, T)`` -> ``(T,)``."""
    return np.sqrt(np.mean(sq_err, axis=0))


def _sorted_separations(phi: np.ndarray) -> np.ndarray:
    N = len(phi)
    d = bearing_separations(np.stack([np.cos(phi), np.sin(phi)], axis=-1), np.zeros(2))
    return np.sort(d[np.triu_indices(N, 1)])


def target_separations(n_uavs: int) -> np.ndarray:
    """Sorted pairwise separations (i < j) of the optimal layouts for N = ``n_uavs`` UAVs, ``(L, N(N-1)/2)``.

    Every layout here maximises det J_N at equal ranges (docs/model.md §2): the paper's (the paired
    layout for N = 4, the fan otherwise), the fan, and for N >= 3 the regular polygon that
    the LGVF orbit keeps (phases 2π/N apart). A team in any of them is "in formation".
    """
    return _target_separations(int(n_uavs)).copy()


@cache
def _target_separations(n_uavs: int) -> np.ndarray:
    # built once per team size: formation_error runs on every recorded step
    layouts = [optimal_bearings(n_uavs, "paired" if n_uavs == 4 else "fan"), optimal_bearings(n_uavs, "fan")]
    if n_uavs >= 3:
        layouts.append(2.0 * np.pi * np.arange(n_uavs) / n_uavs)
    out = np.unique(np.stack([_sorted_separations(p) for p in layouts]).round(12), axis=0)
    out.setflags(write=False)
    return out


def formation_error(delta: np.ndarray) -> np.ndarray:
    """Distance [rad] to the nearest optimal layout, for ``(..., N, N)`` separations δ.

    ``min`` over the layouts of :func:`target_separations` of ``max_ij |δ_ij - δ*_ij|``,
    with labels matched by sorting the separations.
    """
    N = delta.shape[-1]
    if N < 2:
        return np.zeros(delta.shape[:-2])
    iu = np.triu_indices(N, 1)
    d = np.sort(delta[..., iu[0], iu[1]], axis=-1)[..., None, :]
    return np.abs(d - _target_separations(N)).max(axis=-1).min(axis=-1)


def time_to_formation(form_err: np.ndarray, dt: float, tol: float = np.deg2rad(5.0)) -> np.ndarray:
    """First time [s] with formation error below ``tol`` per trial (NaN if never), ``(M, T)`` in."""
    hit = form_err < tol
    first = np.argmax(hit, axis=-1).astype(np.float64)
    first[~hit.any(axis=-1)] = np.nan
    return (first + 1) * dt


class PCRLB:
    """Posterior Cramér–Rao bound along the flown trajectories (Tichavský et al. 1998).

    For linear-Gaussian motion and additive Gaussian sensor noise the recursion is the
    information filter's, with Jacobians at the *true* target:
    ``J_{k+1} = (F J_k⁻¹ Fᵀ + Q)⁻¹ + Σ_i H_iᵀ R⁻¹ H_i(p_i, x_true)``, each scan's information
    from the scenario's sensor entry (``sensors.SENSOR_TABLE``). It reuses the filter's
    per-env steps (``information_filter.predict_one``/``fuse_one``) linearised at the truth with
    noise-free scans, in one compiled loop over the steps and envs.

    ``sensor`` (and ``sensor_params``, its parameters by name): the bound of the same flown
    trajectory had every UAV carried that ``SENSOR_TABLE`` entry instead of the scenario's, at the
    scenario's ``sigma_r`` and ``sigma_theta`` (e.g. ``"bearing_only"``, which no World flies yet:
    only its information enters the bound, docs/model.md §4.3).
    """

    def __init__(self, world, *, sensor: str | None = None, sensor_params: dict | None = None):
        self.world = world
        self.P = world.P.copy()  # the prior information of the filter's first scan
        model, sc = world.motion_model, world.scenario
        self._dims = information_filter.dims(model.dim)
        # the scenario's sensor entry (its information and Jacobian), as the filter reads it
        self._sm = information_filter.scan_model(
            model, sc.sigma_r, sc.sigma_theta, sc.min_fuse_range, sensor=sc.sensor, params=sc.sensor_params
        )
        if sensor is not None:
            # another entry's information: the bound's update reads only scan_information for P
            # (its Jacobian and weights meet the z = 0 scans in the discarded state update), so
            # an entry the filter cannot fly (one-component scans) is bounded exactly too
            entry = SENSOR_TABLE[sensor]
            self._sm = self._sm._replace(
                sensor=entry.code, funcs=sensor_functions(), params=entry.param_values(sensor_params, "sensor")
            )
        elif sensor_params is not None:
            raise ValueError("PCRLB: sensor_params without sensor (the scenario's own come from the scenario)")

    def step(self, uav_pos: np.ndarray | None = None) -> np.ndarray:
        """Advance after ``world.step``; returns ``tr`` of the position block of the bound.

        ``uav_pos`` ``(B, N, 2)``: scan from there instead of the flown positions (the
        optimal-geometry anchor, :func:`optimal_geometry_positions`)."""
        w = self.world
        pos = w.uav_pos if uav_pos is None else uav_pos
        return self.advance(w.truth_state()[None], np.asarray(pos)[None], w.detected[None])[0]

    def advance(self, truth: np.ndarray, uav_pos: np.ndarray, detected: np.ndarray) -> np.ndarray:
        """Advance ``S`` recorded steps at once; returns the traces ``(S, B)`` that :meth:`step` would.

        ``truth`` ``(S, B, n)`` the true states in the filter's ordering, ``uav_pos``
        ``(S, B, N, 2)`` where the scans are taken, ``detected`` ``(S, B, N)`` which scans count.
        """
        truth = np.ascontiguousarray(truth, dtype=np.float64)
        uav_pos = np.ascontiguousarray(uav_pos, dtype=np.float64)
        detected = np.ascontiguousarray(detected, dtype=np.bool_)
        S, B = truth.shape[:2]
        if uav_pos.shape[:2] != (S, B) or detected.shape != uav_pos.shape[:3] or self.P.shape[0] != B:
            raise ValueError(
                f"PCRLB.advance: truth {truth.shape}, uav_pos {uav_pos.shape} and detected {detected.shape} "
                f"do not describe the same {S} steps of this bound's {self.P.shape[0]} envs"
            )
        w = self.world
        P = np.ascontiguousarray(self.P, dtype=np.float64)
        traces = np.empty((S, B))
        scans = RecordedScans(truth, uav_pos, detected)
        _pcrlb_steps(self._dims, scans, P, LinearMotion(w.motion_model.F, w.motion_model.Q), self._sm, traces)
        self.P = P
        return traces


class RecordedScans(NamedTuple):
    """The ``S`` recorded steps :meth:`PCRLB.advance` bounds, as its compiled loop takes them.

    ``truth`` ``(S, B, n)`` the true states in the filter's ordering, ``uav`` ``(S, B, N, 2)``
    where the scans are taken, ``detected`` ``(S, B, N)`` which scans count.
    """

    truth: np.ndarray
    uav: np.ndarray
    detected: np.ndarray


@njit(cache=True, error_model="numpy")
def _pcrlb_steps(dims, scans, P, motion, sm, traces):
    # the filter's own per-env predict and EKF update, so the bound rounds as
    # information_filter.predict / fuse do; the scans only enter P through the geometry, so
    # noise-free z = 0 will do
    truth, uav, detected = scans.truth, scans.uav, scans.detected
    n = len(dims)
    scratch = information_filter.filter_scratch(n, 0)
    x_pred, x_out = np.empty(n), np.empty(n)
    P_pred, Y_pred, Y_out = np.empty((n, n)), np.empty((n, n)), np.empty((n, n))
    prior = Estimate(x_pred, P_pred, Y_pred)
    z = np.zeros((uav.shape[2], 2))
    for s in range(truth.shape[0]):
        for b in range(truth.shape[1]):
            Pb = P[b]
            information_filter.predict_one(dims, Estimate(truth[s, b], Pb, Pb), motion, prior, scratch)
            linearised = Estimate(truth[s, b], Y_pred, Y_pred)  # at the truth; the prior's P is unread
            information_filter.fuse_one(
                dims, linearised, Scans(uav[s, b], z, detected[s, b]), sm, Estimate(x_out, Pb, Y_out), scratch
            )
            traces[s, b] = P[b, sm.pi, sm.pi] + P[b, sm.pj, sm.pj]


def optimal_geometry_positions(uav_pos: np.ndarray, target_xy: np.ndarray) -> np.ndarray:
    """The team moved onto the optimal fan of docs/model.md §2 at the ranges it flies, ``(B, N, 2)``.

    Each UAV keeps its range to the *true* target; the bearings become the fan
    ``φ_c + (k − (N − 1)/2) π/N`` about the team's circular mean bearing ``φ_c``, UAV of bearing
    rank ``k`` in slot ``k``. At equal ranges the fan maximises ``det J_N``; the PCRLB of these
    scans is the anchor "the best geometry at the ranges flown" beside the flown trajectory's
    bound (at unequal ranges the fan is near-optimal, not proven optimal: an anchor, not a bound
    on every geometry).
    """
    d = np.asarray(uav_pos, dtype=np.float64) - np.asarray(target_xy, dtype=np.float64)[:, None, :]
    r = np.hypot(d[..., 0], d[..., 1])
    phi = np.arctan2(d[..., 1], d[..., 0])
    N = phi.shape[1]
    centre = np.angle(np.exp(1j * phi).sum(axis=1))
    rank = np.argsort(np.argsort(np.angle(np.exp(1j * (phi - centre[:, None]))), axis=1), axis=1)
    fan = centre[:, None] + (rank - (N - 1) / 2.0) * np.pi / N
    return np.asarray(target_xy)[:, None, :] + r[..., None] * np.stack([np.cos(fan), np.sin(fan)], axis=-1)


def summarise(series: dict, dt: float, n_state: int) -> dict:
    """Aggregate per-trial series ``(M, T)`` into the leaderboard's scalar metrics.

    ``series`` keys: ``pos_sq``, ``vel_sq``, ``entropy``, ``nees``, ``form_err``, ``crlb_pos``
    (trace of the bound's position block), ``reward``; ``crlb_opt`` (the optimal-geometry
    anchor's, optional) adds ``geometry_bound_rmse_mean``.
    """
    M = series["pos_sq"].shape[0]
    pos_rmse, vel_rmse = rmse(series["pos_sq"]), rmse(series["vel_sq"])
    bound = np.sqrt(np.mean(series["crlb_pos"], axis=0))
    anees = series["nees"].mean(axis=0)
    lo, hi = nees_band(M, n_state)
    ttf = time_to_formation(series["form_err"], dt)
    return {
        "trials": M,
        "pos_rmse_mean": float(pos_rmse.mean()),
        "vel_rmse_mean": float(vel_rmse.mean()),
        "entropy_mean": float(series["entropy"].mean()),
        "efficiency": float(np.mean(pos_rmse / bound)),
        "anees": float(anees.mean()),
        "anees_band": [lo, hi],
        "anees_in_band": float(np.mean((anees >= lo) & (anees <= hi))),
        "formation_time_median": float(np.nanmedian(ttf)) if np.isfinite(ttf).any() else float("nan"),
        "formation_rate": float(np.isfinite(ttf).mean()),
        "final_formation_err_deg": float(np.degrees(np.median(series["form_err"][:, -1]))),
        "return_mean": float(series["reward"].sum(axis=1).mean()),
        "pcrlb_rmse_mean": float(bound.mean()),
        **(
            {"geometry_bound_rmse_mean": float(np.sqrt(np.mean(series["crlb_opt"], axis=0)).mean())}
            if "crlb_opt" in series
            else {}
        ),
    }


# -- a team on a network: each UAV's own filter -------------------------------------------
def disagreement_sq(pos_est: np.ndarray) -> np.ndarray:
    """Mean over the UAV pairs ``i < j`` of the squared distance [m²] between their position
    estimates, ``(..., N, 2)`` -> ``(...)``; 0 for a single UAV (no pair to disagree).

    The square root of its time mean is an episode's ``disagreement_rms``: how far apart, RMS over
    pairs and steps, the UAVs of a networked team believe the target is. On a perfect network
    every UAV holds the fused estimate and it is 0.
    """
    pos_est = np.asarray(pos_est, dtype=np.float64)
    N = pos_est.shape[-2]
    if N < 2:
        return np.zeros(pos_est.shape[:-2])
    i, j = np.triu_indices(N, 1)
    return ((pos_est[..., i, :] - pos_est[..., j, :]) ** 2).sum(axis=-1).mean(axis=-1)


def delivery_rate(delivered, n_steps: int, n_uavs: int) -> float | None:
    """Share of the messages a team could have exchanged that arrived: ``delivered`` (messages
    between distinct UAVs over ``n_steps`` steps, ``NetworkState.delivered``) over the
    ``n_steps N (N - 1)`` directed messages sent; ``None`` for a single UAV (nothing to send)."""
    if n_steps < 1:
        raise ValueError(f"delivery_rate: n_steps must be >= 1, got {n_steps!r}")
    if n_uavs < 2:
        return None
    return float(delivered) / (n_steps * n_uavs * (n_uavs - 1))


def network_record(uav_pos_sq, uav_nees, fused_pos_sq, fused_nees, disagreement, delivered, n_uavs: int) -> dict:
    """One networked episode's scalars from its per-step series (``(T, N)`` for the per-UAV ones,
    ``(T,)`` the others; ``delivered`` the cumulative count of messages delivered, ``(T,)``).

    ``uav_pos_rms``: RMS over steps and UAVs of each UAV's error from its own filter (the
    episode's ``pos_rms`` on a network, since its ``pos_sq`` is the mean over UAVs);
    ``uav_pos_rms_worst``: the worst UAV's RMS; ``uav_nees``: mean over steps and UAVs of each
    UAV's NEES of its own filter; ``fused_pos_rms``, ``fused_nees``: the same of the fused filter
    (every scan at once: what a perfect network would have given, from the same flights);
    ``disagreement_rms``: ``sqrt`` of the time mean of :func:`disagreement_sq`;
    ``messages_delivered`` and ``delivery_rate`` (:func:`delivery_rate`).
    """
    uav_pos_sq, delivered = np.asarray(uav_pos_sq, dtype=np.float64), np.asarray(delivered)
    T = uav_pos_sq.shape[0]
    return {
        "uav_pos_rms": float(np.sqrt(uav_pos_sq.mean())),
        "uav_pos_rms_worst": float(np.sqrt(uav_pos_sq.mean(axis=0)).max()),
        "uav_nees": float(np.mean(uav_nees)),
        "fused_pos_rms": float(np.sqrt(np.mean(fused_pos_sq))),
        "fused_nees": float(np.mean(fused_nees)),
        "disagreement_rms": float(np.sqrt(np.mean(disagreement))),
        "messages_delivered": int(delivered[-1]),
        "delivery_rate": delivery_rate(int(delivered[-1]), T, n_uavs),
    }


# -- the rules, scored from the truth ----------------------------------------------------
def min_separation(uav_pos: np.ndarray) -> np.ndarray:
    """Per env the closest UAV-UAV distance [m], ``(B, N, 2)`` -> ``(B,)``; ``inf`` for a single UAV."""
    uav_pos = np.asarray(uav_pos, dtype=np.float64)
    N = uav_pos.shape[1]
    if N < 2:
        return np.full(uav_pos.shape[0], np.inf)
    i, j = np.triu_indices(N, 1)
    return np.sqrt(((uav_pos[:, i] - uav_pos[:, j]) ** 2).sum(axis=-1)).min(axis=1)


def rule_distances(uav_pos: np.ndarray, target_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per env: the closest UAV's range to the *true* target and the closest UAV-UAV distance.

    ``uav_pos (B, N, 2)``, ``target_xy (B, 2)`` -> two ``(B,)`` arrays [m]; the separation is
    ``inf`` for a single UAV (no pair can collide).
    """
    return rules.ranges(uav_pos, target_xy).min(axis=1), min_separation(uav_pos)


def rule_record(
    min_range: np.ndarray,
    min_sep: np.ndarray,
    *,
    dt: float,
    standoff: float,
    max_range: np.ndarray | None = None,
    corridor_excess: np.ndarray | None = None,
    arrival_radius: float = 0.0,
    window_end: float | None = None,
) -> dict:
    """One episode's rule metrics from its per-step series ``(T,)`` (step ``k`` at time ``(k + 1) dt``).

    The keep-out rule: ``time_inside_s``, time with some UAV strictly inside the ``standoff``
    radius (0 when there is no rule, ``standoff = 0``); ``standoff_violation``: that time is positive.

    The arrival rule (docs/model.md §4.4), from ``max_range`` (the farthest UAV's range to the
    true target) and ``corridor_excess`` (``max_i r_i(t) - c_i(t)``, positive outside the
    corridor): ``arrival_time_s``, the first time every UAV is inside ``arrival_radius``
    (``None`` if never); ``far_range_window_m`` and ``far_range_end_m``, the farthest UAV's
    range at ``window_end`` [s] (the headline window's end; ``None``: the horizon) and at the
    horizon; ``time_outside_s``, time with some UAV outside its corridor; ``arrival_violation``:
    that time is positive (never without a rule, ``arrival_radius = 0``).

    ``violation``: either rule broken.
    """
    inside = float(np.count_nonzero(np.asarray(min_range) < standoff) * dt) if standoff > 0 else 0.0
    sep = float(np.min(min_sep))
    rec = {
        "min_range_m": float(np.min(min_range)),
        "min_separation_m": sep if math.isfinite(sep) else None,
        "time_inside_s": inside,
        "standoff_violation": bool(inside > 0),
    }
    arrival_violation = False
    if max_range is not None:
        far = np.asarray(max_range)
        T = len(far)
        k_end = T - 1 if window_end is None else min(T, max(1, int(round(window_end / dt)))) - 1
        hit = np.flatnonzero(far <= arrival_radius) if arrival_radius > 0 else np.zeros(0, dtype=int)
        outside = (
            float(np.count_nonzero(np.asarray(corridor_excess) > 0) * dt)
            if arrival_radius > 0 and corridor_excess is not None
            else 0.0
        )
        arrival_violation = outside > 0
        rec.update(
            arrival_time_s=float((hit[0] + 1) * dt) if len(hit) else None,
            far_range_window_m=float(far[k_end]),
            far_range_end_m=float(far[-1]),
            time_outside_s=outside,
            arrival_violation=bool(arrival_violation),
        )
    rec["violation"] = bool(rec["standoff_violation"] or arrival_violation)
    return rec


#: The filter's start-up excluded by the ``*_after`` headlines [s]: the first scans from ~113 km
#: leave some 35 m of error for every policy, and it has settled by about 100 s.
STARTUP_S = 100.0
#: The stated accuracy of the ``t_acc`` headline [m].
ACCURACY_M = 10.0
#: The candidate headlines of :func:`episode_headlines`, simplest first (``baselines.headline_study``)
HEADLINES = ("pos_rms", "pos_mean", "pos_log", "pos_rms_after", "pos_mean_after", "pos_log_after", "t_acc")


def _window_mask(T: int, dt: float, window) -> np.ndarray:
    t = (np.arange(T) + 1) * dt
    t1 = window[1] if window[1] is not None else np.inf
    return (t > window[0]) & (t <= t1)


def episode_headlines(pos_sq: np.ndarray, dt: float, window, names=HEADLINES) -> dict[str, np.ndarray]:
    """Per-episode values ``(M,)`` of the candidate headlines ``names`` (default: every one of
    :data:`HEADLINES`) from squared position errors ``(M, T)`` over ``window`` [s] (step ``k``
    at time ``(k + 1) dt``).

    ``pos_rms``: RMS error; ``pos_mean``: mean error; ``pos_log``: geometric mean error (the mean
    log error, exponentiated); each also ``_after`` the filter's start-up (the window from
    :data:`STARTUP_S`); ``t_acc``: the first time [s] the error's RMS over the next 60 s is below
    :data:`ACCURACY_M` (the window's end when it never is). Lower is better for all of them.
    """
    unknown = set(names) - set(HEADLINES)
    if unknown:
        raise ValueError(f"unknown headline {sorted(unknown)[0]!r}; choose from {', '.join(HEADLINES)}")
    pos_sq = np.asarray(pos_sq, dtype=np.float64)
    T = pos_sq.shape[1]
    out = {}
    for name in names:
        if name == "t_acc":
            k = max(1, int(round(60.0 / dt)))
            csum = np.cumsum(np.pad(pos_sq, ((0, 0), (1, 0))), axis=1)
            run = np.sqrt((csum[:, k:] - csum[:, :-k]) / k)  # RMS over the 60 s from each step
            t = (np.arange(run.shape[1]) + 1) * dt
            below = (run < ACCURACY_M) & _window_mask(T, dt, window)[: run.shape[1]]
            end = window[1] if window[1] is not None else T * dt
            out[name] = np.where(below.any(axis=1), t[np.argmax(below, axis=1)], end)
            continue
        kind, _, after = name.partition("_after")
        w = (max(window[0], STARTUP_S), window[1]) if name.endswith("_after") else tuple(window)
        m = _window_mask(T, dt, w)
        if not m.any():
            raise ValueError(f"headline {name}: window {w!r} holds no step of an episode of {T} steps of dt={dt}")
        sq = pos_sq[:, m]
        if kind == "pos_rms":
            out[name] = episode_rms(pos_sq, dt, w)
        elif kind == "pos_mean":
            out[name] = np.sqrt(sq).mean(axis=1)
        else:
            out[name] = np.exp(0.5 * np.log(np.maximum(sq, 1e-18)).mean(axis=1))
    return out


def episode_rms(sq_err: np.ndarray, dt: float, window: tuple[float, float | None] = (0.0, None)) -> np.ndarray:
    """Per-episode RMS error over the time window ``(t0, t1]`` [s] of squared errors ``(M, T)`` -> ``(M,)``.

    Step ``k`` (0-based) holds the error at time ``(k + 1) dt`` and counts when
    ``t0 < (k + 1) dt <= t1`` (so ``(0, 800]`` ends with the step at 800 s and ``(800, None]`` begins
    with the step after it); ``t1 = None`` is the horizon.
    A per-episode value is what a confidence interval over seeds needs.
    """
    sq_err = np.asarray(sq_err)
    T = sq_err.shape[-1]
    sel = _window_mask(T, dt, window)
    if not sel.any():
        raise ValueError(f"window {window!r} holds no step of an episode of {T} steps of dt={dt}")
    return np.sqrt(sq_err[..., sel].mean(axis=-1))
