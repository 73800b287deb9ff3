"""RLlib training (``pip install .[rllib]``): a two-iteration subprocess smoke run writes
checkpoints, ``--resume`` continues it, and the checkpoint evaluates as ``rllib:<checkpoint>``
(batched, deterministic, decisions held for the trained ``action_repeat``) on the leaderboard.

Skipped where RLlib is not installed; ``make test-ray`` (CI) installs the extras in their own
venv and sets ``UAVTRACK_REQUIRE_RAY=1``, which turns the skip into a failure.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from tiny import RLLIB_FLAGS

if os.environ.get("UAVTRACK_REQUIRE_RAY"):
    import ray.rllib  # noqa: F401
else:
    pytest.importorskip(
        "ray.rllib",
        reason="the rllib extra is not installed (pip install -e '.[rllib]'; "
        "make test-ray runs these tests in their own venv)",
    )

import baselines  # noqa: E402
import uavtrack_env  # noqa: E402
from baselines import backends  # noqa: E402
from baselines.evaluation import EpisodeSpec  # noqa: E402
from uavtrack_env.observations import observe  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _train(out: Path, iterations: int, *extra):
    home = out.parent / "home"
    home.mkdir(exist_ok=True)
    env = {**os.environ, "HOME": str(home), "OMP_NUM_THREADS": "1"}
    cmd = [
        sys.executable,
        "-m",
        "training.train_rllib",
        "--out",
        str(out),
        "--iterations",
        str(iterations),
        *RLLIB_FLAGS,
        *extra,
    ]
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)


def test_env_under_rllibs_gymnasium():
    """The env passes PettingZoo's API test under the gymnasium RLlib pins, and in RLlib's wrapper."""
    import gymnasium
    from pettingzoo.test import parallel_api_test
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    parallel_api_test(uavtrack_env.parallel_env("paper-3uav", horizon=30), num_cycles=40)
    env = ParallelPettingZooEnv(uavtrack_env.parallel_env("paper-2uav", horizon=20, action_repeat=10))
    obs, _ = env.reset(seed=1)
    assert set(obs) == {"uav_0", "uav_1"} and env.observation_space["uav_0"].shape == (11,)
    _, rew, _, trunc, _ = env.step({a: np.zeros(2, np.float32) for a in obs})
    assert set(rew) == set(obs) and not trunc["__all__"]
    _, _, _, trunc, _ = env.step({a: np.zeros(2, np.float32) for a in obs})
    assert trunc["__all__"]
    assert int(gymnasium.__version__.split(".")[0]) == 1


def test_rllibs_wrapper_runs_a_lossy_network_with_each_agent_on_its_own_filter():
    """RLlib's PettingZoo wrapper over a networked scenario (issue 25): each agent's observation is
    its own UAV's (``observe`` on the World's per-UAV filters)."""
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    env = ParallelPettingZooEnv(uavtrack_env.parallel_env("paper-3uav", horizon=60, p_link=0.5, comm_range=40e3))
    obs, _ = env.reset(seed=2)
    for _ in range(10):
        obs, *_ = env.step({a: np.zeros(2, np.float32) for a in obs})
    world = env.par_env.world
    assert world.network is not None
    np.testing.assert_array_equal(np.stack([obs[f"uav_{i}"] for i in range(3)]), observe(world)[0])


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("rllib") / "run"
    r = _train(out, 2, "--checkpoint-every", "1")
    assert r.returncode == 0, r.stderr[-4000:]
    return out, r


def test_smoke_run_writes_checkpoints_and_logs(trained):
    out, r = trained
    ckpt = out / "checkpoint"
    assert (ckpt / "rllib_checkpoint.json").exists()
    assert (ckpt / "learner_group" / "learner" / "rl_module" / "shared").is_dir()
    cfg = json.loads((ckpt / "uavtrack_config.json").read_text())
    assert cfg["action_repeat"] == 10 and cfg["iteration"] == 2
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["iter_0001", "iter_0002"]
    rows = [json.loads(line) for line in (out / "progress.jsonl").read_text().splitlines()]
    assert [row["iteration"] for row in rows] == [1, 2]
    assert rows[-1]["env_steps"] == 400 and np.isfinite(rows[-1]["episode_return_mean"])
    assert np.isfinite(json.loads((out / "eval.json").read_text())["pos_rmse_mean"])
    assert "s/iteration" in r.stdout and "pos RMSE" in r.stdout
    # Ray's trial logs went under --out, nothing into $HOME
    home = out.parent / "home"
    assert not (home / "ray_results").exists() and not (home / ".ray").exists()
    assert (out / "ray_results").is_dir()


def test_rllib_trains_on_a_lossy_network(tmp_path):
    """One RLlib iteration on a networked scenario (issue 25): each agent learns from its own UAV's
    observation, and the run records the network it trained on."""
    out = tmp_path / "run"
    r = _train(out, 1, "--set", "p_link=0.5", "--set", "comm_range=40000")
    assert r.returncode == 0, r.stderr[-4000:]
    cfg = json.loads((out / "checkpoint" / "uavtrack_config.json").read_text())
    assert {"p_link": 0.5, "comm_range": 40000}.items() <= cfg["overrides"].items()
    assert np.isfinite(json.loads((out / "eval.json").read_text())["pos_rmse_mean"])


def test_rllib_trains_with_a_sensor_per_uav(tmp_path):
    """One RLlib iteration on a team with a sensor per UAV (issue 25 item 4), recorded as trained."""
    out = tmp_path / "run"
    r = _train(out, 1, "--set", "sensor=range_bearing,bearing_only")
    assert r.returncode == 0, r.stderr[-4000:]
    cfg = json.loads((out / "checkpoint" / "uavtrack_config.json").read_text())
    assert cfg["overrides"]["sensor"] == "range_bearing,bearing_only"
    assert np.isfinite(json.loads((out / "eval.json").read_text())["pos_rmse_mean"])


def test_resume_continues_iterations(trained, tmp_path):
    out, _ = trained
    run = tmp_path / "run"
    shutil.copytree(out, run)
    r = _train(run, 3, "--resume", "--checkpoint-every", "10", "--eval-episodes", "0")
    assert r.returncode == 0, r.stderr[-4000:]
    assert "resuming from" in r.stderr and "at iteration 2" in r.stderr
    rows = [json.loads(line) for line in (run / "progress.jsonl").read_text().splitlines()]
    assert [row["iteration"] for row in rows] == [1, 2, 3]
    assert rows[-1]["env_steps"] == 600  # the sample counter continued
    assert json.loads((run / "checkpoint" / "uavtrack_config.json").read_text())["iteration"] == 3


def test_policy_batched_deterministic_and_held(trained):
    out, _ = trained
    env = uavtrack_env.vector_env(3, "paper-2uav", seed=0)
    for spec in (f"rllib:{out / 'checkpoint'}", f"rllib:{out}", f"rllib:{out / 'checkpoints' / 'iter_0001'}"):
        pol = baselines.make_policy(spec, env)
        assert pol.interval == 10 and pol.uses_observations
    import ray

    assert not ray.is_initialized()  # loading a module starts no Ray
    pol = baselines.make_policy(f"rllib:{out}", env)
    world = env.world
    obs = observe(world)
    team = world.team()
    a = pol.act_batch(team, obs)
    assert a.shape == (3, 2, 2) and np.all(np.abs(a) <= 1)
    # one forward pass for all B * N rows == row by row, and repeatable
    rows = np.concatenate([pol.actions(obs.reshape(6, -1)[i : i + 1]) for i in range(6)]).reshape(3, 2, 2)
    np.testing.assert_allclose(np.clip(rows, -1, 1), a, rtol=1e-6, atol=1e-7)
    pol.reset(0)
    np.testing.assert_array_equal(pol.act_batch(team, obs), a)
    # the decision is held for action_repeat = 10 calls
    for _ in range(9):
        np.testing.assert_array_equal(pol.act_batch(team, obs * 0.5), a)
        assert pol.held
    assert not np.array_equal(pol.act_batch(team, obs * 0.5), a)
    with pytest.raises(ValueError, match="expects observations of shape"):
        baselines.make_policy(f"rllib:{out}", uavtrack_env.vector_env(1, "paper-3uav"))
    with pytest.raises(ValueError, match="checkpoint not found"):
        baselines.make_policy("rllib:/no/such/checkpoint", env)


def test_checkpoint_on_the_leaderboard(trained, tmp_path):
    out, _ = trained
    spec = EpisodeSpec(f"rllib:{out / 'checkpoint'}", "paper-2uav", overrides={"horizon": 100})
    tasks = [(spec, c, k == 0) for k, c in enumerate(backends.chunks(range(6), 3))]
    serial = backends.run_tasks(tasks, backend="serial")
    pooled = backends.run_tasks(tasks, backend="process", workers=2)
    for s, p in zip(serial, pooled):
        for k in s["series"]:
            np.testing.assert_array_equal(s["series"][k], p["series"][k])
    cmd = [
        sys.executable,
        "-m",
        "baselines.leaderboard",
        "--quick",
        "--episodes",
        "3",
        "--set",
        "horizon=100",
        "--policies",
        "feedback",
        f"rllib:{out}",
        "--out",
        str(tmp_path / "lb"),
        "--no-progress",
        "--workers",
        "2",
    ]
    r = subprocess.run(
        cmd,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "HOME": str(tmp_path), "OMP_NUM_THREADS": "1"},
    )
    assert r.returncode == 0, r.stderr[-4000:]
    assert f"| rllib:{out.name} |" in (tmp_path / "lb" / "leaderboard.md").read_text()
    rec = json.loads((tmp_path / "lb" / "leaderboard.json").read_text())
    # --quick is the approach-2 task, on the benchmark's held-out evaluation seeds
    assert [e["seed"] for e in rec["episodes"]["approach-2"][f"rllib:{out.name}"]] == [200000, 200001, 200002]


# -- one network for any team size: the mixed-N vector env, the partner-set module ---------------

from gymnasium import spaces  # noqa: E402

from uavtrack_env import scenarios  # noqa: E402

#: a mixed-N run of two iterations, on top of RLLIB_FLAGS (``_train`` passes those first: 2 envs
#: per runner, one epoch, 8 hidden units, 20-decision episodes): N = 2 and 4 (one env each: 6 UAV
#: slots), 120-step batches (20 decisions of every slot), the partner-set module
RLLIB_MIXED = [
    "--scenario-mix",
    "random-2uav,random-4uav",
    "--max-partners",
    "3",
    "--features-extractor",
    "partner_set",
    "--features-extractor-kwargs",
    '{"hidden": 8}',
    "--train-batch-size",
    "120",
    "--minibatch-size",
    "60",
    "--normalize-reward",
    "--vf-clip-param",
    "0",
    "--kl-coeff",
    "0",
    "--eval-scenario",
    "paper-3uav",
]


@pytest.mark.parametrize(
    "bad, match",
    [
        ({"scenario_mix": "random-2uav,no-such-scenario"}, "unknown scenario 'no-such-scenario'"),
        ({"scenario_mix": "random-2uav:-1"}, "weight of 'random-2uav' must be a positive number"),
        ({"max_partners": -1}, "max_partners must be an integer >= 0, got -1"),
        ({"scenario_mix": "random-4uav", "max_partners": 2}, "max_partners"),
        ({"features_extractor": "attention", "max_partners": 2}, "features_extractor must be '' or 'partner_set'"),
        ({"features_extractor": "partner_set"}, "needs max_partners >= 1"),
        ({"features_extractor": "partner_set", "max_partners": 2, "features_extractor_kwargs": {"width": 4}}, "width"),
        ({"features_extractor_kwargs": {"hidden": 4}}, "without a features_extractor"),
        ({"normalize_reward": True}, "normalize_reward needs a scenario_mix"),
        ({"scenario_mix": "random-2uav,random-3uav", "train_batch_size": 1001}, "multiple of the mix's 5 UAV slots"),
        ({"vf_clip_param": -1.0}, "vf_clip_param must be a finite number >= 0"),
        ({"kl_coeff": float("nan")}, "kl_coeff must be a finite number >= 0"),
        ({"log_std_init": float("inf")}, "log_std_init must be a finite number"),
        ({"eval_every": -2}, "eval_every must be an integer >= 0"),
        ({"sb3_update": True}, "sb3_update needs features_extractor='partner_set'"),
    ],
)
def test_config_refuses_bad_mix_fields(bad, match):
    from training.train_rllib import RLlibConfig

    with pytest.raises(ValueError, match=match):
        RLlibConfig(**{"num_envs_per_env_runner": 2, **bad})


def test_config_mix_defaults_and_what_resume_may_change(tmp_path):
    from training.train_rllib import RLlibConfig

    cfg = RLlibConfig(
        scenario_mix="random-2uav,random-3uav,random-4uav", features_extractor="partner_set", train_batch_size=1100
    )
    # a mix pads to its largest team by default; num_envs_per_env_runner = 4 envs split by weight
    assert cfg.max_partners == 3 and cfg.features_extractor_kwargs == {"max_partners": 3, "hidden": 32}
    assert cfg.mix() == {"random-2uav": 2, "random-3uav": 1, "random-4uav": 1} and cfg.n_slots() == 2 * 2 + 3 + 4
    assert RLlibConfig().scenario_mix == "" and RLlibConfig().features_extractor == ""  # today's path by default
    cfg.save(tmp_path / "config.json")
    RLlibConfig(**{**_asdict(cfg), "iterations": 500, "eval_every": 7}).check_resume(tmp_path / "config.json")
    for changed in ({"normalize_reward": True}, {"max_partners": 5}, {"vf_clip_param": 0.0}):
        with pytest.raises(ValueError, match=next(iter(changed))):
            RLlibConfig(**{**_asdict(cfg), **changed}).check_resume(tmp_path / "config.json")


def _asdict(cfg):
    from dataclasses import asdict

    return asdict(cfg)


def _mix(horizons=(50.0, 70.0)):
    """Two Worlds (N = 2, 3) with different horizons, so one resets while the other steps."""
    return [
        (scenarios.get("random-2uav", horizon=horizons[0], action_repeat=10), 2),
        (scenarios.get("random-3uav", horizon=horizons[1], action_repeat=10), 1),
    ]


def test_slot_vector_env_replays_each_env_bit_for_bit():
    """Every env of the vector env, over several episodes and the deferred (NEXT_STEP) resets,
    is the trajectory ``parallel_env(...).reset(seed=seed + b)`` gives with the same actions."""
    from training.rllib_env import SlotVectorEnv

    K, seed = 3, 11
    env = SlotVectorEnv(_mix(), max_partners=K)
    assert env.num_envs == 2 * 2 + 3 and env.single_observation_space.shape == (8 + 4 * K,)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(0)
    slot_env, slot0 = env.base.slot_env, env.base.slot_offsets
    # per env b: list of episodes, each a list of (obs (N, d), action (N, 2), reward)
    traj = {b: [[]] for b in range(env.base.n_envs)}
    last_obs = {b: obs[slot_env == b] for b in traj}
    resets = 0
    for _ in range(20):
        a = rng.uniform(-1.2, 1.2, (env.num_envs, 2))
        obs, rew, term, trunc, _ = env.step(a)
        assert not term.any()
        for b in traj:
            rows = slot_env == b
            if len(traj[b][-1]) and traj[b][-1][-1] == "done":  # this call showed the new episode
                traj[b][-1].pop()
                traj[b].append([])
                np.testing.assert_array_equal(rew[rows], 0.0)
                assert not trunc[rows].any()
                resets += 1
            else:
                assert len(set(rew[rows].tolist())) == 1  # every UAV of an env gets its team reward
                traj[b][-1].append((last_obs[b], a[rows], float(rew[rows][0])))
                if trunc[rows].all():
                    traj[b][-1].append("done")
                else:
                    assert not trunc[rows].any()
            last_obs[b] = obs[rows]
    assert resets >= 3 and np.all(np.diff(slot0) > 0)
    for b, episodes in traj.items():
        k, _ = env.base.env_of(b)
        sc = env.base.scenarios[k]
        pz = uavtrack_env.parallel_env(sc, max_partners=K)
        for e, steps in enumerate(episodes):
            steps = [s for s in steps if s != "done"]
            o, _ = pz.reset(seed=seed + b) if e == 0 else pz.reset()
            for ob, act, r in steps:
                np.testing.assert_array_equal(np.stack([o[f"uav_{i}"] for i in range(sc.n_uavs)]), ob)
                o, rr, _, tr, _ = pz.step({f"uav_{i}": act[i] for i in range(sc.n_uavs)})
                assert rr["uav_0"] == pytest.approx(r, rel=1e-6)
        assert len(episodes) >= 2


def test_slot_vector_env_seeds_env_runners_apart():
    """RLlib resets runner w with seed + w: its envs start where the previous runner's end."""
    from training.rllib_env import SlotVectorEnv

    mix = _mix()
    for w in (0, 1, 2):
        obs, _ = SlotVectorEnv(mix, max_partners=3, rllib_seed=7).reset(seed=7 + w)
        ref = uavtrack_env.mixed_vector_env(mix, seed=7 + 3 * w, max_partners=3).reset()  # 3 envs a runner
        np.testing.assert_array_equal(obs, ref)


