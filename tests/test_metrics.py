"""docs/model.md §4 metrics against hand-computed values and closed forms."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from scipy import stats

from baselines import metrics
from baselines.evaluation import EpisodeSpec, run_episodes
from baselines.policy import Policy
from uavtrack_env import World, scenarios


def test_rmse_entropy_nees_by_hand():
    sq = np.array([[1.0, 4.0], [9.0, 16.0]])
    np.testing.assert_allclose(metrics.rmse(sq), [np.sqrt(5.0), np.sqrt(10.0)])
    P = np.diag([4.0, 9.0])
    assert metrics.entropy(P) == pytest.approx(0.5 * (2 * np.log(2 * np.pi * np.e) + np.log(36.0)))
    # a 2-D standard normal: H = ln(2 pi e)
    assert metrics.entropy(np.eye(2)) == pytest.approx(np.log(2 * np.pi * np.e))
    assert metrics.nees(np.array([2.0, 3.0]), P) == pytest.approx(4 / 4 + 9 / 9)
    A = np.array([[2.0, 0.5], [0.5, 1.0]])
    e = np.array([0.3, -0.7])
    assert metrics.nees(e, A) == pytest.approx(e @ np.linalg.inv(A) @ e)


def test_nees_band_is_chi2():
    lo, hi = metrics.nees_band(1, 2)
    assert (lo, hi) == pytest.approx((0.05064, 7.3778), rel=1e-3)
    lo, hi = metrics.nees_band(200, 4)
    assert lo == pytest.approx(stats.chi2.ppf(0.025, 800) / 200)
    assert lo < 4 < hi and hi - lo < 1.0


def test_formation_error_and_time():
    # 3 UAVs at the fan optimum (-60, 0, +60 deg) and one 10 deg off
    def delta(phis):
        d = np.abs(np.angle(np.exp(1j * (np.subtract.outer(phis, phis)))))
        return d

    ok = delta(np.radians([-60.0, 0.0, 60.0]))
    off = delta(np.radians([-60.0, 10.0, 60.0]))
    assert metrics.formation_error(ok) == pytest.approx(0.0, abs=1e-12)
    assert np.degrees(metrics.formation_error(off)) == pytest.approx(10.0)
    # paper's 4-UAV layout: two pairs 90 deg apart
    four = delta(np.radians([-45.0, 45.0, -45.0, 45.0]))
    assert metrics.formation_error(four) == pytest.approx(0.0, abs=1e-12)
    # the LGVF orbit's regular polygon is optimal too (docs/model.md §2), the 2-UAV line at 180 deg is not
    tri = delta(np.radians([0.0, 120.0, 240.0]))
    assert metrics.formation_error(tri) == pytest.approx(0.0, abs=1e-12)
    assert np.degrees(metrics.formation_error(delta(np.radians([0.0, 180.0])))) == pytest.approx(90.0)
    err = np.radians([[20.0, 6.0, 4.0, 3.0], [9.0, 8.0, 7.0, 6.0]])
    ttf = metrics.time_to_formation(err, dt=1.0)
    assert ttf[0] == 3.0 and np.isnan(ttf[1])


class Hover(Policy):
    """Keeps still (needs a scenario with v_min = 0)."""

    def decide(self, team, obs):
        return np.tile([0.0, -1.0], team["uav_states"].shape[:2] + (1,))


def test_pcrlb_matches_batch_fisher_information(monkeypatch):
    """Stationary UAVs, a deterministic CV target (Q = 0): the PCRLB recursion must equal the
    batch Fisher information of a linear regression, J_k = F^-kT J_0 F^-k + sum_j F^-(k-j)T M_j F^-(k-j)."""
    sc = scenarios.get(
        "paper-2uav", v_min=0.0, v_cruise=0.0, v_max=1.0, q_cv=0.0, horizon=40, target_xy0=(30_000.0, 20_000.0)
    )
    w = World(sc, 1)
    w.reset(seeds=[0])
    bound = metrics.PCRLB(w)
    J0 = np.linalg.inv(bound.P[0])
    F = w.motion_model.F
    Finv = np.linalg.inv(F)
    traces, Ms = [], []
    for _ in range(40):
        w.step(np.zeros((1, 2)), -np.ones((1, 2)))
        traces.append(bound.step()[0])
        from uavtrack_env.models.sensors import position_information, range_bearing

        r, th = range_bearing(w.uav_pos, w.target_xy)
        Jp = position_information(r, th, sc.sigma_r, sc.sigma_theta).sum(axis=1)[0]
        M = np.zeros((4, 4))
        M[np.ix_([0, 2], [0, 2])] = Jp
        Ms.append(M)
    for k in (1, 10, 40):
        Fk = np.linalg.matrix_power(Finv, k)
        J = Fk.T @ J0 @ Fk
        for j in range(1, k + 1):
            G = np.linalg.matrix_power(Finv, k - j)
            J += G.T @ Ms[j - 1] @ G
        C = np.linalg.inv(J)
        assert traces[k - 1] == pytest.approx(C[0, 0] + C[2, 2], rel=1e-8)


def test_run_episodes_series_consistent_with_world(monkeypatch):
    import sys
    import types

    mod = types.ModuleType("hover_mod")
    mod.Hover = Hover
    monkeypatch.setitem(sys.modules, "hover_mod", mod)
    spec = EpisodeSpec(
        "hover_mod:Hover", "paper-2uav", overrides={"v_min": 0.0, "v_cruise": 0.0, "v_max": 1.0, "horizon": 30}
    )
    res = run_episodes(spec, [3, 4])
    s = res["series"]
    assert s["pos_sq"].shape == (2, 30)
    w = World(spec.build_scenario(), 2)
    w.reset(seeds=[3, 4])
    for _ in range(30):
        w.step(np.zeros((2, 2)), -np.ones((2, 2)))
    err = w.x - w.truth_state()
    np.testing.assert_allclose(s["pos_sq"][:, -1], err[:, 0] ** 2 + err[:, 2] ** 2)
    np.testing.assert_allclose(s["entropy"][:, -1], metrics.entropy(w.P))
    np.testing.assert_allclose(res["tracks"]["uav"][-1], w.uav_pos[0])
    summary = metrics.summarise(s, 1.0, 4)
    assert summary["trials"] == 2 and summary["efficiency"] > 0


class Straight(Policy):
    """Holds every UAV's heading at cruise speed: a scripted fly-over when aimed past the target."""

    def decide(self, team, obs):
        return self.command(team, team["uav_states"][..., 2])


