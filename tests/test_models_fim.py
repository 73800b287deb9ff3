"""Fisher information and the optimal geometry (docs/model.md §2) against independent oracles.

The oracle FIM is built in this file from the range/bearing Jacobian written out by
hand (``dr/dp = (dx, dy)/r``, ``dtheta/dp = (-dy, dx)/r^2``) and ``R = diag(sr^2, st^2)``;
determinants come from ``numpy.linalg.det``; separations from dot products (``arccos``).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from uavtrack_env.models import fim, sensors

SR, ST = 10.0, np.deg2rad(0.1)


def _hand_fim(uav_xy, target_xy, sr=SR, st=ST):
    """``sum_i H_i^T R^-1 H_i`` for one geometry: uav_xy (N, 2), target (2,)."""
    Rinv = np.diag([1 / sr**2, 1 / st**2])
    J = np.zeros((2, 2))
    for p in uav_xy:
        dx, dy = target_xy[0] - p[0], target_xy[1] - p[1]
        r2 = dx * dx + dy * dy
        r = np.sqrt(r2)
        H = np.array([[dx / r, dy / r], [-dy / r2, dx / r2]])
        J += H.T @ Rinv @ H
    return J


def _numeric_jacobian(uav_xy, target_xy, h=1e-3):
    """Central differences of (r, theta) w.r.t. the target position, (N, 2, 2)."""

    def meas(t):
        d = t - uav_xy
        return np.stack([np.hypot(d[:, 0], d[:, 1]), np.arctan2(d[:, 1], d[:, 0])], axis=-1)

    cols = []
    for k in range(2):
        e = np.zeros(2)
        e[k] = h
        cols.append((meas(target_xy + e) - meas(target_xy - e)) / (2 * h))
    return np.stack(cols, axis=-1)


def _random_geometry(g, n, rmin=500.0, rmax=150_000.0):
    target = g.uniform(-1e5, 1e5, 2)
    r = np.exp(g.uniform(np.log(rmin), np.log(rmax), n))
    phi = g.uniform(-np.pi, np.pi, n)
    return target + r[:, None] * np.stack([np.cos(phi), np.sin(phi)], axis=-1), target


def _ring(target, r, phi):
    return np.asarray(target) + np.asarray(r)[..., None] * np.stack([np.cos(phi), np.sin(phi)], axis=-1)


# --------------------------------------------------------------------------- FIM
def test_hand_jacobian_matches_finite_differences():
    g = np.random.default_rng(0)
    uav, tgt = _random_geometry(g, 5)
    H = sensors.jacobian_position(*sensors.range_bearing(uav[None], tgt[None]))[0]
    Hn = _numeric_jacobian(uav, tgt)
    np.testing.assert_allclose(H, Hn, rtol=1e-6, atol=1e-12)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 6])
def test_position_fim_matches_hand_built(n):
    g = np.random.default_rng(100 + n)
    for _ in range(50):
        uav, tgt = _random_geometry(g, n)
        np.testing.assert_allclose(fim.position_fim(uav, tgt), _hand_fim(uav, tgt), rtol=1e-10)
    # other noise levels, and the batched call
    uavs, tgts = zip(*[_random_geometry(g, n) for _ in range(20)])
    uavs, tgts = np.array(uavs), np.array(tgts)
    J = fim.position_fim(uavs, tgts, sigma_r=3.0, sigma_theta=0.01)
    assert J.shape == (20, 2, 2)
    for k in range(20):
        np.testing.assert_allclose(J[k], _hand_fim(uavs[k], tgts[k], 3.0, 0.01), rtol=1e-10)
    # leading batch shapes (2, 10, N, 2)
    J4 = fim.position_fim(uavs.reshape(2, 10, n, 2), tgts.reshape(2, 10, 2), 3.0, 0.01)
    np.testing.assert_array_equal(J4.reshape(20, 2, 2), J)


@pytest.mark.parametrize("n", [2, 3, 4, 5, 6])
def test_det_closed_form_matches_numerical_det(n):
    g = np.random.default_rng(200 + n)
    B = 400
    uavs, tgts = zip(*[_random_geometry(g, n, rmin=200.0) for _ in range(B)])
    uavs, tgts = np.array(uavs), np.array(tgts)
    closed = fim.det_fim_closed_form(uavs, tgts)
    ref = np.array([np.linalg.det(_hand_fim(uavs[k], tgts[k])) for k in range(B)])
    np.testing.assert_allclose(closed, ref, rtol=1e-8)
    # and at other noise levels (R-hat < 1 and > 1 mixed)
    closed = fim.det_fim_closed_form(uavs, tgts, sigma_r=50.0, sigma_theta=0.02)
    ref = np.array([np.linalg.det(_hand_fim(uavs[k], tgts[k], 50.0, 0.02)) for k in range(B)])
    np.testing.assert_allclose(closed, ref, rtol=1e-8)


def test_bearing_separations_match_dot_products():
    g = np.random.default_rng(3)
    uav, tgt = _random_geometry(g, 6)
    d = uav - tgt
    u = d / np.linalg.norm(d, axis=1, keepdims=True)
    ref = np.arccos(np.clip(u @ u.T, -1, 1))
    D = fim.bearing_separations(uav, tgt)
    np.testing.assert_allclose(D, ref, atol=1e-7)
    assert np.all((D >= 0) & (D <= np.pi))
    np.testing.assert_allclose(fim.bearings_from_target(uav, tgt), np.arctan2(d[:, 1], d[:, 0]), atol=1e-15)


def test_bearing_from_target_scalar_is_the_array_formula():
    # the compiled scalar form against math.atan2 on the UAV-minus-target offset
    g = np.random.default_rng(7)
    for n in (1, 4):
        uav, tgt = _random_geometry(g, n)
        phi = fim.bearings_from_target(uav, tgt)
        for i in range(n):
            ref = math.atan2(uav[i, 1] - tgt[1], uav[i, 0] - tgt[0])
            got = fim.bearing_from_target_scalar(uav[i, 0], uav[i, 1], tgt[0], tgt[1])
            assert got == pytest.approx(ref, abs=1e-15) and phi[i] == pytest.approx(ref, abs=1e-15)
    # on the cut: a UAV straight along -x from the target is at +pi
    assert fim.bearing_from_target_scalar(-5.0, 0.0, 0.0, 0.0) == math.pi
    assert fim.bearings_from_target(np.array([[-5.0, 0.0]]), np.zeros(2))[0] == math.pi
    assert fim.bearing_from_target_scalar(0.0, 3.0, 0.0, 1.0) == math.pi / 2


def test_geometry_residual_identity():
    # sum_{i<j} sin^2(phi_i - phi_j) = (N^2 - (N res)^2) / 4, by brute force
    g = np.random.default_rng(4)
    for n in range(1, 8):
        for _ in range(20):
            phi = g.uniform(-np.pi, np.pi, n)
            s = sum(np.sin(phi[i] - phi[j]) ** 2 for i, j in itertools.combinations(range(n), 2))
            res = fim.geometry_residual(phi)
            assert 0 <= res <= 1 + 1e-15
            assert s == pytest.approx((n * n - (n * res) ** 2) / 4, abs=1e-12)
    assert fim.geometry_residual(np.zeros(4)) == pytest.approx(1.0)


# --------------------------------------------------------------------------- optimal geometry
@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 6, 7])
def test_fan_maximises_det_at_equal_large_range(n):
    r, tgt = 100_000.0, np.array([80_000.0, 80_000.0])
    g = np.random.default_rng(300 + n)
    center = g.uniform(-np.pi, np.pi)
    phi = fim.optimal_bearings(n, "fan", center)
    assert phi.shape == (n,) and np.all((phi > -np.pi) & (phi <= np.pi))
    fan_det = np.linalg.det(_hand_fim(_ring(tgt, np.full(n, r), phi), tgt))
    # the theoretical optimum at equal ranges: det J = N a (N b) + (a - b)^2 max sum sin^2,
    # with max sum_{i<j} sin^2 = N^2 / 4 for N >= 2 (and no pairs for N = 1)
    a, b = 1 / SR**2, 1 / (ST * r) ** 2
    best = n * n * a * b + (a - b) ** 2 * (n * n / 4 if n >= 2 else 0.0)
    assert fan_det == pytest.approx(best, rel=1e-9)
    if n >= 2:
        assert fim.geometry_residual(phi) < 1e-12
        rand = g.uniform(-np.pi, np.pi, (3000, n))
        dets = np.linalg.det(np.array([_hand_fim(_ring(tgt, np.full(n, r), p), tgt) for p in rand[:300]]))
        assert np.all(dets <= fan_det * (1 + 1e-12))
        # many more through the (separately verified) closed form
        uavs = _ring(tgt, np.full((3000, n), r), rand)
        closed = fim.det_fim_closed_form(uavs, np.broadcast_to(tgt, (3000, 2)))
        assert closed.max() <= fan_det * (1 + 1e-12)
        assert closed.max() < fan_det * (1 - 1e-6) or n <= 2  # random ones are strictly worse
        assert np.all(fim.geometry_residual(rand) > 1e-6)


def test_fan_separations_match_paper_layouts():
    tgt = np.zeros(2)
    D2 = fim.bearing_separations(_ring(tgt, np.full(2, 1e5), fim.optimal_bearings(2)), tgt)
    assert D2[0, 1] == pytest.approx(np.pi / 2, abs=1e-12)
    D3 = fim.bearing_separations(_ring(tgt, np.full(3, 1e5), fim.optimal_bearings(3, center=1.0)), tgt)
    assert D3[0, 1] == pytest.approx(np.pi / 3, abs=1e-12)
    assert D3[0, 2] == pytest.approx(2 * np.pi / 3, abs=1e-12)
    assert D3[1, 2] == pytest.approx(np.pi / 3, abs=1e-12)
    # the fan is centred on `center`
    for n in (2, 3, 5):
        phi = fim.optimal_bearings(n, center=0.7)
        assert np.angle(np.exp(1j * phi).sum()) == pytest.approx(0.7, abs=1e-12)


def test_paired_layout_for_four_uavs():
    tgt = np.array([5.0, -3.0])
    phi = fim.optimal_bearings(4, "paired", center=0.3)
    D = fim.bearing_separations(_ring(tgt, np.full(4, 1e5), phi), tgt)
    # paper numbering 1..4 -> 0..3: delta_13 = delta_24 = 0, pairs 90 deg apart
    assert D[0, 2] == pytest.approx(0.0, abs=1e-12)
    assert D[1, 3] == pytest.approx(0.0, abs=1e-12)
    for i, j in ((0, 1), (0, 3), (2, 1), (2, 3)):
        assert D[i, j] == pytest.approx(np.pi / 2, abs=1e-12)
    assert fim.geometry_residual(phi) < 1e-12
    # as good as the fan (both optimal), per the hand-built FIM
    fan = fim.optimal_bearings(4, "fan", 0.3)
    d_pair = np.linalg.det(_hand_fim(_ring(tgt, np.full(4, 1e5), phi), tgt))
    d_fan = np.linalg.det(_hand_fim(_ring(tgt, np.full(4, 1e5), fan), tgt))
    assert d_pair == pytest.approx(d_fan, rel=1e-9)
    phi6 = fim.optimal_bearings(6, "paired")
    assert fim.geometry_residual(phi6) < 1e-12
    np.testing.assert_allclose(phi6[:3], phi6[3:])


def test_mirroring_a_uav_through_the_target_changes_nothing():
    g = np.random.default_rng(5)
    uav, tgt = _random_geometry(g, 4)
    mirrored = uav.copy()
    mirrored[1] = 2 * tgt - uav[1]
    np.testing.assert_allclose(fim.position_fim(mirrored, tgt), fim.position_fim(uav, tgt), rtol=1e-9)


def test_geometry_matters_only_when_rhat_is_not_one():
    # R-hat = sigma_theta r / sigma_r = 1: the FIM is isotropic per UAV, so det is geometry-free
    sr, st = 10.0, 1e-3
    r = sr / st
    tgt = np.zeros(2)
    g = np.random.default_rng(6)
    dets = [
        fim.det_fim_closed_form(_ring(tgt, np.full(3, r), g.uniform(-np.pi, np.pi, 3)), tgt, sr, st) for _ in range(20)
    ]
    np.testing.assert_allclose(dets, (3 / sr**2) ** 2, rtol=1e-9)


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "args",
    [
        (0,),
        (-2,),
        (2.5,),
        ("3",),
        (None,),
        (3, "ring"),
        (2, "paired"),
        (5, "paired"),
        (3, "paired"),
    ],
)
def test_optimal_bearings_rejects_bad_input(args):
    with pytest.raises(ValueError):
        fim.optimal_bearings(*args)


@pytest.mark.parametrize(
    "func", [fim.position_fim, fim.det_fim_closed_form, fim.bearing_separations, fim.bearings_from_target]
)
def test_fim_functions_reject_bad_shapes(func):
    good_uav, good_tgt = np.zeros((3, 2)) + [[1, 0], [0, 1], [1, 1]], np.zeros(2)
    func(good_uav, good_tgt)  # fine
    for uav, tgt in [
        (np.zeros(2), good_tgt),
        (np.zeros((3, 3)), good_tgt),
        (good_uav, np.zeros(3)),
        (good_uav, np.zeros((1, 2, 1))),
    ]:
        with pytest.raises(ValueError):
            func(uav, tgt)