def test_slot_vector_env_reward_scale_is_sb3s_vecnormalize():
    """``normalize_reward`` gives the rewards SB3's VecNormalize(norm_reward) gives on the same
    steps (one horizon, so the two envs stay in step)."""
    sb3_vec = pytest.importorskip("stable_baselines3.common.vec_env")
    from training.rllib_env import SlotVectorEnv

    mix = _mix(horizons=(50.0, 50.0))
    env = SlotVectorEnv(mix, max_partners=3, normalize_reward=True, gamma=0.9)
    ref = sb3_vec.VecNormalize(uavtrack_env.mixed_vector_env(mix, max_partners=3), norm_obs=False, gamma=0.9)
    env.reset(seed=5)
    ref.seed(5)
    ref.reset()
    rng = np.random.default_rng(1)
    checked, shown_reset = 0, False
    for _ in range(13):
        a = rng.uniform(-1, 1, (env.num_envs, 2))
        _, rew, _, trunc, _ = env.step(a)
        if shown_reset:  # that call only showed the new episodes: SB3 has no such step
            assert not rew.any()
        else:
            _, r_ref, _, _ = ref.step(a)
            np.testing.assert_allclose(rew, r_ref, rtol=1e-5)
            checked += 1
        shown_reset = trunc.any()
    assert checked >= 10
    assert abs(env.reward_scale.var - ref.ret_rms.var) <= 1e-9 * max(1.0, ref.ret_rms.var)


