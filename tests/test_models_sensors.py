"""Range/bearing sensors (docs/model.md §1.3): geometry by hand, noise statistics over many envs.

Every random check uses fixed keys (deterministic); tolerances are 6 standard errors.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import stats

from uavtrack_env.models import rng, sensors

SR, ST = 10.0, np.deg2rad(0.1)


def test_range_bearing_by_hand():
    uav = np.array([[[0.0, 0.0], [100.0, 0.0], [0.0, -50.0]]])
    tgt = np.array([[100.0, 100.0]])
    r, th = sensors.range_bearing(uav, tgt)
    np.testing.assert_allclose(r[0], [math.sqrt(2) * 100, 100.0, math.hypot(100, 150)], rtol=1e-15)
    np.testing.assert_allclose(th[0], [math.pi / 4, math.pi / 2, math.atan2(150, 100)], rtol=1e-15)


def test_position_information_is_HtRinvH():
    g = np.random.default_rng(0)
    r = g.uniform(1e2, 1e5, (4, 3))
    th = g.uniform(-np.pi, np.pi, (4, 3))
    J = sensors.position_information(r, th, SR, ST)
    H = sensors.jacobian_position(r, th)
    # the Jacobian is the hand formula (cos, sin; -sin/r, cos/r)
    np.testing.assert_allclose(H[..., 0, 0], np.cos(th))
    np.testing.assert_allclose(H[..., 1, 0], -np.sin(th) / r)
    ref = np.einsum("...ki,kl,...lj->...ij", H, np.diag([1 / SR**2, 1 / ST**2]), H)
    np.testing.assert_allclose(J, ref, rtol=1e-12)
    # zero range is clamped, not infinite
    Jz = sensors.position_information(np.zeros(1), np.zeros(1), SR, ST)
    assert np.isfinite(Jz).all()


def test_measurement_noise_statistics():
    B, N = 100_000, 3
    keys = rng.derive_keys(np.repeat(rng.keys_from_seeds([99]), B), np.arange(B))
    g = np.random.default_rng(1)
    uav = g.uniform(-1e4, 1e4, (B, N, 2))
    tgt = np.tile([[8e4, 8e4]], (B, 1))
    counter = np.full(B, 7 * rng.STEP_STRIDE, dtype=np.uint64)
    z, det = sensors.measure(keys, counter, uav, tgt, SR, ST)
    assert det.all()
    r, th = sensors.range_bearing(uav, tgt)
    e_r = (z[..., 0] - r) / SR
    e_t = (z[..., 1] - th) / ST  # no wrap needed: bearings are far from the cut
    assert np.all((z[..., 1] > -np.pi) & (z[..., 1] <= np.pi))
    lim = 6 / math.sqrt(B)
    E = np.concatenate([e_r, e_t], axis=1)  # (B, 2N): 2N unit normals, all independent
    C = np.corrcoef(E.T)
    assert np.abs(C[np.triu_indices(2 * N, 1)]).max() < lim
    assert np.abs(E.mean(axis=0)).max() < lim
    assert np.abs(E.std(axis=0) - 1).max() < 6 * math.sqrt(0.5 / B)
    assert stats.kstest(e_r.ravel(), "norm").pvalue > 1e-4
    assert stats.kstest(e_t.ravel(), "norm").pvalue > 1e-4


def test_detection_probability_and_max_range():
    B, N = 50_000, 2
    keys = rng.keys_from_seeds(range(B))
    uav = np.zeros((B, N, 2))
    uav[:, 1] = [70_000.0, 80_000.0]  # UAV 2 within 10 km
    tgt = np.tile([[80_000.0, 80_000.0]], (B, 1))
    z, det = sensors.measure(keys, np.zeros(B, dtype=np.uint64), uav, tgt, SR, ST, max_range=50_000.0, p_detect=0.7)
    assert not det[:, 0].any()  # 113 km is beyond the 50 km range
    p = det[:, 1].mean()
    assert abs(p - 0.7) < 6 * math.sqrt(0.7 * 0.3 / B)
    _, det_all = sensors.measure(keys, np.zeros(B, dtype=np.uint64), uav, tgt, SR, ST)
    assert det_all.all()


def test_planning_information_is_the_sensor_model_outside_the_clamp_and_the_old_form_inside():
    # the information RHO plans with (docs/model.md §3.3), the range clamped at min_range = 100 m
    a, c, s0 = 1.0 / 25.0**2, 1.0 / 0.02**2, 100.0**2
    for d0, d1 in [(3.0e4, -4.0e4), (-1.0e5, 2.0e3), (150.0, 20.0), (60.0, -30.0), (0.0, 0.0), (5.0, 0.0)]:
        s = d0 * d0 + d1 * d1
        se = max(s, s0)
        got = np.array(sensors.planning_information(d0, d1, s, se, a, c))
        # the old planner's form, J = b I + h d d^T with b = c / se, h = (a - b) / se
        b, h = c / se, (a - c / se) / se
        old = np.array([b + h * d0 * d0, h * d0 * d1, b + h * d1 * d1])
        np.testing.assert_allclose(got, old, rtol=1e-12, atol=1e-12 * np.abs(old).max())
        if s >= s0:  # outside the clamp: the sensor's own entries (docs/model.md §2)
            r = np.sqrt(s)
            ref = sensors.position_information(r, np.arctan2(d1, d0), 25.0, 0.02)
            np.testing.assert_allclose(got, [ref[0, 0], ref[0, 1], ref[1, 1]], rtol=1e-12)


def test_planning_information_vjp_matches_central_differences():
    a, c, s0 = 1.0 / 25.0**2, 1.0 / 0.02**2, 100.0**2
    jb = (0.7, -0.3, 1.9)
    for d0, d1 in [(3.0e4, -4.0e4), (150.0, 20.0), (60.0, -30.0)]:

        def tr(x, y):
            s = x * x + y * y
            j00, j01, j11 = sensors.planning_information(x, y, s, max(s, s0), a, c)
            return jb[0] * j00 + 2 * jb[1] * j01 + jb[2] * j11

        s = d0 * d0 + d1 * d1
        g = sensors.planning_information_vjp(d0, d1, s, max(s, s0), s0, a, c, *jb)
        e = 1e-4 * max(abs(d0), abs(d1))
        num = ((tr(d0 + e, d1) - tr(d0 - e, d1)) / (2 * e), (tr(d0, d1 + e) - tr(d0, d1 - e)) / (2 * e))
        np.testing.assert_allclose(g, num, rtol=1e-6)
