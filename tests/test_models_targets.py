"""Target motion models (docs/model.md §1.2) against independent oracles.

- CV: filterpy's ``Q_discrete_white_noise`` and a hand-built F.
- Singer: a numerical Van Loan discretisation of the continuous model
  ``x' = A x + G w``, ``A = [[0,1,0],[0,0,1],[0,0,-alpha]]``, ``G = [0,0,1]^T``, white noise of
  spectral density ``2 alpha sigma^2`` (filterpy's ``van_loan_discretization`` and a direct
  ``scipy.linalg.expm``), and, where Van Loan itself loses digits (it exponentiates
  ``e^{+alpha T}``), Singer's closed form evaluated in 60-digit arithmetic with mpmath.
- ``MotionModel.power`` against brute-force sums, and the Singer semigroup property.
- The scripted manoeuvre against its closed-form piecewise-parabolic trajectory.
- The CV/Singer truth noise against Q by sample covariance over many envs (fixed keys).
"""

from __future__ import annotations

import math

import mpmath
import numpy as np
import pytest
from filterpy.common import Q_discrete_white_noise, van_loan_discretization
from oracles import singer_van_loan

from uavtrack_env import scenarios
from uavtrack_env.models import rng
from uavtrack_env.models.targets import (
    TrueMotion,
    cv_axis,
    cv_model,
    psd_sqrt,
    singer_axis,
    singer_model,
    truth_in_model_order,
)
from uavtrack_env.world import World


def _rel_cov_err(Q, ref):
    """Largest ``|Q - ref|_ij / sqrt(ref_ii ref_jj)``: relative error in correlation units."""
    d = np.sqrt(np.diag(ref))
    return np.max(np.abs(Q - ref) / np.outer(d, d))


# --------------------------------------------------------------------------- CV
@pytest.mark.parametrize("dt", [0.1, 0.5, 1.0, 2.0, 10.0])
@pytest.mark.parametrize("q", [0.01, 1.0, 3.7])
def test_cv_matches_filterpy(dt, q):
    m = cv_model(dt, q)
    assert m.name == "cv" and m.order == 2 and m.dim == 4
    F_hand = np.array([[1, dt, 0, 0], [0, 1, 0, 0], [0, 0, 1, dt], [0, 0, 0, 1]], dtype=float)
    np.testing.assert_array_equal(m.F, F_hand)
    Q_ref = Q_discrete_white_noise(dim=2, dt=dt, var=q, block_size=2, order_by_dim=True)
    np.testing.assert_allclose(m.Q, Q_ref, rtol=1e-13, atol=0)
    F1, Q1 = cv_axis(dt, q)
    np.testing.assert_allclose(Q1, Q_discrete_white_noise(dim=2, dt=dt, var=q), rtol=1e-13)
    assert m.pos_idx == (0, 2) and m.vel_idx == (1, 3)


# --------------------------------------------------------------------------- Singer
def _van_loan_filterpy(alpha, sigma2, dt):
    A = np.array([[0, 1, 0], [0, 0, 1], [0, 0, -alpha]], dtype=float)
    G = np.array([[0.0], [0.0], [math.sqrt(2 * alpha * sigma2)]])  # unit white noise scaled
    return van_loan_discretization(A, G, dt)


def _van_loan_expm(alpha, sigma2, dt):
    """Van Loan (1978) by hand (the shared oracle)."""
    return singer_van_loan(alpha, sigma2, dt)


def _singer_mp(alpha, sigma2, T):
    """Singer (1970) closed form in 60-digit arithmetic (no cancellation left at float64)."""
    with mpmath.workdps(60):
        a, T, s2 = mpmath.mpf(alpha), mpmath.mpf(T), mpmath.mpf(sigma2)
        E = mpmath.exp(-a * T)
        q11 = (1 - E**2 + 2 * a * T + 2 * a**3 * T**3 / 3 - 2 * a**2 * T**2 - 4 * a * T * E) / (2 * a**5)
        q12 = (E**2 + 1 - 2 * E + 2 * a * T * E - 2 * a * T + a**2 * T**2) / (2 * a**4)
        q13 = (1 - E**2 - 2 * a * T * E) / (2 * a**3)
        q22 = (4 * E - 3 - E**2 + 2 * a * T) / (2 * a**3)
        q23 = (E**2 + 1 - 2 * E) / (2 * a**2)
        q33 = (1 - E**2) / (2 * a)
        q = [[q11, q12, q13], [q12, q22, q23], [q13, q23, q33]]
        F = [[1, T, (a * T - 1 + E) / a**2], [0, 1, (1 - E) / a], [0, 0, E]]
        return (
            np.array([[float(v) for v in row] for row in F]),
            np.array([[float(2 * a * s2 * v) for v in row] for row in q]),
        )