def _module(K=3, hidden=8, seed=0, **cfg):
    import torch

    from training.rllib_module import PartnerSetModule

    torch.manual_seed(seed)
    return PartnerSetModule(
        observation_space=spaces.Box(-1, 1, (8 + 4 * K,), np.float32),
        action_space=spaces.Box(-1, 1, (2,), np.float32),
        model_config={
            "max_partners": K,
            "hidden": hidden,
            "net_arch": [16, 16],
            "features_extractor": "partner_set",
            **cfg,
        },
    )


def _padded_obs(K=3):
    venv = uavtrack_env.mixed_vector_env({"random-2uav": 2, "random-3uav": 1, "random-4uav": 1}, seed=2, max_partners=K)
    venv.reset()
    rng = np.random.default_rng(0)
    for _ in range(4):
        obs, *_ = venv.step(rng.uniform(-1, 1, (venv.num_envs, 2)))
    return obs


def _mean_action(module, obs):
    import torch
    from ray.rllib.core import Columns

    with torch.no_grad():
        out = module.forward_inference({Columns.OBS: torch.as_tensor(obs)})
    return out[Columns.ACTION_DIST_INPUTS][:, :2].numpy()


def test_module_ignores_partner_order_and_absent_slots():
    K = 3
    module, obs = _module(K), _padded_obs(K)
    base = _mean_action(module, obs)
    rng = np.random.default_rng(3)
    for _ in range(4):
        perm = np.stack([rng.permutation(K) for _ in obs])
        shuffled = obs.copy()
        blocks = obs[:, 8 : 8 + 3 * K].reshape(len(obs), K, 3)
        shuffled[:, 8 : 8 + 3 * K] = np.take_along_axis(blocks, perm[..., None], axis=1).reshape(len(obs), -1)
        shuffled[:, 8 + 3 * K :] = np.take_along_axis(obs[:, 8 + 3 * K :], perm, axis=1)
        np.testing.assert_allclose(_mean_action(module, shuffled), base, rtol=0, atol=1e-6)
    absent = np.repeat(obs[:, 8 + 3 * K :] < 0.5, 3, axis=1)
    assert absent.any()
    for fill in (7.0, np.nan):
        garbage = obs.copy()
        garbage[:, 8 : 8 + 3 * K][absent] = fill
        np.testing.assert_array_equal(_mean_action(module, garbage), base)
    # the test can fail: a present partner's block moves the action
    moved = obs.copy()
    moved[:, 8:11] = -moved[:, 8:11]
    assert np.abs(_mean_action(module, moved) - base).max() > 1e-6


