"""Pursuit and random references (docs/model.md §3.4); what every scripted policy shares: the PettingZoo
adapter on every preset, decision latency, and never reading the truth."""

from __future__ import annotations

import numpy as np
import pytest

import uavtrack_env as ue
from baselines import make_policy, policy_class
from baselines.feedback import FeedbackGuidance
from baselines.lgvf import LGVF
from baselines.simple import OffsetPursuit, Pursuit, RandomPolicy
from uavtrack_env.fim import bearing_separations
from uavtrack_env.team import TeamPicture

SCRIPTED = ["feedback", "lgvf", "pursuit", "offset_pursuit", "random"]
TEAM_KEYS = {
    "uav_states",
    "estimate",
    "covariance",
    "delta",
    "time",
    # the track status (docs/model.md §6.6)
    "track_age",
    "steps_since_detection",
    "gated_scans",
    "track_reinits",
    "iterated_updates",
    "track_consistent",
    # each partner state's age in steps (0 on a perfect network; docs/model.md §8.4)
    "state_age",
}


def test_registry_resolves_to_these_classes():
    assert policy_class("feedback") is FeedbackGuidance
    assert policy_class("lgvf") is LGVF
    assert policy_class("pursuit") is Pursuit
    assert policy_class("random") is RandomPolicy
    assert policy_class("offset_pursuit") is OffsetPursuit


def test_offset_pursuit_fans_out_by_bearing_and_hands_over():
    """Three UAVs: the outer ones (by bearing from the estimate) turn 45 degrees outward from the
    line of sight, the middle one flies at the estimate; inside 20 km every UAV flies the orbit."""
    from uavtrack_env.world import World

    sc = ue.scenarios.get("paper-3uav")
    w = World(sc, num_envs=1)
    w.reset(seeds=[0])
    pol = OffsetPursuit(sc, w.motion_model)
    team = w.team()
    d = team.uav_states[0, :, :2] - pol.estimate_xy(team)[0]
    theta = np.arctan2(d[:, 1], d[:, 0])
    order = np.argsort(theta)  # no wrap here: the bearings lie within a few degrees
    a = pol.decide(team, None)
    # the turn command saturates toward each heading; its sign says which way each UAV turns
    want = theta + np.pi - np.radians([-45.0, 0.0, 45.0])[np.argsort(order)]
    turn_sign = np.sign(np.angle(np.exp(1j * (want - team.uav_states[0, :, 2]))))
    assert np.array_equal(np.sign(a[0, :, 0]), turn_sign), (a, want)
    with pytest.raises(ValueError, match="offset_deg"):
        OffsetPursuit(sc, w.motion_model, offset_deg=90)
    near = ue.scenarios.get("paper-3uav", uav_starts=((50e3, 80e3), (80e3, 50e3), (110e3, 80e3)), horizon=900.0)
    w = World(near, num_envs=1)
    w.reset(seeds=[0])
    pol = OffsetPursuit(near, w.motion_model)
    closest = np.inf
    while not w.truncated.all():
        w.act(pol.act_batch(w.team()))
        closest = min(closest, np.hypot(*(w.uav_pos[0] - w.target_xy[0]).T).min())
    assert pol.orbit.handed.all() and closest > 15_000.0, closest


def test_pursuit_flies_at_the_estimate_at_cruise_speed():
    sc = ue.Scenario(n_uavs=3, target_speed=0.0, q_cv=0.0, horizon=300.0, start_jitter_heading=1.0)
    w = ue.World(sc, 4)
    w.reset(seeds=[0, 1, 2, 3])
    pol = Pursuit(sc, w.motion_model)
    team = TeamPicture.of(w)
    psi, v = pol.guidance(team)
    d = w.estimate_xy[:, None] - w.uav_pos
    assert np.allclose(psi, np.arctan2(d[..., 1], d[..., 0])) and np.allclose(v, 110.0)
    r0 = np.linalg.norm(w.uav_pos - w.target_xy[:, None], axis=-1)
    for t in range(sc.n_steps):
        if t == 60:  # turned onto the target, estimate settled
            delta0 = bearing_separations(w.uav_pos, w.target_xy)
        w.act(pol.act_batch(w.team()))
    r1 = np.linalg.norm(w.uav_pos - w.target_xy[:, None], axis=-1)
    assert (r1 < r0 - 25_000).all()  # closes in at ~cruise speed once turned
    # flying down the line of sight keeps every bearing: pursuit never triangulates
    assert np.abs(bearing_separations(w.uav_pos, w.target_xy) - delta0).max() < np.deg2rad(0.2)