# Van Loan is accurate where alpha * dt is moderate (it forms e^{+alpha dt})
@pytest.mark.parametrize("alpha", [0.05, 0.3, 0.9, 2.0])
@pytest.mark.parametrize("dt", [0.1, 1.0, 2.5])
def test_singer_matches_van_loan(alpha, dt):
    sigma2 = 0.66
    F, Q = singer_axis(dt, alpha, sigma2)
    for Phi_ref, Q_ref in (_van_loan_filterpy(alpha, sigma2, dt), _van_loan_expm(alpha, sigma2, dt)):
        np.testing.assert_allclose(F, Phi_ref, rtol=1e-11, atol=1e-13)
        assert _rel_cov_err(Q, 0.5 * (Q_ref + Q_ref.T)) < 1e-9
    m = singer_model(dt, alpha, sigma2)
    assert m.name == "singer" and m.dim == 6 and m.pos_idx == (0, 3) and m.vel_idx == (1, 4)
    np.testing.assert_array_equal(m.F[:3, :3], F)
    np.testing.assert_array_equal(m.F[3:, 3:], F)
    np.testing.assert_array_equal(m.Q[:3, 3:], 0)
    np.testing.assert_array_equal(m.Q[3:, 3:], Q)


# The whole range, including alpha * dt down to 1e-7 (a slow manoeuvre, Singer's
# alpha = 1/60 at dt = 0.1) where the float64 closed form cancels catastrophically.
@pytest.mark.parametrize(
    "alpha,dt",
    [
        (0.9, 1.0),
        (1 / 60, 0.1),
        (1 / 60, 1.0),
        (0.01, 0.1),
        (1e-3, 0.1),
        (1e-6, 0.1),
        (0.5, 1.999),
        (0.5, 2.001),
        (3.0, 5.0),
        (10.0, 2.0),
        (0.2, 0.05),
    ],
)
def test_singer_matches_high_precision_closed_form(alpha, dt):
    F, Q = singer_axis(dt, alpha, 0.66)
    F_ref, Q_ref = _singer_mp(alpha, 0.66, dt)
    np.testing.assert_allclose(F, F_ref, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(Q, Q_ref, rtol=1e-12, atol=0)  # elementwise: every entry is > 0
    assert np.linalg.eigvalsh(Q).min() > -1e-12 * np.abs(Q).max()


def test_singer_rejects_bad_alpha():
    for a in (0.0, -1.0):
        with pytest.raises(ValueError):
            singer_axis(1.0, a, 0.66)


def test_singer_small_alpha_tends_to_white_jerk_limit():
    # alpha -> 0 with 2 alpha sigma2 = S fixed: the white-noise jerk model (constant acceleration)
    S, T = 0.02, 1.5
    alpha = 1e-7
    _, Q = singer_axis(T, alpha, S / (2 * alpha))
    Q_wj = S * np.array([[T**5 / 20, T**4 / 8, T**3 / 6], [T**4 / 8, T**3 / 3, T**2 / 2], [T**3 / 6, T**2 / 2, T]])
    np.testing.assert_allclose(Q, Q_wj, rtol=1e-6)


# --------------------------------------------------------------------------- power
def _brute_power(F, Q, m):
    Fm = np.linalg.matrix_power(F, m)
    Qm = sum(np.linalg.matrix_power(F, j) @ Q @ np.linalg.matrix_power(F, j).T for j in range(m))
    return Fm, Qm


@pytest.mark.parametrize("m", [1, 2, 5, 10, 37])
def test_power_matches_brute_force(m):
    for model in (cv_model(1.0, 0.01), singer_model(0.7, 0.9, 0.66)):
        pm = model.power(m)
        Fm, Qm = _brute_power(model.F, model.Q, m)
        np.testing.assert_allclose(pm.F, Fm, rtol=1e-12, atol=1e-12)
        assert _rel_cov_err(pm.Q, Qm) < 1e-12
        np.testing.assert_array_equal(pm.Q, pm.Q.T)
        assert pm.name == model.name and pm.order == model.order


@pytest.mark.parametrize("m", [2, 10])
def test_power_of_singer_is_singer_over_longer_step(m):
    # an exact discretisation composes: (F, Q)(dt) applied m times = (F, Q)(m dt)
    dt, alpha, s2 = 1.0, 0.9, 0.66
    pm = singer_model(dt, alpha, s2).power(m)
    long = singer_model(m * dt, alpha, s2)
    np.testing.assert_allclose(pm.F, long.F, rtol=1e-12, atol=1e-12)
    assert _rel_cov_err(pm.Q, long.Q) < 1e-10
    # and the CV transition composes too
    np.testing.assert_allclose(cv_model(dt, 0.01).power(m).F, cv_model(m * dt, 0.01).F, rtol=1e-14)


def test_power_zero_is_identity():
    pm = cv_model(1.0, 0.01).power(0)
    np.testing.assert_array_equal(pm.F, np.eye(4))
    np.testing.assert_array_equal(pm.Q, np.zeros((4, 4)))


# --------------------------------------------------------------------------- truth
def _maneuver_closed_form(t, p0, v0, schedule):
    """Position and velocity at time t of a point under piecewise-constant accelerations."""
    p, v, tau = np.array(p0, float), np.array(v0, float), 0.0
    edges = sorted({0.0, t, *[e for row in schedule for e in row[:2] if e < t]})
    for a_, b_ in zip(edges[:-1], edges[1:]):
        acc = np.zeros(2)
        for t0, t1, ax, ay in schedule:
            if t0 <= a_ < t1:
                acc += (ax, ay)
        h = b_ - a_
        p, v = p + v * h + 0.5 * acc * h * h, v + acc * h
        tau = b_
    assert tau == t or t == 0
    return p, v


def test_paper_maneuver_closed_form_values():
    # the numbers worked out by hand from docs/model.md §1.2 (start (80 km, 80 km), v0 = (20, 0))
    sched = scenarios.PAPER_MANEUVER
    for t, p_ref, v_ref in [
        (200.0, (84_000.0, 80_000.0), (20.0, 0.0)),
        (550.0, (95_593.75, 75_406.25), (46.25, -26.25)),
        (1000.0, (101_218.75, 78_781.25), (-21.25, 41.25)),
        (1500.0, (101_218.75 - 21.25 * 500, 78_781.25 + 41.25 * 500), (-21.25, 41.25)),
    ]:
        p, v = _maneuver_closed_form(t, (80_000.0, 80_000.0), (20.0, 0.0), sched)
        np.testing.assert_allclose(p, p_ref, rtol=0, atol=1e-9)
        np.testing.assert_allclose(v, v_ref, rtol=0, atol=1e-12)


@pytest.mark.parametrize("dt", [1.0, 0.5, 2.0])
def test_true_maneuver_follows_schedule_exactly(dt):
    sc = scenarios.get("maneuver-2uav", dt=dt)
    w = World(sc, 3)
    w.reset(seeds=[1, 2, 3])
    p0, v0 = np.array(sc.target_xy0), np.array(sc.target_velocity0)
    np.testing.assert_array_equal(v0, [20.0, 0.0])
    times = (1.0, 2.0, 200.0, 201.0, 202.0, 550.0, 551.0, 552.0, 998.0, 999.0, 1000.0, 1001.0, 1002.0, 1500.0)
    checks = {int(round(t / dt)): t for t in times if float(t / dt).is_integer()}
    zeros = np.zeros((3, 2))
    for k in range(1, sc.n_steps + 1):
        w.step(zeros, zeros)
        if k in checks:
            t = checks[k]
            p, v = _maneuver_closed_form(t, p0, v0, sc.maneuver_schedule)
            tr = w.truth
            np.testing.assert_allclose(tr[:, [0, 3]], np.tile(p, (3, 1)), rtol=0, atol=1e-6)
            np.testing.assert_allclose(tr[:, [1, 4]], np.tile(v, (3, 1)), rtol=0, atol=1e-9)
            # the acceleration component is the scheduled acceleration at time t (as at reset)
            acc = sum(np.array(r[2:]) for r in sc.maneuver_schedule if r[0] <= t < r[1])
            np.testing.assert_allclose(tr[:, [2, 5]], np.tile(acc + np.zeros(2), (3, 1)), atol=1e-15)
    assert w.t[0] == sc.n_steps


def test_true_maneuver_direct_integration_matches_world():
    tm = TrueMotion("maneuver", 1.0, schedule=scenarios.PAPER_MANEUVER)
    s = np.zeros((1, 6))
    s[0, 0], s[0, 3], s[0, 1] = 80_000.0, 80_000.0, 20.0
    keys = rng.keys_from_seeds([0])
    for k in range(1000):
        s = tm.step(s, np.array([float(k)]), keys, np.zeros(1, dtype=np.uint64))
    np.testing.assert_allclose(s[0, [0, 3]], [101_218.75, 78_781.25], atol=1e-6)
    np.testing.assert_allclose(s[0, [1, 4]], [-21.25, 41.25], atol=1e-10)


def test_true_motion_rejects_unknown_kind():
    with pytest.raises(ValueError):
        TrueMotion("ct", 1.0)


def _increments(kind, B=200_000, dt=1.0, **kw):
    tm = TrueMotion(kind, dt, **kw)
    keys = rng.keys_from_seeds([2024])
    keys = rng.derive_keys(np.repeat(keys, B), np.arange(B))  # B independent fixed streams
    s0 = np.zeros((B, 6))
    counter = np.full(B, rng.STEP_STRIDE, dtype=np.uint64)
    return tm.step(s0, np.zeros(B), keys, counter), tm


@pytest.mark.parametrize(
    "kind,kw,dt",
    [
        ("cv", dict(q=0.01), 1.0),
        ("cv", dict(q=2.0), 0.5),
        ("singer", dict(alpha=0.9, sigma2=0.66), 1.0),
    ],
)
def test_truth_noise_has_covariance_Q(kind, kw, dt):
    B = 200_000
    w, tm = _increments(kind, B, dt, **kw)  # from the zero state, one step is pure noise
    if kind == "cv":
        _, Q_axis = cv_axis(dt, kw["q"])
        idx = [[0, 1], [3, 4]]
        np.testing.assert_array_equal(w[:, [2, 5]], 0.0)
    else:
        _, Q_axis = singer_axis(dt, kw["alpha"], kw["sigma2"])
        idx = [[0, 1, 2], [3, 4, 5]]
    k = len(idx[0])
    Q_full = np.zeros((2 * k, 2 * k))
    Q_full[:k, :k] = Q_full[k:, k:] = Q_axis
    X = w[:, idx[0] + idx[1]]
    S = X.T @ X / B  # the mean is known to be zero
    # standard error of the sample second moment of a Gaussian: sqrt((Qii Qjj + Qij^2) / B)
    d = np.diag(Q_full)
    se = np.sqrt((np.outer(d, d) + Q_full**2) / B)
    assert np.all(np.abs(S - Q_full) < 6 * se), np.abs(S - Q_full) / se
    assert np.abs(X.mean(axis=0) / np.sqrt(d / B)).max() < 6
    if kind == "cv":
        # Q_cv has rank 1 per axis: the noise is exactly (dt^2/2, dt) times one scalar
        for ax in idx:
            np.testing.assert_allclose(w[:, ax[0]], 0.5 * dt * w[:, ax[1]], rtol=1e-12, atol=1e-14)


def test_truth_noise_is_white_across_steps_and_envs():
    B = 100_000
    tm = TrueMotion("cv", 1.0, q=1.0)
    keys = rng.keys_from_seeds(range(B))
    s1 = tm.step(np.zeros((B, 6)), np.zeros(B), keys, np.full(B, 4096, dtype=np.uint64))
    s2 = tm.step(np.zeros((B, 6)), np.zeros(B), keys, np.full(B, 8192, dtype=np.uint64))
    lim = 6 / math.sqrt(B)
    assert abs(np.corrcoef(s1[:, 1], s2[:, 1])[0, 1]) < lim  # consecutive steps
    assert abs(np.corrcoef(s1[:, 1], s1[:, 4])[0, 1]) < lim  # x and y axes
    assert abs(np.corrcoef(s1[:-1, 1], s1[1:, 1])[0, 1]) < lim  # adjacent envs


def test_truth_propagates_mean_with_F():
    # noise-free CV truth (q = 0) moves at constant velocity
    tm = TrueMotion("cv", 2.0, q=0.0)
    s = np.array([[1000.0, 6.0, 0.0, -500.0, -3.0, 0.0]])
    keys = rng.keys_from_seeds([0])
    for k in range(10):
        s = tm.step(s, np.array([2.0 * k]), keys, np.array([4096 * (k + 1)], dtype=np.uint64))
    np.testing.assert_allclose(s[0], [1000.0 + 120.0, 6.0, 0.0, -500.0 - 60.0, -3.0, 0.0], atol=1e-9)


def test_psd_sqrt_and_truth_projection():
    for Q in (cv_axis(1.0, 0.01)[1], singer_axis(1.0, 0.9, 0.66)[1], np.zeros((3, 3))):
        L = psd_sqrt(Q)
        np.testing.assert_allclose(L @ L.T, Q, rtol=1e-10, atol=1e-15 + 1e-12 * np.abs(Q).max())
    truth = np.arange(12.0).reshape(2, 6)
    np.testing.assert_array_equal(truth_in_model_order(truth, cv_model(1.0, 0.01)), truth[:, [0, 1, 3, 4]])
    np.testing.assert_array_equal(truth_in_model_order(truth, singer_model(1.0, 0.9, 0.66)), truth)
