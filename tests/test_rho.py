"""RHO (docs/model.md §3.3): objective and gradient, warm starts, robustness to bad starts, env faces."""

from __future__ import annotations

import importlib.util
from dataclasses import replace

import numpy as np
import pytest

import uavtrack_env
from baselines import policy_class
from baselines.rho import RecedingHorizon
from uavtrack_env import scenarios
from uavtrack_env.models import filters, kinematics, sensors
from uavtrack_env.team import TeamPicture
from uavtrack_env.world import World

HAS_FEEDBACK = importlib.util.find_spec("baselines.feedback") is not None


def _world(name, B=2, steps=50, seeds=None, **overrides):
    sc = scenarios.get(name, **overrides)
    w = World(sc, num_envs=B)
    w.reset(seeds=seeds or list(range(B)))
    for _ in range(steps):
        w.act(np.zeros((B, sc.n_uavs, 2)))
    return sc, w


def _flee(policy, team):
    """A deliberately bad warm start: every UAV turns to fly straight away from the estimate."""
    ctx = policy.context(team)
    return policy.rollout(
        ctx, lambda pos, psi, tgt, j: np.arctan2(pos[..., 1] - tgt[:, None, 1], pos[..., 0] - tgt[:, None, 0])
    )


def _ranges(w):
    d = w.uav_pos - w.target_xy[:, None, :]
    return np.hypot(d[..., 0], d[..., 1])


