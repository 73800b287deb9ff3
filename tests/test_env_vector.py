"""The SB3 VecEnv face: identical to the ParallelEnv, auto-reset, SB3 and SuperSuit routes."""

from __future__ import annotations

import numpy as np
import pytest

import uavtrack_env


def _actions(rng, n_envs, n_uavs):
    return rng.uniform(-1.2, 1.2, (n_envs * n_uavs, 2))


@pytest.mark.parametrize("name", ["paper-2uav", "maneuver-4uav", "random-3uav"])
def test_vector_env_matches_parallel_env_for_same_seeds(name):
    """Same seeds, same actions: the same trajectories, bit for bit (observations, rewards,
    estimates): both faces run one per-env step kernel, so the batch size changes no rounding."""
    B, seed, steps = 4, 100, 60
    venv = uavtrack_env.vector_env(B, name, seed=seed, horizon=steps)
    N = venv.n_agents
    rng = np.random.default_rng(0)
    acts = [_actions(rng, B, N) for _ in range(steps)]
    vobs = [venv.reset()]
    vrew, vx, vst = [], [], []
    for k in range(steps):
        obs, rew, dones, infos = venv.step(acts[k])
        if k == steps - 1:
            assert dones.all()
            obs = np.stack([i["terminal_observation"] for i in infos])
            assert all(i["TimeLimit.truncated"] for i in infos)
        else:
            vx.append(venv.team().estimate.copy())
            vst.append(venv.team().uav_states.copy())
            assert not dones.any()
        vobs.append(obs)
        vrew.append(rew)
    for b in range(B):
        env = uavtrack_env.parallel_env(name, horizon=steps)
        obs, infos = env.reset(seed=seed + b)
        np.testing.assert_allclose(
            np.stack([obs[a] for a in env.possible_agents]), vobs[0][b * N : (b + 1) * N], atol=1e-6
        )
        for k in range(steps):
            act = {a: acts[k][b * N + i] for i, a in enumerate(env.possible_agents)}
            obs, rew, term, trunc, infos = env.step(act)
            np.testing.assert_array_equal(
                np.stack([obs[a] for a in env.possible_agents]), vobs[k + 1][b * N : (b + 1) * N]
            )
            np.testing.assert_array_equal(vrew[k][b * N : (b + 1) * N], np.float32(rew["uav_0"]))
            if k < steps - 1:
                np.testing.assert_array_equal(infos["uav_0"]["team"]["estimate"], vx[k][b])
                np.testing.assert_array_equal(infos["uav_0"]["team"]["uav_states"], vst[k][b])


@pytest.mark.parametrize("name", ["maneuver-3uav", "random-4uav"])
def test_threads_change_nothing(name):
    """Every env is stepped alone by the same kernel, so splitting the batch over threads
    (uneven slices here: 7 envs) gives bit-identical trajectories, rewards and resets."""
    B, steps = 7, 40
    runs = []
    for threads in (1, 2, 3):
        venv = uavtrack_env.vector_env(B, name, seed=11, threads=threads, horizon=25, action_repeat=2)
        trace = [venv.reset()]
        for k in range(steps):
            obs, rew, dones, _ = venv.step(_actions(np.random.default_rng(k), B, venv.n_agents))
            trace += [obs, rew, dones, venv.world.x.copy(), venv.world.P.copy(), venv.world.truth.copy()]
        runs.append(trace)
    for other in runs[1:]:
        for a, b in zip(runs[0], other):
            np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="threads must be a positive integer, got 0"):
        uavtrack_env.vector_env(2, name, threads=0)


def test_threaded_step_keeps_torch_thread_count():
    """numba's OpenMP pool and PyTorch share one OpenMP runtime; starting the pool must not
    change the thread count a learner set."""
    torch = pytest.importorskip("torch")
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        (torch.ones(64, 64) @ torch.ones(64, 64)).sum()
        venv = uavtrack_env.vector_env(4, "paper-2uav", seed=0, threads=2)
        venv.reset()
        venv.step(np.zeros((8, 2)))
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)


def test_auto_reset_continues_streams_like_parallel_reset():
    venv = uavtrack_env.vector_env(2, "random-2uav", seed=7, horizon=5)
    venv.reset()
    zero = np.zeros((4, 2))
    for _ in range(5):
        obs, _, dones, _ = venv.step(zero)
    assert dones.all()
    after = venv.world.uav_pos.copy()
    for b in range(2):
        env = uavtrack_env.parallel_env("random-2uav", horizon=5)
        env.reset(seed=7 + b)
        first, _ = env.reset()  # next episode of the same stream
        np.testing.assert_array_equal(env.world.uav_pos[0], after[b])
        np.testing.assert_allclose(np.stack(list(first.values())), obs[2 * b : 2 * b + 2], atol=1e-6)