def test_rule_distances_brute_force():
    rng = np.random.default_rng(1)
    uav, tgt = rng.normal(size=(5, 3, 2)) * 1e3, rng.normal(size=(5, 2)) * 1e3
    r, sep = metrics.rule_distances(uav, tgt)
    for b in range(5):
        assert r[b] == pytest.approx(min(np.linalg.norm(uav[b, i] - tgt[b]) for i in range(3)))
        assert sep[b] == pytest.approx(min(np.linalg.norm(uav[b, i] - uav[b, j]) for i in range(3) for j in range(i)))
    assert np.isinf(metrics.rule_distances(uav[:, :1], tgt)[1]).all()
    rec = metrics.rule_record(np.array([9.0, 4.0, 6.0, 3.0]), np.array([7.0, 5.0, 8.0, 9.0]), dt=2.0, standoff=5.0)
    assert rec == {
        "min_range_m": 3.0,
        "min_separation_m": 5.0,
        "time_inside_s": 4.0,
        "standoff_violation": True,
        "violation": True,
    }
    assert metrics.rule_record(np.array([1.0]), np.array([np.inf]), dt=1.0, standoff=0.0)["violation"] is False


def test_arrival_record_by_hand():
    """Arrival time, the farthest UAV at the window's end and at the horizon, time outside the corridor."""
    far = np.array([50.0, 40.0, 30.0, 20.0, 25.0])  # steps at t = 2, 4, 6, 8, 10 s
    excess = np.array([-1.0, 2.0, 3.0, -4.0, -5.0])
    # the same keep-out series (every UAV 100 m out, alone) under each arrival case
    rule = functools.partial(metrics.rule_record, np.full(5, 100.0), np.full(5, np.inf), dt=2.0)
    rec = rule(standoff=10.0, max_range=far, corridor_excess=excess, arrival_radius=30.0, window_end=4.0)
    assert rec["arrival_time_s"] == 6.0 and rec["far_range_window_m"] == 40.0 and rec["far_range_end_m"] == 25.0
    assert rec["time_outside_s"] == 4.0 and rec["arrival_violation"] and rec["violation"]
    assert not rec["standoff_violation"]
    never = rule(standoff=10.0, max_range=far + 100, corridor_excess=-np.ones(5), arrival_radius=30.0)
    assert never["arrival_time_s"] is None and not never["violation"] and never["far_range_window_m"] == 125.0
    # no rule (radius 0): never a violation, whatever the excess
    off = rule(standoff=0.0, max_range=far, corridor_excess=excess, arrival_radius=0.0)
    assert not off["arrival_violation"] and off["time_outside_s"] == 0.0 and off["arrival_time_s"] is None


