"""One network for any team size: a short mixed-N PPO run with the partner-set extractor, and
the ``ppo:<zip>`` policy that flies its model on teams of 2, 3 and 4 UAVs."""

from __future__ import annotations

import json

import numpy as np
import pytest
from tiny import PPO_MIXED

import uavtrack_env
from uavtrack_env.observations import observe, pad_observations


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    from training.config import TrainConfig
    from training.train_ppo import train

    out = tmp_path_factory.mktemp("mixed")
    cfg = TrainConfig(out=str(out), **PPO_MIXED)
    return cfg, train(cfg)


def _params(model):
    return np.concatenate([p.detach().numpy().ravel() for p in model.policy.parameters()])


def test_mixed_run_learns_and_saves_its_layout(trained):
    from baselines.learned import load_ppo
    from training.extractor import PartnerSetExtractor
    from training.train_ppo import make_env, make_model

    cfg, final = trained
    saved = json.loads(final.with_suffix(".json").read_text())
    assert saved["max_partners"] == 3 and saved["features_extractor"] == "partner_set"
    assert saved["features_extractor_kwargs"]["max_partners"] == 3
    model = load_ppo(final)
    assert isinstance(model.policy.features_extractor, PartnerSetExtractor)
    assert model.num_timesteps >= cfg.total_timesteps
    # the same seed builds the same initial network: training moved it
    base, env = make_env(cfg)
    assert base.num_envs == 2 * 2 + 2 * 3 and base.observation_space.shape == (20,)
    fresh = make_model(cfg, env, final.parent)
    assert _params(fresh).shape == _params(model).shape and not np.allclose(_params(fresh), _params(model))


@pytest.mark.parametrize("n_uavs", [2, 3, 4])
def test_ppo_policy_flies_any_team_size(trained, n_uavs):
    from baselines import make_policy

    _, final = trained
    env = uavtrack_env.parallel_env(f"paper-{n_uavs}uav", horizon=60)
    policy = make_policy(f"ppo:{final}", env)
    obs, infos = env.reset(seed=5)
    for _ in range(12):
        act = policy.act(obs, infos)
        assert set(act) == set(env.agents) and all(np.isfinite(a).all() and np.abs(a).max() <= 1 for a in act.values())
        obs, _, _, _, infos = env.step(act)
    # the env's own padded layout gives the same decision as padding inside the policy
    padded_env = uavtrack_env.parallel_env(f"paper-{n_uavs}uav", horizon=60, max_partners=3)
    o, _ = padded_env.reset(seed=5)
    raw, _ = env.reset(seed=5)
    np.testing.assert_array_equal(
        np.stack(list(o.values())), pad_observations(np.stack(list(raw.values()))[None], 3)[0]
    )
    policy.reset()
    a_raw = policy.act_batch(env.world.team(), observe(env.world))
    policy.reset()
    np.testing.assert_array_equal(policy.act_batch(padded_env.world.team(), observe(padded_env.world)), a_raw)


def test_trained_policy_ignores_partner_order(trained):
    from baselines import make_policy

    _, final = trained
    env = uavtrack_env.vector_env(3, "random-4uav", seed=9, horizon=60, max_partners=3)
    env.reset()
    for _ in range(5):
        env.step(np.random.default_rng(0).uniform(-1, 1, (12, 2)))
    policy = make_policy(f"ppo:{final}", env)
    obs = observe(env.world)
    base = policy.act_batch(env.world.team(), obs)
    rng = np.random.default_rng(1)
    for _ in range(3):
        perm = rng.permutation(3)
        shuffled = obs.copy()
        shuffled[..., 8:17] = obs[..., 8:17].reshape(3, 4, 3, 3)[:, :, perm].reshape(3, 4, 9)
        shuffled[..., 17:] = obs[..., 17:][..., perm]
        policy.reset()
        np.testing.assert_allclose(policy.act_batch(env.world.team(), shuffled), base, atol=1e-5)


def test_team_too_large_for_the_model_is_refused(trained):
    from baselines import make_policy

    _, final = trained
    env = uavtrack_env.parallel_env("paper-2uav", n_uavs=5)
    with pytest.raises(ValueError, match=r"max_partners=3.*5 UAVs"):
        make_policy(f"ppo:{final}", env)


def test_mixed_config_checks():
    from training.config import TrainConfig

    cfg = TrainConfig.from_args(
        ["--scenario-mix", "random-2uav,random-4uav:2", "--features-extractor", "partner_set", "--no-progress"]
    )
    assert cfg.max_partners == 3 and cfg.features_extractor_kwargs == {"max_partners": 3, "hidden": 32}
    assert cfg.mix() == {"random-2uav": 6, "random-4uav": 10}
    cfg = TrainConfig.from_args(
        [
            "--scenario",
            "paper-3uav",
            "--max-partners",
            "4",
            "--features-extractor",
            "partner_set",
            "--features-extractor-kwargs",
            '{"hidden": 8}',
        ]
    )
    assert cfg.features_extractor_kwargs == {"max_partners": 4, "hidden": 8} and not cfg.scenario_mix
    for kw, match in [
        ({"features_extractor": "attention"}, "features_extractor"),
        ({"features_extractor": "partner_set"}, "needs max_partners"),
        ({"scenario_mix": "random-2uav,random-4uav", "max_partners": 2}, "max_partners=2"),
        ({"scenario": "paper-4uav", "eval_scenario": "paper-4uav", "max_partners": 1}, "max_partners=1"),
        (
            {
                "scenario_mix": "random-2uav",
                "max_partners": 1,
                "features_extractor": "partner_set",
                "features_extractor_kwargs": {"width": 3},
            },
            "width",
        ),
        ({"scenario_mix": "random-9uav"}, "unknown scenario"),
        ({"scenario_mix": "random-2uav,random-3uav", "num_envs": 1}, "num_envs=1"),
    ]:
        with pytest.raises(ValueError, match=match):
            TrainConfig(**kw)


def test_init_from_starts_a_fresh_run_from_a_saved_models_weights(trained, tmp_path):
    """``--init-from`` (a fine-tune): the new run's network before any update is the saved one,
    decision for decision; a model of another layout or a missing file is refused by name."""
    from baselines.learned import load_ppo
    from training.config import TrainConfig
    from training.train_ppo import InitMismatch, init_weights, make_env, make_model

    cfg, final = trained
    ft = TrainConfig(out=str(tmp_path / "ft"), **{**PPO_MIXED, "seed": cfg.seed + 7, "init_from": str(final)})
    base, env = make_env(ft)
    model = make_model(ft, env, None)
    assert not np.allclose(_params(model), _params(load_ppo(final)))  # another seed: other random weights
    init_weights(model, ft.init_from)
    assert np.array_equal(_params(model), _params(load_ppo(final)))
    obs = env.reset()
    a_new, _ = model.predict(obs, deterministic=True)
    a_src, _ = load_ppo(final).predict(obs, deterministic=True)
    assert np.array_equal(a_new, a_src)

    plain = TrainConfig(out=str(tmp_path / "plain"), num_envs=2, n_steps=16, batch_size=32, net_arch=[8])
    _, penv = make_env(plain)
    with pytest.raises(InitMismatch, match="other layers"):
        init_weights(make_model(plain, penv, None), str(final))
    with pytest.raises(ValueError, match="init_from: model file not found: 'nope.zip'"):
        TrainConfig(out=str(tmp_path / "x"), init_from="nope.zip")
