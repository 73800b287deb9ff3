"""A sensor per UAV (``Scenario.sensor`` a tuple, issue 25 item 4): scenario checks, the scans,
the filter against an independent decomposition, the World against uniform-entry Worlds on the
same flights, the track, the NIS degrees of freedom and the PCRLB.

Oracles: each UAV's scan is its entry's scan in a team of that entry alone (bit for bit); the
information-form update of a mixed team is the sum of the single-UAV updates of uniform teams
(``H^T R^-1 H`` and ``H^T R^-1 (nu + H x-)`` add over scans); the PCRLB step is the closed-form
``(F P F^T + Q)^-1 + E J E^T`` with ``J`` from ``fim.position_fim``'s per-UAV sum.
"""

from __future__ import annotations

import numpy as np
import pytest

from uavtrack_env import fim, scenarios
from uavtrack_env.models import information_filter, rng, sensors, tracking
from uavtrack_env.world import World

TEAM = ("range_bearing", "bearing_only", "range_only")
PASSIVE_LED = ("range_bearing", "bearing_only", "bearing_only")


# -- the scenario -------------------------------------------------------------------------------
def test_per_uav_sensor_forms_and_normalisation():
    sc = scenarios.get("paper-3uav", sensor=list(TEAM))
    assert sc.sensor == TEAM and sc.sensors == TEAM and sc.mixed_sensors
    assert scenarios.get("paper-3uav", sensor="range_bearing, bearing_only,range_only").sensor == TEAM
    uniform = scenarios.get("paper-3uav", sensor=["bearing_only"] * 3)
    assert uniform.sensor == "bearing_only" and not uniform.mixed_sensors  # the one-entry path
    assert scenarios.get("paper-2uav").sensors == ("range_bearing", "range_bearing")
    assert scenarios.parse_overrides(["sensor=range_bearing,bearing_only"]) == {"sensor": "range_bearing,bearing_only"}


@pytest.mark.parametrize(
    "overrides, match",
    [
        (dict(sensor=("range_bearing", "bearing_only")), "sensor.*2 entries for 3 UAVs"),
        (dict(sensor=("range_bearing", "sonar", "bearing_only")), "sensor.*entry 1 .'sonar'. must be one of"),
        (dict(sensor=("range_bearing", 3, "bearing_only")), "sensor=.*one name per UAV"),
        (dict(sensor=TEAM, sensor_params={"growth": 2.0}), "sensor_params.*must be empty with a sensor per UAV"),
    ],
)
def test_bad_per_uav_sensor_is_refused_naming_the_field(overrides, match):
    with pytest.raises(ValueError, match=match):
        scenarios.get("paper-3uav", **overrides)


# -- the scans ----------------------------------------------------------------------------------
def _geometry(B=6, N=3, seed=1):
    g = np.random.default_rng(seed)
    uav = g.uniform(-60e3, 60e3, (B, N, 2))
    target = g.uniform(-5e3, 5e3, (B, 2))
    keys = rng.keys_from_seeds(list(range(B)))
    return keys, uav, target


def test_each_uav_scan_is_its_entrys_scan_bit_for_bit():
    keys, uav, target = _geometry()
    kw = dict(sigma_r=10.0, sigma_theta=np.deg2rad(0.1), p_detect=0.7)
    z, det = sensors.measure(keys, np.uint64(7), uav, target, sensor=TEAM, **kw)
    assert z.shape == (6, 3, 2)
    for k, name in enumerate(TEAM):
        zu, du = sensors.measure(keys, np.uint64(7), uav, target, sensor=name, **kw)
        dim = zu.shape[-1]
        assert np.array_equal(z[:, k, :dim], zu[:, k]) and np.array_equal(det[:, k], du[:, k])
        assert np.isnan(z[:, k, dim:]).all()  # past the entry's components: not measured
    z1, _ = sensors.measure(
        keys, np.uint64(7), uav, target, sensor=("bearing_only", "range_only", "bearing_only"), **kw
    )
    assert z1.shape == (6, 3, 1)  # the widest entry sets the width


