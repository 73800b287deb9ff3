"""The extended information filter (docs/model.md §1.4) against independent oracles.

Main oracle: filterpy's ``ExtendedKalmanFilter`` replaying the very scans a World
episode produced, one UAV at a time (sequential updates), with F and Q built
independently (hand-built F; filterpy's ``Q_discrete_white_noise``; a Van Loan
``expm`` for Singer) and the measurement function and Jacobian written out here.

Why the tolerance can be tight: the EIF linearises every UAV's scan at the *predicted*
state ``x-`` (docs/model.md §1.4: ``nu_i = wrap(z_i - h(x-))``, ``H_i`` at ``x-``) and sums the
information. The Kalman form that is algebraically identical to that sum is a
sequential update of the measurement model linearised at ``x-``:
``h_i(x) ~ h_i(x-) + H_i (x - x-)``. So the oracle hands filterpy exactly that linear
model (its ``Hx`` and ``HJacobian`` closures, built from the hand-written h and H at
``x-``) plus a wrapped bearing ``residual``. Then the two filters differ by rounding
only (information form + Cholesky versus Joseph-form covariance updates), and agree to
~1e-11 (checked at 1e-8) over a whole 1500-step episode. (A filterpy EKF that re-linearises after each
UAV's update is a different, if close, estimator; it is checked loosely below.)
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import ExtendedKalmanFilter
from mpmath import mp
from oracles import singer_van_loan
from scipy.linalg import hilbert, invhilbert

from uavtrack_env import scenarios
from uavtrack_env.models import filters
from uavtrack_env.models.kinematics import turn_fraction_for_heading
from uavtrack_env.models.targets import cv_model, singer_model
from uavtrack_env.world import World


# --------------------------------------------------------------------------- oracle pieces
def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def _h(pos_t, uav):
    dx, dy = pos_t[0] - uav[0], pos_t[1] - uav[1]
    return np.array([np.hypot(dx, dy), np.arctan2(dy, dx)])


def _H_pos(pos_t, uav):
    dx, dy = pos_t[0] - uav[0], pos_t[1] - uav[1]
    r2 = dx * dx + dy * dy
    r = np.sqrt(r2)
    return np.array([[dx / r, dy / r], [-dy / r2, dx / r2]])


def _oracle_F_Q(sc):
    dt = sc.dt
    if sc.filter_model == "cv":
        F1 = np.array([[1.0, dt], [0.0, 1.0]])
        F = np.kron(np.eye(2), F1)
        Q = Q_discrete_white_noise(dim=2, dt=dt, var=sc.q_cv, block_size=2, order_by_dim=True)
        return F, Q, (0, 2)
    Phi, Qa = singer_van_loan(sc.singer_alpha, sc.singer_sigma2, dt)
    Qa = 0.5 * (Qa + Qa.T)
    return np.kron(np.eye(2), Phi), np.kron(np.eye(2), Qa), (0, 3)


def _residual(z, hx):
    y = z - hx
    y[1] = _wrap(y[1])
    return y


def _record_episode(sc, seed, steps=None):
    """Run a World (B = 1) with a deterministic steering law; record what the filter saw."""
    w = World(sc, 1)
    w.reset(seeds=[seed])
    rec = {"x0": w.x[0].copy(), "P0": w.P[0].copy(), "uav": [], "z": [], "det": [], "x": [], "P": []}
    N = sc.n_uavs
    sides = np.where(np.arange(N) % 2 == 0, 1.0, -1.0)
    for k in range(steps or sc.n_steps):
        d = w.estimate_xy[:, None, :] - w.uav_pos
        los = np.arctan2(d[..., 1], d[..., 0])
        r = np.hypot(d[..., 0], d[..., 1])
        # spread while far, then orbit at ~25 km: the geometry keeps changing all episode
        beta = np.where(r > 30_000.0, np.deg2rad(35.0), np.deg2rad(88.0)) * sides
        turn = turn_fraction_for_heading(los + beta, w.uav_heading, sc.dt, sc.omega_max)
        speed = np.full((1, N), 0.3 * np.sin(0.01 * k))
        w.step(turn, speed)
        rec["uav"].append(w.uav_pos[0].copy())
        rec["z"].append(w.z[0].copy())
        rec["det"].append(w.detected[0].copy())
        rec["x"].append(w.x[0].copy())
        rec["P"].append(w.P[0].copy())
    return {k: (np.array(v) if isinstance(v, list) else v) for k, v in rec.items()}


def _replay_filterpy(sc, rec, relinearise=False):
    F, Q, (ix, iy) = _oracle_F_Q(sc)
    n = F.shape[0]
    R = np.diag([sc.sigma_r**2, sc.sigma_theta**2])
    ekf = ExtendedKalmanFilter(dim_x=n, dim_z=2)
    ekf.x = rec["x0"].reshape(n, 1).copy()
    ekf.P = rec["P0"].copy()
    ekf.F, ekf.Q, ekf.R = F, Q, R
    xs, Ps, n_used = [], [], 0
    for k in range(len(rec["z"])):
        ekf.predict()
        x_pred = ekf.x.copy()
        p_pred = x_pred[[ix, iy], 0]
        for i in range(sc.n_uavs):
            uav = rec["uav"][k, i]
            if not rec["det"][k, i] or np.hypot(*(p_pred - uav)) <= sc.min_fuse_range:
                continue
            n_used += 1

            def jac(x, uav=uav):
                H = np.zeros((2, n))
                pt = (x if relinearise else x_pred)[[ix, iy], 0]
                H[:, [ix, iy]] = _H_pos(pt, uav)
                return H

            def hx(x, uav=uav):
                if relinearise:
                    return _h(x[[ix, iy], 0], uav).reshape(2, 1)
                lin = _h(p_pred, uav) + _H_pos(p_pred, uav) @ (x[[ix, iy], 0] - p_pred)
                return lin.reshape(2, 1)

            ekf.update(rec["z"][k, i].reshape(2, 1), jac, hx, R=R, residual=_residual)
        xs.append(ekf.x[:, 0].copy())
        Ps.append(ekf.P.copy())
    return np.array(xs), np.array(Ps), n_used


def _assert_same_filter(rec, xs, Ps, tol):
    sd = np.sqrt(np.einsum("kii->ki", Ps))
    # covariances in correlation units, state differences in standard deviations
    dP = np.abs(rec["P"] - Ps) / (sd[:, :, None] * sd[:, None, :])
    dx = np.abs(rec["x"] - xs) / sd
    assert dP.max() < tol, dP.max()
    assert dx.max() < tol, dx.max()
    np.testing.assert_allclose(np.einsum("kii->ki", rec["P"]), np.einsum("kii->ki", Ps), rtol=tol)


CASES = [
    ("paper-2uav", {}),
    ("paper-3uav", {}),
    ("maneuver-2uav", {}),
    ("paper-2uav", {"p_detect": 0.6}),  # missed detections are skipped by both
]


@pytest.mark.parametrize("name,over", CASES)
def test_eif_equals_filterpy_sequential_ekf(name, over):
    sc = scenarios.get(name, **over)
    rec = _record_episode(sc, seed=7)
    assert len(rec["z"]) == 1500
    xs, Ps, n_used = _replay_filterpy(sc, rec)
    expected_used = rec["det"].sum()
    assert n_used == expected_used  # the steering law keeps every UAV outside the guard
    if over.get("p_detect", 1.0) < 1:
        assert 0.5 < expected_used / rec["det"].size < 0.7
    _assert_same_filter(rec, xs, Ps, tol=1e-8)
    # sanity of the episode itself: the estimate tracks (not a vacuous comparison)
    assert np.all(np.isfinite(rec["x"]))
    assert rec["P"][-1, 0, 0] < rec["P0"][0, 0]


def test_eif_close_to_relinearising_sequential_ekf():
    # re-linearising after each UAV's update changes the result by O(step / range)
    sc = scenarios.get("paper-2uav")
    rec = _record_episode(sc, seed=3, steps=400)
    xs, Ps, _ = _replay_filterpy(sc, rec, relinearise=True)
    sd = np.sqrt(np.einsum("kii->ki", Ps))
    assert (np.abs(rec["x"] - xs) / sd).max() < 0.05
    assert (np.abs(rec["P"] - Ps) / (sd[:, :, None] * sd[:, None, :])).max() < 0.05


def test_predict_matches_hand_formulas():
    g = np.random.default_rng(0)
    for model in (cv_model(1.0, 0.01), singer_model(0.5, 0.9, 0.66)):
        n = model.dim
        A = g.normal(size=(5, n, n))
        P = A @ A.transpose(0, 2, 1) + 0.1 * np.eye(n)
        x = g.normal(size=(5, n)) * 1e3
        xp, Pp, Yp = filters.predict(x, P, model)
        for b in range(5):
            np.testing.assert_allclose(xp[b], model.F @ x[b], rtol=1e-13, atol=1e-10)
            Pref = model.F @ P[b] @ model.F.T + model.Q
            np.testing.assert_allclose(Pp[b], Pref, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(Yp[b] @ Pref, np.eye(n), atol=1e-8)


def test_fuse_skips_unused_and_close_scans():
    model = cv_model(1.0, 0.01)
    x = np.array([[1000.0, 1.0, 2000.0, -1.0]])
    Y = np.diag([1e-4, 1e-2, 1e-4, 1e-2])[None]
    uav = np.array([[[0.0, 0.0], [1000.0, 2050.0]]])  # UAV 2 is 50 m from the estimate
    z = np.array([[[2240.0, 1.1], [55.0, 1.5]]])
    # unused everywhere: nothing changes
    x1, Y1, P1 = filters.fuse(
        x, Y, uav_xy=uav, z=z, use=np.array([[False, False]]), model=model, sigma_r=10.0, sigma_theta=1e-3
    )
    np.testing.assert_allclose(x1, x, rtol=1e-14)
    np.testing.assert_allclose(Y1, Y, rtol=1e-14)
    # the 50 m scan is skipped under a 100 m guard: same as fusing UAV 1 alone
    xa, Ya, _ = filters.fuse(
        x,
        Y,
        uav_xy=uav,
        z=z,
        use=np.array([[True, True]]),
        model=model,
        sigma_r=10.0,
        sigma_theta=1e-3,
        min_fuse_range=100.0,
    )
    xb, Yb, _ = filters.fuse(
        x, Y, uav_xy=uav[:, :1], z=z[:, :1], use=np.array([[True]]), model=model, sigma_r=10.0, sigma_theta=1e-3
    )
    np.testing.assert_allclose(xa, xb, rtol=1e-14)
    np.testing.assert_allclose(Ya, Yb, rtol=1e-14)
    # without the guard it is fused
    xc, Yc, _ = filters.fuse(
        x, Y, uav_xy=uav, z=z, use=np.array([[True, True]]), model=model, sigma_r=10.0, sigma_theta=1e-3
    )
    assert not np.allclose(Yc, Ya)


def test_fuse_wraps_bearing_innovation():
    # target due west of the UAV: bearings near +-pi; a measurement just across the cut
    model = cv_model(1.0, 0.01)
    x = np.array([[-10_000.0, 0.0, 1e-3, 0.0]])
    Y = np.diag([1e-2, 1.0, 1e-2, 1.0])[None]
    uav = np.zeros((1, 1, 2))
    th_hat = np.arctan2(1e-3, -10_000.0)  # just below pi
    z_cross = np.array([[[10_000.0, th_hat + 2e-4 - 2 * np.pi]]])  # +2e-4 rad, written across the cut
    z_plain = np.array([[[10_000.0, th_hat + 2e-4]]])
    xa, _, _ = filters.fuse(
        x, Y, uav_xy=uav, z=z_cross, use=np.ones((1, 1), bool), model=model, sigma_r=10.0, sigma_theta=1e-3
    )
    xb, _, _ = filters.fuse(
        x, Y, uav_xy=uav, z=z_plain, use=np.ones((1, 1), bool), model=model, sigma_r=10.0, sigma_theta=1e-3
    )
    np.testing.assert_allclose(xa, xb, atol=1e-9)
    assert abs(xa[0, 2] - x[0, 2]) < 10.0  # a 2e-4 rad innovation moves y by < 2 m, not 60 km


# --------------------------------------------------------------------------- initialise
@pytest.mark.parametrize("model", [cv_model(1.0, 0.01), singer_model(1.0, 0.9, 0.66)])
def test_initialise_is_information_weighted_fusion(model):
    g = np.random.default_rng(11)
    B, N, sr, st = 6, 3, 10.0, np.deg2rad(0.1)
    uav = g.uniform(-5e4, 5e4, (B, N, 2))
    z = np.stack([g.uniform(2e4, 1.2e5, (B, N)), g.uniform(-np.pi, np.pi, (B, N))], axis=-1)
    use = np.ones((B, N), bool)
    use[1, 0] = False
    use[2, :2] = False
    use[3] = False  # no scan at all: the external cue
    cue = g.uniform(-1e5, 1e5, (B, 2))
    x, Y, P = filters.initialise(
        uav,
        z,
        use,
        model=model,
        sigma_r=sr,
        sigma_theta=st,
        vel_std=15.0,
        acc_std=1.0,
        fallback_xy=cue,
        fallback_std=5000.0,
    )
    n = model.dim
    ix, iy = model.pos_idx
    vx, vy = model.vel_idx
    for b in range(B):
        Jsum, rhs = np.zeros((2, 2)), np.zeros(2)
        for i in range(N):
            if not use[b, i]:
                continue
            r, th = z[b, i]
            p_i = uav[b, i] + r * np.array([np.cos(th), np.sin(th)])
            # Jacobian of (r, theta) at the measured point, written out by hand
            H = np.array([[np.cos(th), np.sin(th)], [-np.sin(th) / r, np.cos(th) / r]])
            J_i = H.T @ np.diag([1 / sr**2, 1 / st**2]) @ H
            Jsum += J_i
            rhs += J_i @ p_i
        if not use[b].any():
            Jsum, rhs = np.eye(2) / 5000.0**2, cue[b] / 5000.0**2
        pos = np.linalg.solve(Jsum, rhs)
        np.testing.assert_allclose(x[b, [ix, iy]], pos, rtol=0, atol=1e-6)
        np.testing.assert_allclose(np.delete(x[b], [ix, iy]), 0.0)
        Yref = np.zeros((n, n))
        Yref[np.ix_([ix, iy], [ix, iy])] = Jsum
        Yref[vx, vx] = Yref[vy, vy] = 1 / 15.0**2
        if n == 6:
            Yref[2, 2] = Yref[5, 5] = 1.0
        np.testing.assert_allclose(Y[b], Yref, rtol=1e-12, atol=1e-18)
        np.testing.assert_allclose(P[b] @ Yref, np.eye(n), atol=1e-8)
    # a single UAV: the fused position is its polar-to-Cartesian point
    b = 2
    r, th = z[b, 2]
    np.testing.assert_allclose(x[b, [ix, iy]], uav[b, 2] + r * np.array([np.cos(th), np.sin(th)]), atol=1e-6)


def test_world_reset_initialises_from_first_scan():
    sc = scenarios.get("paper-3uav")
    w = World(sc, 2)
    w.reset(seeds=[1, 2])
    x, Y, P = filters.initialise(
        w.uav_pos,
        w.z,
        w.detected,
        model=w.motion_model,
        sigma_r=sc.sigma_r,
        sigma_theta=sc.sigma_theta,
        vel_std=sc.init_vel_std,
        acc_std=sc.init_acc_std,
        fallback_xy=w.target_xy,
        fallback_std=sc.cue_std,
    )
    np.testing.assert_array_equal(w.x, x)
    np.testing.assert_array_equal(w.Y, Y)
    err = np.hypot(*(w.estimate_xy - w.target_xy).T)
    assert np.all(err < 500.0)  # about 100 m cross-range at 113 km


# --------------------------------------------------------------------------- spd_inverse
def _mp_inverse(A):
    with mp.workdps(60):
        M = mp.matrix(A.tolist()) ** -1
        return np.array(M.tolist(), dtype=float)


def test_spd_inverse_on_ill_conditioned_matrices():
    g = np.random.default_rng(21)
    eps = np.finfo(float).eps
    for n, cond in [(2, 1e3), (4, 1e8), (6, 1e12), (6, 1e14)]:
        for _ in range(5):
            V, _ = np.linalg.qr(g.normal(size=(n, n)))
            w = np.geomspace(1.0, 1.0 / cond, n) * 10.0 ** g.uniform(-6, 6)
            A = (V * w) @ V.T
            A = 0.5 * (A + A.T)
            Ainv = filters.spd_inverse(A[None])[0]
            ref = _mp_inverse(A)
            kappa = np.linalg.cond(A)
            err = np.linalg.norm(Ainv - ref, 2) / np.linalg.norm(ref, 2)
            assert err < 50 * kappa * eps, (n, cond, err)
            np.testing.assert_array_equal(Ainv, Ainv.T)
            np.linalg.cholesky(Ainv)  # positive definite
    # Hilbert matrices: exact integer inverses (cond ~ 1e10 at n = 8, ~1e13 at n = 10)
    for n in (4, 6, 8, 10):
        H = hilbert(n)
        ref = invhilbert(n, exact=True).astype(float)
        Hinv = filters.spd_inverse(H[None])[0]
        err = np.linalg.norm(Hinv - ref, 2) / np.linalg.norm(ref, 2)
        assert err < 50 * np.linalg.cond(H) * eps, (n, err)
        np.linalg.cholesky(Hinv)


def test_spd_inverse_batched_scaled_and_repairs_rounding():
    g = np.random.default_rng(22)
    # the filter's own scales: position info ~1e-2, velocity ~4e-3, strong correlations
    A = g.normal(size=(50, 6, 6))
    S = A @ A.transpose(0, 2, 1) + 1e-6 * np.eye(6)
    D = np.diag([1e3, 1.0, 1e-2, 1e3, 1.0, 1e-2])
    S = D @ S @ D
    Sinv = filters.spd_inverse(S)
    for b in range(0, 50, 7):
        ref = _mp_inverse(S[b])
        kappa = np.linalg.cond(S[b])
        assert np.linalg.norm(Sinv[b] - ref, 2) / np.linalg.norm(ref, 2) < 50 * kappa * np.finfo(float).eps
    # leading batch dims
    np.testing.assert_allclose(filters.spd_inverse(S.reshape(5, 10, 6, 6)).reshape(50, 6, 6), Sinv, rtol=1e-12)
    # a PSD matrix that rounding pushed just below zero: repaired to a finite SPD inverse
    V, _ = np.linalg.qr(g.normal(size=(3, 3)))
    bad = (V * [-1e-15, 1.0, 2.0]) @ V.T
    bad = 0.5 * (bad + bad.T)
    assert np.linalg.eigvalsh(bad).min() < 0
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.cholesky(bad)
    out = filters.spd_inverse(np.stack([bad, np.eye(3)]))
    assert np.isfinite(out).all()
    np.linalg.cholesky(out)
    np.testing.assert_allclose(out[1], np.eye(3), atol=1e-15)


# --------------------------------------------------------------------------- long run
def _long_run(name, min_fuse_range, B, episodes, steps):
    sc = scenarios.get(
        name,
        uav_starts=((66_000.0, 66_000.0), (-2000.0, 2000.0)),
        start_jitter_xy=500.0,
        min_fuse_range=min_fuse_range,
        horizon=float(steps),
    )
    w = World(sc, B)
    w.reset(seeds=list(range(B)))
    g = np.random.default_rng(1)
    total, min_r, fused_close, n_bad = 0, np.inf, 0, 0
    for e in range(episodes):
        if e:
            w.reset()  # new episodes continue each env's stream
        for _ in range(steps):
            d = w.target_xy - w.uav_pos[:, 0]
            turn = np.empty((B, 2))
            # UAV 1 flies straight at the target, passes over it, turns back, repeatedly
            turn[:, 0] = turn_fraction_for_heading(
                np.arctan2(d[:, 1], d[:, 0]), w.uav_heading[:, 0], sc.dt, sc.omega_max
            )
            turn[:, 1] = g.uniform(-1, 1, B)
            r = w.step(turn, np.zeros((B, 2)))
            total += B
            rr = np.hypot(*(w.target_xy - w.uav_pos[:, 0]).T)
            min_r = min(min_r, rr.min())
            fused_close += int((rr < 100.0).sum())
            if not (
                np.isfinite(w.x).all() and np.isfinite(w.P).all() and np.isfinite(w.Y).all() and np.isfinite(r).all()
            ):
                n_bad += 1
            assert np.array_equal(w.Y, np.swapaxes(w.Y, 1, 2))
            assert np.array_equal(w.P, np.swapaxes(w.P, 1, 2))
            np.linalg.cholesky(w.Y)  # raises LinAlgError if any Y is not positive definite
            np.linalg.cholesky(w.P)
        assert w.truncated.all()
    err = np.hypot(*(w.estimate_xy - w.target_xy).T)
    return total, min_r, fused_close, n_bad, err


@pytest.mark.parametrize("name,guard", [("paper-2uav", 100.0), ("paper-2uav", 0.0), ("maneuver-2uav", 100.0)])
def test_long_run_with_overflight_stays_spd_and_finite(name, guard):
    t0 = time.perf_counter()
    total, min_r, close, n_bad, err = _long_run(name, guard, B=100, episodes=2, steps=600)
    assert total >= 100_000
    assert n_bad == 0
    assert min_r < 20.0 and close > 100  # the overflight really happened, many times
    assert np.median(err) < 50.0  # and the filter still tracks afterwards
    assert time.perf_counter() - t0 < 30.0


# --------------------------------------------------------------------------- track management
# (docs/model.md §6) each step against an independent textbook form

SR, ST = 10.0, np.deg2rad(0.1)


def _wide_problem(model, seed=0, spread=3000.0, n_uavs=2):
    """A prior ``spread`` wide (and that far off) at ~20 km from the UAVs, with their exact-ish scans."""
    g = np.random.default_rng(seed)
    n = model.dim
    i, j = model.pos_idx
    truth = np.zeros(n)
    truth[i], truth[j] = 20_000.0, 5_000.0
    A = g.normal(size=(n, n))
    P = A @ A.T + np.eye(n)
    P[[i, j], [i, j]] += spread**2
    x = truth + np.linalg.cholesky(P) @ g.normal(size=n)
    uav = np.stack([g.uniform(-3000, 3000, n_uavs), g.uniform(-3000, 3000, n_uavs)], axis=1)
    d = truth[[i, j]] - uav
    z = np.stack(
        [
            np.hypot(d[:, 0], d[:, 1]) + SR * g.normal(size=n_uavs),
            np.arctan2(d[:, 1], d[:, 0]) + ST * g.normal(size=n_uavs),
        ],
        axis=1,
    )
    return x, P, uav, z


def _info_update(model, x, P, uav, z, x_lin=None, converted=False):
    n = model.dim
    Y = np.linalg.inv(P)
    post = filters.Estimate(np.empty(n), np.empty((n, n)), np.empty((n, n)))
    nis, used, dof = filters.info_update_one(
        filters.dims(n),
        filters.Estimate(x, P, Y),
        x if x_lin is None else x_lin,
        filters.Scans(uav, z, np.ones(len(uav), bool)),
        filters.scan_model(model, SR, ST, 0.0),
        converted,
        post,
        filters.filter_scratch(n, len(uav)),
    )
    assert dof == 2 * used  # (range, bearing) scans: two components each
    return post.x, post.Y, post.P, nis, used


@pytest.mark.parametrize("model", [cv_model(1.0, 0.01), singer_model(1.0, 0.9, 0.66)])
def test_converted_update_is_the_kalman_update_of_the_converted_points(model):
    x, P, uav, z = _wide_problem(model)
    xo, Yo, Po, nis, used = _info_update(model, x, P, uav, z, converted=True)
    # oracle: each scan as the Cartesian point p = uav + r (cos b, sin b) with covariance G R G^T
    # (G the polar-to-Cartesian Jacobian at the measurement), fused by the covariance-form Kalman update
    i, j = model.pos_idx
    H = np.zeros((2 * len(uav), model.dim))
    pts, Rs = [], []
    for k, ((ux, uy), (r, b)) in enumerate(zip(uav, z)):
        H[2 * k, i] = H[2 * k + 1, j] = 1.0
        pts += [ux + r * np.cos(b), uy + r * np.sin(b)]
        G = np.array([[np.cos(b), -r * np.sin(b)], [np.sin(b), r * np.cos(b)]])
        Rs.append(G @ np.diag([SR**2, ST**2]) @ G.T)
    R = np.zeros((2 * len(uav),) * 2)
    for k, Rk in enumerate(Rs):
        R[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] = Rk
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    nu = np.array(pts) - H @ x
    np.testing.assert_allclose(xo, x + K @ nu, rtol=0, atol=1e-6)
    IKH = np.eye(model.dim) - K @ H
    np.testing.assert_allclose(Po, IKH @ P @ IKH.T + K @ R @ K.T, rtol=1e-6, atol=1e-9)  # Joseph form
    assert used == len(uav)
    np.testing.assert_allclose(nis, nu @ np.linalg.solve(S, nu), rtol=1e-7)


@pytest.mark.parametrize("model", [cv_model(1.0, 0.01), singer_model(1.0, 0.9, 0.66)])
def test_linearised_update_nis_is_the_stacked_innovation_test(model):
    x, P, uav, z = _wide_problem(model, seed=3, spread=200.0, n_uavs=3)
    xo, Yo, Po, nis, used = _info_update(model, x, P, uav, z)
    i, j = model.pos_idx
    H = np.zeros((2 * len(uav), model.dim))
    nu = []
    for k, (u, (r, b)) in enumerate(zip(uav, z)):
        H[2 * k : 2 * k + 2, [i, j]] = _H_pos(x[[i, j]], u)
        h = _h(x[[i, j]], u)
        nu += [r - h[0], _wrap(b - h[1])]
    nu = np.array(nu)
    S = H @ P @ H.T + np.kron(np.eye(len(uav)), np.diag([SR**2, ST**2]))
    np.testing.assert_allclose(nis, nu @ np.linalg.solve(S, nu), rtol=1e-6)
    np.testing.assert_allclose(xo, x + P @ H.T @ np.linalg.solve(S, nu), atol=1e-6)


def test_iterated_update_converges_to_the_map_estimate():
    from scipy.optimize import least_squares

    model = cv_model(1.0, 0.01)
    x, P, uav, z = _wide_problem(model, seed=5, spread=3000.0)
    i, j = model.pos_idx
    Linv = np.linalg.cholesky(np.linalg.inv(P)).T  # ||Linv (s - x)||^2 = (s - x)^T P^-1 (s - x)

    def residual(s):
        res = [Linv @ (s - x)]
        for u, (r, b) in zip(uav, z):
            h = _h(s[[i, j]], u)
            res.append([(r - h[0]) / SR, _wrap(b - h[1]) / ST])
        return np.concatenate(res)

    map_est = least_squares(residual, x, xtol=1e-14, ftol=1e-14, gtol=1e-14).x
    x_lin = x.copy()
    for _ in range(20):  # Gauss-Newton passes of the iterated update, as the kernel runs them
        xo, Yo, Po, nis, used = _info_update(model, x, P, uav, z, x_lin=x_lin)
        x_lin = xo
    np.testing.assert_allclose(xo, map_est, atol=1e-5)
    ekf = _info_update(model, x, P, uav, z)[0]
    # the prior is wide enough here that the single update is measurably off the MAP point
    assert np.hypot(*(ekf - map_est)[[i, j]]) > 10 * np.hypot(*(xo - map_est)[[i, j]]) + 1.0


def test_gate_distance_is_the_polar_innovation_test():
    g = np.random.default_rng(2)
    model = cv_model(1.0, 0.01)
    i, j = model.pos_idx
    for _ in range(20):
        A = g.normal(size=(4, 4)) * g.uniform(1, 500)
        P = A @ A.T + np.eye(4)
        x = g.normal(size=4) * 1e4
        u = g.normal(size=2) * 1e4
        r0, th0 = _h(x[[i, j]], u)
        nu = np.array([g.normal() * 30, g.normal() * 1e-3])
        H = _H_pos(x[[i, j]], u)
        S = H @ P[np.ix_([i, j], [i, j])] @ H.T + np.diag([SR**2, ST**2])
        c, s = np.cos(th0), np.sin(th0)
        d0, d1 = nu[0] * c - r0 * nu[1] * s, nu[0] * s + r0 * nu[1] * c  # H^-1 nu
        d2 = filters.gate_distance(P, filters.scan_model(model, SR, ST, 0.0), d0, d1, r0, c, s)
        np.testing.assert_allclose(d2, nu @ np.linalg.solve(S, nu), rtol=1e-8)


def test_chi2_upper_and_prior_spread():
    from statistics import NormalDist

    from scipy import stats

    for level in (0.99, 0.999):
        zq = NormalDist().inv_cdf(level)
        for dof in (2, 4, 8, 40, 160):
            tol = 0.03 if dof < 20 else 0.005
            assert abs(filters.chi2_upper(float(dof), zq) / stats.chi2.ppf(level, dof) - 1) < tol
    g = np.random.default_rng(0)
    for _ in range(10):
        A = g.normal(size=(6, 6))
        P = A @ A.T
        assert np.isclose(filters.prior_spread(P, 0, 3), np.linalg.eigvalsh(P[np.ix_([0, 3], [0, 3])])[-1])
    assert filters.track_params(
        init_index=10,
        iterate_index=1,
        iterations=5,
        gate=0.999,
        gate_coast=10,
        reinit_gated=3,
        nis_level=0.999,
        vel_std=15,
        acc_std=1,
    ).gate_d2 == pytest.approx(stats.chi2.ppf(0.999, 2))


def _tpar(sc=None):
    sc = scenarios.get("paper-2uav") if sc is None else sc
    return sc.track_params()


def _track_update(model, x, P, uav, z, status=None, use=None):
    B = 1
    status = filters.track_status(B) if status is None else status
    nis_buf = np.zeros((B, 20, 2))
    use = np.ones((B, len(uav)), bool) if use is None else use
    Y = np.linalg.inv(P)[None]
    out = filters.track_update(
        x[None], P[None], Y, uav_xy=uav[None], z=z[None], use=use, model=model, sigma_r=SR, sigma_theta=ST,
        params=_tpar(), status=status, nis_buf=nis_buf,
    )  # fmt: skip
    return out, status, nis_buf


def _plain_fuse(model, x, P, uav, z, use):
    # the paper's update of one env's prior (x, P) on its scans, as a batch of one
    Y = np.linalg.inv(P)[None]
    return filters.fuse(x[None], Y, uav_xy=uav[None], z=z[None], use=use, model=model, sigma_r=SR, sigma_theta=ST)


def test_track_update_is_the_plain_fuse_for_a_narrow_prior():
    model = cv_model(1.0, 0.01)
    x, P, uav, z = _wide_problem(model, seed=1, spread=50.0)
    (xo, Yo, Po), status, _ = _track_update(model, x, P, uav, z)
    xf, Yf, Pf = _plain_fuse(model, x, P, uav, z, np.ones((1, 2), bool))
    assert np.array_equal(xo, xf) and np.array_equal(Yo, Yf) and np.array_equal(Po, Pf)
    assert status["guarded"][0] == 0 and status["since"][0] == 0


def test_track_update_modes_by_nonlinearity_index():
    model = cv_model(1.0, 0.01)
    # ~3 km wide at ~20 km: eta ~ 45 > 10, the converted update
    x, P, uav, z = _wide_problem(model, seed=0, spread=3000.0)
    (xo, _, Po), status, _ = _track_update(model, x, P, uav, z)
    np.testing.assert_array_equal(xo[0], _info_update(model, x, P, uav, z, converted=True)[0])
    assert status["reinit"][0] == 1 and status["iterated"][0] == 0
    # ~700 m wide: 1 < eta < 10, the iterated update
    x, P, uav, z = _wide_problem(model, seed=0, spread=700.0)
    lam = np.linalg.eigvalsh(P[np.ix_([0, 2], [0, 2])])[-1]
    assert 1 < lam / (z[:, 0].min() * SR) < 10
    (xo, _, _), status, _ = _track_update(model, x, P, uav, z)
    assert status["iterated"][0] == 1 and status["reinit"][0] == 0
    assert not np.array_equal(xo[0], _info_update(model, x, P, uav, z)[0])


def test_gated_scans_are_not_fused_and_repeated_gating_restarts_like_a_reset():
    model = cv_model(1.0, 0.01)
    x, P, uav, z = _wide_problem(model, seed=4, spread=1000.0)
    x = x.copy()
    x[0] += 15_000.0  # 15 sigma off: every scan is gated
    status = filters.track_status(1)
    (xo, Yo, Po), status, nis_buf = _track_update(model, x, P, uav, z, status=status)
    assert status["gated"][0] == 2 and status["gated_run"][0] == 1
    xp, _, _ = _plain_fuse(model, x, P, uav, z, np.zeros((1, 2), bool))
    np.testing.assert_array_equal(xo, xp)  # nothing fused: the prediction
    assert status["inconsistent"][0] == 20 and status["since"][0] == 1  # flagged: 20 passes to clear
    status["gated_run"][0] = 2  # the third gated step in a row restarts the track
    (xo, Yo, Po), status, _ = _track_update(model, x, P, uav, z, status=status)
    xi, Yi, Pi = filters.initialise(
        uav[None],
        z[None],
        np.ones((1, 2), bool),
        model=model,
        sigma_r=SR,
        sigma_theta=ST,
        vel_std=15.0,
        acc_std=1.0,
        fallback_xy=np.zeros((1, 2)),
        fallback_std=1.0,
    )
    np.testing.assert_allclose(xo, xi, atol=1e-6)
    np.testing.assert_allclose(Yo, Yi, rtol=1e-9)
    assert status["reinit"][0] == 1 and status["age"][0] == 0
    assert status["inconsistent"][0] == 0


def test_track_update_refuses_options_or_status_of_another_kind():
    """The track options are a TrackParams and the status TRACK_STATUS records: the old float
    array of options and (B, 9) int64 columns are refused, not read by position."""
    model = cv_model(1.0, 0.01)
    x, P, uav, z = _wide_problem(model, seed=1, spread=50.0)
    kw = dict(uav_xy=uav[None], z=z[None], use=np.ones((1, 2), bool), model=model, sigma_r=SR, sigma_theta=ST)
    prior = (x[None], P[None], np.linalg.inv(P)[None])
    nis_buf = np.zeros((1, 20, 2))
    with pytest.raises(TypeError, match="TrackParams"):
        filters.track_update(*prior, **kw, params=np.array(_tpar()), status=filters.track_status(1), nis_buf=nis_buf)
    with pytest.raises(ValueError, match="TRACK_STATUS records"):
        filters.track_update(*prior, **kw, params=_tpar(), status=np.zeros((1, 9), np.int64), nis_buf=nis_buf)
    with pytest.raises(TypeError, match="TRACK_STATUS"):
        filters.status_columns(np.zeros((1, 9), np.int64))
    status = filters.track_status(3)
    status["reinit"] = [1, 2, 3]
    cols = filters.status_columns(status)  # a view, one column a field in declaration order
    assert cols.shape == (3, len(filters.TRACK_STATUS.names)) and np.shares_memory(cols, status)
    np.testing.assert_array_equal(cols[:, filters.TRACK_STATUS.names.index("reinit")], [1, 2, 3])


def test_the_flag_clears_only_after_a_full_window_of_passing_tests():
    """A window of W = 4 holds one failing NIS; the steps after it are consistent. The flag stays up
    until the test has passed 4 times in a row after the failing entry left the window, not only
    until the window's sum first drops below its quantile (which the 4th step's would)."""
    model = cv_model(1.0, 0.01)
    x, P, uav, z = _wide_problem(model, seed=1, spread=50.0)  # narrow: the plain update, NIS ~ chi2(4)
    status = filters.track_status(1)
    nis_buf = np.zeros((1, 4, 2))
    nis_buf[0, 3] = (1e6, 2.0)  # an old failing entry, overwritten by the 4th step
    flags, sums = [], []
    for _ in range(8):
        filters.track_update(
            x[None], P[None], np.linalg.inv(P)[None], uav_xy=uav[None], z=z[None], use=np.ones((1, 2), bool),
            model=model, sigma_r=SR, sigma_theta=ST, params=_tpar(), status=status, nis_buf=nis_buf,
        )  # fmt: skip
        flags.append(int(status["inconsistent"][0]))
        sums.append(nis_buf[0, :, 0].sum())
    assert sums[3] < 50 < sums[2]  # the failing entry left the window at the 4th step
    assert flags == [4, 4, 4, 3, 2, 1, 0, 0]


# --------------------------------------------------------------------------- large bearing noise
def _circle_intersection(c0, r0, c1, r1, near):
    """The intersection of two circles nearer to ``near`` (closed form): the exact range-only fix."""
    d = np.hypot(*(c1 - c0))
    a = (r0**2 - r1**2 + d**2) / (2 * d)
    h = np.sqrt(r0**2 - a**2)
    u = (c1 - c0) / d
    m = c0 + a * u
    cands = [m + h * np.array([-u[1], u[0]]), m - h * np.array([-u[1], u[0]])]
    return min(cands, key=lambda p: np.hypot(*(p - near)))


def test_curvature_index_is_the_arc_departure_from_its_tangent_in_range_sigmas():
    r, sr, st = 100_000.0, 10.0, np.deg2rad(5.0)
    # a point one cross-range sigma along the tangent lies this far outside the range circle
    c = r * st
    departure = np.hypot(r, c) - r
    kappa = filters.curvature_index(r, 1 / sr**2, 1 / st**2)
    assert kappa == pytest.approx(r * st**2 / sr)
    assert departure / sr == pytest.approx(kappa / 2, rel=st**2)  # to second order in sigma_theta


@pytest.mark.parametrize("deg", [5.0, 10.0, 30.0])
def test_first_estimate_with_large_bearing_noise_is_the_range_arcs_intersection(deg):
    # two UAVs 3 degrees apart seen from a target 112 km out; exact ranges, bearings off by ~1 sigma
    model = cv_model(1.0, 0.01)
    st = np.deg2rad(deg)
    target = np.array([0.0, 0.0])
    uav = np.array([[112_000.0, 0.0], [112_000.0 * np.cos(0.052), 112_000.0 * np.sin(0.052)]])
    d = target - uav
    z = np.stack([np.hypot(d[:, 0], d[:, 1]), np.arctan2(d[:, 1], d[:, 0]) + np.array([1.0, -0.8]) * st], axis=1)
    args = (uav[None], z[None], np.ones((1, 2), bool))
    kw = dict(model=model, sigma_r=SR, sigma_theta=st, vel_std=15.0, acc_std=1.0)
    kw.update(fallback_xy=np.zeros((1, 2)), fallback_std=1.0)
    x_old, _, P_old = filters.initialise(*args, **kw)  # the closed form: tangents at the measured points
    x, Y, P = filters.initialise(*args, **kw, iterate_index=1.0)
    exact = _circle_intersection(uav[0], z[0, 0], uav[1], z[1, 0], near=x[0, [0, 2]])
    err_old = np.hypot(*(x_old[0, [0, 2]] - target))
    claimed_old = np.sqrt(np.linalg.eigvalsh(P_old[0][np.ix_([0, 2], [0, 2])])[-1])
    assert err_old > 10 * claimed_old  # what the issue saw: km off with a claimed spread of ~100 m
    # refined: the range arcs' crossing to well under the ranges' own sigma (the bearings barely pull)
    np.testing.assert_allclose(x[0, [0, 2]], exact, atol=0.5 * SR * (1 + deg / 10))
    np.testing.assert_allclose(P[0], np.linalg.inv(Y[0]), rtol=1e-9, atol=1e-9)
    err = np.hypot(*(x[0, [0, 2]] - target))
    assert err < 3 * np.sqrt(np.linalg.eigvalsh(P[0][np.ix_([0, 2], [0, 2])])[-1])


def test_first_estimate_unchanged_for_the_paper_sensor():
    sc = scenarios.get("paper-3uav")
    w = World(sc, num_envs=4)
    w.reset(seeds=[0, 1, 2, 3])
    args = (w.uav_pos, w.z, w.detected)
    kw = dict(model=w.motion_model, sigma_r=sc.sigma_r, sigma_theta=sc.sigma_theta, vel_std=sc.init_vel_std)
    kw.update(acc_std=sc.init_acc_std, fallback_xy=np.zeros((4, 2)), fallback_std=sc.cue_std)
    plain = filters.initialise(*args, **kw)
    guarded = filters.initialise(*args, **kw, iterate_index=sc.track_iterate_index)
    for a, b in zip(plain, guarded):
        np.testing.assert_array_equal(a, b)
