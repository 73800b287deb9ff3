"""Team rewards (``uavtrack_env/rewards.py``) through the World, each against an independent formula.

Every ``Scenario.reward`` value is checked on batched Worlds (several envs, random actions, the
constant-velocity and the Singer filter model): ``fim_logdet`` against the closed-form
determinant of docs/model.md §2, ``info_gain`` against numpy's log-determinant of the position
block of the covariance, ``neg_position_error`` against the true target,
``neg_position_variance`` against the trace of the covariance's position block. The penalties are
checked on geometries whose counts are known by construction, and ``reward_scale`` on all of
it. The tests go through the World's public arrays only, so they hold however the reward
kernel is organised inside.
"""

from __future__ import annotations

import numpy as np
import pytest

from uavtrack_env import scenarios
from uavtrack_env.models.fim import det_fim_closed_form, position_fim
from uavtrack_env.rewards import info_logdet_one, position_information_logdet
from uavtrack_env.world import World

REWARDS = ("info_gain", "fim_logdet", "neg_position_error", "neg_position_variance")
# the position entries of the filter state, written out here rather than read from the model:
# [x, vx, y, vy] (cv) and [x, vx, ax, y, vy, ay] (singer)
POS = {"cv": [0, 2], "singer": [0, 3]}
FILTERS = ("cv", "singer")
B = 3


def _world(name: str = "random-3uav", envs: int = B, seed: int = 0, **overrides) -> World:
    w = World(scenarios.get(name, **overrides), num_envs=envs)
    w.reset(seeds=[seed + b for b in range(envs)])
    return w


def _step(w: World, rng: np.random.Generator) -> np.ndarray:
    """One random step of every env; returns the reward (and checks it is what ``last_reward`` holds)."""
    shape = (w.n_envs, w.n_uavs)
    r = w.step(rng.uniform(-1, 1, shape), rng.uniform(-1, 1, shape)).copy()
    np.testing.assert_array_equal(r, w.last_reward)
    return r


def _oracle_info_logdet(P: np.ndarray, filter_model: str) -> np.ndarray:
    """``log det`` of the inverse of the position block of ``P`` ``(B, n, n)``, by numpy."""
    idx = POS[filter_model]
    sign, logdet = np.linalg.slogdet(P[:, idx][:, :, idx])
    assert (sign > 0).all()
    return -logdet


@pytest.mark.parametrize("filter_model", FILTERS)
def test_fim_logdet_is_log_det_of_the_closed_form_at_the_estimate(filter_model):
    w = _world(reward="fim_logdet", filter_model=filter_model)
    sc, rng = w.scenario, np.random.default_rng(1)
    for _ in range(40):
        r = _step(w, rng)
        np.testing.assert_array_equal(w.estimate_xy, w.x[:, POS[filter_model]])
        closed = det_fim_closed_form(w.uav_pos, w.estimate_xy, sc.sigma_r, sc.sigma_theta)
        np.testing.assert_allclose(r, np.log(closed), rtol=1e-9)
        # the summed H^T R^-1 H agrees too, and the estimate (not the truth) is where it is taken
        np.testing.assert_allclose(
            r, np.log(np.linalg.det(position_fim(w.uav_pos, w.estimate_xy, sc.sigma_r, sc.sigma_theta))), rtol=1e-9
        )
    at_truth = np.log(det_fim_closed_form(w.uav_pos, w.target_xy, sc.sigma_r, sc.sigma_theta))
    assert not np.allclose(r, at_truth, rtol=1e-12, atol=0)


@pytest.mark.parametrize("filter_model", FILTERS)
def test_info_gain_telescopes_to_the_information_gathered(filter_model):
    w = _world(reward="info_gain", filter_model=filter_model, horizon=80.0)
    rng = np.random.default_rng(2)
    start = _oracle_info_logdet(w.P, filter_model)
    np.testing.assert_allclose(w.info_logdet, start, rtol=1e-12)
    total, prev = np.zeros(B), start
    while not w.truncated.all():
        r = _step(w, rng)
        now = _oracle_info_logdet(w.P, filter_model)
        np.testing.assert_allclose(w.info_logdet, now, rtol=1e-12)
        np.testing.assert_allclose(r, now - prev, rtol=1e-9, atol=1e-9)
        total, prev = total + r, now
    assert w.t.tolist() == [80] * B
    np.testing.assert_allclose(total, _oracle_info_logdet(w.P, filter_model) - start, rtol=1e-9, atol=1e-9)
    assert (total > 0).all()  # 80 scans gather information however the UAVs fly


