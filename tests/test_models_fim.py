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


# --------------------------------------------------------------------------- per sensor (issue 25)
# the oracles: bearing only J_i = w w^T / (st r)^2, range only J_i = u u^T / sr^2 (docs/model.md §1.3),
# built here from the line of sight; the closed forms of docs/model.md §2 with a = 0 or b_i = 0
PASSIVE = ("bearing_only", "range_only")


def _hand_fim_sensor(uav_xy, target_xy, sensor, sr=SR, st=ST):
    sensor = [sensor] * len(uav_xy) if isinstance(sensor, str) else sensor
    J = np.zeros((2, 2))
    for p, s in zip(uav_xy, sensor):
        d = target_xy - p
        r = np.hypot(*d)
        u, w = d / r, np.array([-d[1], d[0]]) / r
        if s in ("range_only", "range_bearing"):
            J += np.outer(u, u) / sr**2
        if s in ("bearing_only", "range_bearing"):
            J += np.outer(w, w) / (st * r) ** 2
    return J


@pytest.mark.parametrize("sensor", PASSIVE)
def test_position_fim_per_sensor_matches_hand_built(sensor):
    g = np.random.default_rng(400)
    for n in (1, 2, 3, 5):
        for _ in range(20):
            uav, tgt = _random_geometry(g, n)
            np.testing.assert_allclose(
                fim.position_fim(uav, tgt, sensor=sensor), _hand_fim_sensor(uav, tgt, sensor), rtol=1e-10, atol=1e-30
            )
    # the range and bearing parts add to range_bearing's FIM
    uavs, tgts = map(np.array, zip(*[_random_geometry(g, 4) for _ in range(10)]))
    both = sum(fim.position_fim(uavs, tgts, 3.0, 0.01, sensor=s) for s in PASSIVE)
    np.testing.assert_allclose(both, fim.position_fim(uavs, tgts, 3.0, 0.01), rtol=1e-12)


def test_position_fim_takes_one_sensor_per_uav():
    g = np.random.default_rng(401)
    mix = ["bearing_only", "range_only", "range_bearing"]
    uavs, tgts = map(np.array, zip(*[_random_geometry(g, 3) for _ in range(10)]))
    J = fim.position_fim(uavs, tgts, sensor=mix)
    for k in range(10):
        np.testing.assert_allclose(J[k], _hand_fim_sensor(uavs[k], tgts[k], mix), rtol=1e-10, atol=1e-30)
    np.testing.assert_array_equal(
        fim.position_fim(uavs, tgts, sensor=["range_bearing"] * 3), fim.position_fim(uavs, tgts)
    )
    with pytest.raises(ValueError, match="sensor: 2 entries for 3 UAVs"):
        fim.position_fim(uavs, tgts, sensor=mix[:2])
    with pytest.raises(ValueError, match="params: per-UAV sensors take one dict"):
        fim.position_fim(uavs, tgts, sensor=mix, params={})


@pytest.mark.parametrize("sensor", [*PASSIVE, ["bearing_only", "range_only", "range_bearing", "bearing_only"]])
def test_det_closed_form_per_sensor_matches_numerical_det(sensor):
    g = np.random.default_rng(402)
    n = 4 if not isinstance(sensor, str) else None
    for k in range(1, 7) if n is None else (n,):
        uavs, tgts = map(np.array, zip(*[_random_geometry(g, k, rmin=200.0) for _ in range(200)]))
        for sr, st in ((SR, ST), (50.0, 0.02)):
            closed = fim.det_fim_closed_form(uavs, tgts, sr, st, sensor=sensor)
            J = fim.position_fim(uavs, tgts, sr, st, sensor=sensor)
            ref = np.linalg.det(J)
            # a rank-one J (one passive UAV) has det 0, which numpy's det rounds to ~1e-16 tr(J)^2
            tol = 1e-12 * np.trace(J, axis1=-2, axis2=-1) ** 2
            np.testing.assert_allclose(closed, ref, rtol=1e-7, atol=tol.max())
    # the special forms of docs/model.md §2: bearing only sum_{i<j} b_i b_j sin^2, range only a^2 sum sin^2
    uav, tgt = _random_geometry(g, 3)
    r = np.hypot(*(uav - tgt).T)
    D = fim.bearing_separations(uav, tgt)
    b = 1 / (ST * r) ** 2
    pairs = list(itertools.combinations(range(3), 2))
    bo = sum(b[i] * b[j] * np.sin(D[i, j]) ** 2 for i, j in pairs)
    ro = sum(np.sin(D[i, j]) ** 2 for i, j in pairs) / SR**4
    assert fim.det_fim_closed_form(uav, tgt, sensor="bearing_only") == pytest.approx(bo, rel=1e-12)
    assert fim.det_fim_closed_form(uav, tgt, sensor="range_only") == pytest.approx(ro, rel=1e-12)