def test_corridor_by_hand_and_compiled_twin():
    from uavtrack_env import rules, scenarios

    sc = scenarios.get("paper-2uav", arrival_radius=35e3, arrival_slack=0.35, arrival_grace=400.0, arrival_closing=0.5)
    r0 = np.array([100e3, 113e3])
    # before the grace ends: (1 + s) r0; then closing at 0.5 * 110 m/s; never below the radius
    np.testing.assert_allclose(rules.corridor(r0, 300.0, sc), 1.35 * r0)
    np.testing.assert_allclose(rules.corridor(r0, 1400.0, sc), 1.35 * r0 - 55.0 * 1000.0)
    np.testing.assert_allclose(rules.corridor(r0, 1e5, sc), [35e3, 35e3])
    for t in (0.0, 399.0, 800.0, 1500.0, 5000.0):
        for r in r0:
            assert rules.corridor_one(r, t, 35e3, 0.35, 400.0, 0.5, 110.0) == rules.corridor(r, t, sc)


def test_episode_rms_window():
    sq = np.array([[1.0, 4.0, 9.0, 16.0]])  # errors at t = 1, 2, 3, 4 s
    np.testing.assert_allclose(metrics.episode_rms(sq, 1.0, (0.0, 2.0)), [np.sqrt(2.5)])
    np.testing.assert_allclose(metrics.episode_rms(sq, 1.0, (2.0, None)), [np.sqrt(12.5)])
    with pytest.raises(ValueError, match="holds no step"):
        metrics.episode_rms(sq, 1.0, (10.0, 20.0))


def test_violation_metrics_on_a_scripted_fly_over(monkeypatch):
    """Two UAVs fly due east past a still target: closest range, chord time and spacing are geometry."""
    import sys
    import types

    mod = types.ModuleType("flyover_mod")
    mod.Straight = Straight
    monkeypatch.setitem(sys.modules, "flyover_mod", mod)
    d, R, v = 2_000.0, 5_000.0, 110.0
    ov = {
        "uav_starts": ((-20_000.0, d), (-20_000.0, -3_000.0)),
        "uav_heading0": 0.0,
        "target_xy0": (0.0, 0.0),
        "target_speed": 0.0,
        "q_cv": 0.0,
        "horizon": 400.0,
        "standoff": R,
    }
    res = run_episodes(EpisodeSpec("flyover_mod:Straight", "paper-2uav", overrides=ov), [7])
    from baselines.evaluation import episode_records

    rec = episode_records(res)[0]
    assert rec["min_range_m"] == pytest.approx(d, abs=v / 2)  # sampled once a second at 110 m/s
    chord = 2 * np.sqrt(R**2 - d**2) / v  # time the first UAV spends inside R
    assert rec["time_inside_s"] == pytest.approx(chord, abs=1.0)
    assert rec["violation"] is True
    assert rec["min_separation_m"] == pytest.approx(d + 3_000.0, rel=1e-9)
    ov["standoff"] = 1_000.0  # a radius it never enters
    rec = episode_records(run_episodes(EpisodeSpec("flyover_mod:Straight", "paper-2uav", overrides=ov), [7]))[0]
    assert rec["time_inside_s"] == 0.0 and rec["violation"] is False


def test_episode_headlines_by_hand():
    """Every candidate headline on a two-episode series worked out by hand (dt = 50 s, so the
    start-up cut at 100 s drops the first two steps)."""
    err = np.array([[40.0, 30.0, 9.0, 9.0, 9.0, 9.0], [20.0, 20.0, 20.0, 20.0, 20.0, 20.0]])
    h = metrics.episode_headlines(err**2, 50.0, (0.0, 300.0))
    np.testing.assert_allclose(h["pos_rms"], np.sqrt((err**2).mean(axis=1)))
    np.testing.assert_allclose(h["pos_mean"], err.mean(axis=1))
    np.testing.assert_allclose(h["pos_log"], np.exp(np.log(err).mean(axis=1)))
    np.testing.assert_allclose(h["pos_rms_after"], [9.0, 20.0])
    np.testing.assert_allclose(h["pos_log_after"], [9.0, 20.0])
    # t_acc: the 60 s running RMS (two steps of 50 s) first below 10 m over steps at 150 and 200 s;
    # the second episode never gets there: the window's end
    np.testing.assert_allclose(h["t_acc"], [150.0, 300.0])
    assert set(h) == set(metrics.HEADLINES)
    with pytest.raises(ValueError, match="holds no step"):
        metrics.episode_headlines(err**2, 50.0, (400.0, None))