def test_module_is_sb3s_policy_on_the_same_weights():
    """With SB3's weights copied in, the module's mean action, log std and value are those of SB3's
    MlpPolicy with the partner-set extractor: the two trainers train the same network."""
    pytest.importorskip("stable_baselines3")
    import torch
    from ray.rllib.core import Columns
    from stable_baselines3.common.policies import ActorCriticPolicy

    from training.extractor import policy_kwargs

    K = 3
    obs_space = spaces.Box(-1, 1, (8 + 4 * K,), np.float32)
    sb3 = ActorCriticPolicy(
        obs_space,
        spaces.Box(-1, 1, (2,), np.float32),
        lambda _: 3e-4,
        log_std_init=-0.5,
        **policy_kwargs(K, hidden=8, net_arch=[16, 16]),
    )
    module = _module(K, seed=1)
    rename = {
        "features_extractor.": "features.",
        "mlp_extractor.policy_net.": "pi_net.",
        "mlp_extractor.value_net.": "vf_net.",
    }
    state = {}
    for key, v in sb3.state_dict().items():
        if key.startswith(("pi_features_extractor.", "vf_features_extractor.")):
            continue  # SB3's aliases of the shared extractor
        for old, new in rename.items():
            key = key.replace(old, new) if key.startswith(old) else key
        state[key] = v
    module.load_state_dict(state)  # strict: the same parameters, one for one
    obs = torch.as_tensor(_padded_obs(K))
    with torch.no_grad():
        mean = sb3.get_distribution(obs).distribution.mean
        value = sb3.predict_values(obs).squeeze(-1)
        out = module.forward_train({Columns.OBS: obs})
        np.testing.assert_allclose(out[Columns.ACTION_DIST_INPUTS][:, :2], mean, atol=1e-6)
        np.testing.assert_allclose(out[Columns.ACTION_DIST_INPUTS][:, 2:], -0.5)
        np.testing.assert_allclose(module.compute_values({Columns.OBS: obs}), value, atol=1e-6)
        np.testing.assert_allclose(module.compute_values({}, embeddings=out[Columns.EMBEDDINGS]), value, atol=1e-6)
    # and it starts as SB3 starts: orthogonal layers with SB3's gains, the action layer small
    fresh = _module(K, seed=2)
    w = fresh.action_net.weight.detach()
    assert torch.linalg.svdvals(w).max() == pytest.approx(0.01, rel=1e-4)
    assert torch.linalg.svdvals(fresh.pi_net[0].weight.detach()).max() == pytest.approx(np.sqrt(2), rel=1e-4)


