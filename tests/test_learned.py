"""ppo:<zip> loads without running pickled code; module:Class must be a Policy."""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import cloudpickle
import numpy as np
import pytest

import uavtrack_env
from baselines import make_policy, policy_class
from baselines.model_zip import load_ppo, safe_custom_objects

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "baselines" / "models" / "ppo_paper-2uav.zip"


class _Payload:
    """Unpickling this writes a marker file: proof that the zip's code ran."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (Path(self.marker).write_text, ("pwned",))


def _craft(tmp_path, key, extra_fields=None):
    """A copy of the shipped zip whose entry ``key`` is a pickle that writes a marker file."""
    marker = tmp_path / f"marker_{key}"
    src = zipfile.ZipFile(SHIPPED)
    data = json.loads(src.read("data"))
    entry = dict(data.get(key, {}))
    entry.update(extra_fields or {})
    entry[":serialized:"] = base64.b64encode(cloudpickle.dumps(_Payload(marker))).decode()
    data[key] = entry
    dst = tmp_path / f"crafted_{key}.zip"
    with zipfile.ZipFile(dst, "w") as z:
        for name in src.namelist():
            z.writestr(name, json.dumps(data) if name == "data" else src.read(name))
    shutil.copy(SHIPPED.with_suffix(".json"), dst.with_suffix(".json"))
    return dst, marker


@pytest.mark.parametrize("key", ["policy_class", "observation_space", "lr_schedule", "_last_obs", "ep_info_buffer"])
def test_crafted_zip_runs_no_code(tmp_path, key):
    path, marker = _craft(tmp_path, key)
    # the oracle: SB3's own loader runs the payload (so this test can fail)
    from stable_baselines3 import PPO

    try:
        PPO.load(path, device="cpu")
    except Exception:
        pass
    assert marker.exists(), "the crafted payload should run under a plain PPO.load"
    marker.unlink()
    env = uavtrack_env.parallel_env("paper-2uav")
    pol = make_policy(f"ppo:{path}", env)
    obs, infos = env.reset(seed=0)
    pol.reset(0)
    pol.act(obs, infos)
    assert not marker.exists()


def test_unknown_pickled_entry_is_refused(tmp_path):
    path, marker = _craft(tmp_path, "evil_hook")
    with pytest.raises(ValueError, match="evil_hook.*pickled code"):
        load_ppo(path)
    assert not marker.exists()


def test_unknown_policy_class_is_refused(tmp_path):
    path, _ = _craft(tmp_path, "policy_class", {"__init__": "<function Sneaky.__init__ at 0x1>"})
    with pytest.raises(ValueError, match="policy class 'Sneaky'"):
        load_ppo(path)


def test_not_a_zip_is_a_clear_error(tmp_path):
    bad = tmp_path / "model.zip"
    bad.write_bytes(b"")
    with pytest.raises(ValueError, match="not a Stable-Baselines3 model zip"):
        safe_custom_objects(bad)
    with pytest.raises(ValueError, match="not found"):
        load_ppo(tmp_path / "missing.zip")


def test_safe_load_predicts_like_sb3():
    from stable_baselines3 import PPO

    ref = PPO.load(SHIPPED, device="cpu")  # the shipped model is ours: trusted here, as the oracle
    safe = load_ppo(SHIPPED)
    obs = np.random.default_rng(0).uniform(-1, 1, (64, 11)).astype(np.float32)
    np.testing.assert_array_equal(ref.predict(obs, deterministic=True)[0], safe.predict(obs, deterministic=True)[0])
    assert safe.observation_space == ref.observation_space and safe.action_space == ref.action_space


def test_module_class_must_be_a_policy():
    with pytest.raises(ValueError, match="not a subclass of baselines.Policy"):
        policy_class("numpy:ndarray")
    with pytest.raises(ValueError, match="not a subclass of baselines.Policy"):
        policy_class("math:pi")
    with pytest.raises(ValueError, match="cannot import module"):
        policy_class("no_such_module_xyz:Thing")
    with pytest.raises(ValueError, match="has no attribute"):
        policy_class("baselines.simple:Nope")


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


def test_a_zip_without_its_config_warns_with_the_interval_it_assumes(tmp_path):
    """No training config beside the zip: the policy still runs, and says that it assumed one
    decision per simulation step and how to give the right interval."""
    pytest.importorskip("stable_baselines3")  # inside pytest.warns a missing module would read as "did not warn"
    bare = tmp_path / "nocard.zip"
    shutil.copy(SHIPPED, bare)
    env = uavtrack_env.parallel_env("paper-2uav")
    with pytest.warns(UserWarning, match=r"no training config.*action_repeat 1.*decision_interval=N"):
        pol = make_policy(f"ppo:{bare}", env)
    assert pol.interval == 1
    with_card = make_policy(f"ppo:{SHIPPED}", env)
    assert with_card.interval == json.loads(SHIPPED.with_suffix(".json").read_text())["action_repeat"]


def test_a_zip_swapped_under_the_loader_never_runs_its_payload(tmp_path):
    """A second thread swaps the model file between the shipped zip and a crafted one as fast as
    it can while the loader loads it 40 times: the bytes are read once, so every load is either
    the benign model or a clear refusal, and the payload never runs."""
    import threading

    crafted, marker = _craft(tmp_path, "lr_schedule")
    crafted_data = crafted.read_bytes()
    benign = SHIPPED.read_bytes()
    target = tmp_path / "swapped.zip"
    target.write_bytes(benign)
    shutil.copy(SHIPPED.with_suffix(".json"), target.with_suffix(".json"))
    stop = threading.Event()

    def swap():
        tmp = tmp_path / "swap.tmp"
        while not stop.is_set():
            for blob in (crafted_data, benign):
                tmp.write_bytes(blob)
                os.replace(tmp, target)

    t = threading.Thread(target=swap, daemon=True)
    t.start()
    loaded = refused = 0
    try:
        for _ in range(40):
            try:
                load_ppo(target)
                loaded += 1
            except ValueError:
                refused += 1
    finally:
        stop.set()
        t.join()
    assert not marker.exists()
    assert loaded + refused == 40


def _bounded(code: str, limit_bytes: int = 1_500 * 2**20) -> subprocess.CompletedProcess:
    """Run ``code`` in a subprocess whose address space is capped (a regression fails, not the machine)."""
    pre = f"import resource; resource.setrlimit(resource.RLIMIT_AS, ({limit_bytes}, {limit_bytes}))\n"
    return subprocess.run([sys.executable, "-c", pre + code], capture_output=True, text=True, cwd=ROOT, timeout=120)


def test_size_bounds_refuse_before_building(tmp_path):
    """A zip entry that inflates to 1 GiB, a declared observation space of 3e9 entries, and a layer of
    4e8 units in the zip's plain-JSON policy_kwargs: each a clear refusal naming its bound, inside a 1.5 GB cap."""
    pytest.importorskip("stable_baselines3")  # the subprocess loads through SB3
    src = zipfile.ZipFile(SHIPPED)
    bomb = tmp_path / "bomb.zip"
    with zipfile.ZipFile(bomb, "w", compression=zipfile.ZIP_DEFLATED) as z:
        for name in src.namelist():
            z.writestr(name, src.read(name))
        z.writestr("padding", b"\0" * 2**30)  # ~1 MB compressed
    shutil.copy(SHIPPED.with_suffix(".json"), bomb.with_suffix(".json"))
    data = json.loads(src.read("data"))
    data["observation_space"]["_shape"] = [3_000_000_000]
    wide_obs = tmp_path / "wide_obs.zip"
    with zipfile.ZipFile(wide_obs, "w") as z:
        for name in src.namelist():
            z.writestr(name, json.dumps(data) if name == "data" else src.read(name))
    shutil.copy(SHIPPED.with_suffix(".json"), wide_obs.with_suffix(".json"))
    data = json.loads(src.read("data"))
    data["policy_kwargs"]["net_arch"] = [400_000_000]  # the zip's own policy_kwargs, plain JSON
    wide_net = tmp_path / "wide_net.zip"
    with zipfile.ZipFile(wide_net, "w") as z:
        for name in src.namelist():
            z.writestr(name, json.dumps(data) if name == "data" else src.read(name))
    shutil.copy(SHIPPED.with_suffix(".json"), wide_net.with_suffix(".json"))
    for path, bound in (
        (bomb, "bound of an entry"),
        (wide_obs, "outside 1..10000 entries"),
        (wide_net, "at most 16 layers"),
    ):
        r = _bounded(
            "from baselines.model_zip import load_ppo\n"
            f"try:\n    load_ppo({str(path)!r})\nexcept ValueError as e:\n    print('REFUSED', e)\n"
        )
        assert r.returncode == 0 and "REFUSED" in r.stdout and bound in r.stdout, (path, r.stdout, r.stderr[-2000:])


def test_loading_and_flying_a_partner_set_model_imports_nothing_of_training():
    """Inference sits below training: the shipped partner-set model loads, rebuilds its extractor
    and flies its fast path without ``training`` (its features extractor lives in baselines)."""
    code = (
        "import sys, numpy as np, uavtrack_env\n"
        "from baselines import make_policy\n"
        "env = uavtrack_env.parallel_env('paper-3uav')\n"
        "pol = make_policy('ppo:ppo_general', env)\n"
        "fe = pol.sb3.policy.features_extractor\n"
        "print(type(fe).__module__, type(fe).__name__, pol.fast_actor is not None, fe.max_partners)\n"
        "print(sorted(m for m in sys.modules if m == 'training' or m.startswith('training.')))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    lines = r.stdout.strip().splitlines()
    assert lines[-2] == "baselines.extractor PartnerSetExtractor True 5"
    assert lines[-1] == "[]"


def test_training_extractor_is_the_one_class():
    """``training.extractor`` (where older code and SB3's own pickles name it) is the same class."""
    import training.extractor
    from baselines.extractor import PartnerSetExtractor

    assert training.extractor.PartnerSetExtractor is PartnerSetExtractor
