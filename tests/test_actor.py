"""The numba forward of a trained policy's mean action (``baselines.actor.FastActor``) against
SB3's own ``predict``: on the shipped models, fresh partner-set models and closed-loop episodes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import uavtrack_env
from baselines import make_policy
from baselines.model_zip import load_ppo

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "baselines" / "models" / "ppo_paper-2uav.zip"


# -- the fast deterministic path (FastActor) against SB3's own predict -------------------------

GENERAL = SHIPPED.with_name("ppo_general.zip")


def _random_obs(width, K=None, rows=400, seed=0):
    """Uniform observations; with ``K`` partner slots, random presence flags and NaN in absent slots."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.5, 1.5, (rows, width)).astype(np.float32)
    if K:
        flags = rng.random((rows, K)) < 0.6
        x[:, 8 + 3 * K :] = flags
        x[:, 8 : 8 + 3 * K][np.repeat(~flags, 3, axis=1)] = np.nan  # absent slots must not be read
    return x


@pytest.mark.parametrize("path, K", [(SHIPPED, None), (GENERAL, 5)])
def test_fast_actor_matches_predict_on_shipped_models(path, K):
    from baselines.actor import FastActor

    sb3 = load_ppo(path)
    actor = FastActor.from_sb3(sb3.policy)
    assert actor is not None and actor.partners == (K or 0)
    obs = _random_obs(sb3.observation_space.shape[0], K)
    ref = sb3.predict(obs, deterministic=True)[0]
    np.testing.assert_allclose(actor(obs), ref, rtol=0, atol=1e-5)
    assert np.abs(ref).max() > 0.5  # a non-trivial action range is compared
    with pytest.raises(ValueError, match=r"expects \(M, "):
        actor(obs[:, :-1])


def _tiny_partner_set_ppo(activation, net_arch, seed=0):
    """A freshly built PPO with the partner_set extractor, weights scrambled so actions saturate."""
    import torch
    from stable_baselines3 import PPO

    from baselines.extractor import policy_kwargs

    venv = uavtrack_env.mixed_vector_env({"random-2uav": 1, "random-4uav": 1}, seed=0, horizon=20)
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=8,
        batch_size=16,
        n_epochs=1,
        seed=seed,
        device="cpu",
        policy_kwargs=policy_kwargs(3, hidden=8, net_arch=net_arch, activation_fn=activation),
    )
    torch.manual_seed(seed)
    with torch.no_grad():  # far from the orthogonal init (tiny action head): clipping gets exercised
        for p in model.policy.parameters():
            p.copy_(torch.randn_like(p))
    return model


@pytest.mark.parametrize("act_name, net_arch", [("Tanh", [16]), ("ReLU", [16, 8]), ("Tanh", [])])
def test_fast_actor_matches_predict_on_fresh_partner_set_model(act_name, net_arch):
    import torch

    from baselines.actor import FastActor

    model = _tiny_partner_set_ppo(getattr(torch.nn, act_name), net_arch)
    actor = FastActor.from_sb3(model.policy)
    assert actor is not None and actor.partners == 3
    obs = _random_obs(8 + 4 * 3, 3)
    obs[:5, 8 + 3 * 3 :] = 0.0  # lone UAVs: nothing to pool
    ref = model.predict(obs, deterministic=True)[0]
    np.testing.assert_allclose(actor(obs), ref, rtol=0, atol=1e-5)
    assert (np.abs(ref) == 1.0).any() and (np.abs(ref) < 1.0).any()  # both sides of the clip


def test_unknown_architecture_falls_back_to_predict():
    import torch
    from stable_baselines3 import PPO

    from baselines.actor import FastActor
    from baselines.learned import PPOPolicy

    env = uavtrack_env.parallel_env("paper-2uav")
    venv = uavtrack_env.vector_env(1, "paper-2uav", seed=0)
    unknown = [
        PPO("MlpPolicy", venv, n_steps=8, batch_size=16, use_sde=True, device="cpu"),  # state-dependent noise
        PPO("MlpPolicy", venv, n_steps=8, batch_size=16, device="cpu", policy_kwargs={"activation_fn": torch.nn.ELU}),
    ]  # an activation it does not know
    for sb3 in unknown:
        assert FastActor.from_sb3(sb3.policy) is None
        pol = PPOPolicy.from_env(env, sb3_model=sb3)
        assert pol.fast_actor is None
        obs, infos = env.reset(seed=0)
        pol.reset(0)
        a = pol.act(obs, infos)
        o = np.stack([obs[k] for k in sorted(obs)])
        np.testing.assert_array_equal(np.stack([a[k] for k in sorted(a)]), sb3.predict(o, deterministic=True)[0])


