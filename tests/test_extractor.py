"""The partner-set features extractor: a numpy oracle, partner-order invariance of features and
of a PPO policy's actions, no influence of absent slots, save/load, and bad input."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")  # the extractor is a torch module (tests/conftest.py)

from gymnasium import spaces  # noqa: E402

import uavtrack_env  # noqa: E402
from training.extractor import PartnerSetExtractor, policy_kwargs  # noqa: E402

K = 3


def _padded_obs():
    """Real padded observations of N = 2, 3, 4 teams (1, 2 and 3 present partners)."""
    venv = uavtrack_env.mixed_vector_env({"random-2uav": 2, "random-3uav": 2, "maneuver-4uav": 2}, seed=3, horizon=30)
    venv.reset()
    rng = np.random.default_rng(0)
    for _ in range(6):
        obs, *_ = venv.step(rng.uniform(-1, 1, (venv.num_envs, 2)))
    return obs


def _extractor(seed=0, hidden=16):
    torch.manual_seed(seed)
    return PartnerSetExtractor(spaces.Box(-1, 1, (8 + 4 * K,), np.float32), max_partners=K, hidden=hidden)


def _permute(obs, rng):
    """Each row's partner slots shuffled (blocks and presence flags together), absent ones too."""
    out = obs.copy()
    for m in range(len(obs)):
        perm = rng.permutation(K)
        blocks = obs[m, 8 : 8 + 3 * K].reshape(K, 3)
        out[m, 8 : 8 + 3 * K] = blocks[perm].ravel()
        out[m, 8 + 3 * K :] = obs[m, 8 + 3 * K :][perm]
    return out


def _oracle(ext, obs):
    """The docstring's formula, partner by partner, in float64."""
    W = [
        (layer.weight.detach().double().numpy(), layer.bias.detach().double().numpy())
        for layer in ext.partner
        if isinstance(layer, torch.nn.Linear)
    ]
    rows = []
    for o in obs.astype(np.float64):
        hs = []
        for k in range(K):
            if o[8 + 3 * K + k] > 0.5:
                h = o[8 + 3 * k : 11 + 3 * k]
                for w, b in W:
                    h = np.tanh(w @ h + b)
                hs.append(h)
        hs = np.array(hs)
        rows.append(np.concatenate([o[:8], hs.mean(axis=0), hs.max(axis=0), [len(hs) / K]]))
    return np.array(rows)


def _features(ext, obs):
    with torch.no_grad():
        return ext(torch.as_tensor(obs)).numpy()


def test_matches_oracle_on_real_observations():
    obs = _padded_obs()
    ext = _extractor()
    assert ext.features_dim == 8 + 2 * 16 + 1
    np.testing.assert_allclose(_features(ext, obs), _oracle(ext, obs), atol=1e-5)
    # N differs across the batch: the count feature says 1/3, 2/3, 3/3 partners
    np.testing.assert_allclose(sorted(set(_features(ext, obs)[:, -1].round(4))), [1 / 3, 2 / 3, 1.0], atol=1e-4)


def test_partner_order_does_not_matter():
    obs = _padded_obs()
    ext = _extractor()
    rng = np.random.default_rng(1)
    base = _features(ext, obs)
    for _ in range(5):
        np.testing.assert_allclose(_features(ext, _permute(obs, rng)), base, rtol=0, atol=1e-6)
    # a sanity check that the test can fail: changing one present partner changes the features
    changed = obs.copy()
    changed[:, 8:11] = -changed[:, 8:11]
    assert np.abs(_features(ext, changed) - base).max() > 1e-3


def test_absent_slots_have_no_influence():
    obs = _padded_obs()
    ext = _extractor()
    absent = np.repeat(obs[:, 8 + 3 * K :] < 0.5, 3, axis=1)
    assert absent.any()
    base = _features(ext, obs)
    for fill in (5.0, -1.0, np.nan, np.inf):
        garbage = obs.copy()
        garbage[:, 8 : 8 + 3 * K][absent] = fill
        np.testing.assert_array_equal(_features(ext, garbage), base)
    # and no NaN reaches the gradients either
    x = torch.as_tensor(garbage)
    ext(x).sum().backward()
    assert all(torch.isfinite(p.grad).all() for p in ext.parameters())


def test_lone_uav_pools_to_zero():
    obs = np.zeros((1, 8 + 4 * K), dtype=np.float32)
    obs[0, :8] = 0.5
    f = _features(_extractor(), obs)
    np.testing.assert_array_equal(f[0, 8:], 0.0)
    np.testing.assert_array_equal(f[0, :8], 0.5)


def test_ppo_policy_actions_ignore_partner_order_and_survive_save_load(tmp_path):
    from stable_baselines3 import PPO

    venv = uavtrack_env.mixed_vector_env({"random-2uav": 1, "random-4uav": 1}, seed=0, horizon=20)
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=8,
        batch_size=24,
        n_epochs=1,
        seed=0,
        device="cpu",
        policy_kwargs=policy_kwargs(K, hidden=8, net_arch=[16]),
    )
    model.learn(total_timesteps=48)
    obs = _padded_obs()
    act, _ = model.predict(obs, deterministic=True)
    rng = np.random.default_rng(2)
    for _ in range(3):
        np.testing.assert_allclose(model.predict(_permute(obs, rng), deterministic=True)[0], act, atol=1e-5)
    model.save(tmp_path / "m.zip")
    loaded = PPO.load(tmp_path / "m.zip", device="cpu")
    assert isinstance(loaded.policy.features_extractor, PartnerSetExtractor)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], act)


def test_bad_input_raises():
    with pytest.raises(ValueError, match=r"not the padded layout with max_partners=3 \(expected \(20,\)\)"):
        PartnerSetExtractor(spaces.Box(-1, 1, (14,), np.float32), max_partners=3)
    with pytest.raises(ValueError, match="max_partners=0"):
        PartnerSetExtractor(spaces.Box(-1, 1, (8,), np.float32), max_partners=0)
    with pytest.raises(ValueError, match="hidden=0"):
        PartnerSetExtractor(spaces.Box(-1, 1, (20,), np.float32), max_partners=3, hidden=0)