@pytest.fixture(scope="module")
def trained_mixed(tmp_path_factory):
    out = tmp_path_factory.mktemp("rllib_mixed") / "run"
    r = _train(out, 2, *RLLIB_MIXED, "--eval-every", "1")
    assert r.returncode == 0, r.stderr[-4000:]
    return out, r


def test_mixed_smoke_run_trains_and_plays_any_team_size(trained_mixed, tmp_path):
    out, r = trained_mixed
    rows = [json.loads(line) for line in (out / "progress.jsonl").read_text().splitlines()]
    # 120 agent steps per iteration: 20 decisions of each of the 2 + 4 UAV slots
    assert [row["agent_steps"] for row in rows] == [120, 240] and np.isfinite(rows[-1]["vf_loss"])
    saved = json.loads((out / "checkpoint" / "uavtrack_config.json").read_text())
    assert saved["module_id"] == "default_policy" and saved["max_partners"] == 3
    scale = json.loads((out / "checkpoint" / "reward_scale.json").read_text())
    assert scale["count"] > 120 and scale["var"] > 0
    from training.train_rllib import eval_curve

    steps, rmse = eval_curve(out)
    assert steps.tolist() == [120, 240] and np.isfinite(rmse).all()
    from baselines.evaluation import run_episodes

    for scenario, N in (("paper-2uav", 2), ("random-4uav", 4)):
        pol = baselines.make_policy(f"rllib:{out}", uavtrack_env.vector_env(2, scenario, seed=0))
        assert pol.max_partners == 3 and pol.interval == 10
        env = uavtrack_env.vector_env(2, scenario, seed=0)  # unpadded: the policy pads
        a = pol.act_batch(env.world.team(), observe(env.world))
        padded = observe(env.world, 3)
        b = baselines.make_policy(f"rllib:{out}", env).actions(padded.reshape(2 * N, -1)).reshape(2, N, 2)
        np.testing.assert_array_equal(a, b)
        res = run_episodes(
            EpisodeSpec(f"rllib:{out}", scenario, overrides={"horizon": 100}), [0, 1], record_tracks=False
        )
        assert np.isfinite(res["series"]["pos_sq"]).all()
    with pytest.raises(ValueError, match="max_partners=3 partner slots: it flies teams of up to 4"):
        baselines.make_policy(f"rllib:{out}", uavtrack_env.vector_env(1, scenarios.get("random-4uav", n_uavs=5)))