# -- the filter ---------------------------------------------------------------------------------
def test_mixed_update_is_the_sum_of_single_uav_updates():
    """Information form: Y = Y- + sum_k J_k and y = Y- x- + sum_k i_k, each (J_k, i_k) the update of
    UAV k's scan alone by a uniform team of its entry, all linearised at the same prior."""
    keys, uav, target = _geometry(B=5)
    sc = scenarios.get("paper-3uav", sensor=TEAM)
    model = World(sc, 1).motion_model
    n = model.dim
    i, j = model.pos_idx
    kw = dict(sigma_r=sc.sigma_r, sigma_theta=sc.sigma_theta)
    z, det = sensors.measure(keys, np.uint64(3), uav, target, sensor=TEAM, **kw)
    g = np.random.default_rng(4)
    x_pred = np.zeros((5, n))
    x_pred[:, i], x_pred[:, j] = target[:, 0] + g.normal(0, 50, 5), target[:, 1] + g.normal(0, 50, 5)
    Y_pred = np.tile(np.diag(np.full(n, 1e-4)), (5, 1, 1))
    x, Y, _ = information_filter.fuse(x_pred, Y_pred, uav_xy=uav, z=z, use=det, model=model, sensor=TEAM, **kw)
    Y_sum = Y_pred.copy()
    y_sum = np.einsum("bij,bj->bi", Y_pred, x_pred)
    for k, name in enumerate(TEAM):
        entry = sensors.SENSOR_TABLE[name]
        zk = np.ascontiguousarray(z[:, k : k + 1, : entry.options["dim"]])
        xk, Yk, _ = information_filter.fuse(
            x_pred, Y_pred, uav_xy=uav[:, k : k + 1], z=zk, use=det[:, k : k + 1], model=model, sensor=name, **kw
        )
        Y_sum += Yk - Y_pred
        y_sum += np.einsum("bij,bj->bi", Yk, xk) - np.einsum("bij,bj->bi", Y_pred, x_pred)
    np.testing.assert_allclose(Y, Y_sum, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(x, np.linalg.solve(Y_sum, y_sum[..., None])[..., 0], rtol=0, atol=1e-6)


# -- the World ----------------------------------------------------------------------------------
def _fly(sc, B=4, steps=60, seed=0):
    w = World(sc, B)
    w.reset(seeds=list(range(B)))
    g = np.random.default_rng(seed)
    out = []
    for _ in range(steps):
        w.act(g.uniform(-1, 1, (B, sc.n_uavs, 2)))
        out.append((w.z.copy(), w.detected.copy(), w.uav_pos.copy(), w.truth.copy()))
    return w, out


@pytest.mark.parametrize("extra", [{}, dict(p_link=0.5, comm_delay=2, fov=3.0)])
def test_world_scans_are_each_entrys_own_on_the_same_flight(extra):
    """A mixed World and uniform Worlds fly the same UAVs and target (the sensors do not move
    them), and each UAV's scans are those its entry's uniform World takes, step by step."""
    _, mixed = _fly(scenarios.get("paper-3uav", sensor=TEAM, p_detect=0.8, **extra))
    for k, name in enumerate(TEAM):
        _, alone = _fly(scenarios.get("paper-3uav", sensor=name, p_detect=0.8, **extra))
        for (zm, dm, pm, tm), (zu, du, pu, tu) in zip(mixed, alone):
            assert np.array_equal(pm, pu) and np.array_equal(tm, tu)
            dim = zu.shape[-1]
            assert np.array_equal(zm[:, k, :dim], zu[:, k]) and np.array_equal(dm[:, k], du[:, k])


def test_lone_env_replays_the_batch_bit_for_bit():
    sc = scenarios.get("paper-3uav", sensor=PASSIVE_LED, p_detect=0.9)
    wb, _ = _fly(sc, B=3, steps=80)
    w1 = World(sc, 1)
    w1.reset(seeds=[2])
    g = np.random.default_rng(0)
    for _ in range(80):
        w1.act(g.uniform(-1, 1, (3, 3, 2))[2:3])
    for f in ("x", "P", "z", "track_status", "nis_window", "last_reward"):
        a, b = getattr(w1, f)[0], getattr(wb, f)[2]
        assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), f


def test_nis_window_counts_each_scans_components():
    w, _ = _fly(scenarios.get("paper-3uav", sensor=TEAM), B=2, steps=1)
    assert (w.detected.all(axis=1)).all()
    assert (w.nis_window[:, 0, 1] == 2 + 1 + 1).all()  # range_bearing 2 dof, each one-component scan 1


def test_mixed_track_is_consistent_and_beats_its_passive_members():
    """Over steps 200-600 of 24 seeds the fused team's position NEES averages 2 (2 dof) within 3
    standard errors of the seeds' means (the steps of one seed are correlated, the seeds are
    not), and one active UAV among passive ones tracks better than an all-passive team."""
    B = 24
    res = {}
    for team in (PASSIVE_LED, "bearing_only"):
        sc = scenarios.get("paper-3uav", sensor=team)
        w = World(sc, B)
        w.reset(seeds=list(range(100, 100 + B)))
        i, j = w.motion_model.pos_idx
        g = np.random.default_rng(5)
        nees, err = [], []
        for t in range(600):
            w.act(g.uniform(-1, 1, (B, 3, 2)))
            if t >= 200:
                e = np.stack([w.x[:, i] - w.truth[:, 0], w.x[:, j] - w.truth[:, 3]], axis=-1)
                Pp = w.P[:, [i, j]][:, :, [i, j]]
                nees.append(np.einsum("bi,bij,bj->b", e, np.linalg.inv(Pp), e))
                err.append(np.hypot(e[:, 0], e[:, 1]))
        res[team] = (np.mean(nees, axis=0), np.median(err))
    seed_means = res[PASSIVE_LED][0]
    assert abs(seed_means.mean() - 2.0) < 3 * seed_means.std(ddof=1) / np.sqrt(B), seed_means  # measured 2.05
    assert res[PASSIVE_LED][1] < 0.5 * res["bearing_only"][1], res  # measured 12.0 m against 85.0 m


