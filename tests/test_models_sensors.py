"""The sensors (docs/model.md §1.3): range/bearing geometry by hand, noise statistics over many
envs; the one-component entries (bearing_only, range_only): their scans, information, Jacobian,
RHO's planning pair and its derivative, and the filter's refusal to fly them.

Every random check uses fixed keys (deterministic); tolerances are 6 standard errors.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from oracles import check_planning_pair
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


# -- the one-component entries: bearing_only and range_only (docs/model.md §1.3, issue 25) --------
ONE_COMPONENT = {"bearing_only": ("bearing",), "range_only": ("range",)}


def test_each_entry_declares_its_components():
    table = sensors.SENSOR_TABLE
    assert table.names[:3] == ("range_bearing", "bearing_only", "range_only")
    rb = table["range_bearing"].options
    assert rb["dim"] == 2 and rb["components"] == ("range", "bearing") and rb["initiates"]
    for name, comps in ONE_COMPONENT.items():
        o = table[name].options
        assert o["dim"] == 1 and o["components"] == comps and not o["initiates"]
        assert o["plan_information"] is not None and o["plan_information_vjp"] is not None
        assert table[name].params == ()


def test_one_component_scans_are_the_columns_of_range_bearings_bit_for_bit():
    # the same draws: a passive team's bearings are an active team's, so paired runs share noise
    B, N = 64, 4
    g = np.random.default_rng(2)
    uav = g.uniform(-6e4, 6e4, (B, N, 2))
    tgt = g.uniform(-6e4, 6e4, (B, 2))
    keys = rng.keys_from_seeds(list(range(B)))
    counter = np.arange(B, dtype=np.uint64) * np.uint64(rng.STEP_STRIDE)
    args = (keys, counter, uav, tgt, SR, ST)
    z, det = sensors.measure(*args, max_range=7e4, p_detect=0.6)
    for name, col in (("range_only", 0), ("bearing_only", 1)):
        z1, det1 = sensors.measure(*args, max_range=7e4, p_detect=0.6, sensor=name)
        assert z1.shape == (B, N, 1)
        np.testing.assert_array_equal(z1[..., 0], z[..., col])
        np.testing.assert_array_equal(det1, det)
    assert 0 < det.mean() < 1  # both the range limit and the misses were exercised


def test_one_component_information_is_the_row_HtRinvH_and_its_jacobian_the_derivative():
    g = np.random.default_rng(4)
    r = g.uniform(1e2, 1e5, (5, 3))
    th = g.uniform(-np.pi, np.pi, (5, 3))
    u = np.stack([np.cos(th), np.sin(th)], axis=-1)
    w = np.stack([-np.sin(th), np.cos(th)], axis=-1)
    hand = {
        "bearing_only": np.einsum("...i,...j->...ij", w, w) / (ST**2 * r[..., None, None] ** 2),
        "range_only": np.einsum("...i,...j->...ij", u, u) / SR**2,
    }
    weights = {"bearing_only": 1 / ST**2, "range_only": 1 / SR**2}
    for name in ONE_COMPONENT:
        J = sensors.position_information(r, th, SR, ST, sensor=name)
        np.testing.assert_allclose(J, hand[name], rtol=1e-12, atol=1e-30)
        H = sensors.jacobian_position(r, th, sensor=name)
        assert H.shape == (5, 3, 1, 2)
        np.testing.assert_allclose(J, weights[name] * np.einsum("...ki,...kj->...ij", H, H), rtol=1e-12)
        e = sensors.SENSOR_TABLE[name].options
        # the weights the filter would read, with the second row and weight zero
        assert e["weights"](3e4, 1 / SR**2, 1 / ST**2, np.zeros(0)) == (weights[name], 0.0)
        assert e["jacobian"](3e4, 0.6, 0.8, np.zeros(0))[2:] == (0.0, 0.0)
    # the two parts add to range_bearing's information
    both = sum(sensors.position_information(r, th, SR, ST, sensor=n) for n in ONE_COMPONENT)
    np.testing.assert_allclose(both, sensors.position_information(r, th, SR, ST), rtol=1e-12)
    # the Jacobian rows against central differences of the measurement of the target position
    uav = np.array([[1e3, -2e3], [4e4, 3e4]])
    tgt = np.array([2.5e4, 1.5e4])
    r0, th0 = sensors.range_bearing(uav[None], tgt[None])
    for name, meas in (
        ("range_only", lambda t: np.hypot(*(t - uav).T)),
        ("bearing_only", lambda t: np.arctan2(*(t - uav).T[::-1])),
    ):
        H = sensors.jacobian_position(r0, th0, sensor=name)[0, :, 0]
        num = np.stack([(meas(tgt + e) - meas(tgt - e)) / 2e-3 for e in 1e-3 * np.eye(2)], axis=-1)
        np.testing.assert_allclose(H, num, rtol=1e-6)


@pytest.mark.parametrize("name", list(ONE_COMPONENT))
def test_one_component_planning_pairs_are_the_information_and_its_exact_derivative(name):
    # RHO's pair (docs/model.md §3.3): outside the range clamp the entry's own information, inside
    # a finite continuation; the derivative against central differences on both sides
    e = sensors.SENSOR_TABLE[name].options

    def information(r, th):
        return sensors.position_information(r, th, 25.0, 0.02, sensor=name)

    check_planning_pair(
        e["plan_information"], e["plan_information_vjp"], information, np.zeros(0), 100.0**2, 1 / 25.0**2, 1 / 0.02**2
    )
    assert sensors.planning_functions(name).addresses.shape == (4,)  # RHO can plan with it


def test_the_table_checks_the_declared_components():
    rb = sensors.SENSOR_TABLE["range_bearing"]
    kw = {k: rb.options[k] for k in ("information", "jacobian", "weights")}
    cases = [
        ({"dim": 3, "components": ("a", "b", "c")}, "dim=3 must be 1 or 2"),
        ({"dim": 1}, r"components=\('range', 'bearing'\) must be a tuple of 1 distinct names"),
        ({"dim": 1, "components": ("bearing",)}, "fixes no point; give initiates=False"),
        ({"components": ("range", "range")}, "must be a tuple of 2 distinct names"),
        ({"components": ["range", "bearing"]}, "must be a tuple"),
    ]
    for options, message in cases:
        with pytest.raises(ValueError, match=message):
            sensors.SENSOR_TABLE.register("bad_components", rb.kernel, doc="bad", **kw, **options)
        assert "bad_components" not in sensors.SENSOR_TABLE


def test_the_filter_flies_the_passive_entries_and_refuses_components_it_cannot_read():
    # the filter reads (range, bearing), bearing-only and range-only scans (issue 25); an entry
    # declaring another component (a Doppler rate here) is refused, naming it and what is read
    for name in ("range_bearing", *ONE_COMPONENT):
        assert sensors.filter_refusal(name) is None
        assert sensors.sensor_entry(name) is sensors.SENSOR_TABLE[name]
    rb = sensors.SENSOR_TABLE["bearing_only"]
    kw = {k: rb.options[k] for k in ("information", "jacobian", "weights")}
    sensors.SENSOR_TABLE.register(
        "doppler_only", rb.kernel, doc="a rate", dim=1, components=("doppler",), initiates=False, **kw
    )
    try:
        with pytest.raises(
            ValueError, match=r"sensor 'doppler_only' gives 1-component scans \(doppler\); the filter reads scans"
        ):
            sensors.sensor_entry("doppler_only")
        why = sensors.filter_refusal("doppler_only")
        assert "(range, bearing; range; bearing)" in why
        assert "doppler_only is usable for the FIM, geometry and PCRLB helpers" in why
        # the swapped order is not a layout the filter reads either (its gate reads row 0 as the range)
        sensors.SENSOR_TABLE.register("bearing_range", rb.kernel, doc="swapped", components=("bearing", "range"), **kw)
        assert "gives 2-component scans (bearing, range)" in sensors.filter_refusal("bearing_range")
    finally:
        for name in ("doppler_only", "bearing_range"):
            if name in sensors.SENSOR_TABLE:
                sensors.SENSOR_TABLE.unregister(name)


def test_the_component_codes_are_derived_from_the_declaration_never_given():
    codes = {
        name: sensors.SENSOR_TABLE[name].options["component_codes"](np.zeros(0)) for name in sensors.SENSOR_TABLE.names
    }
    assert codes["range_bearing"] == (0, 1) and codes["bearing_only"] == (1, -1) and codes["range_only"] == (0, -1)
    assert sensors.sensor_functions().shape == (len(sensors.SENSOR_TABLE), 2 * len(sensors.SENSOR_FUNCTIONS))
    rb = sensors.SENSOR_TABLE["range_bearing"]
    kw = {k: rb.options[k] for k in ("information", "jacobian", "weights", "component_codes")}
    with pytest.raises(ValueError, match="component_codes is derived from components"):
        sensors.SENSOR_TABLE.register("given_codes", rb.kernel, doc="bad", **kw)
    assert "given_codes" not in sensors.SENSOR_TABLE


def test_rho_plans_with_a_passive_sensors_information_and_exact_gradient():
    # RHO's objective and gradient (docs/model.md §3.3) with bearing_only's pair, called through its
    # address: the oracle is the recursion with fim.position_fim(sensor="bearing_only"). The planner
    # is built on a range_bearing World and handed the passive pair, so the team's picture is fixed.
    from types import SimpleNamespace

    from baselines.rho import RecedingHorizon
    from baselines.rho_objective import plan_sensor
    from uavtrack_env import scenarios
    from uavtrack_env.models import filters, fim
    from uavtrack_env.team import TeamPicture
    from uavtrack_env.world import World

    sc = scenarios.get("paper-3uav")
    w = World(sc, 2)
    w.reset(seeds=[0, 1])
    for _ in range(40):
        w.act(np.zeros((2, sc.n_uavs, 2)))
    team = TeamPicture.of(w)
    for name in ONE_COMPONENT:
        pol = RecedingHorizon(sc, w.motion_model, closing_weight=0.0)
        ctx = pol.context(team)
        pol.sensor, pol.sensor_keep = plan_sensor(
            SimpleNamespace(sensor=name, sensor_params={}, sigma_r=sc.sigma_r, sigma_theta=sc.sigma_theta)
        )
        assert not pol.sensor.inline
        u = np.random.default_rng(1).uniform(-0.95, 0.95, (2, sc.n_uavs, pol.Np))
        f, grad = pol.objective(u, ctx, grad=True)
        pts, _ = pol.path(u, ctx["pos0"], ctx["psi0"])
        mm = w.motion_model.power(pol.m)
        i, j = w.motion_model.pos_idx
        Y, x, ref = filters.spd_inverse(team.covariance), team.estimate.copy(), np.zeros(2)
        for step in range(pol.Np):
            x = x @ mm.F.T
            J = np.stack(
                [
                    fim.position_fim(pts[b, :, step], x[b, [i, j]], sc.sigma_r, sc.sigma_theta, sensor=name)
                    for b in range(2)
                ]
            )
            Y = filters.spd_inverse(mm.F @ filters.spd_inverse(Y) @ mm.F.T + mm.Q)
            Y[:, [i, i, j, j], [i, j, i, j]] += J.reshape(-1, 4)
            ref += -filters.logdet_2x2(filters.position_block(filters.spd_inverse(Y), w.motion_model))
        np.testing.assert_allclose(f, ref, rtol=1e-9, atol=1e-7)
        eps = 1e-6
        steps = eps * np.eye(u.size).reshape(-1, *u.shape)
        num = np.array([(pol.objective(u + e, ctx)[0] - pol.objective(u - e, ctx)[0]).sum() for e in steps])
        num = num.reshape(u.shape) / (2 * eps)
        scale = max(np.abs(num).max(), 1e-3)
        assert np.abs(grad - num).max() <= 1e-5 * scale + 1e-7, (name, np.abs(grad - num).max(), scale)