def test_random_is_uniform_and_seeded_by_reset():
    env = ue.parallel_env("paper-4uav")
    _, infos = env.reset(seed=0)
    team = {k: np.asarray(v)[None].repeat(500, 0) for k, v in infos["uav_0"]["team"].items()}
    pol = make_policy("random", env)
    pol.reset(7)
    a = pol.act_batch(team)
    assert a.shape == (500, 4, 2) and np.abs(a).max() <= 1.0
    assert abs(a.mean()) < 0.02 and abs(a.var() - 1 / 3) < 0.01  # U(-1, 1): mean 0, var 1/3
    pol.reset(7)
    assert np.array_equal(pol.act_batch(team), a)
    pol.reset(8)
    assert not np.array_equal(pol.act_batch(team), a)


@pytest.mark.parametrize("scenario", ue.scenarios.names())
def test_every_policy_runs_through_the_parallel_env(scenario):
    """``policy.act(obs, infos)`` on each preset: a short episode, valid actions, a latency."""
    for name in SCRIPTED:
        env = ue.parallel_env(scenario, horizon=50)
        pol = make_policy(name, env)
        obs, infos = env.reset(seed=1)
        pol.reset(1)
        steps = 0
        while env.agents:
            act = pol.act(obs, infos)
            assert set(act) == set(env.agents)
            for a in act.values():
                assert a.shape == (2,) and a.dtype == np.float32 and np.isfinite(a).all() and np.abs(a).max() <= 1
            obs, _, _, _, infos = env.step(act)
            steps += 1
        assert steps == 50
        lat = pol.median_latency_us()
        assert np.isfinite(lat) and lat > 0


@pytest.mark.parametrize("scenario", ["paper-2uav", "maneuver-3uav", "random-4uav"])
def test_scripted_policies_never_read_the_truth(scenario):
    """Two envs, same seed: in the second, the truth (world state and the infos' "truth") is
    replaced with garbage at every decision and restored before the step. The actions must be
    the same bit for bit; the batch path also gets a team dict alone (``obs=None``)."""
    rng = np.random.default_rng(0)
    for name in SCRIPTED:
        ref, bad = ue.parallel_env(scenario, horizon=80), ue.parallel_env(scenario, horizon=80)
        p_ref, p_bad = make_policy(name, ref), make_policy(name, bad)
        (o_ref, i_ref), (o_bad, i_bad) = ref.reset(seed=5), bad.reset(seed=5)
        p_ref.reset(5)
        p_bad.reset(5)
        assert set(i_bad["uav_0"]["team"]) == TEAM_KEYS
        while ref.agents:
            a_ref = p_ref.act(o_ref, i_ref)
            saved = bad.world.truth.copy()
            bad.world.truth[:] = rng.normal(0, 1e6, saved.shape)
            garbage = {
                ag: {"team": info["team"], "truth": {"target": np.full(6, np.nan)}} for ag, info in i_bad.items()
            }
            team = {k: np.asarray(v)[None] for k, v in i_bad["uav_0"]["team"].items()}
            a_bad = p_bad.act(o_bad, garbage)
            bad.world.truth[:] = saved
            for ag in a_ref:
                assert np.array_equal(a_ref[ag], a_bad[ag]), (name, ag)
            if name != "random":  # stateless draw order aside, the team dict alone decides
                assert np.array_equal(
                    p_bad.act_batch(team, None)[0].astype(np.float32),
                    np.stack([a_bad[ag] for ag in sorted(a_bad, key=lambda s: int(s.split("_")[1]))]),
                )
            o_ref, _, _, _, i_ref = ref.step(a_ref)
            o_bad, _, _, _, i_bad = bad.step(a_bad)
