"""``baselines.policy``: the contract of the base class every policy implements.

Oracles: the heading-to-turn formula of docs/model.md §1.1 and the speed fraction computed by
hand, numpy's own generator for the reseeded stream, a fake clock for the latency, and the
World's arrays for the estimate helpers and the PettingZoo adapter.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

import uavtrack_env
from baselines import Policy, make_policy
from uavtrack_env import scenarios
from uavtrack_env.team import TeamPicture
from uavtrack_env.world import World

DEG = math.pi / 180.0


class Constant(Policy):
    """Returns the same action everywhere, records what ``decide`` was given."""

    name = "constant"

    def __init__(self, scenario, model, value=0.0):
        super().__init__(scenario, model)
        self.value = value
        self.seen = []

    def decide(self, team, obs):
        self.seen.append((team, obs))
        return np.full((team.uav_states.shape[0], self.n_uavs, 2), self.value)


class NoDecide(Policy):
    pass


def _world(name="paper-2uav", B=2, **over) -> World:
    w = World(scenarios.get(name, horizon=20.0, **over), num_envs=B)
    w.reset(seeds=list(range(B)))
    return w


# -- construction ------------------------------------------------------------------------------
def test_from_env_reads_the_scenario_and_model_of_a_world_and_a_parallel_env():
    w = _world("maneuver-3uav")
    pol = Constant.from_env(w, value=0.25)
    assert pol.scenario is w.scenario and pol.motion_model is w.motion_model
    assert pol.n_uavs == 3 and pol.value == 0.25
    env = uavtrack_env.parallel_env("paper-4uav", horizon=20.0)
    pol = Constant.from_env(env)
    assert pol.scenario is env.scenario and pol.motion_model is env.world.motion_model and pol.n_uavs == 4
    assert pol.motion_model.dim == 4  # paper: the CV filter


def test_from_env_refuses_unknown_parameters():
    with pytest.raises(TypeError, match="unexpected keyword argument 'gain'"):
        Constant.from_env(_world(), gain=2.0)


def test_a_policy_without_decide_fails_when_asked_to_act():
    w = _world()
    pol = NoDecide.from_env(w)
    with pytest.raises(NotImplementedError, match=r"does not define decide\(team, obs\)"):
        pol.act_batch(w.team())
    assert math.isnan(pol.median_latency_us())  # the failed call is no decision


def test_reset_reseeds_the_policy_stream():
    pol = Constant.from_env(_world())
    pol.reset(seed=42)
    first = pol.rng.uniform(size=5)
    np.testing.assert_array_equal(first, np.random.default_rng(42).uniform(size=5))
    pol.reset(seed=42)
    np.testing.assert_array_equal(pol.rng.uniform(size=5), first)
    pol.reset(seed=43)
    assert not np.array_equal(pol.rng.uniform(size=5), first)


# -- act_batch ---------------------------------------------------------------------------------
def test_act_batch_clips_to_the_unit_box():
    w = _world()
    for value, expect in ((3.0, 1.0), (-7.5, -1.0), (0.3, 0.3)):
        a = Constant.from_env(w, value=value).act_batch(w.team())
        assert a.shape == (2, 2, 2)
        np.testing.assert_array_equal(a, np.full((2, 2, 2), expect))


def test_act_batch_passes_a_team_picture_and_the_observations():
    w = _world()
    pol = Constant.from_env(w)
    team, obs = w.team(), np.ones((2, 2, 8), dtype=np.float32)
    pol.act_batch(team, obs)
    assert pol.seen[-1][0] is team and pol.seen[-1][1] is obs
    # the picture's older dict form is converted, field by field, before decide sees it
    pol.act_batch(dict(team.items()))
    got = pol.seen[-1][0]
    assert isinstance(got, TeamPicture) and pol.seen[-1][1] is None
    for k in TeamPicture.FIELDS:
        np.testing.assert_array_equal(getattr(got, k), getattr(team, k), err_msg=k)


def test_latency_is_per_env_and_held_decisions_are_not_timed(monkeypatch):
    """One sample per call, the call's time divided by the envs; a call that sets ``held`` adds none."""
    clock = iter(np.arange(100) * 0.008)  # each perf_counter call 8 ms later
    monkeypatch.setattr(time, "perf_counter", lambda: float(next(clock)))

    class Holds(Constant):
        def decide(self, team, obs):
            self.held = len(self.seen) % 2 == 1  # every second decision repeats the first
            return super().decide(team, obs)

    w = _world(B=4)
    pol = Holds.from_env(w)
    assert math.isnan(pol.median_latency_us())
    for _ in range(4):
        pol.act_batch(w.team())
    # 8 ms a call over 4 envs = 2000 us a team decision; two of the four calls were held
    assert pol.median_latency_us() == pytest.approx(2000.0, rel=1e-9)
    assert pol.held is True  # the last call held


# -- the PettingZoo adapter ------------------------------------------------------------------
def test_act_maps_agents_to_their_rows_of_act_batch():
    class ByAgent(Policy):
        def decide(self, team, obs):
            # UAV i's action is (x_i / 1e6, obs[i, 0]): distinct per agent, and from both inputs
            return np.stack([team.uav_states[..., 0] / 1e6, obs[..., 0]], axis=-1)

    env = uavtrack_env.parallel_env("paper-3uav", horizon=20.0)
    obs, infos = env.reset(seed=0)
    pol = ByAgent.from_env(env)
    out = pol.act(obs, infos)
    assert list(out) == env.agents and all(v.dtype == np.float32 and v.shape == (2,) for v in out.values())
    pos = env.world.uav_pos[0]
    for i, agent in enumerate(env.agents):
        np.testing.assert_allclose(out[agent], [pos[i, 0] / 1e6, obs[agent][0]], rtol=1e-6)
    # and it steps the env
    env.step(out)
    assert env.world.t[0] == 1


