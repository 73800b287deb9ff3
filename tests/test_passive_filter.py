"""The filter flying the passive sensors (``bearing_only``, ``range_only``; docs/model.md §1.3, §6).

Oracles written here, not taken from the package: filterpy's ``ExtendedKalmanFilter`` for one
measurement update, scipy's chi-square quantile for the gate, ``scipy.optimize.least_squares``
for the bearing intersection and the closed form ``sigma_theta / (1 - |cos gamma|)`` of its
acceptance index, and the chi-square band of the position NEES over seeds of whole episodes.
"""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter
from pettingzoo.test import parallel_api_test, parallel_seed_test
from scipy import stats
from scipy.optimize import least_squares

import uavtrack_env as ue
from baselines import make_policy, metrics
from baselines.feedback import FeedbackGuidance
from uavtrack_env import scenarios
from uavtrack_env.fim import bearing_separations
from uavtrack_env.models import filters
from uavtrack_env.models.targets import cv_model, singer_model
from uavtrack_env.models.tracking import INTERSECTION_INDEX, intersect_bearings

SR, ST = 10.0, np.deg2rad(0.1)  # the paper's sensor noise [m], [rad]
PASSIVE = ("bearing_only", "range_only")
DEG = np.pi / 180


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def _h(pos, uavs, sensor):
    # one row per UAV: the component the passive entry measures
    d = pos[None] - uavs
    return np.arctan2(d[:, 1], d[:, 0]) if sensor == "bearing_only" else np.hypot(d[:, 0], d[:, 1])


def _h_rows(pos, uavs, sensor):
    d = pos[None] - uavs
    r2 = (d * d).sum(axis=1)
    if sensor == "bearing_only":
        return np.stack([-d[:, 1], d[:, 0]], axis=1) / r2[:, None]
    return d / np.sqrt(r2)[:, None]


def _sigma(sensor):
    return ST if sensor == "bearing_only" else SR


def _prior(model, seed):
    """A random SPD prior about a target ~20 km from the UAVs (position spread ~100 m, narrow enough that no index guards it)."""
    g = np.random.default_rng(seed)
    n = model.dim
    i, j = model.pos_idx
    A = g.normal(size=(n, n))
    P = A @ A.T + np.eye(n)
    scale = np.ones(n)
    scale[[i, j]] = 50.0
    P = P * np.outer(scale, scale)
    x = g.normal(size=n) * 5.0
    x[[i, j]] = [20_000.0, 1_000.0]
    return x, P


# -- one measurement update --------------------------------------------------------------------
@pytest.mark.parametrize("sensor", PASSIVE)
@pytest.mark.parametrize("model", [cv_model(1.0, 0.01), singer_model(1.0, 0.9, 0.66)], ids=["cv", "singer"])
def test_one_update_equals_filterpy_ekf(sensor, model):
    """A one-component update of three UAVs' scans is filterpy's EKF update with h = atan2 (wrapped) or the range."""
    i, j = model.pos_idx
    n = model.dim
    x, P = _prior(model, seed=3)
    # UAV 2 due east of the target: its bearing lies near -pi, and its scan is written across the cut
    uavs = np.array([[0.0, 0.0], [25_000.0, -18_000.0], [40_000.0, 1_000.0 + 1e-3]])
    truth = x[[i, j]] + np.array([60.0, -80.0])
    g = np.random.default_rng(7)
    z = _h(truth, uavs, sensor) + _sigma(sensor) * g.normal(size=3)
    if sensor == "bearing_only":
        z[2] = z[2] - 2 * np.pi if z[2] > 0 else z[2] + 2 * np.pi  # the same bearing, the other side of the cut
    xo, Yo, Po = filters.fuse(
        x[None], np.linalg.inv(P)[None], uav_xy=uavs[None], z=z[None, :, None], use=np.ones((1, 3), bool),
        model=model, sigma_r=SR, sigma_theta=ST, sensor=sensor,
    )  # fmt: skip

    def hx(xs):
        return _h(xs[[i, j], 0], uavs, sensor).reshape(3, 1)

    def jac(xs):
        H = np.zeros((3, n))
        H[:, [i, j]] = _h_rows(xs[[i, j], 0], uavs, sensor)
        return H

    residual = (lambda a, b: _wrap(a - b)) if sensor == "bearing_only" else np.subtract
    ekf = ExtendedKalmanFilter(dim_x=n, dim_z=3)
    ekf.x, ekf.P = x.reshape(n, 1).copy(), P.copy()
    ekf.update(z.reshape(3, 1), jac, hx, R=np.eye(3) * _sigma(sensor) ** 2, residual=residual)
    sd = np.sqrt(np.diag(ekf.P))
    # in the posterior's own units: state differences in sigmas, covariances in correlation units
    assert np.abs((xo[0] - ekf.x[:, 0]) / sd).max() < 1e-9
    assert np.abs((Po[0] - ekf.P) / np.outer(sd, sd)).max() < 1e-9
    np.testing.assert_allclose(Yo[0] @ ekf.P, np.eye(n), atol=1e-8)
    assert np.abs(xo[0, [i, j]] - x[[i, j]]).max() > 1.0  # the scans moved the estimate: not a no-op