def test_mixed_resume_restores_the_reward_scale(trained_mixed, tmp_path):
    out, _ = trained_mixed
    run = tmp_path / "run"
    shutil.copytree(out, run)
    before = json.loads((run / "checkpoint" / "reward_scale.json").read_text())
    r = _train(run, 3, *RLLIB_MIXED, "--resume", "--eval-episodes", "0")
    assert r.returncode == 0, r.stderr[-4000:]
    after = json.loads((run / "checkpoint" / "reward_scale.json").read_text())
    assert after["count"] == pytest.approx(before["count"] + 120)  # continued, not restarted at 1e-4
    r = _train(run, 4, *RLLIB_MIXED, "--resume", "--max-partners", "4")
    assert r.returncode != 0 and "max_partners" in r.stderr


def _learner(learner_class=None):
    """A PPO Learner of the partner-set module, built in this process (no Ray)."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    from training.rllib_module import PartnerSetModule

    obs_space, act_space = spaces.Box(-1, 1, (8 + 4 * 3,), np.float32), spaces.Box(-1, 1, (2,), np.float32)
    model = {"max_partners": 3, "hidden": 4, "net_arch": [8], "features_extractor": "partner_set"}
    config = (
        PPOConfig()
        .environment(observation_space=obs_space, action_space=act_space)
        .rl_module(rl_module_spec=RLModuleSpec(module_class=PartnerSetModule, model_config=model))
        .training(use_kl_loss=False, vf_clip_param=float("inf"))
    )
    if learner_class is not None:
        config = config.training(learner_class=learner_class)
    spaces_ = {"__env__": (obs_space, act_space), "default_policy": (obs_space, act_space)}
    return config.build_learner(env=None, spaces=spaces_), config


def test_sb3_update_standardises_advantages_per_minibatch_with_adams_eps():
    """``--sb3-update``'s loss on raw advantages is RLlib's loss on the advantages standardised
    over the minibatch's valid rows (SB3's formula); its Adam has SB3's eps."""
    import torch
    from ray.rllib.core import Columns
    from ray.rllib.evaluation.postprocessing import Postprocessing

    from training.rllib_module import sb3_style_learner

    sb3_like, config = _learner(sb3_style_learner())
    plain, _ = _learner()
    assert [o.defaults["eps"] for o in sb3_like._named_optimizers.values()] == [1e-5]
    assert [o.defaults["eps"] for o in plain._named_optimizers.values()] == [1e-8]
    module = sb3_like.module["default_policy"]
    plain.module["default_policy"].load_state_dict(module.state_dict())
    rng = np.random.default_rng(4)
    M = 40
    obs = torch.as_tensor(_padded_obs(3)[np.arange(M) % 7])
    with torch.no_grad():
        dist_in = module.forward_inference({Columns.OBS: obs})[Columns.ACTION_DIST_INPUTS]
    mask = torch.as_tensor(rng.uniform(size=M) > 0.2)
    adv = torch.as_tensor(rng.normal(3.0, 5.0, M), dtype=torch.float32)
    batch = {
        Columns.OBS: obs,
        Columns.ACTIONS: torch.as_tensor(rng.uniform(-1, 1, (M, 2)), dtype=torch.float32),
        Columns.ACTION_DIST_INPUTS: dist_in,
        Columns.ACTION_LOGP: torch.as_tensor(rng.normal(-1.0, 0.3, M), dtype=torch.float32),
        Columns.LOSS_MASK: mask,
        Postprocessing.ADVANTAGES: adv,
        Postprocessing.VALUE_TARGETS: torch.as_tensor(rng.normal(0, 2, M), dtype=torch.float32),
    }

    def loss(learner, b):
        fwd = learner.module["default_policy"].forward_train(b)
        out = learner.compute_loss_for_module(module_id="default_policy", config=config, batch=b, fwd_out=fwd)
        return out.detach().item()

    a = adv[mask]
    standardised = {**batch, Postprocessing.ADVANTAGES: (adv - a.mean()) / (a.std() + 1e-8)}
    assert loss(sb3_like, batch) == pytest.approx(loss(plain, standardised), rel=1e-5)
    assert abs(loss(plain, batch) - loss(plain, standardised)) > 1e-3  # raw advantages give another loss