def test_closed_forms_refuse_an_entry_without_one():
    uav, tgt = np.array([[1.0, 0.0], [0.0, 1.0]]), np.zeros(2)
    for call in (
        lambda: fim.det_fim_closed_form(uav, tgt, sensor=["range_bearing", "demo"]),
        lambda: fim.optimal_bearings(2, sensor="demo"),
        lambda: fim.information_weights(np.ones(2), sensor="demo"),
    ):
        with pytest.raises(ValueError, match="'demo' has no closed"):
            call()


def test_two_bearing_only_sensors_at_equal_range_are_90_degrees_apart():
    # det J = b^2 sin^2 delta (docs/model.md §2): 90 deg, at any common range, and at unequal ones
    tgt = np.array([3e4, -2e4])
    delta = np.linspace(0.0, np.pi, 3601)
    for r in ((5e4, 5e4), (1e4, 1e4), (2e4, 9e4)):
        uavs = _ring(tgt, np.array(r), np.stack([np.zeros_like(delta), delta], axis=-1))
        det = np.linalg.det(fim.position_fim(uavs, np.broadcast_to(tgt, (len(delta), 2)), sensor="bearing_only"))
        assert delta[np.argmax(det)] == pytest.approx(np.pi / 2, abs=1e-12)
        phi, logdet = fim.optimal_geometry(r, sensor="bearing_only")
        assert abs(wrap_delta(phi[1] - phi[0])) == pytest.approx(np.pi / 2, abs=1e-6)
        assert logdet == pytest.approx(np.log(det.max()), abs=1e-9)
    assert fim.optimal_bearings(2, sensor="bearing_only")[1] - fim.optimal_bearings(2)[0] == pytest.approx(np.pi / 2)


def wrap_delta(x):
    return (x + np.pi / 2) % np.pi - np.pi / 2  # a separation modulo pi (mirroring a UAV changes nothing)


@pytest.mark.parametrize("sensor", ["bearing_only", "range_only", "range_bearing"])
@pytest.mark.parametrize("n", [2, 3, 4, 5])
def test_the_fan_is_the_numerical_optimum_at_equal_range_for_every_sensor(sensor, n):
    # the classic result (docs/model.md §2): at equal ranges det J_N = b^2 S (bearing only),
    # a^2 S (range only) or N^2 a b + (a - b)^2 S (range/bearing), S = sum_{i<j} sin^2 <= N^2 / 4
    # with equality where sum e^{2j phi} = 0: the fan, bearings pi / N apart
    r = 4e4
    a, b = 1 / SR**2, 1 / (ST * r) ** 2
    best = {"bearing_only": b * b, "range_only": a * a, "range_bearing": (a - b) ** 2}[sensor] * n * n / 4
    best += n * n * a * b if sensor == "range_bearing" else 0.0
    phi_fan = fim.optimal_bearings(n, sensor=sensor)
    np.testing.assert_allclose(np.diff(phi_fan), np.pi / n, rtol=1e-12)
    tgt = np.zeros(2)
    fan_det = np.linalg.det(fim.position_fim(_ring(tgt, np.full(n, r), phi_fan), tgt, sensor=sensor))
    assert fan_det == pytest.approx(best, rel=1e-9)
    # the optimiser, from random starts only, finds the same maximum, at an optimal placement
    phi, logdet = fim.optimal_geometry(np.full(n, r), sensor=sensor, seed=n)
    assert logdet == pytest.approx(np.log(best), abs=1e-9)
    assert fim.geometry_residual(phi) < 1e-4
    # and brute force never beats it
    rand = np.random.default_rng(n).uniform(-np.pi, np.pi, (20000, n))
    dets = fim.det_fim_closed_form(_ring(tgt, np.full((20000, n), r), rand), np.zeros((20000, 2)), sensor=sensor)
    assert dets.max() <= best * (1 + 1e-12)


