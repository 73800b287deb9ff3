"""RHO plans a mixed team (docs/model.md §3.3): each UAV's scans carry its own sensor entry's
planning information (``baselines.rho_objective.PlanSensor`` with one row per UAV).

The team pictures come from a uniform (range/bearing) World: the planner only reads the
picture, so these tests do not depend on a World flying the mixed team."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from baselines.rho import RecedingHorizon
from baselines.rho_objective import PlanSensor, plan_sensor
from uavtrack_env import scenarios
from uavtrack_env.models import fim
from uavtrack_env.models.sensors import SENSOR_TABLE
from uavtrack_env.team import TeamPicture
from uavtrack_env.world import World

RB, BO, RO = "range_bearing", "bearing_only", "range_only"
MIXED = (RB, BO, RO)


def _picture(name="paper-3uav", B=2, steps=40):
    sc = scenarios.get(name)
    w = World(sc, B)
    w.reset(seeds=list(range(B)))
    for _ in range(steps):
        w.act(np.zeros((B, sc.n_uavs, 2)))
    return w, TeamPicture.of(w)


def _planner(sensor, w, team, **params):
    sc = scenarios.get(w.scenario.name, sensor=sensor)
    pol = RecedingHorizon(sc, w.motion_model, **params)
    return sc, pol, pol.context(team)


@pytest.mark.parametrize("sensor", [RB, BO])
def test_a_uniform_team_said_per_uav_plans_bit_for_bit_as_said_once(sensor):
    # the per-UAV rows (each UAV's pair called through its address) against the team's one row
    # (range_bearing inlined, bearing_only called once cast): the same numbers, bit for bit
    w, team = _picture()
    _, pol, ctx = _planner(sensor, w, team)
    rec = pol.sensor
    assert rec.funcs.shape == (1, 4) and rec.inline == (sensor == RB)
    u = np.random.default_rng(3).uniform(-1, 1, (2, 3, pol.Np))
    f, g = pol.objective(u, ctx, grad=True)
    pol.sensor = PlanSensor(False, np.tile(rec.funcs, (3, 1)), np.tile(rec.params, (3, 1)), rec.a, rec.inv_st2)
    f2, g2 = pol.objective(u, ctx, grad=True)
    np.testing.assert_array_equal(f, f2)
    np.testing.assert_array_equal(g, g2)
    # and a tuple of one name repeated is the name
    same, _ = plan_sensor(SimpleNamespace(sensor=(sensor,) * 3, sensor_params={}, sigma_r=10.0, sigma_theta=1e-3))
    assert same.funcs.shape == (1, 4) and same.inline == (sensor == RB)


def _information_form(pol, w, team, pts, sensor):
    # docs/model.md §3.3 literally, env by env: Y_{j+1} = (F Y_j^-1 F^T + Q)^-1 + E J_N E^T with
    # explicit inverses, J_N fim.position_fim's sum of each UAV's own entry's information
    mm = w.motion_model.power(pol.m)
    pos = list(w.motion_model.pos_idx)
    sc = pol.scenario
    out = []
    for b in range(len(pts)):
        Y, x, total = np.linalg.inv(team.covariance[b]), team.estimate[b], 0.0
        for step in range(pol.Np):
            x = mm.F @ x
            Y = np.linalg.inv(mm.F @ np.linalg.inv(Y) @ mm.F.T + mm.Q)
            Y[np.ix_(pos, pos)] += fim.position_fim(pts[b, :, step], x[pos], sc.sigma_r, sc.sigma_theta, sensor=sensor)
            total -= np.log(np.linalg.det(np.linalg.inv(Y)[np.ix_(pos, pos)]))
        out.append(total)
    return np.array(out)


def test_the_mixed_objective_is_the_recursion_with_each_uavs_own_information():
    w, team = _picture()
    _, pol, ctx = _planner(MIXED, w, team, closing_weight=0.0)
    assert pol.sensor.funcs.shape == (3, 4) and not pol.sensor.inline
    u = np.random.default_rng(1).uniform(-1, 1, (2, 3, pol.Np))
    f, _ = pol.objective(u, ctx)
    pts, _ = pol.path(u, ctx["pos0"], ctx["psi0"])
    np.testing.assert_allclose(f, _information_form(pol, w, team, pts, MIXED), rtol=1e-8, atol=1e-6)
    # each UAV's sensor is seen: the team's of any one entry differs
    for one in (RB, BO, RO):
        _, other, _ = _planner(one, w, team, closing_weight=0.0)
        assert (np.abs(other.objective(u, ctx)[0] - f) > 1e-3).all()


@pytest.mark.parametrize("params", [{}, {"min_range": 1.5e5}])  # the second: inside the range clamp
def test_the_mixed_gradient_matches_central_differences(params):
    # directional derivatives along random directions: (f(u + h v) - f(u - h v)) / 2h = g . v per env
    w, team = _picture()
    _, pol, ctx = _planner((BO, RB, BO), w, team, **params)
    rng = np.random.default_rng(7)
    u = rng.uniform(-0.95, 0.95, (2, 3, pol.Np))
    _, g = pol.objective(u, ctx, grad=True)
    h = 1e-6
    for v in rng.normal(size=(12,) + u.shape):
        fd = (pol.objective(u + h * v, ctx)[0] - pol.objective(u - h * v, ctx)[0]) / (2 * h)
        exact = (g * v).sum(axis=(1, 2))
        scale = np.abs(g).sum(axis=(1, 2)) * np.abs(v).max() + 1e-3
        assert (np.abs(fd - exact) <= 1e-6 * scale + 1e-7).all(), (fd, exact)


def test_a_mixed_plan_is_never_worse_than_its_warm_starts():
    w, team = _picture(steps=60)
    _, pol, _ = _planner((RB, BO, BO), w, team, warm_starts=("straight", "pursuit"))
    pol.plan(team)
    s = pol.last_solve
    assert (s["f"] >= s["f_start"]).all() and np.isfinite(s["f"]).all()


def test_a_sensor_without_a_planning_pair_in_the_list_is_refused_naming_it():
    e = SENSOR_TABLE[RB]
    kw = {k: e.options[k] for k in ("information", "jacobian", "weights")}
    SENSOR_TABLE.register("unplanned_mixed", e.kernel, doc="range/bearing without RHO's pair", **kw)
    try:
        sc = scenarios.get("paper-3uav", sensor=(RB, "unplanned_mixed", BO))
        w, _ = _picture(steps=0)
        with pytest.raises(ValueError, match=r"RHO cannot plan with sensor 'unplanned_mixed'.*\(UAV 1 of the sensors"):
            RecedingHorizon(sc, w.motion_model)
    finally:
        SENSOR_TABLE.unregister("unplanned_mixed")
    # per-UAV sensors plan with each entry's defaults: parameters are refused, naming them
    with pytest.raises(ValueError, match=r"sensor_params=\{'growth': 1.0\} with a sensor per UAV"):
        plan_sensor(SimpleNamespace(sensor=(RB, BO), sensor_params={"growth": 1.0}, sigma_r=10.0, sigma_theta=1e-3))