def test_quiet_slots_share_one_read_only_empty_info():
    """Slots with nothing to report get NO_INFO (read-only; its copies are plain dicts), the
    slots whose episode ended fresh dicts with their own last observation; observations are
    new arrays each step, so one kept across a step or an auto-reset does not change."""
    import copy
    import pickle

    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from uavtrack_env.vector import NO_INFO

    venv = uavtrack_env.vector_env(3, "paper-2uav", seed=1, horizon=4)
    kept = [venv.reset()]
    kept_copies = [kept[0].copy()]
    rng = np.random.default_rng(2)
    for k in range(4):
        obs, _, dones, infos = venv.step(_actions(rng, 3, 2))
        assert type(infos) is list and len(infos) == 6
        if k < 3:
            assert not dones.any() and all(i is NO_INFO for i in infos)
            kept.append(obs)
            kept_copies.append(obs.copy())
    assert dones.all() and len({id(i) for i in infos}) == 6  # one fresh dict a finished slot
    last = np.stack([i["terminal_observation"] for i in infos])
    assert not np.array_equal(last, obs)  # the last observation, not the new episode's first
    for a, b in zip(kept, kept_copies):
        np.testing.assert_array_equal(a, b)
    infos[0]["extra"] = 1  # a finished slot's dict is the caller's
    assert NO_INFO == {} and len(NO_INFO) == 0 and NO_INFO.get("episode") is None and "x" not in NO_INFO
    for write in (
        lambda d: d.__setitem__("x", 1),
        lambda d: d.update(x=1),
        lambda d: d.setdefault("x", 1),
        lambda d: d.pop("x", None),
        lambda d: d.clear(),
    ):
        with pytest.raises(TypeError, match="read-only: copy it first"):
            write(NO_INFO)
    assert NO_INFO == {}
    for c in (
        NO_INFO.copy(),
        dict(NO_INFO),
        copy.copy(NO_INFO),
        copy.deepcopy(NO_INFO),
        pickle.loads(pickle.dumps(NO_INFO)),
    ):
        assert type(c) is dict and c == {}
        c["x"] = 1
    # SB3's wrappers write only into the finished slots' infos: episode stats and normalised
    # terminal observations arrive there, and nothing leaks into NO_INFO
    wrapped = VecNormalize(VecMonitor(uavtrack_env.vector_env(2, "paper-2uav", seed=3, horizon=3)))
    wrapped.reset()
    for _ in range(3):
        _, _, dones, infos = wrapped.step(np.zeros((4, 2)))
    assert dones.all() and all(i["episode"]["l"] == 3 and "terminal_observation" in i for i in infos)
    assert NO_INFO == {}


def test_vector_env_bad_actions():
    venv = uavtrack_env.vector_env(3, "paper-2uav", seed=0)
    venv.reset()
    before = venv.world.x.copy()
    with pytest.raises(ValueError, match=r"shape \(6, 2\)"):
        venv.step_async(np.zeros((5, 2)))
    a = np.zeros((6, 2))
    a[3, 1] = np.nan
    with pytest.raises(ValueError, match="env 1, uav_1"):
        venv.step_async(a)
    np.testing.assert_array_equal(venv.world.x, before)


def test_team_and_truth_are_batched():
    venv = uavtrack_env.vector_env(5, "maneuver-3uav", seed=0)
    venv.reset()
    team, truth = venv.team(), venv.truth()
    assert team.uav_states.shape == (5, 3, 4)
    assert team.estimate.shape == (5, 6) and team.covariance.shape == (5, 6, 6)
    assert team.delta.shape == (5, 3, 3) and truth["target"].shape == (5, 6)
    assert venv.state().shape == (5,) + venv.state_space.shape


def test_env_and_slot_counts_have_their_own_names():
    """n_envs is B (the envs), n_slots is B*N (SB3's num_envs); num_envs= is the older keyword."""
    venv = uavtrack_env.vector_env(5, "paper-3uav")
    assert (venv.n_envs, venv.n_slots, venv.num_envs, venv.n_worlds) == (5, 15, 15, 5)
    assert venv.reset().shape == (15, venv.observation_space.shape[0])
    for kw in ({"n_envs": 4}, {"num_envs": 4}):
        v = uavtrack_env.vector_env(scenario="paper-2uav", **kw)
        assert (v.n_envs, v.num_envs) == (4, 8)
    assert uavtrack_env.vector_env().n_envs == 1
    assert uavtrack_env.vector_env(np.int64(2)).n_slots == 4
    with pytest.raises(ValueError, match="not both"):
        uavtrack_env.vector_env(2, num_envs=2)
    for bad in (0, -1, 2.0, True, "2"):
        with pytest.raises(ValueError, match=f"n_envs must be a positive integer, got {bad!r}"):
            uavtrack_env.vector_env(bad)
    with pytest.raises(ValueError, match="num_envs must be a positive integer, got 0"):
        uavtrack_env.vector_env(num_envs=0)


def test_sb3_check_and_ppo_learns_a_step():
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    venv = VecMonitor(uavtrack_env.vector_env(2, "paper-2uav", horizon=64, action_repeat=10))
    model = PPO(
        "MlpPolicy", venv, n_steps=16, batch_size=32, n_epochs=1, seed=3, policy_kwargs={"net_arch": [16]}, device="cpu"
    )
    model.learn(total_timesteps=128)
    obs = venv.reset()
    act, _ = model.predict(obs, deterministic=True)
    assert act.shape == (4, 2)