def test_range_only_geometry_does_not_depend_on_the_ranges():
    # det J_N = a^2 sum_{i<j} sin^2 delta_ij: the fan stays optimal at any ranges
    r = np.array([2e3, 3e4, 9e4, 1.5e5])
    phi, logdet = fim.optimal_geometry(r, sensor="range_only")
    assert logdet == pytest.approx(np.log((1 / SR**4) * 16 / 4), abs=1e-9)
    assert fim.geometry_residual(phi) < 1e-4
    tgt = np.zeros(2)
    fan = np.linalg.det(
        fim.position_fim(_ring(tgt, r, fim.optimal_bearings(4, sensor="range_only")), tgt, sensor="range_only")
    )
    assert np.log(fan) == pytest.approx(logdet, abs=1e-9)


def _grid_optimum(r, sensor, step_deg=0.25):
    # brute force for three UAVs: UAV 0 at bearing 0 (a common rotation changes nothing), UAVs 1
    # and 2 over [0, 180) deg (mirroring a UAV through the target changes nothing)
    grid = np.deg2rad(np.arange(0.0, 180.0, step_deg))
    p1, p2 = np.meshgrid(grid, grid, indexing="ij")
    phi = np.stack([np.zeros_like(p1), p1, p2], axis=-1).reshape(-1, 3)
    uavs = _ring(np.zeros(2), np.broadcast_to(r, phi.shape), phi)
    return fim.det_fim_closed_form(uavs, np.zeros((len(phi), 2)), sensor=sensor).max()


@pytest.mark.parametrize(
    "r,sensor",
    [
        ((1e4, 3e4, 8e4), "bearing_only"),
        ((2e4, 2e4, 6e4), "bearing_only"),
        ((1.5e4, 3e4, 5e4), ["bearing_only", "range_only", "range_bearing"]),
        ((6e3, 9e3, 1.2e4), ["bearing_only", "bearing_only", "range_bearing"]),
    ],
)
def test_the_numerical_optimum_where_no_closed_form_holds(r, sensor):
    # unequal ranges or mixed sensors: optimal_geometry against a brute-force grid (0.25 deg)
    phi, logdet = fim.optimal_geometry(r, sensor=sensor)
    grid = _grid_optimum(np.array(r), sensor)
    got = np.linalg.det(fim.position_fim(_ring(np.zeros(2), np.array(r), phi), np.zeros(2), sensor=sensor))
    assert np.log(got) == pytest.approx(logdet, abs=1e-9)
    assert grid <= got * (1 + 1e-9)  # at least as good as every grid point
    assert got <= grid * (1 + 1e-4)  # and the grid, 0.25 deg fine, is within its resolution
    # the optimum is a stationary point: no small move of one bearing improves it
    for i in range(3):
        for e in (1e-3, -1e-3):
            moved = phi.copy()
            moved[i] += e
            J = fim.position_fim(_ring(np.zeros(2), np.array(r), moved), np.zeros(2), sensor=sensor)
            assert np.linalg.det(J) <= got * (1 + 1e-12)


def test_a_bearing_and_a_range_sensor_share_a_line_of_sight():
    # mixed, closed form: det(b w1 w1^T + a u2 u2^T) = a b cos^2 delta, largest at delta = 0 or pi
    phi, logdet = fim.optimal_geometry([3e4, 7e4], sensor=["bearing_only", "range_only"])
    assert abs(wrap_delta(phi[1] - phi[0])) == pytest.approx(0.0, abs=1e-6)
    assert logdet == pytest.approx(np.log(1 / SR**2 / (ST * 3e4) ** 2), abs=1e-9)


def test_unequal_bearing_only_ranges_move_the_optimum_off_the_fan():
    # why the numerical optimum is needed: the fan is no longer optimal for bearing-only scans
    r = np.array([1e4, 3e4, 8e4])
    phi, logdet = fim.optimal_geometry(r, sensor="bearing_only")
    fan = fim.optimal_bearings(3, sensor="bearing_only")
    fan_det = np.linalg.det(fim.position_fim(_ring(np.zeros(2), r, fan), np.zeros(2), sensor="bearing_only"))
    assert np.log(fan_det) < logdet - 1e-3