# -- the model inside the objective ----------------------------------------------------
def test_path_matches_the_simulator_kinematics():
    sc, w = _world("paper-3uav", B=2, steps=0)
    pol = RecedingHorizon(sc, w.motion_model)
    u = np.random.default_rng(0).uniform(-1, 1, (2, 3, pol.Np))
    pts, _ = pol.path(u, w.uav_pos, w.uav_heading)
    pos, hd = w.uav_pos.copy(), w.uav_heading.copy()
    frac = kinematics.fraction_from_speed(sc.v_cruise, sc.v_min, sc.v_max)
    for k in range(pol.Np * pol.m):
        pos, hd, _ = kinematics.step(
            pos, hd, u[..., k // pol.m], frac, dt=sc.dt, omega_max=sc.omega_max, v_min=sc.v_min, v_max=sc.v_max
        )
        if (k + 1) % pol.m == 0:
            np.testing.assert_allclose(pts[..., (k + 1) // pol.m - 1, :], pos, rtol=0, atol=1e-7)


@pytest.mark.parametrize("name", ["paper-2uav", "maneuver-2uav"])
def test_information_part_matches_the_information_form(name):
    # oracle: docs/model.md §3.3 literally, Y_{j+1} = (F Y_j^-1 F^T + Q)^-1 + E J_N E^T with explicit inverses
    sc, w = _world(name, B=2, steps=40)
    pol = RecedingHorizon(sc, w.motion_model, closing_weight=0.0)
    team = TeamPicture.of(w)
    ctx = pol.context(team)
    u = np.random.default_rng(1).uniform(-1, 1, (2, sc.n_uavs, pol.Np))
    parts = {}
    f, _ = pol.objective(u, ctx, parts=parts)
    np.testing.assert_allclose(f, parts["info"])
    pts, _ = pol.path(u, ctx["pos0"], ctx["psi0"])
    Fm, Qm = w.motion_model.power(pol.m).F, w.motion_model.power(pol.m).Q
    i, j = w.motion_model.pos_idx
    Y = filters.spd_inverse(team.covariance)
    x = team.estimate.copy()
    ref = np.zeros(2)
    for step in range(pol.Np):
        x = x @ Fm.T
        r, th = sensors.range_bearing(pts[:, :, step], x[:, [i, j]])
        J = sensors.position_information(r, th, sc.sigma_r, sc.sigma_theta).sum(axis=1)
        Y = filters.spd_inverse(Fm @ filters.spd_inverse(Y) @ Fm.T + Qm)
        Y[:, [i, i, j, j], [i, j, i, j]] += J.reshape(-1, 4)
        ref += -filters.logdet_2x2(filters.position_block(filters.spd_inverse(Y), w.motion_model))
    np.testing.assert_allclose(f, ref, rtol=1e-9, atol=1e-7)


@pytest.mark.parametrize(
    "name,steps", [("paper-2uav", 60), ("paper-4uav", 60), ("maneuver-2uav", 60), ("paper-4uav", 900)]
)
def test_gradient_matches_central_differences(name, steps):
    # steps=900 with 45 degree headings brings the UAVs within a few km, where the range
    # penalty and the 1/r^2 bearing information are active
    sc, w = _world(name, B=2, steps=steps)
    pol = RecedingHorizon(sc, w.motion_model)
    ctx = pol.context(TeamPicture.of(w))
    rng = np.random.default_rng(7)
    eps = 1e-6
    for _ in range(3):
        u = rng.uniform(-0.95, 0.95, (2, sc.n_uavs, pol.Np))
        _, g = pol.objective(u, ctx, grad=True)
        num = np.zeros_like(u)
        for idx in np.ndindex(u.shape):
            up, um = u.copy(), u.copy()
            up[idx] += eps
            um[idx] -= eps
            num[idx] = (pol.objective(up, ctx)[0][idx[0]] - pol.objective(um, ctx)[0][idx[0]]) / (2 * eps)
        scale = max(np.abs(num).max(), 1e-3)
        assert np.abs(g - num).max() <= 1e-5 * scale + 1e-7, (np.abs(g - num).max(), scale)


def test_no_nan_when_a_uav_sits_on_the_estimate():
    sc, w = _world("paper-2uav", B=1, steps=5)
    pol = RecedingHorizon(sc, w.motion_model)
    team = TeamPicture.of(w)
    est = team.estimate[0, list(w.motion_model.pos_idx)]
    states = team.uav_states.copy()
    states[0, 0, :2] = est  # on the estimate
    states[0, 1, :2] = est + [30.0, -20.0]  # inside the range clamp
    team = replace(team, uav_states=states)
    ctx = pol.context(team)
    for u in (np.zeros((1, 2, pol.Np)), np.random.default_rng(3).uniform(-1, 1, (1, 2, pol.Np))):
        f, g = pol.objective(u, ctx, grad=True)
        assert np.isfinite(f).all() and np.isfinite(g).all()
    # a plan whose target estimate the UAV crosses exactly at a planning point
    ctx2 = dict(ctx)
    pts, _ = pol.path(np.zeros((1, 2, pol.Np)), ctx["pos0"], ctx["psi0"])
    ctx2["target"] = np.repeat(pts[:, :1, 3:4, :], pol.Np, axis=2)[:, 0]
    f, g = pol.objective(np.zeros((1, 2, pol.Np)), ctx2, grad=True)
    assert np.isfinite(f).all() and np.isfinite(g).all()
    # inside the clamp the gradient is still the exact one
    ctx2["target"] = ctx2["target"] + np.array([20.0, -10.0])
    u = np.zeros((1, 2, pol.Np))
    _, g = pol.objective(u, ctx2, grad=True)
    num = np.zeros_like(u)
    for idx in np.ndindex(u.shape):
        up, um = u.copy(), u.copy()
        up[idx] += 1e-6
        um[idx] -= 1e-6
        num[idx] = (pol.objective(up, ctx2)[0][0] - pol.objective(um, ctx2)[0][0]) / 2e-6
    assert np.abs(g - num).max() <= 1e-5 * np.abs(num).max() + 1e-7
    with np.errstate(all="raise"):
        u = pol.plan(team)
    assert np.isfinite(u).all() and np.abs(u).max() <= 1.0


# -- the solver and its warm starts ----------------------------------------------------------
def test_plan_is_never_worse_than_its_warm_starts():
    sc, w = _world("paper-3uav", B=4, steps=30)
    rng = np.random.default_rng(11)
    guesses = [
        lambda p, t: rng.uniform(-1, 1, (4, 3, p.Np)),
        _flee,
        lambda p, t: np.ones((4, 3, p.Np)),
        lambda p, t: -np.ones((4, 3, p.Np)),
    ]
    pol = RecedingHorizon(sc, w.motion_model, warm_starts=("feedback", "pursuit", "straight", *guesses), maxiter=5)
    team = TeamPicture.of(w)
    ctx = pol.context(team)
    u = pol.plan(team)
    f = pol.objective(u, ctx)[0]
    best = np.max(np.stack(list(pol.last_solve["candidates"].values())), axis=0)
    assert (f >= best - 1e-12).all()
    np.testing.assert_allclose(f, pol.last_solve["f"])
    # and over an episode, with the shifted plan among the starts
    pol = RecedingHorizon(sc, w.motion_model, replan_every=5)
    for _ in range(60):
        team = TeamPicture.of(w)
        w.act(pol.act_batch(team))
        if pol.last_solve:
            cand = np.max(np.stack(list(pol.last_solve["candidates"].values())), axis=0)
            assert (pol.last_solve["f"] >= cand - 1e-12).all()


def test_shift_keeps_the_old_headings_at_the_new_planning_points():
    sc, w = _world("paper-2uav", B=3, steps=0)
    pol = RecedingHorizon(sc, w.motion_model)
    u = np.random.default_rng(5).uniform(-1, 1, (3, 2, pol.Np))
    np.testing.assert_allclose(pol.shift(u, np.zeros(3, int)), u, rtol=0, atol=1e-15)
    one = pol.shift(u, np.full(3, pol.m))
    np.testing.assert_allclose(one[..., :-1], u[..., 1:], rtol=0, atol=1e-15)
    np.testing.assert_allclose(one[..., -1], u[..., -1], rtol=0, atol=1e-15)
    age = np.array([1, 7, 23])
    s = pol.shift(u, age)
    for b, e in enumerate(age):
        # heading change accumulated by the old plan between now and each new planning point
        old = np.repeat(u[b], pol.m, axis=-1)
        old = np.concatenate([old, np.repeat(u[b, :, -1:], pol.Np * pol.m, axis=-1)], axis=-1)
        want = np.cumsum(old[:, e : e + pol.Np * pol.m], axis=-1)[:, pol.m - 1 :: pol.m]
        np.testing.assert_allclose(np.cumsum(s[b] * pol.m, axis=-1), want, atol=1e-12)


@pytest.mark.skipif(not HAS_FEEDBACK, reason="baselines.feedback not available")
def test_feedback_warm_start_is_used_and_leaves_its_latches_alone():
    sc, w = _world("paper-3uav", B=2, steps=0)
    pol = RecedingHorizon(sc, w.motion_model, replan_every=10)
    w.act(pol.act_batch(w.team()))
    assert "feedback" in pol.last_solve["candidates"]
    ref = policy_class("feedback")(sc, w.motion_model)
    for _ in range(200):
        team = TeamPicture.of(w)
        ref.act_batch(team)
        w.act(pol.act_batch(team))
    # the shadow guidance saw the same real pictures as a plain FeedbackGuidance: same stage latch
    np.testing.assert_array_equal(pol.feedback_guidance.stage2(TeamPicture.of(w)), ref.stage2(TeamPicture.of(w)))
    assert np.isfinite(pol.last_solve["candidates"]["feedback"]).all()


def test_replan_interval_and_plan_following():
    sc, w = _world("paper-2uav", B=1, steps=0)
    pol = RecedingHorizon(sc, w.motion_model, replan_every=15, step_multiple=10)
    acts = []
    for _ in range(30):
        a = pol.act_batch(w.team())
        acts.append(a)
        if len(acts) == 1:
            plan = pol.current_plan
        if len(acts) == 15:
            assert len(pol.plan_latency_s) == 1
        w.act(a)
    assert len(pol.plan_latency_s) == 2  # at steps 0 and 15
    for k in range(15):
        np.testing.assert_allclose(acts[k][0, :, 0], plan[0, :, k // 10])
    speed = kinematics.speed_from_fraction(acts[3][0, :, 1], sc.v_min, sc.v_max)
    np.testing.assert_allclose(speed, sc.v_cruise)
    # a new episode (time back at 0) plans afresh
    w.reset(seeds=[1])
    pol.act_batch(w.team())
    assert len(pol.plan_latency_s) == 3 and "shift" not in pol.last_solve["candidates"]


def test_batched_envs_reset_independently():
    sc, w = _world("paper-2uav", B=3, steps=0)
    pol = RecedingHorizon(sc, w.motion_model, replan_every=10)
    for _ in range(25):
        w.act(pol.act_batch(w.team()))
    w.reset(seeds=[9], mask=np.array([False, True, False]))
    a = pol.act_batch(w.team())
    assert a.shape == (3, 2, 2) and np.isfinite(a).all()
    np.testing.assert_array_equal(pol.plan_step, [20, 0, 20])


def test_parameter_validation():
    sc = scenarios.get("paper-2uav")
    model = World(sc).motion_model
    for bad in (
        {"horizon_steps": 0},
        {"step_multiple": 1.5},
        {"replan_every": 0},
        {"tol": 0.0},
        {"maxiter": -1},
        {"closing_weight": -1.0},
        {"closing_cos": 1.5},
        {"handover": "yes"},
        {"standoff": -1.0},
        {"warm_starts": ("nope",)},
        {"min_range": -5.0},
        {"horizon_steps": 100_000},
        {"horizon_steps": 100, "step_multiple": 1000},
    ):
        with pytest.raises(ValueError):
            RecedingHorizon(sc, model, **bad)


# -- behaviour over episodes ----------------------------------------------------------------
def _episode(pol, w):
    r0 = _ranges(w)[0].copy()
    rmax = r0.copy()
    for _ in range(w.scenario.n_steps):
        w.act(pol.act_batch(w.team()))
        rmax = np.maximum(rmax, _ranges(w)[0])
    return r0, _ranges(w)[0], rmax


def test_closes_in_when_the_uavs_start_heading_away():
    sc, w = _world("paper-2uav", B=1, steps=0, uav_heading0=np.deg2rad(225.0))
    pol = RecedingHorizon(sc, w.motion_model, replan_every=10)
    r0, r1, _ = _episode(pol, w)
    assert (r1 < 0.6 * r0).all(), (r0, r1)


def test_closes_in_from_a_warm_start_that_flies_away():
    # the trap of the paper's Fig. 12: the bearings already 90 degrees apart, both UAVs heading
    # away, and the only warm starts the shifted plan and a plan that keeps fleeing
    starts = ((-30_000.0, 80_000.0), (80_000.0, -30_000.0))
    sc, w = _world("paper-2uav", B=1, steps=0, uav_starts=starts, uav_heading0=np.deg2rad(225.0))
    pol = RecedingHorizon(sc, w.motion_model, replan_every=10, warm_starts=("shift", _flee))
    r0, r1, rmax = _episode(pol, w)
    assert (r1 < 0.5 * r0).all(), (r0, r1)
    assert (rmax < r0 + 5_000.0).all(), rmax


def test_information_alone_is_myopic():
    # why closing_weight exists: without it the 90 s look-ahead prefers keeping a formed
    # geometry over turning back, and the same trap flies away (what the paper's Fig. 12 shows)
    starts = ((-30_000.0, 80_000.0), (80_000.0, -30_000.0))
    sc, w = _world("paper-2uav", B=1, steps=0, uav_starts=starts, uav_heading0=np.deg2rad(225.0), horizon=600.0)
    pol = RecedingHorizon(sc, w.motion_model, replan_every=10, closing_weight=0.0, warm_starts=("shift", _flee))
    r0, r1, _ = _episode(pol, w)
    assert (r1 > r0 + 30_000.0).all(), (r0, r1)


def test_approaches_inside_its_closing_cone_and_forms_the_geometry_before_feedback():
    """From the paper's starts every UAV closes at about half its speed (the cone's edge, cos 60
    degrees) or faster while the bearings spread to 90 degrees sooner than feedback guidance
    spreads them (the paper's §5.1 claim)."""
    from baselines.feedback import FeedbackGuidance
    from baselines.metrics import formation_error, time_to_formation
    from uavtrack_env.models.fim import bearing_separations

    times = {}
    for cls in (RecedingHorizon, FeedbackGuidance):
        sc, w = _world("paper-2uav", B=2, steps=0, seeds=[1000, 1001], horizon=1200.0)
        pol = cls(sc, w.motion_model)
        r0 = _ranges(w).copy()
        err = []
        for k in range(sc.n_steps):
            w.act(pol.act_batch(w.team()))
            err.append(formation_error(bearing_separations(w.uav_pos, w.target_xy)))
            if k + 1 == 800 and cls is RecedingHorizon:
                # the cone is a penalty, not a wall: the slowest UAV here averages 0.44 v
                assert (_ranges(w) < r0 - 0.4 * sc.v_cruise * 800.0).all(), (r0, _ranges(w))
        times[cls.__name__] = np.nan_to_num(time_to_formation(np.stack(err, axis=-1), sc.dt), nan=np.inf)
    assert (times["RecedingHorizon"] < times["FeedbackGuidance"] - 100.0).all(), times


def test_hands_over_to_the_orbit_and_stops_planning():
    """Inside R0 = 20 km of the estimate a UAV flies the LGVF orbit for the rest of the episode
    (it never enters the 15 km keep-out radius), and an env whose UAVs all handed over plans no more."""
    starts = ((60_000.0, 60_000.0), (100_000.0, 60_000.0))  # 28 km from the target
    sc, w = _world("paper-2uav", B=1, steps=0, uav_starts=starts, horizon=900.0)
    pol = RecedingHorizon(sc, w.motion_model, replan_every=10)
    closest = np.inf
    for _ in range(sc.n_steps):
        w.act(pol.act_batch(w.team()))
        closest = min(closest, _ranges(w).min())
    assert pol.handed.all() and closest > 17_000.0, (pol.handed, closest)
    assert abs(_ranges(w) - 20_000.0).max() < 1_500.0, _ranges(w)
    assert len(pol.plan_latency_s) < sc.n_steps / 10 - 20  # planning stopped once both were on the orbit
    off = RecedingHorizon(sc, w.motion_model, handover=False)
    assert off.handed is None


@pytest.mark.parametrize("name", ["paper-2uav", "paper-3uav", "paper-4uav", "maneuver-2uav"])
def test_runs_through_the_pettingzoo_adapter(name):
    env = uavtrack_env.parallel_env(name, horizon=30)
    pol = policy_class("rho").from_env(env)
    obs, infos = env.reset(seed=3)
    pol.reset(seed=3)
    steps = 0
    while env.agents:
        actions = pol.act(obs, infos)
        assert set(actions) == set(env.agents)
        for a in actions.values():
            assert a.shape == (2,) and a.dtype == np.float32 and np.all(np.abs(a) <= 1.0)
        obs, rew, term, trunc, infos = env.step(actions)
        steps += 1
    assert steps == 30
    assert np.isfinite(pol.median_latency_us()) and pol.median_latency_us() > 0
    assert len(pol.plan_latency_s) == 30


@pytest.mark.slow
def test_decision_latency_budget():
    # docs/model.md §3.3 / the benchmark's target: <= 20 ms per team decision at N = 4, Np = 9, m = 10
    sc, w = _world("paper-4uav", B=1, steps=0)
    pol = RecedingHorizon(sc, w.motion_model)
    for _ in range(300):
        w.act(pol.act_batch(w.team()))
    assert pol.median_latency_us() <= 20_000.0, pol.median_latency_us()


@pytest.mark.parametrize("maxiter", [60, 3])
def test_direct_solver_replays_scipy_minimize_bit_for_bit(monkeypatch, maxiter):
    """``rho.lbfgsb_unit_box`` against scipy's own ``minimize(method="L-BFGS-B")`` on the box,
    the oracle it replays: the same plans, iterations, evaluations and message, to the last bit
    (``maxiter=3`` stops on the iteration cap)."""
    import copy

    from baselines import rho

    if not rho.DIRECT_LBFGSB:
        pytest.skip("this scipy goes through minimize itself")
    sc, w = _world("paper-4uav", B=3, steps=40)
    pol = RecedingHorizon(sc, w.motion_model, maxiter=maxiter)
    for _ in range(3):  # a previous plan, so the shifted warm start is among the candidates
        w.act(pol.act_batch(TeamPicture.of(w)))
    team = TeamPicture.of(w)
    prev = (pol.current_plan, np.full(3, 1), np.ones(3, dtype=bool))
    got = {}
    for direct in (True, False):
        monkeypatch.setattr(rho, "DIRECT_LBFGSB", direct)
        p = copy.deepcopy(pol)
        got[direct] = (p.plan(team, prev), p.last_solve)
    (u1, s1), (u0, s0) = got[True], got[False]
    assert np.array_equal(u1, u0)
    assert (s1["nit"], s1["nfev"], s1["message"]) == (s0["nit"], s0["nfev"], s0["message"])
    assert np.array_equal(s1["f"], s0["f"])
    if maxiter == 3:
        assert s1["nit"] == 3 and "ITERATIONS REACHED LIMIT" in s1["message"]
