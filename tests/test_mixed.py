"""The mixed-N VecEnv: per-env replay against lone envs, independent truncation and auto-reset,
slot layout, SB3 compatibility, the mix helpers and bad input."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")  # MixedVecEnv is an SB3 VecEnv (tests/conftest.py)

import uavtrack_env  # noqa: E402
from uavtrack_env import scenarios  # noqa: E402
from uavtrack_env.mixed import MixedVecEnv, parse_mix, split_envs  # noqa: E402

# different team sizes, truth models and horizons: each World truncates on its own clock
MIX = [
    (scenarios.get("random-2uav", horizon=12), 2),
    (scenarios.get("maneuver-4uav", horizon=18), 1),
    (scenarios.get("paper-3uav", horizon=15), 2),
]
SEED = 40


def _rollout(venv, steps, seed=0):
    rng = np.random.default_rng(seed)
    acts = [rng.uniform(-1.2, 1.2, (venv.num_envs, 2)) for _ in range(steps)]
    out = [venv.reset()]
    rews, dones, infos = [], [], []
    for a in acts:
        o, r, d, i = venv.step(a)
        out.append(o)
        rews.append(r)
        dones.append(d)
        infos.append(i)
    return acts, out, rews, dones, infos


def test_each_env_replays_a_lone_parallel_env_bit_for_bit():
    venv = MixedVecEnv(MIX, seed=SEED)
    assert venv.max_partners == 3 and venv.observation_space.shape == (8 + 4 * 3,)
    assert venv.n_worlds == 5 and venv.num_envs == 2 * 2 + 4 + 2 * 3
    assert venv.n_envs == 5 and venv.n_slots == venv.num_envs  # the envs of the mix, and SB3's slots
    steps = 11  # inside every World's first episode
    acts, obs, rews, _, _ = _rollout(venv, steps)
    for b in range(venv.n_envs):
        k, _ = venv.env_of(b)
        slots = np.flatnonzero(venv.slot_env == b)
        env = uavtrack_env.parallel_env(MIX[k][0], max_partners=3)
        o, _ = env.reset(seed=SEED + b)
        np.testing.assert_array_equal(np.stack([o[a] for a in env.possible_agents]), obs[0][slots])
        for t in range(steps):
            o, r, *_ = env.step({a: acts[t][s] for a, s in zip(env.possible_agents, slots)})
            np.testing.assert_array_equal(np.stack([o[a] for a in env.possible_agents]), obs[t + 1][slots])
            np.testing.assert_array_equal(rews[t][slots], np.float32(r["uav_0"]))


def test_worlds_truncate_and_reset_on_their_own_like_vector_env():
    """Across auto-resets each World of the mix is the vector_env of its scenario, seeded at
    its first env's seed: the same observations, rewards, dones and terminal observations."""
    steps = 40  # two or three episodes per World
    venv = MixedVecEnv(MIX, seed=SEED)
    acts, obs, rews, dones, infos = _rollout(venv, steps)
    for k, (sc, n) in enumerate(MIX):
        lone = uavtrack_env.vector_env(n, sc, seed=SEED + venv.env_offsets[k], max_partners=3)
        s0, s1 = venv.slot_offsets[k], venv.slot_offsets[k + 1]
        np.testing.assert_array_equal(lone.reset(), obs[0][s0:s1])
        n_done = 0
        for t in range(steps):
            o, r, d, i = lone.step(acts[t][s0:s1])
            np.testing.assert_array_equal(o, obs[t + 1][s0:s1])
            np.testing.assert_array_equal(r, rews[t][s0:s1])
            np.testing.assert_array_equal(d, dones[t][s0:s1])
            assert d.all() == ((t + 1) % sc.n_steps == 0)
            for slot in np.flatnonzero(d):
                mine = infos[t][s0 + slot]
                assert mine["TimeLimit.truncated"]
                np.testing.assert_array_equal(mine["terminal_observation"], i[slot]["terminal_observation"])
            n_done += int(d.all())
        assert n_done == steps // sc.n_steps >= 2
    # a World's truncation leaves the others mid-episode (their slots carry no infos)
    t = MIX[0][0].n_steps - 1
    assert dones[t][:4].all() and not dones[t][4:].any() and infos[t][4] == {}