def test_a_team_none_of_whose_scans_fixes_a_point_does_not_initiate():
    w = World(scenarios.get("paper-3uav", sensor=("bearing_only", "range_only", "bearing_only")), 2)
    assert np.isinf(w.track_params.init_index) and np.isinf(w.track_params.reinit_gated)
    assert np.isfinite(World(scenarios.get("paper-3uav", sensor=TEAM), 1).track_params.init_index)


def test_initialise_starts_from_the_fixing_uavs_and_intersects_bearings_otherwise():
    sc = scenarios.get("paper-3uav", sensor=PASSIVE_LED)
    w = World(sc, 4)
    w.reset(seeds=[0, 1, 2, 3])
    i, j = w.motion_model.pos_idx
    err = np.hypot(w.x[:, i] - w.truth[:, 0], w.x[:, j] - w.truth[:, 3])
    r = np.hypot(*(w.uav_pos[:, 0] - w.truth[:, ::3]).T)
    assert (err < 5 * r * sc.sigma_theta + 5 * sc.sigma_r).all()  # the active UAV's scan, not the cue
    # nothing that fixes a point detects: two clearly crossing bearings start the track
    uav = np.array([[[0.0, -50e3], [40e3, 0.0], [0.0, 60e3]]])
    target = np.array([[1000.0, 2000.0]])
    z, _ = sensors.measure(
        rng.keys_from_seeds([0]), np.uint64(0), uav, target, 10.0, np.deg2rad(0.1), sensor=PASSIVE_LED
    )
    det = np.array([[False, True, True]])
    x, _, _ = tracking.initialise(
        uav, z, det, model=w.motion_model, sigma_r=10.0, sigma_theta=np.deg2rad(0.1), vel_std=1.0, acc_std=1.0,
        fallback_xy=np.array([[20e3, 20e3]]), fallback_std=5e3, sensor=PASSIVE_LED,
    )  # fmt: skip
    assert np.hypot(x[0, i] - 1000.0, x[0, j] - 2000.0) < 500.0  # not the cue, 25 km off


def test_pcrlb_of_a_mixed_team_is_the_closed_form_step():
    from baselines.metrics import PCRLB

    sc = scenarios.get("paper-3uav", sensor=TEAM)
    w = World(sc, 2)
    w.reset(seeds=[0, 1])
    bound = PCRLB(w)
    P0 = bound.P.copy()
    w.act(np.zeros((2, 3, 2)))
    bound.step()
    model = w.motion_model
    i, j = model.pos_idx
    truth = w.truth_state()
    for b in range(2):
        J = fim.position_fim(w.uav_pos[b], truth[b, [i, j]], sc.sigma_r, sc.sigma_theta, sensor=TEAM)
        Y = np.linalg.inv(model.F @ P0[b] @ model.F.T + model.Q)
        Y[np.ix_([i, j], [i, j])] += J
        np.testing.assert_allclose(bound.P[b], np.linalg.inv(Y), rtol=1e-7, atol=1e-9)


# -- the faces ----------------------------------------------------------------------------------
def test_pettingzoo_api_and_seed_tests_pass_with_a_sensor_per_uav():
    from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test

    import uavtrack_env

    kw = dict(horizon=60, sensor=TEAM)
    parallel_api_test(uavtrack_env.parallel_env("paper-3uav", **kw), num_cycles=80)
    parallel_seed_test(lambda: uavtrack_env.parallel_env("paper-3uav", **kw), num_cycles=40)
    api_test(uavtrack_env.env("paper-3uav", p_link=0.5, comm_delay=1, **kw), num_cycles=40)


def test_leaderboard_backends_agree_on_a_mixed_team_with_the_shipped_model():
    from tiny import backends_agree, skip_without_training_stack

    from baselines import backends
    from baselines.evaluation import EpisodeSpec

    skip_without_training_stack()
    tasks = []
    for policy in ("feedback", "rho", "ppo:ppo_general"):
        spec = EpisodeSpec(policy, "paper-3uav", overrides={"horizon": 200, "sensor": PASSIVE_LED})
        tasks += [(spec, c, k == 0) for k, c in enumerate(backends.chunks(range(200_000, 200_004), 2))]
    for result in backends_agree(tasks):
        assert np.isfinite(result["series"]["pos_sq"]).all()


def test_ppo_trains_with_a_sensor_per_uav(tmp_path):
    import os
    import subprocess
    import sys
    from pathlib import Path

    from tiny import PPO_FLAGS, skip_without_training_stack

    skip_without_training_stack()
    out = tmp_path / "run"
    cmd = [
        sys.executable, "-m", "training.train_ppo", "--out", str(out), "--total-timesteps", "128", *PPO_FLAGS,
        "--set", "horizon=200", "sensor=range_bearing,bearing_only",
    ]  # fmt: skip
    root = Path(__file__).resolve().parents[1]
    r = subprocess.run(
        cmd, cwd=root, env={**os.environ, "OMP_NUM_THREADS": "1"}, capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 0, r.stderr[-4000:]
    assert (out / "final_model.zip").exists()