# -- the chi-square(1) gate --------------------------------------------------------------------
def _scan_at(x, P, uav, sensor, d2, model):
    """A scan from ``uav`` whose squared Mahalanobis distance about the prior is ``d2`` (hand-built)."""
    i, j = model.pos_idx
    pos = x[[i, j]]
    hrow = _h_rows(pos, uav[None], sensor)[0]
    S = hrow @ P[np.ix_([i, j], [i, j])] @ hrow + _sigma(sensor) ** 2
    return _h(pos, uav[None], sensor)[0] + np.sqrt(d2 * S)


def _run_track(model, x, P, uavs, z, sensor, tp, status, nis_buf):
    return filters.track_update(
        x[None], P[None], np.linalg.inv(P)[None], uav_xy=uavs[None], z=z[None, :, None],
        use=np.ones((1, len(uavs)), bool), model=model, sigma_r=SR, sigma_theta=ST, params=tp,
        status=status, nis_buf=nis_buf, sensor=sensor,
    )  # fmt: skip


def test_the_one_component_gate_is_the_chi_square_1_quantile():
    """``gate_d1`` is scipy's chi-square(1) quantile at the scenario's gate probability, for every gate."""
    for gate in (0.9, 0.99, 0.999, 0.99999):
        sc = scenarios.get("paper-2uav", sensor="bearing_only", track_gate=gate)
        tp = sc.track_params()
        # 1e-9: the normal quantile of (1 + gate) / 2 loses digits of 1 - gate near 1
        assert tp.gate_d1 == pytest.approx(stats.chi2.ppf(gate, 1), rel=1e-9)
        assert tp.gate_d2 == pytest.approx(stats.chi2.ppf(gate, 2), rel=1e-12)
    assert scenarios.get("paper-2uav", sensor="bearing_only", track_gate=1.0).track_params().gate_d1 == np.inf