def test_info_gain_summed_by_act_telescopes_too():
    """With ``action_repeat`` the decision's return is the sum of its steps, so it telescopes as well."""
    w = _world("random-2uav", reward="info_gain", horizon=95.0, action_repeat=10)
    rng = np.random.default_rng(3)
    start, total, decisions = w.info_logdet.copy(), np.zeros(B), 0
    while not w.truncated.all():
        total += w.act(rng.uniform(-1, 1, (B, w.n_uavs, 2)))
        decisions += 1
    assert decisions == 10 and w.t.tolist() == [95] * B  # the last decision is cut at the horizon
    np.testing.assert_allclose(total, _oracle_info_logdet(w.P, "cv") - start, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("filter_model", FILTERS)
def test_neg_position_error_is_minus_the_estimate_error_in_km(filter_model):
    w = _world(reward="neg_position_error", filter_model=filter_model)
    rng = np.random.default_rng(4)
    for _ in range(30):
        r = _step(w, rng)
        err = w.estimate_xy - w.target_xy
        np.testing.assert_allclose(r, -np.hypot(err[:, 0], err[:, 1]) / 1000.0, rtol=1e-12)
    assert (r < 0).all()


@pytest.mark.parametrize("filter_model", FILTERS)
def test_neg_position_variance_is_minus_the_position_trace_in_10m_squared(filter_model):
    w = _world(reward="neg_position_variance", filter_model=filter_model)
    rng, idx = np.random.default_rng(6), POS[filter_model]
    for _ in range(30):
        r = _step(w, rng)
        np.testing.assert_allclose(r, -(w.P[:, idx[0], idx[0]] + w.P[:, idx[1], idx[1]]) / 100.0, rtol=1e-12)
    assert (r < 0).all()


def test_position_information_logdet_functions_match_numpy():
    w = _world("maneuver-3uav", reward="info_gain")
    for _ in range(5):
        _step(w, np.random.default_rng(5))
    oracle = _oracle_info_logdet(w.P, "singer")
    np.testing.assert_allclose(position_information_logdet(w.P, w.motion_model), oracle, rtol=1e-12)
    for b in range(B):
        assert info_logdet_one(w.P[b], 0, 3) == pytest.approx(oracle[b], rel=1e-12)


# -- penalties: geometries whose counts are known ------------------------------------------
# four UAVs flying the same heading keep their spacing; 1 km thresholds are far from every
# pair distance below (100-150 m or tens of km), so one step of at most 130 m changes no count
CLUSTERS = {
    # starts -> (UAV pairs closer than 1 km, UAVs within 2 km of the target at (80 km, 80 km))
    "apart": (((0.0, 0.0), (20_000.0, 0.0), (0.0, 20_000.0), (40_000.0, 0.0)), 0, 0),
    "one pair": (((0.0, 0.0), (100.0, 0.0), (0.0, 20_000.0), (40_000.0, 0.0)), 1, 0),
    "three close": (((0.0, 0.0), (100.0, 0.0), (0.0, 100.0), (40_000.0, 0.0)), 3, 0),
    "all close": (((0.0, 0.0), (100.0, 0.0), (0.0, 100.0), (100.0, 100.0)), 6, 0),
    "two at the target": (((80_500.0, 80_000.0), (79_000.0, 80_000.0), (0.0, 0.0), (40_000.0, 0.0)), 0, 2),
    "three at the target": (((80_500.0, 80_000.0), (80_600.0, 80_000.0), (80_500.0, 80_100.0), (0.0, 0.0)), 3, 3),
}
PENALTIES = dict(min_separation=1_000.0, separation_penalty=2.5, keepout_radius=2_000.0, keepout_penalty=0.75)


def _same_steps(worlds: list[World], steps: int = 3) -> list[np.ndarray]:
    """Step every World with one shared straight-and-level command; the rewards of each World per step."""
    out = [[] for _ in worlds]
    for _ in range(steps):
        for k, w in enumerate(worlds):
            zeros = np.zeros((w.n_envs, w.n_uavs))
            out[k].append(w.step(zeros, zeros).copy())
    return [np.array(r) for r in out]


@pytest.mark.parametrize("reward", REWARDS)
@pytest.mark.parametrize("case", list(CLUSTERS))
def test_penalties_count_close_pairs_and_uavs_inside_the_keepout(case, reward):
    starts, pairs, inside = CLUSTERS[case]
    kw = dict(n_uavs=4, uav_starts=starts, reward=reward, horizon=10.0)
    base, pen = _world("paper-4uav", envs=2, **kw), _world("paper-4uav", envs=2, **kw, **PENALTIES)
    r_base, r_pen = _same_steps([base, pen])
    # the counts the geometry was built for are the ones the positions show after each step
    d = np.linalg.norm(pen.uav_pos[:, :, None] - pen.uav_pos[:, None], axis=-1)
    i, j = np.triu_indices(4, k=1)
    assert ((d[:, i, j] < 1_000.0).sum(axis=1) == pairs).all()
    assert ((np.linalg.norm(pen.uav_pos - pen.target_xy[:, None], axis=-1) < 2_000.0).sum(axis=1) == inside).all()
    expected = r_base - 2.5 * pairs - 0.75 * inside
    np.testing.assert_allclose(r_pen, expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(pen.P, base.P)  # a penalty changes the reward only, never the flight or the track


def test_keepout_is_measured_from_the_true_target():
    # a cue far off and no scans (out of range): the estimate stays kilometres from the target
    starts = ((80_500.0, 80_000.0), (0.0, 0.0))
    kw = dict(uav_starts=starts, reward="neg_position_error", max_range=100.0, cue_std=20_000.0, horizon=5.0)
    base, pen = (
        _world("paper-2uav", envs=4, **kw),
        _world("paper-2uav", envs=4, **kw, keepout_radius=2_000.0, keepout_penalty=1.0),
    )
    r_base, r_pen = _same_steps([base, pen])
    assert (np.linalg.norm(pen.estimate_xy - pen.target_xy, axis=-1) > 3_000.0).all()
    np.testing.assert_allclose(r_pen, r_base - 1.0, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("reward", REWARDS)
def test_arrival_penalty_is_per_km_outside_the_corridor(reward):
    """A corridor closing at the full cruise speed from the start (no slack, no grace): a UAV
    flying across the line of sight falls behind it and pays ``arrival_penalty`` per km outside;
    a UAV inside the floor radius pays nothing."""
    from uavtrack_env import rules

    starts = ((80_000.0, 50_000.0), (80_000.0, 75_000.0))  # 30 km and 5 km from the target
    kw = dict(uav_starts=starts, reward=reward, horizon=5.0, uav_heading0=0.0)
    rule = dict(arrival_radius=10_000.0, arrival_slack=0.0, arrival_grace=0.0, arrival_closing=1.0)
    base, pen = _world("paper-2uav", envs=2, **kw), _world("paper-2uav", envs=2, **kw, **rule, arrival_penalty=0.5)
    off = _world("paper-2uav", envs=2, **kw, **rule)  # the rule without a penalty: the reward is untouched
    r_base, r_pen, r_off = _same_steps([base, pen, off])
    # after the steps taken: c = max(10 km, r(0) - 110 m/s * t); the far UAV flew east, across its line of sight
    c = rules.corridor(pen.start_range, pen.t[:, None] * pen.scenario.dt, pen.scenario)
    excess = np.maximum(np.linalg.norm(pen.uav_pos - pen.target_xy[:, None], axis=-1) - c, 0.0).sum(axis=1)
    assert (c[:, 1] == 10_000.0).all() and (excess > 300.0).all()
    np.testing.assert_allclose(r_pen[-1], r_base[-1] - 0.5 * excess / 1e3, rtol=1e-12, atol=1e-9)
    np.testing.assert_array_equal(r_off, r_base)
    np.testing.assert_array_equal(pen.P, base.P)


def test_separation_penalty_needs_two_uavs():
    kw = dict(n_uavs=1, uav_starts=((0.0, 0.0),), reward="fim_logdet", horizon=5.0)
    base, pen = _world("paper-2uav", envs=1, **kw), _world("paper-2uav", envs=1, **kw, min_separation=1e6)
    r_base, r_pen = _same_steps([base, pen])
    np.testing.assert_array_equal(r_pen, r_base)


@pytest.mark.parametrize("reward", REWARDS)
def test_reward_scale_multiplies_the_reward_and_the_penalties(reward):
    starts, pairs, inside = CLUSTERS["three at the target"]
    kw = dict(n_uavs=4, uav_starts=starts, reward=reward, horizon=10.0, **PENALTIES)
    worlds = [_world("paper-4uav", envs=2, **kw, reward_scale=s) for s in (1.0, -2.5, 1e-3)]
    unit, neg, small = _same_steps(worlds, steps=5)
    assert pairs and inside  # both penalties are in the scaled number
    np.testing.assert_allclose(neg, -2.5 * unit, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(small, 1e-3 * unit, rtol=1e-12, atol=1e-15)
    for w in worlds[1:]:
        np.testing.assert_array_equal(w.P, worlds[0].P)
        np.testing.assert_array_equal(w.info_logdet, worlds[0].info_logdet)


def test_the_reward_choice_never_changes_the_simulation():
    worlds = [_world("random-3uav", reward=r) for r in REWARDS]
    rngs = [np.random.default_rng(6) for _ in worlds]
    for _ in range(20):
        for w, rng in zip(worlds, rngs):
            _step(w, rng)
    for w in worlds[1:]:
        for name in ("uav_pos", "truth", "x", "P", "info_logdet"):
            np.testing.assert_array_equal(getattr(w, name), getattr(worlds[0], name), err_msg=name)