def test_sb3_learns_on_the_mixed_env():
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    venv = VecMonitor(uavtrack_env.mixed_vector_env({"random-2uav": 1, "random-3uav": 1}, seed=0, horizon=20))
    model = PPO(
        "MlpPolicy", venv, n_steps=8, batch_size=20, n_epochs=1, policy_kwargs={"net_arch": [8]}, seed=0, device="cpu"
    )
    before = np.concatenate([p.detach().numpy().ravel() for p in model.policy.parameters()])
    model.learn(total_timesteps=3 * 5 * 8)
    after = np.concatenate([p.detach().numpy().ravel() for p in model.policy.parameters()])
    assert model.num_timesteps >= 80 and not np.allclose(before, after)
    act, _ = model.predict(venv.reset(), deterministic=True)
    assert act.shape == (5, 2) and np.isfinite(act).all()


def test_seed_none_mix_mapping_and_views():
    venv = uavtrack_env.mixed_vector_env({"paper-2uav": 2, "paper-4uav": 1}, max_partners=5)
    assert venv.observation_space.shape == (28,)
    assert venv.slot_env.tolist() == [0, 0, 1, 1, 2, 2, 2, 2]
    assert venv.slot_uav.tolist() == [0, 1, 0, 1, 0, 1, 2, 3]
    assert len(venv.seed(7)) == venv.num_envs and venv.seed(7)[4:] == [9] * 4
    obs = venv.reset()
    assert venv.observation_space.contains(obs[0]) and obs[:, 8 + 15 :].sum(axis=1).tolist() == [1] * 4 + [3] * 4
    assert [t.uav_states.shape for t in venv.team()] == [(2, 2, 4), (1, 4, 4)]
    assert [t["target"].shape for t in venv.truth()] == [(2, 4), (1, 4)]
    assert venv.env_of(2) == (1, 0) and venv.get_attr("max_partners", [0, 3]) == [5, 5]
    venv.close()


def test_bad_input_raises():
    with pytest.raises(ValueError, match="at least one"):
        MixedVecEnv({})
    with pytest.raises(ValueError, match="pairs"):
        MixedVecEnv(["paper-2uav"])
    with pytest.raises(ValueError, match=r"max_partners=1.*n_uavs - 1 = 3"):
        MixedVecEnv({"paper-2uav": 1, "paper-4uav": 1}, max_partners=1)
    with pytest.raises(ValueError, match="num_envs must be a positive integer"):
        MixedVecEnv({"paper-2uav": 0})
    with pytest.raises(ValueError, match="unknown scenario field"):
        MixedVecEnv({"paper-2uav": 1}, sigma_rr=1.0)
    venv = MixedVecEnv({"paper-2uav": 1, "paper-3uav": 1}, seed=0)
    venv.reset()
    with pytest.raises(ValueError, match=r"shape \(5, 2\)"):
        venv.step(np.zeros((4, 2)))
    bad = np.zeros((5, 2))
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match=r"env 1, uav_1 \(slot 3\) must be finite"):
        venv.step(bad)
    with pytest.raises(ValueError, match="outside"):
        venv.env_of(2)


def test_parse_mix_and_split_envs():
    assert parse_mix("random-2uav, random-3uav:2") == [("random-2uav", 1.0), ("random-3uav", 2.0)]
    assert split_envs([1, 1, 1], 48) == [16, 16, 16]
    assert split_envs([1, 2], 10) == [4, 6] and sum(split_envs([1, 1, 1], 10)) == 10
    assert split_envs([100, 1], 2) == [1, 1]  # every scenario keeps at least one env
    for text, match in [
        ("", "non-empty"),
        ("random-9uav", "unknown scenario"),
        ("paper-2uav:x", "number"),
        ("paper-2uav:0", "positive"),
        ("paper-2uav,paper-2uav", "twice"),
    ]:
        with pytest.raises(ValueError, match=match):
            parse_mix(text)
    with pytest.raises(ValueError, match="num_envs=1"):
        split_envs([1, 1], 1)
