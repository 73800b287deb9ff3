"""The sensor table (uavtrack_env/models/sensors.py SENSOR_TABLE): range_bearing is its first entry,
and a sensor registered from outside (a range/bearing sensor whose range noise grows with the
range, a parameter of its own) is what the World measures with, what the filter fuses, what the
FIM helpers and the PCRLB sum and what RHO plans with (its planning pair): checked against hand
computations and finite differences, and, at zero growth, bit for bit against the built-in sensor
through the table's indirect path."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from oracles import check_planning_pair

from baselines import make_policy, metrics
from baselines.rho import RecedingHorizon
from uavtrack_env import scenarios
from uavtrack_env.models import filters, fim, rng, sensors
from uavtrack_env.models.kinematics import wrap_scalar
from uavtrack_env.models.sensors import SENSOR_TABLE, information_entries, jacobian_entries
from uavtrack_env.models.targets import cv_model
from uavtrack_env.team import TeamPicture
from uavtrack_env.variants import Param
from uavtrack_env.world import World

SCALE = 1e4  # m: the range over which the toy sensor's range noise grows by `growth` sigma_r


def _toy_measure(ctx, params, z, detected):
    # range/bearing with range noise sigma_r (1 + growth r / SCALE), drawn from the env's stream
    # exactly as the built-in sensor draws (so growth = 0 replays it)
    uav, noise = ctx.uav, ctx.noise
    rng.normal_into(ctx.key, ctx.counter + np.uint64(sensors.NOISE_STREAM), noise)
    for k in range(uav.shape[0]):
        dx, dy = ctx.tx - uav[k, 0], ctx.ty - uav[k, 1]
        r = np.sqrt(dx * dx + dy * dy)
        z[k, 0] = r + ctx.sigma_r * (1.0 + params[0] * r / SCALE) * noise[2 * k]
        z[k, 1] = wrap_scalar(np.arctan2(dy, dx) + ctx.sigma_theta * noise[2 * k + 1])
        detected[k] = r <= ctx.max_range
        if (
            ctx.p_detect < 1.0
            and not rng.uniform_one(ctx.key, ctx.counter + np.uint64(sensors.DETECT_STREAM), k) < ctx.p_detect
        ):
            detected[k] = False


def _toy_weights(r, a, inv_st2, params):
    g = 1.0 + params[0] * r / SCALE
    return a / (g * g), inv_st2


def _toy_information(r, c, s, a, inv_st2, params):
    g = 1.0 + params[0] * r / SCALE
    return information_entries(r, c, s, a / (g * g), inv_st2)


def _toy_jacobian(r, c, s, params):
    return jacobian_entries(r, c, s)


def _toy_plan_information(d0, d1, s, se, a, inv_st2, params):
    # range_bearing's planning form with the toy's range information at the clamped range sqrt(se)
    g = 1.0 + params[0] * np.sqrt(se) / SCALE
    return sensors.planning_information(d0, d1, s, se, a / (g * g), inv_st2)


def _toy_plan_information_vjp(d0, d1, s, se, s0, a, inv_st2, jb00, jb01, jb11, params):
    # range_bearing's derivative at the toy's a(se), plus the part of a(se) moving with se (outside
    # the clamp): tr(Jbar J) holds a(se) q / se, q = d^T Jbar d, and d se / d d = 2 d
    rho = np.sqrt(se)
    g = 1.0 + params[0] * rho / SCALE
    g0, g1 = sensors.planning_information_vjp(d0, d1, s, se, s0, a / (g * g), inv_st2, jb00, jb01, jb11)
    if s > s0:
        q = d0 * (jb00 * d0 + jb01 * d1) + d1 * (jb01 * d0 + jb11 * d1)
        da_dse = -a * params[0] / (SCALE * g * g * g * rho)
        k = 2.0 * q * da_dse / se
        g0, g1 = g0 + k * d0, g1 + k * d1
    return g0, g1


@pytest.fixture
def toy():
    SENSOR_TABLE.register(
        "growing_range_noise",
        _toy_measure,
        doc="range/bearing, range noise growing with the range",
        params=(Param("growth", 1.0, 0.0, 100.0, help="range noise growth per 10 km, in sigma_r"),),
        information=_toy_information,
        jacobian=_toy_jacobian,
        weights=_toy_weights,
        plan_information=_toy_plan_information,
        plan_information_vjp=_toy_plan_information_vjp,
    )
    yield "growing_range_noise"
    SENSOR_TABLE.unregister("growing_range_noise")


def _fly(sc, B=3, decisions=60, seed=5):
    w = World(sc, B)
    w.reset(seeds=[seed + b for b in range(B)])
    g = np.random.default_rng(1)
    out = []
    for _ in range(decisions):
        w.act(g.uniform(-1, 1, (B, sc.n_uavs, 2)))
        out.append([a.copy() for a in (w.z, w.x, w.P, w.track_status, w.last_reward)])
    return w, out


def test_range_bearing_is_the_first_entry_and_the_scenario_default():
    assert SENSOR_TABLE.names[0] == "range_bearing" and SENSOR_TABLE["range_bearing"].code == sensors.RANGE_BEARING
    assert scenarios.get("paper-2uav").sensor == "range_bearing" and "range_bearing" in scenarios.SENSORS
    e = SENSOR_TABLE["range_bearing"]
    assert e.options["dim"] == 2 and e.options["initiates"] and e.params == ()
    # its compiled information and Jacobian are the module's functions' numbers
    assert e.options["information"](5e4, 0.6, 0.8, 0.01, 3e5, np.zeros(0)) == information_entries(
        5e4, 0.6, 0.8, 0.01, 3e5
    )
    assert e.options["jacobian"](5e4, 0.6, 0.8, np.zeros(0)) == jacobian_entries(5e4, 0.6, 0.8)
    # and its planning pair (what RHO plans with) is the module's planning functions', inside the
    # range clamp (s < s0) and outside it
    for d0, d1, s0 in ((3e4, -4e4, 1e4), (60.0, -30.0, 1e4)):
        s = d0 * d0 + d1 * d1
        args = (d0, d1, s, max(s, s0))
        assert e.options["plan_information"](*args, 0.01, 3e5, np.zeros(0)) == sensors.planning_information(
            *args, 0.01, 3e5
        )
        vjp = (*args, s0, 0.01, 3e5, 0.7, -0.3, 1.9)
        assert e.options["plan_information_vjp"](*vjp, np.zeros(0)) == sensors.planning_information_vjp(*vjp)


@pytest.mark.parametrize("sc_name", ["paper-3uav", "maneuver-2uav"])
def test_a_user_sensor_at_zero_growth_replays_the_built_in_bit_for_bit(toy, sc_name):
    base = scenarios.get(sc_name, reward="fim_logdet", p_detect=0.8, sigma_theta=0.05, track_init_index=3.0)
    _, ref = _fly(base)
    _, got = _fly(scenarios.get(base, sensor=toy, **{"sensor.growth": 0.0}))
    for a, b in zip(ref, got):
        for u, v in zip(a, b):
            np.testing.assert_array_equal(u, v)


def test_the_world_measures_and_fuses_with_the_scenario_sensor(toy):
    sc = scenarios.get("paper-2uav", sensor=toy, **{"sensor.growth": 2.0})
    assert sc.sensor_params == {"growth": 2.0}
    w = World(sc, 2000)
    w.reset(seeds=list(range(2000)))
    r = np.hypot(*(w.target_xy[:, None] - w.uav_pos).transpose(2, 0, 1))
    resid = (w.z[..., 0] - r) / (sc.sigma_r * (1.0 + 2.0 * r / SCALE))
    assert abs(resid.std() - 1.0) < 0.03 and abs(resid.mean()) < 0.05  # the toy's noise law, 4000 scans
    ref = World(replace(sc, sensor="range_bearing", sensor_params={}), 2000)
    ref.reset(seeds=list(range(2000)))
    assert not np.array_equal(w.z, ref.z) and np.array_equal(w.z[..., 1], ref.z[..., 1])
    # the first estimate's information is the toy's: J = sum_i a_i u u^T + b_i n n^T at the scans
    J = np.linalg.inv(w.P[0][np.ix_([0, 2], [0, 2])])
    z = w.z[0]
    oracle = np.zeros((2, 2))
    for k in range(2):
        rr, th = z[k]
        u, n = np.array([np.cos(th), np.sin(th)]), np.array([-np.sin(th), np.cos(th)])
        a_k = 1.0 / (sc.sigma_r * (1.0 + 2.0 * rr / SCALE)) ** 2
        oracle += a_k * np.outer(u, u) + np.outer(n, n) / (sc.sigma_theta * rr) ** 2
    np.testing.assert_allclose(J, oracle, rtol=1e-7)


def test_the_filter_update_fuses_the_sensor_information_and_weights(toy):
    model = cv_model(1.0, 0.01)
    g = np.random.default_rng(3)
    B, N, SR, ST = 4, 3, 10.0, 1e-3
    uav = g.uniform(-5e4, 5e4, (B, N, 2))
    target = g.uniform(6e4, 9e4, (B, 2))
    x_pred = np.zeros((B, 4))
    x_pred[:, 0], x_pred[:, 2] = target[:, 0] + 30.0, target[:, 1] - 20.0
    Y_pred = np.tile(np.diag([1e-4, 1e-2, 1e-4, 1e-2]), (B, 1, 1))
    z, _ = sensors.measure(rng.keys_from_seeds(list(range(B))), 0, uav, target, SR, ST, sensor=toy)
    use = np.ones((B, N), bool)
    x, Y, P = filters.fuse(
        x_pred,
        Y_pred,
        uav_xy=uav,
        z=z,
        use=use,
        model=model,
        sigma_r=SR,
        sigma_theta=ST,
        sensor=toy,
        sensor_params={"growth": 3.0},
    )
    for b in range(B):  # the EKF information update by hand: H at the prediction, R with the toy's law
        H, Rinv, nu = [], [], []
        for k in range(N):
            d = x_pred[b, [0, 2]] - uav[b, k]
            rr = np.hypot(*d)
            u = d / rr
            H.append(np.array([[u[0], 0, u[1], 0], [-u[1] / rr, 0, u[0] / rr, 0]]))
            Rinv.append(np.diag([1.0 / (SR * (1.0 + 3.0 * rr / SCALE)) ** 2, 1.0 / ST**2]))
            nu.append([z[b, k, 0] - rr, np.angle(np.exp(1j * (z[b, k, 1] - np.arctan2(d[1], d[0]))))])
        Y_ref = Y_pred[b] + sum(h.T @ ri @ h for h, ri in zip(H, Rinv))
        x_ref = x_pred[b] + np.linalg.solve(Y_ref, sum(h.T @ ri @ v for h, ri, v in zip(H, Rinv, nu)))
        np.testing.assert_allclose(Y[b], Y_ref, rtol=1e-9)
        np.testing.assert_allclose(x[b], x_ref, rtol=1e-12, atol=1e-6)


def test_fim_helpers_and_the_pcrlb_sum_the_sensor_entry(toy):
    uav = np.array([[0.0, 0.0], [3e4, -1e4], [-2e4, 5e4]])
    tgt = np.array([8e4, 7e4])
    J = fim.position_fim(uav, tgt, 10.0, 1e-3, sensor=toy, params={"growth": 0.5})
    oracle = np.zeros((2, 2))
    for p in uav:
        d = tgt - p
        rr, u = np.hypot(*d), d / np.hypot(*d)
        n = np.array([-u[1], u[0]])
        oracle += np.outer(u, u) / (10.0 * (1 + 0.5 * rr / SCALE)) ** 2 + np.outer(n, n) / (1e-3 * rr) ** 2
    np.testing.assert_allclose(J, oracle, rtol=1e-12)
    np.testing.assert_array_equal(
        fim.position_fim(uav, tgt, 10.0, 1e-3), fim.position_fim(uav, tgt, 10.0, 1e-3, sensor="range_bearing")
    )
    # the PCRLB of a World with the toy sensor: one step of the recursion by hand from the prior
    sc = scenarios.get("paper-3uav", sensor=toy, **{"sensor.growth": 0.5})
    w = World(sc, 1)
    w.reset(seeds=[2])
    bound = metrics.PCRLB(w)
    P0 = bound.P[0].copy()
    w.step(np.zeros((1, 3)), np.zeros((1, 3)))
    tr = bound.step()[0]
    m = w.motion_model
    truth = w.truth_state()[0]
    Jn = np.linalg.inv(m.F @ P0 @ m.F.T + m.Q)
    for p in w.uav_pos[0]:
        d = truth[[0, 2]] - p
        rr, u = np.hypot(*d), d / np.hypot(*d)
        n = np.array([-u[1], u[0]])
        Jp = np.outer(u, u) / (sc.sigma_r * (1 + 0.5 * rr / SCALE)) ** 2 + np.outer(n, n) / (sc.sigma_theta * rr) ** 2
        Jn[np.ix_([0, 2], [0, 2])] += Jp
    Pn = np.linalg.inv(Jn)
    assert tr == pytest.approx(Pn[0, 0] + Pn[2, 2], rel=1e-9)


def test_a_sensor_that_cannot_initiate_starts_from_the_cue_and_never_restarts():
    SENSOR_TABLE.register(
        "no_initiation",
        sensors.SENSOR_TABLE["range_bearing"].kernel,
        doc="range/bearing whose single scans may not start a track",
        information=SENSOR_TABLE["range_bearing"].options["information"],
        jacobian=SENSOR_TABLE["range_bearing"].options["jacobian"],
        weights=SENSOR_TABLE["range_bearing"].options["weights"],
        initiates=False,
    )
    try:
        sc = scenarios.get("paper-2uav", sensor="no_initiation", cue_std=5000.0, track_reinit_gated=1)
        w = World(sc, 4)
        w.reset(seeds=[1, 2, 3, 4])
        ref = World(replace(sc, sensor="range_bearing"), 4)
        ref.reset(seeds=[1, 2, 3, 4])
        assert (w.detected == ref.detected).all() and w.detected.all()
        # the cue's information (1/cue_std^2) instead of the scans'
        np.testing.assert_allclose(w.Y[:, 0, 0], 1.0 / 5000.0**2)
        assert ref.Y[0, 0, 0] > 1e-4
        for _ in range(30):
            w.step(np.zeros((4, 2)), np.zeros((4, 2)))
        assert (w.track_status["reinit"] == 0).all()
    finally:
        SENSOR_TABLE.unregister("no_initiation")


def test_sensor_entries_and_parameters_are_refused_clearly(toy):
    with pytest.raises(ValueError, match=r"needs the compiled function\(s\) \['information', 'jacobian', 'weights'\]"):
        SENSOR_TABLE.register("half", _toy_measure, doc="no information")
    with pytest.raises(ValueError, match=r"sensor\.growth=-1.*outside \[0, 100\]"):
        scenarios.get("paper-2uav", sensor=toy, **{"sensor.growth": -1})
    with pytest.raises(ValueError, match="'range_bearing' has no parameter 'growth'"):
        scenarios.get("paper-2uav", **{"sensor.growth": 1})
    with pytest.raises(ValueError, match="sensor=.*must be one of"):
        scenarios.get("paper-2uav", sensor="sonar")


# -- RHO plans with the scenario's sensor (docs/model.md §3.3) -----------------------------------
def _planner(sc, B=2, steps=40, **params):
    w = World(sc, B)
    w.reset(seeds=list(range(B)))
    for _ in range(steps):
        w.act(np.zeros((B, sc.n_uavs, 2)))
    pol = RecedingHorizon(sc, w.motion_model, **params)
    return w, pol, pol.context(TeamPicture.of(w))


def test_the_toy_planning_pair_is_its_information_and_the_exact_derivative(toy):
    def information(r, th):  # the entry's own information (checked above by hand)
        return sensors.position_information(r, th, 25.0, 0.02, sensor=toy, params={"growth": 2.0})

    params = np.array([2.0])
    check_planning_pair(
        _toy_plan_information, _toy_plan_information_vjp, information, params, 100.0**2, 1 / 25.0**2, 1 / 0.02**2
    )


def test_rho_plans_with_the_scenario_sensor_information(toy):
    # oracle: docs/model.md §3.3 literally, Y_{j+1} = (F Y_j^-1 F^T + Q)^-1 + E J_N E^T, J_N the toy's FIM
    sc = scenarios.get("paper-3uav", sensor=toy, **{"sensor.growth": 2.0})
    w, pol, ctx = _planner(sc, closing_weight=0.0)
    u = np.random.default_rng(1).uniform(-1, 1, (2, sc.n_uavs, pol.Np))
    f, _ = pol.objective(u, ctx)
    pts, _ = pol.path(u, ctx["pos0"], ctx["psi0"])
    mm = w.motion_model.power(pol.m)
    i, j = w.motion_model.pos_idx
    team = TeamPicture.of(w)
    Y, x, ref = filters.spd_inverse(team.covariance), team.estimate.copy(), np.zeros(2)
    for step in range(pol.Np):
        x = x @ mm.F.T
        J = np.stack([fim.position_fim(pts[b, :, step], x[b, [i, j]], sc.sigma_r, sc.sigma_theta, sensor=toy,
                                       params={"growth": 2.0}) for b in range(2)])  # fmt: skip
        Y = filters.spd_inverse(mm.F @ filters.spd_inverse(Y) @ mm.F.T + mm.Q)
        Y[:, [i, i, j, j], [i, j, i, j]] += J.reshape(-1, 4)
        ref += -filters.logdet_2x2(filters.position_block(filters.spd_inverse(Y), w.motion_model))
    np.testing.assert_allclose(f, ref, rtol=1e-9, atol=1e-7)
    # and the growth is seen: range_bearing's objective differs
    rb = RecedingHorizon(replace(sc, sensor="range_bearing", sensor_params={}), w.motion_model, closing_weight=0.0)
    assert (np.abs(rb.objective(u, ctx)[0] - f) > 1e-3).all()


@pytest.mark.parametrize("params", [{}, {"min_range": 1.5e5}])  # the second: inside the range clamp
def test_rho_gradient_with_the_scenario_sensor_matches_central_differences(toy, params):
    sc = scenarios.get("paper-3uav", sensor=toy, **{"sensor.growth": 2.0})
    _, pol, ctx = _planner(sc, **params)
    u = np.random.default_rng(7).uniform(-0.95, 0.95, (2, sc.n_uavs, pol.Np))
    _, g = pol.objective(u, ctx, grad=True)
    eps = 1e-6
    # one entry of u moved at a time: only its env's objective moves (the others' differences are 0)
    steps = eps * np.eye(u.size).reshape(-1, *u.shape)
    num = np.array([(pol.objective(u + e, ctx)[0] - pol.objective(u - e, ctx)[0]).sum() for e in steps])
    num = num.reshape(u.shape) / (2 * eps)
    scale = max(np.abs(num).max(), 1e-3)
    assert np.abs(g - num).max() <= 1e-5 * scale + 1e-7, (np.abs(g - num).max(), scale)


def _rho_decisions(sc, steps=80, **params):
    w = World(sc, 2)
    w.reset(seeds=[7, 8])
    pol = RecedingHorizon(sc, w.motion_model, **params)
    pol.reset(0)
    out = []
    for _ in range(steps):
        a = pol.act_batch(w.team())
        out.append((a, pol.last_solve["f"]))
        w.act(a)
    return out


@pytest.mark.parametrize("params", [{}, {"handover": False, "min_range": 1.5e5}])
def test_rho_at_zero_growth_decides_as_with_range_bearing_bit_for_bit(toy, params):
    # the toy's pair goes through the objective's indirect call, range_bearing's is inlined
    base = scenarios.get("paper-3uav")
    ref = _rho_decisions(base, **params)
    got = _rho_decisions(scenarios.get(base, sensor=toy, **{"sensor.growth": 0.0}), **params)
    for (a, f), (b, g) in zip(ref, got):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(f, g)
    grown = _rho_decisions(scenarios.get(base, sensor=toy, **{"sensor.growth": 2.0}), steps=3, **params)
    assert not all(np.array_equal(a, b) for (a, _), (b, _) in zip(ref, grown))


def test_rho_refuses_a_sensor_without_its_planning_pair(toy):
    e = SENSOR_TABLE[toy]
    kw = {k: e.options[k] for k in ("information", "jacobian", "weights")}
    SENSOR_TABLE.register("unplanned", e.kernel, doc="the toy without its planning pair", params=e.params, **kw)
    try:
        sc = scenarios.get("paper-2uav", sensor="unplanned")
        w = World(sc, 1)  # the World measures and fuses with it; RHO cannot plan with it
        with pytest.raises(ValueError, match=r"RHO cannot plan with sensor 'unplanned'.*plan_information_vjp"):
            RecedingHorizon(sc, w.motion_model)
        with pytest.raises(ValueError, match="RHO cannot plan with sensor 'unplanned'"):
            make_policy("rho", w)
    finally:
        SENSOR_TABLE.unregister("unplanned")
    with pytest.raises(ValueError, match="gives plan_information without plan_information_vjp"):
        SENSOR_TABLE.register("half_planned", e.kernel, doc="half", plan_information=_toy_plan_information, **kw)
    assert "half_planned" not in SENSOR_TABLE