def test_supersuit_route_still_works():
    ss = pytest.importorskip("supersuit")
    from stable_baselines3.common.vec_env import VecMonitor

    env = uavtrack_env.parallel_env("paper-2uav", horizon=30)
    vec = ss.pettingzoo_env_to_vec_env_v1(env)
    vec = ss.concat_vec_envs_v1(vec, 2, num_cpus=0, base_class="stable_baselines3")
    vec = VecMonitor(vec)
    obs = vec.reset()
    assert obs.shape == (4, env.observation_space("uav_0").shape[0])
    for _ in range(30):
        obs, rew, dones, infos = vec.step(np.zeros((4, 2)))
    assert dones.all()


def test_vector_env_refuses_non_numeric_actions():
    venv = uavtrack_env.vector_env(3, "paper-2uav", seed=0)
    venv.reset()
    before = venv.world.x.copy()
    with pytest.raises(ValueError, match="real numeric"):
        venv.step_async(np.full((6, 2), "0.1"))
    with pytest.raises(ValueError, match="real numeric"):
        venv.step_async(np.zeros((6, 2), dtype=complex))
    np.testing.assert_array_equal(venv.world.x, before)


def test_step_before_reset_raises():
    venv = uavtrack_env.vector_env(2, "paper-2uav")
    with pytest.raises(RuntimeError, match="before reset"):
        venv.step(np.zeros((4, 2)))
    from uavtrack_env import World, scenarios

    w = World(scenarios.get("paper-2uav"), 2)
    w.reset(seeds=[0], mask=np.array([True, False]))
    with pytest.raises(RuntimeError, match="env 1 .*never reset"):
        w.act(np.zeros((2, 2, 2)))


def test_world_act_refuses_nan_and_non_numeric():
    from uavtrack_env import World, scenarios

    w = World(scenarios.get("paper-2uav"), 3)
    w.reset(seeds=[0, 1, 2])
    a = np.zeros((3, 2, 2))
    a[2, 1, 0] = np.nan
    with pytest.raises(ValueError, match="env 2, uav_1 must be finite"):
        w.act(a)
    with pytest.raises(ValueError, match="real numeric"):
        w.act(np.zeros((3, 2, 2)).astype(str))
    with pytest.raises(ValueError, match="shape"):
        w.act(np.zeros((3, 2)))
    assert (w.t == 0).all()


def test_render_rgb_array_for_sb3_video(tmp_path):
    venv = uavtrack_env.vector_env(2, "paper-2uav", render_mode="rgb_array", max_cycles=3, seed=0)
    assert venv.render_mode == "rgb_array" and "rgb_array" in venv.metadata["render_modes"]
    venv.reset()
    for _ in range(4):  # past the horizon: env 0 resets and its track restarts
        venv.step(np.zeros((4, 2)))
    img = venv.render()
    assert img.shape[2] == 3 and img.dtype == np.uint8 and img.std() > 0
    # what SB3's VecVideoRecorder checks and calls (building one needs moviepy, not a dependency)
    assert venv.get_attr("render_mode") == ["rgb_array"] * venv.num_envs
    with pytest.raises(ValueError, match="render_mode"):
        uavtrack_env.vector_env(2, render_mode="human")


def test_auto_threads_follow_the_batch_and_numba_and_change_no_number():
    """threads=None: one thread for a small batch (numba's pool never started), at most numba's
    thread count for a large one; the numbers are those of one thread, observations included."""
    import os
    import subprocess
    import sys

    import numba

    from uavtrack_env.world import ENVS_PER_THREAD, World, auto_threads

    sc = uavtrack_env.scenarios.get("random-3uav")
    assert World(sc, 1, threads=None).threads == 1 and auto_threads(2 * ENVS_PER_THREAD - 1) == 1
    big = 4096
    assert World(sc, big, threads=None).threads == min(numba.get_num_threads(), big // ENVS_PER_THREAD)
    # NUMBA_NUM_THREADS caps it (read when numba is imported, so in a fresh interpreter)
    code = "from uavtrack_env import World, scenarios; print(World(scenarios.get('paper-2uav'), 4096, threads=None).threads)"
    env = {**os.environ, "NUMBA_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[-1] == "1"
    B, steps = 2 * ENVS_PER_THREAD + 3, 12
    runs = []
    for threads in (1, None, 3):
        venv = uavtrack_env.vector_env(B, "random-3uav", seed=5, threads=threads, horizon=10)
        assert venv.world.threads == (auto_threads(B) if threads is None else threads)
        trace = [venv.reset()]
        for k in range(steps):
            obs, rew, dones, _ = venv.step(_actions(np.random.default_rng(k), B, venv.n_agents))
            trace += [obs, rew, dones, venv.world.x.copy(), venv.world.P.copy()]
        runs.append(trace)
    assert any(d.any() for d in runs[0][3::5])  # an auto-reset inside the run
    for other in runs[1:]:
        for a, b in zip(runs[0], other):
            np.testing.assert_array_equal(a, b)