# -- helpers for scripted policies -------------------------------------------------------------
@pytest.mark.parametrize("name", ["paper-2uav", "maneuver-2uav"])
def test_estimate_helpers_read_position_and_velocity(name):
    """CV orders the state [x, vx, y, vy], Singer [x, vx, ax, y, vy, ay]."""
    w = _world(name)
    w.act(np.zeros((2, 2, 2)))
    pol = Constant.from_env(w)
    team = w.team()
    order = 2 if name.startswith("paper") else 3
    np.testing.assert_array_equal(pol.estimate_xy(team), w.x[:, [0, order]])
    np.testing.assert_array_equal(pol.estimate_vel(team), w.x[:, [1, order + 1]])


def test_command_turns_by_the_rate_limit_and_keeps_cruise_speed():
    """``turn = clip(wrap(psi_cmd - psi) / (dt omega_max), -1, 1)``; speed defaults to v_cruise:
    ``2 (110 - 70) / (130 - 70) - 1 = 1/3``."""
    w = _world(B=1)
    pol = Constant.from_env(w)
    team = w.team()
    psi = team.uav_states[0, :, 2]  # 45 deg both
    cmd = np.array([[psi[0] + 1.5 * DEG, psi[1] - 170 * DEG]])
    a = pol.command(team, cmd)
    np.testing.assert_allclose(a[0, :, 0], [0.5, -1.0], rtol=1e-12)
    np.testing.assert_allclose(a[0, :, 1], [1 / 3, 1 / 3], rtol=1e-12)
    # across the +-pi seam the short way round: 179 deg -> -179 deg is +2 deg, a fraction of 2/3
    w.uav_heading[0] = [179 * DEG, -179 * DEG]
    a = pol.command(w.team(), np.array([[-179 * DEG, 179 * DEG]]))
    np.testing.assert_allclose(a[0, :, 0], [2 / 3, -2 / 3], rtol=1e-9)


def test_command_maps_speeds_to_fractions():
    w = _world(B=1)
    pol = Constant.from_env(w)
    team = w.team()
    heading = team.uav_states[..., 2]
    a = pol.command(team, heading, np.array([[70.0, 115.0]]))
    np.testing.assert_allclose(a[0], [[0.0, -1.0], [0.0, 0.5]], atol=1e-12)
    a = pol.command(team, heading, np.array([[10.0, 500.0]]))  # outside the range: clipped
    np.testing.assert_array_equal(a[0, :, 1], [-1.0, 1.0])
    with pytest.raises(ValueError, match=r"speed command of shape \(1, 3\) for headings of shape \(1, 2\)"):
        pol.command(team, heading, np.full((1, 3), 100.0))


def test_registered_policies_share_the_contract():
    """A registry policy is a Policy: its act_batch gives finite ``(B, N, 2)`` actions (the clip
    to [-1, 1] is the base class's, tested above) and times each call."""
    w = _world("paper-3uav", B=3)
    for name in ("feedback", "pursuit", "random"):
        pol = make_policy(name, w)
        assert isinstance(pol, Policy) and pol.n_uavs == 3
        pol.reset(seed=0)
        a = pol.act_batch(w.team())
        assert a.shape == (3, 3, 2) and np.isfinite(a).all(), name
        assert pol.median_latency_us() > 0.0, name


@pytest.mark.parametrize(
    "name,params,match",
    [
        ("offset_pursuit", {"offset_deg": 90.0}, r"offset_deg must be a number in \[0, 90\) degrees, got 90.0"),
        ("offset_pursuit", {"offset_deg": True}, r"offset_deg must be a number in \[0, 90\) degrees, got True"),
        ("feedback", {"k": -1.0}, r"k must be a positive gain or 2 positive gains, got -1\.0$"),
        ("feedback", {"k": "x"}, r"k must be a positive gain or 2 positive gains, got 'x'$"),
        ("feedback", {"law": "best"}, r"law must be 'auto', 'paper' or 'general', got 'best'"),
        ("lgvf", {"standoff": 0.0}, r"standoff must be a positive distance \[m\], got 0.0"),
        ("lgvf", {"k_v": float("nan")}, r"k_v must be a finite gain >= 0 \[1/s\], got nan"),
        ("lgvf", {"direction": 2}, r"direction must be \+1 \(counter-clockwise\) or -1 \(clockwise\), got 2"),
    ],
)
def test_bad_parameters_are_refused_naming_the_value(name, params, match):
    """The contract for every policy: a bad parameter is a ValueError naming it, at construction."""
    with pytest.raises(ValueError, match=match):
        make_policy(name, _world(B=1), **params)


def test_unknown_policies_are_refused_by_name():
    w = _world(B=1)
    with pytest.raises(ValueError, match=r"unknown policy 'nope'; registered: feedback, rho, lgvf, pursuit"):
        make_policy("nope", w)
    with pytest.raises(ValueError, match=r"module 'tests.test_policy' has no attribute 'Missing'"):
        make_policy("tests.test_policy:Missing", w)
    with pytest.raises(ValueError, match=r"policy 'math:pi' is 3.14159.*not a subclass of baselines.Policy"):
        make_policy("math:pi", w)
    pol = make_policy("tests.test_policy:Constant", w, value=0.5)  # a user's Policy by module:Class
    np.testing.assert_array_equal(pol.act_batch(w.team()), np.full((1, 2, 2), 0.5))