@pytest.mark.parametrize("sensor", PASSIVE)
@pytest.mark.parametrize("far", [1.1, 100.0], ids=["just-outside", "far-outside"])
def test_a_scan_outside_the_chi_square_1_gate_is_gated_and_one_inside_fused(sensor, far):
    """After a coast the gate tests each scan at 1 dof: d^2 = 0.8 q is fused, d^2 = far * q gated and counted.

    ``far = 1.1`` puts the gated scan between the chi-square(1) and chi-square(2) thresholds
    (11.9 against 10.8 and 13.8 at 99.9 %), so a gate read at 2 dof would fuse it.
    """
    model = cv_model(1.0, 0.01)
    x, P = _prior(model, seed=5)
    sc = scenarios.get("paper-2uav", sensor=sensor)
    tp = sc.track_params()
    q = tp.gate_d1
    assert 1.1 * q < tp.gate_d2
    uavs = np.array([[0.0, 0.0], [26_000.0, -15_000.0]])
    z = np.array([_scan_at(x, P, uavs[0], sensor, 0.8 * q, model), _scan_at(x, P, uavs[1], sensor, far * q, model)])
    status = filters.track_status(1)
    status["since"][0] = int(tp.gate_coast) - 1  # this step is the gate_coast-th since a fused scan: guarded
    nis_buf = np.zeros((1, 20, 2))
    xo, Yo, Po = _run_track(model, x, P, uavs, z, sensor, tp, status, nis_buf)
    assert status["guarded"][0] == 1 and status["gated"][0] == 1 and status["since"][0] == 0
    assert status["reinit"][0] == 0  # one component fixes no point: no converted update
    # what is left is one EKF pass on UAV 0's scan alone
    xf, Yf, Pf = filters.fuse(
        x[None], np.linalg.inv(P)[None], uav_xy=uavs[None, :1], z=z[None, :1, None], use=np.ones((1, 1), bool),
        model=model, sigma_r=SR, sigma_theta=ST, sensor=sensor,
    )  # fmt: skip
    np.testing.assert_allclose(xo, xf, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(Po, Pf, rtol=1e-10, atol=1e-12)
    # the window holds the fused scan's NIS plus the gated one's d^2, at one dof a scan
    np.testing.assert_allclose(nis_buf[0, 0], [(0.8 + far) * q, 2.0], rtol=1e-8)


def _guard_counts(sensor, r, lam):
    """(guarded, iterated, reinit) after one scan (d^2 = 1) from ``r`` away against an isotropic prior of spread ``lam``."""
    model = cv_model(1.0, 0.01)
    uavs = np.array([[0.0, 0.0]])
    x = np.array([r, 0.0, 0.0, 0.0])
    P = np.diag([lam, 25.0, lam, 25.0])
    tp = scenarios.get("paper-2uav", sensor=sensor).track_params()
    status = filters.track_status(1)
    _run_track(model, x, P, uavs, np.array([_scan_at(x, P, uavs[0], sensor, 1.0, model)]), sensor, tp, status,
               np.zeros((1, 20, 2)))  # fmt: skip
    return tuple(int(status[k][0]) for k in ("guarded", "iterated", "reinit"))


def test_a_bearing_only_scan_is_guarded_by_the_bearing_nonlinearity_index():
    """A bearing-only step is guarded where lambda / (r^2 sigma_theta) > 1, and only there; a range-only one where
    lambda / (r sigma_r) > 1; and a bearing-only prior far wider than init_index never takes the converted update."""
    # 3 km out, lambda = 2e4 m^2: too wide for the bearing's curvature (1.27), not for a range (0.67)
    assert _guard_counts("bearing_only", 3_000.0, 2.0e4) == (1, 1, 0)
    assert _guard_counts("range_only", 3_000.0, 2.0e4) == (0, 0, 0)
    # 20 km out, lambda = 1e5 m^2: linear enough for a bearing (0.14), not for a range (0.5 -> 5 at 2 km)
    assert _guard_counts("bearing_only", 20_000.0, 1.0e5) == (0, 0, 0)
    assert _guard_counts("range_only", 2_000.0, 1.0e5) == (1, 1, 0)
    # eta = 63 > track_init_index: iterated, not converted (a bearing fixes no point to convert)
    assert _guard_counts("bearing_only", 3_000.0, 1.0e6) == (1, 1, 0)


@pytest.mark.parametrize("sensor", PASSIVE)
def test_repeated_gating_of_one_component_scans_coasts_instead_of_restarting(sensor):
    """A step that would restart a (range, bearing) track (every scan gated, the run long enough) coasts here."""
    model = cv_model(1.0, 0.01)
    x, P = _prior(model, seed=2)
    tp = scenarios.get("paper-2uav", sensor=sensor).track_params()
    uavs = np.array([[0.0, 0.0], [26_000.0, -15_000.0]])
    z = np.array([_scan_at(x, P, u, sensor, 100.0, model) for u in uavs])
    status = filters.track_status(1)
    status["since"][0] = int(tp.gate_coast)
    status["gated_run"][0] = int(tp.reinit_gated) - 1
    xo, _, Po = _run_track(model, x, P, uavs, z, sensor, tp, status, np.zeros((1, 20, 2)))
    assert status["gated"][0] == 2 and status["gated_run"][0] == tp.reinit_gated
    assert status["reinit"][0] == 0 and status["age"][0] == 1  # no restart: the track ages on
    np.testing.assert_array_equal(xo[0], x)  # nothing fused: the prediction
    np.testing.assert_allclose(Po[0], P, rtol=1e-10)


# -- initiation by bearing intersection --------------------------------------------------------
def _intersect(uavs, z, use, sigma_theta=ST, min_fuse_range=0.0):
    model = cv_model(1.0, 0.01)
    B = len(uavs)
    prior = np.tile(np.diag([0.0, 1 / 15.0**2, 0.0, 1 / 15.0**2]), (B, 1, 1))
    return intersect_bearings(
        uavs, z[..., None], use, model=model, motion_prior=prior, sigma_r=SR, sigma_theta=sigma_theta,
        min_fuse_range=min_fuse_range, iterations=10,
    )  # fmt: skip


def test_intersection_is_the_weighted_least_squares_point():
    """At well-separated geometry the intersection is scipy's least-squares fit of the bearings, and its
    position covariance the inverse of the fit's J^T J."""
    target = np.array([60_000.0, 70_000.0])
    uavs = np.array([[0.0, 0.0], [40_000.0, -10_000.0], [-10_000.0, 50_000.0], [90_000.0, 20_000.0]])
    st = np.deg2rad(1.0)  # noise large enough that the fit's residuals are not zero
    g = np.random.default_rng(11)
    z = _h(target, uavs, "bearing_only") + st * g.normal(size=4)

    def res(p):
        return _wrap(z - _h(p, uavs, "bearing_only")) / st

    fit = least_squares(res, target + 500.0, xtol=1e-15, ftol=1e-15, gtol=1e-15)
    hit, x, Y, P = _intersect(uavs[None], z[None], np.ones((1, 4), bool), sigma_theta=st)
    assert hit[0]
    np.testing.assert_allclose(x[0, [0, 2]], fit.x, atol=1e-3)
    assert np.linalg.norm(fit.x - target) > 10.0  # the noise moved the fit: the check is not at the truth
    np.testing.assert_allclose(P[0][np.ix_([0, 2], [0, 2])], np.linalg.inv(fit.jac.T @ fit.jac), rtol=1e-6)
    np.testing.assert_allclose(np.diag(P[0])[[1, 3]], 15.0**2, rtol=1e-12)  # the motion prior is kept
    assert np.allclose(x[0, [1, 3]], 0.0)


def test_intersection_refuses_one_detection_parallel_bearings_and_lines_behind():
    """No track starts from one bearing, from near-parallel ones, or from lines that cross behind a UAV."""
    target = np.array([80_000.0, 80_000.0])
    good = np.array([[0.0, 0.0], [60_000.0, 0.0]])
    parallel = np.array([[0.0, 0.0], [100.0, -100.0]])  # 100 m apart at 113 km: ~0.07 deg
    behind = np.array([[0.0, 0.0], [10_000.0, 0.0]])
    uavs = np.stack([good, good, parallel, behind, behind])
    z = np.stack([_h(target, u, "bearing_only") for u in uavs])
    # lines through (5, 5) km pointing away from it: from both UAVs, or from the second only
    z[3] = _h(np.array([5_000.0, 5_000.0]), behind, "bearing_only") + np.pi
    z[4] = _h(np.array([5_000.0, 5_000.0]), behind, "bearing_only") + [0.0, np.pi]
    use = np.ones((5, 2), bool)
    use[1, 1] = False  # one detection only
    hit, x, _, _ = _intersect(uavs, z, use)
    np.testing.assert_array_equal(hit, [True, False, False, False, False])
    np.testing.assert_allclose(x[0, [0, 2]], target, atol=1e-3)  # noise-free bearings: the truth


def test_intersection_acceptance_is_the_closed_form_index():
    """Two UAVs at equal range, bearings gamma apart: the intersection's index is sigma_theta / (1 - |cos gamma|),
    and it is accepted just below INTERSECTION_INDEX and refused just above."""
    st = np.deg2rad(5.0)
    r = 50_000.0
    target = np.array([10_000.0, -20_000.0])
    gammas, uavs = [], []
    for index in (0.9, 1.1):
        gamma = np.arccos(1 - st / (index * INTERSECTION_INDEX))
        phi = np.array([-gamma / 2, gamma / 2]) + 0.3
        uavs.append(target + r * np.stack([np.cos(phi), np.sin(phi)], axis=-1))
        gammas.append(gamma)
    uavs = np.array(uavs)
    z = np.stack([_h(target, u, "bearing_only") for u in uavs])
    hit, x, _, P = _intersect(uavs, z, np.ones((2, 2), bool), sigma_theta=st)
    lam = np.linalg.eigvalsh(P[:, [0, 2]][:, :, [0, 2]])[:, -1]
    np.testing.assert_allclose(lam / (r**2 * st), st / (1 - np.cos(gammas)), rtol=1e-6)
    np.testing.assert_array_equal(hit, [True, False])


def test_intersection_refuses_a_fit_that_does_not_explain_its_bearings():
    # one bearing a half-turn off: Gauss-Newton runs away along the lines to ~1e10 m, where the
    # last linearised covariance still passes the index; the residual test refuses it
    uav = np.array([[[0.0, 0.0], [10_000.0, 0.0]]])
    th = np.arctan2(5e3 - uav[0, :, 1], 5e3 - uav[0, :, 0]) + [np.pi, 0.0]
    prior = np.diag([0, 1 / 225, 0, 1 / 225.0])[None]
    kw = dict(model=cv_model(1.0, 0.01), motion_prior=prior, sigma_r=10.0, sigma_theta=np.deg2rad(5), iterations=10)
    hit, x, _, _ = intersect_bearings(uav, th[None, :, None], np.ones((1, 2), bool), **kw)
    assert not hit[0] and np.abs(x).max() > 1e9
    # the same lines without the half-turn cross at (5 km, 5 km) and start a track
    th = th - [np.pi, 0.0]
    hit, x, _, _ = intersect_bearings(uav, th[None, :, None], np.ones((1, 2), bool), **kw)
    assert hit[0] and np.allclose(x[0, [0, 2]], 5e3)


def test_intersection_respects_min_fuse_range():
    """A crossing within min_fuse_range of a detecting UAV starts nothing (its bearing Jacobian is unusable there)."""
    target = np.array([1_000.0, 500.0])
    uavs = np.array([[[0.0, 0.0], [2_000.0, 0.0]]])
    z = _h(target, uavs[0], "bearing_only")[None]
    assert _intersect(uavs, z, np.ones((1, 2), bool))[0][0]
    assert not _intersect(uavs, z, np.ones((1, 2), bool), min_fuse_range=1_500.0)[0][0]


# -- whole episodes ----------------------------------------------------------------------------
SEEDS = 32
BURN_IN = 100  # steps: the first fixes from the cue or the intersection are km wide


def _fly(name, sensor, seeds=SEEDS, **over):
    """Feedback on ``name`` with ``sensor`` over ``seeds`` envs: per-step position NEES ``(T, B)``, start and
    final position errors ``(B,)``, and the World."""
    w = ue.World(scenarios.get(name, sensor=sensor, **over), num_envs=seeds)
    w.reset(seeds=list(range(seeds)))
    pol = make_policy("feedback", w)
    pol.reset(seed=0)
    i, j = w.motion_model.pos_idx
    out = []

    def err(w):
        e = w.x - w.truth_state()
        return e[:, [i, j]]

    def record(w):
        out.append(metrics.nees(err(w), w.P[:, [i, j]][:, :, [i, j]]))

    start = np.linalg.norm(err(w), axis=1)
    while not w.truncated.all():
        w.act(pol.act_batch(w.team(), None), on_substep=record)
    return np.array(out), start, np.linalg.norm(err(w), axis=1), w


@pytest.mark.parametrize("sensor", PASSIVE)
@pytest.mark.parametrize("name", ["paper-2uav", "paper-4uav"])
def test_passive_tracks_are_consistent_and_converge(name, sensor):
    """Over 32 seeds of feedback episodes the position NEES averages inside its 2-dof 95 % band (not
    optimistic), seldom leaves it at any one step, and the tracks end far closer than they started."""
    nees, start, final, w = _fly(name, sensor)
    lo, hi = metrics.nees_band(SEEDS, 2)
    per_step = nees[BURN_IN:].mean(axis=1)  # the seed average at each step, whose band this is
    assert lo <= per_step.mean() <= hi, per_step.mean()
    assert (per_step > hi).mean() < 0.1  # ~2.5 % for a consistent filter; the steps are correlated
    # the median: a clean bearing intersection may start a track within tens of metres
    assert np.median(final) < np.median(start) / 50, (np.median(final), np.median(start))
    assert final.max() < 50.0  # metres, against km-wide starts
    assert (w.team()["track_reinits"] == 0).all()  # neither sensor converts or restarts


def test_a_bearing_only_team_starts_from_its_intersection_where_it_crosses_clearly():
    """paper-4uav's starts see the target ~6 deg apart, above the sqrt(2 sigma_theta) = 3.4 deg the acceptance rule
    asks, and start from the intersection with a consistent spread; paper-2uav's ~3 deg (and any range-only team)
    start from the cue."""
    spread = {}
    for name, sensor in (("paper-4uav", "bearing_only"), ("paper-2uav", "bearing_only"), ("paper-4uav", "range_only")):
        sc = scenarios.get(name, sensor=sensor)
        w = ue.World(sc, num_envs=SEEDS)
        w.reset(seeds=list(range(SEEDS)))
        i, j = w.motion_model.pos_idx
        P = w.P[:, [i, j]][:, :, [i, j]]
        spread[name, sensor] = np.sqrt(np.trace(P, axis1=1, axis2=2)) / (np.sqrt(2) * sc.cue_std)
        if name == "paper-4uav" and sensor == "bearing_only":
            nees = metrics.nees((w.x - w.truth_state())[:, [i, j]], P)
            lo, hi = metrics.nees_band(SEEDS, 2)
            assert lo <= nees.mean() <= hi, nees.mean()
    assert (spread["paper-4uav", "bearing_only"] < 0.9).all()
    np.testing.assert_allclose(spread["paper-2uav", "bearing_only"], 1.0, rtol=1e-9)
    np.testing.assert_allclose(spread["paper-4uav", "range_only"], 1.0, rtol=1e-9)


@pytest.mark.parametrize("sensor", PASSIVE)
def test_the_feedback_law_forms_each_modes_two_uav_optimum(sensor):
    """With a passive filter's estimate, the two-UAV law still reaches 90 deg, the optimum of both modes
    (det J = b1 b2 sin^2 delta or a^2 sin^2 delta), before the first UAV is within 5 km of the target."""
    c, perp = -np.array([1.0, 1.0]) / np.sqrt(2) * 25_000.0, np.array([1.0, -1.0]) / np.sqrt(2)
    starts = tuple(tuple(c + s * 3_000.0 * perp) for s in (-0.5, 0.5))
    sc = ue.Scenario(
        n_uavs=2, target_xy0=(0.0, 0.0), target_speed=0.0, q_cv=0.0, uav_starts=starts, horizon=1500.0,
        uav_heading0=np.pi / 4, start_jitter_xy=1_000.0, sensor=sensor,
    )  # fmt: skip
    w = ue.World(sc, 2)
    w.reset(seeds=[0, 1])
    pol = FeedbackGuidance(sc, w.motion_model, law="paper", handover=False)
    pol.reset(0)
    while np.linalg.norm(w.uav_pos - w.target_xy[:, None], axis=-1).min() >= 5_000.0 and not w.truncated.all():
        w.act(pol.act_batch(w.team()))
    sep = bearing_separations(w.uav_pos, w.target_xy)[:, 0, 1]
    assert np.abs(sep / DEG - 90.0).max() < 2.0, sep / DEG


# -- the PettingZoo interface ------------------------------------------------------------------
@pytest.mark.parametrize("sensor", PASSIVE)
def test_pettingzoo_api_and_seeding_on_a_passive_scenario(sensor):
    """PettingZoo's parallel API and seed tests pass with a passive sensor (paper-4uav)."""
    parallel_api_test(ue.parallel_env("paper-4uav", sensor=sensor, horizon=120), num_cycles=150)
    parallel_seed_test(lambda: ue.parallel_env("paper-4uav", sensor=sensor, horizon=80), num_cycles=100)