def test_sampling_and_fast_false_go_through_predict(monkeypatch):
    from baselines.learned import PPOPolicy

    env = uavtrack_env.parallel_env("paper-2uav")
    sb3 = load_ppo(SHIPPED)
    calls = []
    real = sb3.predict
    monkeypatch.setattr(
        sb3, "predict", lambda o, deterministic: calls.append(deterministic) or real(o, deterministic=deterministic)
    )
    obs, infos = env.reset(seed=0)
    for kwargs, expected in [({}, []), ({"deterministic": False}, [False]), ({"fast": False}, [True])]:
        calls.clear()
        pol = PPOPolicy.from_env(env, sb3_model=sb3, **kwargs)
        assert (pol.fast_actor is None) == (kwargs.get("fast") is False)
        pol.reset(0)
        pol.act(obs, infos)
        assert calls == expected, kwargs
    with pytest.raises(ValueError, match="fast='yes'"):
        PPOPolicy.from_env(env, sb3_model=sb3, fast="yes")


def _episode_actions(spec, scenario, steps, **params):
    env = uavtrack_env.parallel_env(scenario)
    pol = make_policy(spec, env, **params)
    obs, infos = env.reset(seed=3)
    pol.reset(3)
    out = []
    for _ in range(steps):
        a = pol.act(obs, infos)
        out.append(np.stack([a[k] for k in sorted(a)]))
        obs, _, _, _, infos = env.step(a)
    return np.array(out), pol


@pytest.mark.parametrize("path, scenario", [(SHIPPED, "paper-2uav"), (GENERAL, "paper-2uav"), (GENERAL, "paper-4uav")])
def test_closed_loop_episode_is_the_same_through_the_fast_path(path, scenario):
    fast, pol = _episode_actions(f"ppo:{path}", scenario, 300)
    assert pol.fast_actor is not None
    slow, _ = _episode_actions(f"ppo:{path}", scenario, 300, fast=False)
    # the numba kernels round differently from torch's matmul (float32), nothing more
    np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-5)
    assert np.abs(np.diff(slow, axis=0)).max() > 0.1  # the policy did steer during the episode


def test_kernel_tanh_is_tanh_to_float32_rounding():
    """The fast path's tanh (a rational fit inside its kernel), seen through the public
    :class:`FastActor` of a one-unit network whose weights pass ``x`` through unchanged."""
    import torch
    from gymnasium import spaces
    from stable_baselines3.common.policies import ActorCriticPolicy

    from baselines.actor import FastActor

    policy = ActorCriticPolicy(
        spaces.Box(-np.inf, np.inf, (1,), np.float32),
        spaces.Box(-2.0, 2.0, (1,), np.float32),  # wider than tanh's range: the clip never acts
        lambda _: 0.0,
        net_arch=dict(pi=[1], vf=[1]),
        activation_fn=torch.nn.Tanh,
    )
    with torch.no_grad():  # tanh(1 * x + 0), then 1 * that + 0: float32-exact around the tanh
        for layer in (policy.mlp_extractor.policy_net[0], policy.action_net):
            layer.weight.fill_(1.0)
            layer.bias.zero_()
    actor = FastActor.from_sb3(policy)
    assert actor is not None

    def each(a):
        return actor(a[:, None])[:, 0]

    x = np.concatenate([np.linspace(-12, 12, 200_001), [0.0, 1e-30, -1e-8, np.inf, -np.inf]]).astype(np.float32)
    got = each(x)
    np.testing.assert_allclose(got, np.tanh(x.astype(np.float64)), rtol=0, atol=1e-6)
    np.testing.assert_array_equal(got, -each(-x))  # odd, bit for bit
    assert np.abs(got).max() <= 1.0


@pytest.mark.parametrize("path, scenario", [(SHIPPED, "paper-2uav"), (GENERAL, "paper-3uav")])
def test_leaderboard_records_are_unchanged_by_the_fast_path(path, scenario):
    from baselines.evaluation import EpisodeSpec, episode_records, run_episodes

    def records(fast):
        spec = EpisodeSpec(f"ppo:{path}", scenario, {"fast": fast}, {"horizon": 300.0})
        return episode_records(run_episodes(spec, [5, 6, 7], record_tracks=False))  # B = 3 in one World

    fast, slow = records(True), records(False)
    for f, s in zip(fast, slow):
        assert f["seed"] == s["seed"]
        for key in ("pos_rms", "vel_rms", "return"):
            assert f[key] == pytest.approx(s[key], rel=1e-5, abs=1e-6), key