def test_optimal_geometry_positions_keep_ranges_and_form_the_fan():
    from uavtrack_env.models.fim import bearing_separations

    rng = np.random.default_rng(3)
    tgt = rng.normal(size=(4, 2)) * 1e3
    uav = tgt[:, None, :] + rng.uniform(20e3, 120e3, size=(4, 3, 1)) * np.stack(
        [np.cos(a := rng.uniform(0, 1, size=(4, 3))), np.sin(a)], axis=-1
    )
    opt = metrics.optimal_geometry_positions(uav, tgt)
    np.testing.assert_allclose(np.hypot(*(opt - tgt[:, None]).T), np.hypot(*(uav - tgt[:, None]).T))
    sep = bearing_separations(opt, tgt)
    iu = np.triu_indices(3, 1)
    np.testing.assert_allclose(np.sort(sep[:, iu[0], iu[1]], axis=1), [[np.pi / 3, np.pi / 3, 2 * np.pi / 3]] * 4)
    # the bearing order is kept: the UAV with the lowest bearing stays lowest
    phi = lambda p: np.arctan2(*(p - tgt[:, None]).transpose(2, 0, 1)[::-1])  # noqa: E731
    assert (np.argsort(phi(opt), axis=1) == np.argsort(phi(uav), axis=1)).all()


def test_pcrlb_advance_over_recorded_steps_equals_stepping_it():
    """``PCRLB.advance`` on S recorded steps gives, bit for bit, what S calls of ``step`` give
    (the per-step form is the one the batch-Fisher test above checks), flown and anchored."""
    sc = scenarios.get("maneuver-3uav", horizon=40)  # the 6-state filter
    w = World(sc, 3)
    w.reset(seeds=[1, 2, 3])
    one, block = metrics.PCRLB(w), metrics.PCRLB(w)
    rng = np.random.default_rng(0)
    truth, uav, det, want = [], [], [], []
    for _ in range(40):
        w.step(rng.uniform(-1, 1, (3, 3)), np.zeros((3, 3)))
        opt = metrics.optimal_geometry_positions(w.uav_pos, w.target_xy)
        want.append(one.step(opt))
        truth.append(w.truth_state())
        uav.append(opt)
        det.append(w.detected.copy())
    got = np.concatenate(
        [block.advance(np.stack(truth[a:b]), np.stack(uav[a:b]), np.stack(det[a:b])) for a, b in ((0, 13), (13, 40))]
    )
    assert np.array_equal(got, np.stack(want))
    assert np.array_equal(block.P, one.P)
    with pytest.raises(ValueError, match="same 2 steps"):
        block.advance(np.stack(truth[:2]), np.stack(uav[:3]), np.stack(det[:2]))


def test_run_episodes_every_step_equals_a_step_by_step_evaluation(monkeypatch):
    """Every series of every step, against the metrics evaluated on the World after each step
    (the recording copies the state and reduces it in blocks; a block of 7 steps, not dividing
    the horizon, changes nothing)."""
    import sys
    import types

    from baselines import evaluation
    from uavtrack_env import rules
    from uavtrack_env.models.fim import bearing_separations

    mod = types.ModuleType("straight_mod")
    mod.Straight = Straight
    monkeypatch.setitem(sys.modules, "straight_mod", mod)
    spec = EpisodeSpec("straight_mod:Straight", "paper-3uav", overrides={"horizon": 30, "p_detect": 0.7})
    monkeypatch.setattr(evaluation, "RECORD_BLOCK", 7)
    res = run_episodes(spec, [5, 6])
    s = res["series"]
    sc = spec.build_scenario()
    w = World(sc, 2)
    w.reset(seeds=[5, 6])
    flown, anchor = metrics.PCRLB(w), metrics.PCRLB(w)
    start = w.start_range.copy()
    pol = Straight(sc, w.motion_model)
    for k in range(30):
        w.act(pol.act_batch(w.team()))
        err = w.x - w.truth_state()
        r = rules.ranges(w.uav_pos, w.target_xy)
        want = {
            "pos_sq": err[:, 0] ** 2 + err[:, 2] ** 2,
            "vel_sq": err[:, 1] ** 2 + err[:, 3] ** 2,
            "entropy": metrics.entropy(w.P),
            "nees": metrics.nees(err, w.P),
            "form_err": metrics.formation_error(bearing_separations(w.uav_pos, w.target_xy)),
            "crlb_pos": flown.step(),
            "crlb_opt": anchor.step(metrics.optimal_geometry_positions(w.uav_pos, w.target_xy)),
            "min_range": r.min(axis=1),
            "max_range": r.max(axis=1),
            "min_sep": metrics.min_separation(w.uav_pos),
            "corridor_excess": (r - rules.corridor(start, (k + 1) * sc.dt, sc)).max(axis=1),
            "reward": w.last_reward,
            "steps_since_detection": w.track_status["since"],
        }
        for key, v in want.items():
            assert np.array_equal(s[key][:, k], v), (key, k)
    assert np.array_equal(res["tracks"]["uav"][-1], w.uav_pos[0])
    assert np.array_equal(res["tracks"]["cov"][-1], w.P[0][np.ix_([0, 2], [0, 2])])
    assert res["tracks"]["uav"].shape == (31, 3, 2) and res["tracks"]["estimate"].shape == (31, 2)
