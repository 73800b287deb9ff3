"""The PettingZoo faces: API conformance, seeding, spaces, infos, errors, render, pickling."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test
from pettingzoo.test.seed_test import seed_test

import uavtrack_env
from uavtrack_env import scenarios

SCENARIOS = scenarios.names()


@pytest.mark.parametrize("name", SCENARIOS)
def test_pettingzoo_api(name):
    parallel_api_test(uavtrack_env.parallel_env(name, horizon=120), num_cycles=150)
    api_test(uavtrack_env.env(name, horizon=40), num_cycles=60)


@pytest.mark.parametrize("name", SCENARIOS)
def test_pettingzoo_seeding(name):
    parallel_seed_test(lambda: uavtrack_env.parallel_env(name, horizon=80), num_cycles=100)
    seed_test(lambda: uavtrack_env.env(name, horizon=30), num_cycles=30)


def _random_rollout(env, seed, steps=None):
    obs, infos = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = [obs]
    while env.agents and (steps is None or len(out) <= steps):
        act = {a: rng.uniform(-1.5, 1.5, 2).astype(np.float32) for a in env.agents}
        obs, rew, term, trunc, infos = env.step(act)
        out.append(obs)
    return out, infos


@pytest.mark.parametrize("name", ["paper-4uav", "maneuver-3uav", "random-2uav"])
def test_observations_inside_space_and_state(name):
    env = uavtrack_env.parallel_env(name, horizon=300)
    obs_seq, _ = _random_rollout(env, 3)
    space = env.observation_space("uav_0")
    for obs in obs_seq:
        for a, o in obs.items():
            assert o.dtype == np.float32 and space.contains(o), (a, o)
    env.reset(seed=1)
    s = env.state()
    assert env.state_space.contains(s) and s.shape == env.state_space.shape


def test_infos_carry_team_picture_and_truth():
    env = uavtrack_env.parallel_env("paper-3uav")
    obs, infos = env.reset(seed=5)
    team, truth = infos["uav_0"]["team"], infos["uav_0"]["truth"]
    assert team["uav_states"].shape == (3, 4)
    assert team["estimate"].shape == (4,) and team["covariance"].shape == (4, 4)
    assert truth["target"].shape == (4,)
    np.testing.assert_allclose(team["uav_states"][:, :2], scenarios.default_starts(3))
    np.testing.assert_allclose(team["uav_states"][:, 2], np.deg2rad(45))
    np.testing.assert_allclose(truth["target"], [80_000, 0, 80_000, 6.0], atol=1e-9)
    # first-scan estimate is within a few metres of the truth (sigma_r = 10 m)
    assert np.hypot(team["estimate"][0] - 80_000, team["estimate"][2] - 80_000) < 60
    # delta is the symmetric matrix of angles at the estimated target
    d = team["delta"]
    assert np.allclose(d, d.T) and np.allclose(np.diag(d), 0) and (d >= 0).all() and (d <= np.pi).all()
    env6 = uavtrack_env.parallel_env("maneuver-2uav")
    _, infos6 = env6.reset(seed=0)
    assert infos6["uav_1"]["team"]["estimate"].shape == (6,)
    np.testing.assert_allclose(infos6["uav_1"]["truth"]["target"], [80_000, 20, 0, 80_000, 0, 0])


def test_truncation_at_horizon_and_action_repeat():
    env = uavtrack_env.parallel_env("paper-2uav", horizon=95, action_repeat=10)
    env.reset(seed=0)
    n = 0
    while env.agents:
        _, rew, term, trunc, infos = env.step({a: np.zeros(2) for a in env.agents})
        n += 1
        assert not any(term.values())
    assert n == 10 and all(trunc.values())  # 9 full decisions + one of 5 steps
    assert env.world.t[0] == 95
    assert infos["uav_0"]["team"]["time"] == pytest.approx(95.0)
    with pytest.raises(RuntimeError):
        env.step({})


def test_action_repeat_reward_is_sum_of_steps():
    a = uavtrack_env.parallel_env("paper-2uav", action_repeat=5)
    b = uavtrack_env.parallel_env("paper-2uav")
    a.reset(seed=2)
    b.reset(seed=2)
    act = {"uav_0": np.array([0.3, -0.2]), "uav_1": np.array([-1.0, 1.0])}
    _, ra, *_ = a.step(act)
    total = sum(b.step(act)[1]["uav_0"] for _ in range(5))
    assert ra["uav_0"] == pytest.approx(total, rel=1e-12, abs=1e-12)
    np.testing.assert_array_equal(a.world.x, b.world.x)


@pytest.mark.parametrize(
    "bad, match",
    [
        ({"uav_0": [np.nan, 0.0], "uav_1": [0, 0]}, "uav_0.*finite"),
        ({"uav_0": [0.0, np.inf], "uav_1": [0, 0]}, "uav_0.*finite"),
        ({"uav_0": [0.0, 0.0, 0.0], "uav_1": [0, 0]}, "uav_0.*shape"),
        ({"uav_0": [0.0, 0.0], "uav_1": "fast"}, "uav_1"),
        ({"uav_0": ["0.5", "0.1"], "uav_1": [0, 0]}, "uav_0.*real numeric"),
        ({"uav_0": "0.5", "uav_1": [0, 0]}, "uav_0.*real numeric"),
        ({"uav_0": [1 + 1j, 0.0], "uav_1": [0, 0]}, "uav_0.*real numeric"),
        ({"uav_0": np.array([0.1, 0.2], dtype=object), "uav_1": [0, 0]}, "uav_0.*real numeric"),
        ({"uav_0": [0.0, 0.0]}, "missing.*uav_1"),
        ({"uav_0": [0.0, 0.0], "uav_1": [0, 0], "uav_7": [0, 0]}, "unknown.*uav_7"),
    ],
)
def test_bad_actions_raise_and_leave_state_unchanged(bad, match):
    env = uavtrack_env.parallel_env("paper-2uav")
    env.reset(seed=0)
    env.step({a: np.zeros(2) for a in env.agents})
    before = {k: np.copy(v) for k, v in vars(env.world).items() if isinstance(v, np.ndarray)}
    with pytest.raises(ValueError, match=match):
        env.step(bad)
    for k, v in before.items():
        np.testing.assert_array_equal(getattr(env.world, k), v, err_msg=k)


def test_out_of_range_actions_are_clipped():
    a = uavtrack_env.parallel_env("paper-2uav")
    b = uavtrack_env.parallel_env("paper-2uav")
    a.reset(seed=4)
    b.reset(seed=4)
    a.step({"uav_0": [5.0, -9.0], "uav_1": [-3.0, 2.0]})
    b.step({"uav_0": [1.0, -1.0], "uav_1": [-1.0, 1.0]})
    np.testing.assert_array_equal(a.world.uav_pos, b.world.uav_pos)
    np.testing.assert_allclose(a.world.uav_speed, [[70.0, 130.0]])


def test_kinematics_through_env():
    sc = scenarios.get("paper-2uav")
    env = uavtrack_env.parallel_env("paper-2uav")
    env.reset(seed=0)
    h0 = env.world.uav_heading.copy()
    p0 = env.world.uav_pos.copy()
    env.step({"uav_0": [1.0, 1.0], "uav_1": [-0.5, -1.0]})
    np.testing.assert_allclose(env.world.uav_heading - h0, [[sc.omega_max, -0.5 * sc.omega_max]])
    step = env.world.uav_pos - p0
    np.testing.assert_allclose(np.hypot(step[..., 0], step[..., 1]), [[130.0, 70.0]])


@pytest.mark.parametrize("reward", ["info_gain", "fim_logdet", "neg_position_error"])
def test_rewards_shared_and_meaningful(reward):
    env = uavtrack_env.parallel_env("paper-2uav", reward=reward, horizon=200)
    env.reset(seed=0)
    logdet0 = env.world.info_logdet[0]
    total = 0.0
    while env.agents:
        _, rew, *_ = env.step({a: np.zeros(2) for a in env.agents})
        assert len(set(rew.values())) == 1
        r = rew["uav_0"]
        total += r
        w = env.world
        if reward == "fim_logdet":
            J = uavtrack_env.fim.position_fim(w.uav_pos[0], w.estimate_xy[0], 10.0, np.deg2rad(0.1))
            assert r == pytest.approx(np.log(np.linalg.det(J)), rel=1e-9)
        elif reward == "neg_position_error":
            assert r == pytest.approx(-np.linalg.norm(w.estimate_xy[0] - w.target_xy[0]) / 1000.0)
    if reward == "info_gain":
        # telescopes: the episode return is the information gathered since the first scan
        P = env.world.P[0][[0, 2]][:, [0, 2]]
        assert total == pytest.approx(-np.log(np.linalg.det(P)) - logdet0, rel=1e-9)
        assert total > 0


def test_penalties():
    starts = ((0.0, 0.0), (50.0, 0.0))
    env = uavtrack_env.parallel_env(
        "paper-2uav", uav_starts=starts, min_separation=500.0, separation_penalty=2.0, reward="fim_logdet"
    )
    ref = uavtrack_env.parallel_env("paper-2uav", uav_starts=starts, reward="fim_logdet")
    env.reset(seed=0)
    ref.reset(seed=0)
    act = {a: np.zeros(2) for a in env.agents}
    r, r0 = env.step(act)[1]["uav_0"], ref.step(act)[1]["uav_0"]
    assert r == pytest.approx(r0 - 2.0)
    ko = uavtrack_env.parallel_env(
        "paper-2uav",
        uav_starts=((80_000.0, 79_500.0), (0.0, 0.0)),
        keepout_radius=1_000.0,
        keepout_penalty=3.0,
        reward="fim_logdet",
    )
    ko_ref = uavtrack_env.parallel_env("paper-2uav", uav_starts=((80_000.0, 79_500.0), (0.0, 0.0)), reward="fim_logdet")
    ko.reset(seed=0)
    ko_ref.reset(seed=0)
    assert ko.step(act)[1]["uav_0"] == pytest.approx(ko_ref.step(act)[1]["uav_0"] - 3.0)


def test_reset_seed_reproducible_and_distinct():
    env = uavtrack_env.parallel_env("random-3uav")
    o1, _ = env.reset(seed=11)
    s1 = env.world.uav_pos.copy()
    o2, _ = env.reset(seed=11)
    np.testing.assert_array_equal(s1, env.world.uav_pos)
    env.reset(seed=12)
    assert not np.allclose(s1, env.world.uav_pos)
    # unseeded resets continue the stream: different episodes, reproducible from the first seed
    env.reset(seed=11)
    env.reset()
    ep2 = env.world.uav_pos.copy()
    env.reset(seed=11)
    env.reset()
    np.testing.assert_array_equal(ep2, env.world.uav_pos)
    assert not np.allclose(ep2, s1)


def test_pickle_roundtrip_gives_same_episode():
    env = uavtrack_env.parallel_env("paper-3uav", sigma_r=20.0)
    clone = pickle.loads(pickle.dumps(env))
    assert clone.scenario.sigma_r == 20.0
    a, _ = _random_rollout(env, 9, steps=20)
    b, _ = _random_rollout(clone, 9, steps=20)
    for x, y in zip(a, b):
        for k in x:
            np.testing.assert_array_equal(x[k], y[k])


@pytest.mark.parametrize("name", SCENARIOS)
def test_render_rgb_array_and_state(name):
    env = uavtrack_env.parallel_env(name, render_mode="rgb_array", horizon=50)
    env.reset(seed=0)
    while env.agents:
        env.step({a: np.array([0.5, 0.0]) for a in env.agents})
        assert env.state_space.contains(env.state())
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert img.std() > 5  # something was drawn
    env.close()
    with pytest.warns(UserWarning):
        assert uavtrack_env.parallel_env("paper-2uav").render() is None
    with pytest.raises(ValueError, match="render_mode"):
        uavtrack_env.parallel_env("paper-2uav", render_mode="video")


def test_state_and_render_before_reset_raise():
    env = uavtrack_env.parallel_env("paper-2uav", render_mode="rgb_array")
    with pytest.raises(RuntimeError, match="state.*before reset"):
        env.state()
    with pytest.raises(RuntimeError, match="render.*before reset"):
        env.render()


def test_max_cycles_sets_the_episode_length():
    env = uavtrack_env.parallel_env("paper-2uav", max_cycles=7, action_repeat=3)
    env.reset(seed=0)
    steps = 0
    while env.agents:
        env.step({a: np.zeros(2) for a in env.agents})
        steps += 1
    assert steps == 7 and env.scenario.horizon == 21.0
    with pytest.raises(ValueError, match="max_cycles"):
        uavtrack_env.parallel_env(max_cycles=0)
    with pytest.raises(ValueError, match="not both"):
        uavtrack_env.parallel_env(max_cycles=5, horizon=100.0)


def test_human_mode_without_display_warns_once():
    """Two human-mode envs in one fresh process (so no earlier env has warned yet), no display:
    one warning, from the first, none from the second."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    code = (
        "import warnings, numpy as np, uavtrack_env\n"
        "with warnings.catch_warnings(record=True) as caught:\n"
        "    warnings.simplefilter('always')\n"
        "    for _ in range(2):\n"
        "        env = uavtrack_env.parallel_env('paper-2uav', render_mode='human', horizon=5.0)\n"
        "        env.reset(seed=0)\n"
        "        env.step({a: np.zeros(2) for a in env.agents})\n"
        "        env.close()\n"
        "        print('warnings so far:', sum('no window can open' in str(w.message) for w in caught))\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    root = Path(__file__).resolve().parents[1]
    r = subprocess.run([sys.executable, "-c", code], cwd=root, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.split("\n")[:2] == ["warnings so far: 1", "warnings so far: 1"], r.stdout


def test_deepcopy_and_pickle_mid_episode_continue_the_episode_bit_for_bit():
    """A copy (copy.deepcopy) or a pickle round trip of an env in flight continues its episode:
    the same actions give the same observations, rewards and infos as the original."""
    import copy
    import pickle

    env = uavtrack_env.parallel_env("paper-3uav")
    env.reset(seed=7)
    for k in range(5):
        env.step({a: np.array([0.1 * k, -0.3], np.float32) for a in env.agents})
    copies = [copy.deepcopy(env), pickle.loads(pickle.dumps(env))]
    act = {a: np.array([0.4, 0.2], np.float32) for a in env.possible_agents}
    for _ in range(3):
        ref = env.step(act)
        for c in copies:
            got = c.step(act)
            for a in env.possible_agents:
                np.testing.assert_array_equal(got[0][a], ref[0][a])
                assert got[1][a] == ref[1][a]
                np.testing.assert_array_equal(got[4][a]["team"]["covariance"], ref[4][a]["team"]["covariance"])
    assert all(c.agents == env.agents for c in copies)
    fresh = pickle.loads(pickle.dumps(uavtrack_env.parallel_env("paper-2uav")))  # never reset: still not
    with pytest.raises(RuntimeError, match="call reset"):
        fresh.step({a: np.zeros(2, np.float32) for a in fresh.possible_agents})


def test_infos_kept_across_steps_do_not_change_and_read_late_are_the_step_s():
    """Infos are built lazily, yet an info kept (read or not) is the picture of its own step:
    oracle, the World's arrays copied right after that step."""
    from uavtrack_env.models.fim import bearing_separations
    from uavtrack_env.models.targets import truth_in_model_order

    env = uavtrack_env.parallel_env("paper-4uav", horizon=40)
    w = env.world

    def snapshot():
        return {
            "uav_states": w.uav_states()[0].copy(),
            "estimate": w.x[0].copy(),
            "covariance": w.P[0].copy(),
            "delta": bearing_separations(w.uav_pos, w.estimate_xy)[0],
            "time": float(w.t[0] * env.scenario.dt),
            "gated_scans": int(w.track_status["gated"][0]),
            "target": truth_in_model_order(w.truth, w.motion_model)[0].copy(),
        }

    _, infos = env.reset(seed=4)
    kept = [(infos, snapshot())]
    rng = np.random.default_rng(4)
    while env.agents:
        _, _, _, _, infos = env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})
        if len(kept) % 3 == 0:
            infos["uav_2"]["team"]["covariance"]  # some read at once, the rest only at the end
        kept.append((infos, snapshot()))
    assert len(kept) == 41 and kept[0][1]["time"] == 0.0 and kept[-1][1]["time"] == 40.0
    for infos, ref in kept:
        assert set(infos) == set(env.possible_agents)
        assert len({id(i) for i in infos.values()}) == 1  # the team's one info, as before
        team, truth = infos["uav_0"]["team"], infos["uav_0"]["truth"]
        for k in ("uav_states", "estimate", "covariance", "delta"):
            np.testing.assert_array_equal(team[k], ref[k])
        assert team["time"] == ref["time"] and team["gated_scans"] == ref["gated_scans"]
        np.testing.assert_array_equal(truth["target"], ref["target"])