@pytest.mark.parametrize(
    "r, closes",
    [
        ((5e4, 5e4, 5e4), True),  # equal: the fan's N^2 b^2 / 4
        ((4e4, 5e4, 6e4), True),  # the weighted doubled bearings close a polygon: B^2 / 4
        ((2e4, 2.5e4, 3e4, 3.5e4), True),
        ((1e4, 3e4, 8e4), False),  # the nearest UAV outweighs the rest: b_max (B - b_max)
        ((2e4, 5e4, 9e4, 1.2e5), False),
    ],
)
def test_the_bearing_only_maximum_at_unequal_ranges_is_the_numerical_optimum(r, closes):
    # docs/model.md §2: det J = (B^2 - |sum b e^{2j phi}|^2) / 4, maximised in closed form; the
    # oracle is optimal_geometry's search over the bearings (BFGS from random starts)
    _, logdet = fim.optimal_geometry(r, sensor="bearing_only", starts=48)
    assert np.log(fim.bearing_only_max_det(r, ST)) == pytest.approx(logdet, abs=1e-6)
    b = 1.0 / (ST * np.asarray(r)) ** 2
    assert (b.max() <= b.sum() / 2) == closes  # both branches are exercised


def test_the_bearing_only_maximum_refuses_bad_ranges():
    for bad in ([], [1e4, -1.0], [np.nan, 1e4]):
        with pytest.raises(ValueError, match="ranges"):
            fim.bearing_only_max_det(bad)


def test_optimal_geometry_rejects_bad_input():
    for bad in ([], [1e4, -1.0], [[1e4]], [np.inf]):
        with pytest.raises(ValueError, match="ranges"):
            fim.optimal_geometry(bad)
    with pytest.raises(ValueError, match="starts"):
        fim.optimal_geometry([1e4, 2e4], starts=0)
    with pytest.raises(ValueError, match="sensor: 1 entries for 2 UAVs"):
        fim.optimal_geometry([1e4, 2e4], sensor=["bearing_only"])
    # one range-only UAV fixes no position: log det is -inf
    assert fim.optimal_geometry([1e4], sensor="range_only")[1] == -np.inf


# --------------------------------------------------------------------------- the PCRLB per sensor
def _world(name, seed=3):
    from uavtrack_env import scenarios
    from uavtrack_env.world import World

    sc = scenarios.get(name)
    w = World(sc, 2)
    w.reset(seeds=[seed, seed + 1])
    return w


def test_the_pcrlb_of_a_passive_sensor_is_looser_along_the_flown_trajectory():
    from baselines import metrics

    w = _world("paper-3uav")
    rb, same = metrics.PCRLB(w), metrics.PCRLB(w, sensor="range_bearing")
    bo, ro = metrics.PCRLB(w, sensor="bearing_only"), metrics.PCRLB(w, sensor="range_only")
    g = np.random.default_rng(0)
    for _ in range(30):
        w.act(g.uniform(-1, 1, (2, 3, 2)))
        t_rb, t_same, t_bo, t_ro = rb.step(), same.step(), bo.step(), ro.step()
        np.testing.assert_array_equal(t_same, t_rb)  # the override with the scenario's own entry
        assert np.all(t_bo > t_rb) and np.all(t_ro > t_rb)
    with pytest.raises(ValueError, match="sensor_params without sensor"):
        metrics.PCRLB(w, sensor_params={})


@pytest.mark.parametrize("name,n", [("paper-2uav", 2), ("paper-3uav", 3)])
@pytest.mark.parametrize("sensor", PASSIVE)
def test_the_pcrlb_of_a_passive_sensor_adds_the_closed_form_information(name, n, sensor):
    # one step of the recursion (docs/model.md §4.3) on the fan at equal range r about the truth:
    # sum_i b w w^T = (N b / 2) I (bearing only), sum_i a u u^T = (N a / 2) I (range only)
    from baselines import metrics

    w = _world(name)
    w.step(np.zeros((2, n)), np.zeros((2, n)))
    sc, m = w.scenario, w.motion_model
    i, j = m.pos_idx
    truth = w.truth_state()
    r = 5e4
    phi = fim.optimal_bearings(n, center=0.4)
    uav = truth[:, None, [i, j]] + r * np.stack([np.cos(phi), np.sin(phi)], axis=-1)
    bound = metrics.PCRLB(w, sensor=sensor)
    P0 = bound.P.copy()
    tr = bound.advance(truth[None], uav[None], np.ones((1, 2, n), dtype=bool))[0]
    per = 1 / (sc.sigma_theta * r) ** 2 if sensor == "bearing_only" else 1 / sc.sigma_r**2
    for b in range(2):
        Jn = np.linalg.inv(m.F @ P0[b] @ m.F.T + m.Q)
        Jn[np.ix_([i, j], [i, j])] += (n * per / 2) * np.eye(2)
        Pn = np.linalg.inv(Jn)
        assert tr[b] == pytest.approx(Pn[i, i] + Pn[j, j], rel=1e-9)
