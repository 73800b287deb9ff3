"""The TorchRL faces (``pip install -e '.[marl]'``): TorchRL's own PettingZooWrapper over flat
infos, and the batched ``torchrl_env``: TorchRL's ``check_env_specs``, and the replay identity
against the PettingZoo ParallelEnv (env ``b`` seeded ``s`` is ``parallel_env.reset(seed=s + b)``,
bit for bit, through auto-resets and partial resets).

Skipped where torchrl is not installed; ``make test-marl`` installs the extra in its own venv
and sets ``UAVTRACK_REQUIRE_MARL=1``, which turns the skip into a failure.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from collections.abc import Mapping

import numpy as np
import pytest

if os.environ.get("UAVTRACK_REQUIRE_MARL"):
    import torchrl
else:
    torchrl = pytest.importorskip(
        "torchrl",
        reason="the marl extra is not installed (pip install -e '.[marl]'; "
        "make test-marl runs these tests in their own venv)",
    )

import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402
from torchrl.envs import PettingZooWrapper  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

import uavtrack_env  # noqa: E402
from uavtrack_env.team import TeamPicture  # noqa: E402
from uavtrack_env.torchrl_face import flat_infos, flatten_info, pettingzoo_env  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested")


def _stack(d: dict, agents) -> np.ndarray:
    return np.stack([d[a] for a in agents])


# -- item 0: TorchRL's own wrapper ---------------------------------------------------------


def test_flatten_info_joins_nested_keys_with_a_dot():
    a, b = np.arange(3.0), np.int64(4)
    assert flatten_info({"team": {"x": a, "deep": {"y": b}}, "z": 1.5}) == {"team.x": a, "team.deep.y": b, "z": 1.5}
    # tensordict's own flatten separator, so its unflatten gives the nesting back
    td = TensorDict({"team.x": torch.ones(2), "truth.target": torch.zeros(2)}, batch_size=()).unflatten_keys(".")
    assert set(td.keys(True, True)) == {("team", "x"), ("truth", "target")}
    with pytest.raises(ValueError, match="needs a PettingZoo ParallelEnv, got int"):
        flat_infos(3)


def test_pettingzoo_wrapper_builds_checks_and_replays_the_parallel_env():
    """PettingZooWrapper over flat infos builds, passes check_env_specs, and rolls out the
    ParallelEnv's own numbers; the ParallelEnv's default infos stay nested."""
    steps, seed = 12, 5
    pz = PettingZooWrapper(flat_infos(uavtrack_env.parallel_env("paper-3uav", horizon=steps)), return_state=True)
    check_env_specs(pz)
    assert pz.group_map == {"uav": ["uav_0", "uav_1", "uav_2"]}
    rng = np.random.default_rng(1)
    acts = rng.uniform(-1.3, 1.3, (steps, 3, 2)).astype(np.float32)
    td = pz.reset(seed=seed)  # the wrapper hands reset's keywords to the ParallelEnv
    trace = []
    for k in range(steps):
        td["uav", "action"] = torch.from_numpy(acts[k])
        td = pz.step(td)
        trace.append(td["next"].clone())
        td = td["next"]
    env = uavtrack_env.parallel_env("paper-3uav", horizon=steps)
    obs, infos = env.reset(seed=seed)
    # the default PettingZoo infos are untouched: still nested mappings
    assert isinstance(infos["uav_0"]["team"], Mapping) and set(infos["uav_0"]["team"]) == set(TeamPicture.FIELDS)
    agents = env.possible_agents
    for k in range(steps):
        obs, rew, term, trunc, infos = env.step({a: acts[k][i] for i, a in enumerate(agents)})
        out = trace[k]
        np.testing.assert_array_equal(out["uav", "observation"].numpy(), _stack(obs, agents))
        np.testing.assert_array_equal(out["uav", "reward"].numpy()[:, 0], np.float32(rew["uav_0"]))
        np.testing.assert_array_equal(out["state"].numpy(), env.state())
        assert bool(out["done"]) == trunc["uav_0"] == (k == steps - 1)
        # TorchRL's wrapper keeps infos in float32: our numbers, rounded once
        est = out["uav", "info", "team.estimate"].numpy()
        np.testing.assert_array_equal(est, np.tile(infos["uav_0"]["team"]["estimate"].astype(np.float32), (3, 1)))
        np.testing.assert_array_equal(
            out["uav", "info", "truth.target"].numpy()[0], infos["uav_0"]["truth"]["target"].astype(np.float32)
        )


def test_pettingzoo_env_passes_wrapper_options():
    pz = pettingzoo_env("paper-2uav", max_cycles=4, torchrl_return_state=False)
    assert "state" not in pz.observation_spec.keys()
    assert pz.rollout(10).shape == (4,)  # stops at the horizon of max_cycles decisions


# -- item 1: the batched env ------------------------------------------------------------------


@pytest.mark.parametrize(
    "name, overrides",
    [
        ("paper-3uav", {}),
        ("maneuver-4uav", {"max_partners": 5}),
        ("random-2uav", {"action_repeat": 2}),
        ("paper-3uav", {"p_link": 0.5, "comm_range": 40e3, "comm_delay": 1, "sensor": "bearing_only"}),
    ],
)
def test_batched_env_passes_check_env_specs(name, overrides):
    env = uavtrack_env.torchrl_env(3, name, seed=0, **overrides)
    check_env_specs(env)
    N = env.n_agents
    assert env.batch_size == (3,)
    assert env.observation_spec["uav", "observation"].shape[:2] == (3, N)
    assert env.observation_spec["state"].shape == (3, 5 * N + 5)
    assert env.full_action_spec["uav", "action"].shape == (3, N, 2)
    lean = uavtrack_env.torchrl_env(2, name, infos=False, **overrides)
    check_env_specs(lean)
    assert "info" not in lean.observation_spec.keys()
    # the per-env numbers only, flat: the same values as the full infos'
    flat = uavtrack_env.torchrl_env(3, name, seed=0, infos="scalars", **overrides)
    check_env_specs(flat)
    full = uavtrack_env.torchrl_env(3, name, seed=0, **overrides)
    act = TensorDict({"uav": {"action": torch.full((3, N, 2), 0.3)}}, batch_size=(3,))
    flat.set_seed(0), full.set_seed(0)  # check_env_specs used the first seeds
    flat.reset(), full.reset()
    a, b = flat.step(act.clone())["next", "info"], full.step(act.clone())["next", "info"]
    scalars = [f for f in TeamPicture.FIELDS if b["team", f].ndim == 1]
    assert set(a.keys()) == {"position_error", *scalars} and "track_consistent" in scalars
    assert torch.equal(a["position_error"], b["position_error"])
    for f in scalars:
        assert torch.equal(a[f], b["team", f]), f


@pytest.mark.parametrize("infos", [True, "scalars", False])
def test_unchecked_tensordicts_equal_the_checked_ones(infos):
    """On the CPU each step's tensordict is built without TensorDict's per-value checks: the
    checked constructor, on the same seeds and actions, gives the same keys, shapes, dtypes
    and values, through an auto-reset (horizon 3, 7 steps)."""
    envs = [uavtrack_env.torchrl_env(2, "paper-3uav", seed=4, horizon=3, infos=infos) for _ in range(2)]
    assert envs[0]._unchecked
    envs[1]._unchecked = False
    tds = [e.reset() for e in envs]
    g = torch.Generator().manual_seed(5)
    for _ in range(7):
        act = torch.rand(2, 3, 2, generator=g) * 2 - 1
        outs = []
        for k, e in enumerate(envs):
            tds[k].set(("uav", "action"), act.clone())
            out, tds[k] = e.step_and_maybe_reset(tds[k])
            outs.append(out)
        a, b = (o.exclude(("uav", "action")) for o in outs)
        assert set(a.keys(True, True)) == set(b.keys(True, True))
        for key in b.keys(True, True):
            assert a[key].dtype == b[key].dtype and torch.equal(a[key], b[key]), key
        assert a.batch_size == b.batch_size and a["next", "uav"].batch_size == b["next", "uav"].batch_size == (2, 3)


def _replay_parallel(name, seed, acts, horizon, episodes):
    """What parallel_env gives for one env: per decision (obs, reward, state, done, infos),
    episode after episode, the first seeded and the next ones continuing the stream."""
    env = uavtrack_env.parallel_env(name, horizon=horizon)
    agents = env.possible_agents
    out, k = [], 0
    for e in range(episodes):
        obs, infos = env.reset(seed=seed if e == 0 else None)
        out.append(("reset", _stack(obs, agents), None, env.state(), False, infos["uav_0"]))
        for _ in range(min(horizon, len(acts) - k)):
            obs, rew, _, trunc, infos = env.step({a: acts[k][i] for i, a in enumerate(agents)})
            out.append(("step", _stack(obs, agents), rew["uav_0"], env.state(), trunc["uav_0"], infos["uav_0"]))
            k += 1
    return out


def _assert_info(td_info, b, info, pos_idx):
    team = info["team"]
    for f in TeamPicture.FIELDS:
        np.testing.assert_array_equal(td_info["team", f][b].numpy(), team[f], err_msg=f)
    np.testing.assert_array_equal(td_info["truth", "target"][b].numpy(), info["truth"]["target"])
    # an oracle of its own: the distance between the two positions the filter state holds
    d = team["estimate"][list(pos_idx)] - info["truth"]["target"][list(pos_idx)]
    assert td_info["position_error"][b].item() == pytest.approx(float(np.sqrt(d @ d)), rel=1e-12)


@pytest.mark.parametrize("name", ["paper-3uav", "maneuver-3uav"])
def test_batched_env_replays_parallel_env_through_auto_resets(name):
    """step_and_maybe_reset over two and a half episodes: every env's observations, rewards,
    states, flags and infos are the ParallelEnv's, seeded seed + b, bit for bit (rewards rounded
    to float32 once); the auto-reset continues each stream as parallel_env.reset() does."""
    B, N, seed, horizon = 3, 3, 40, 8
    steps = 2 * horizon + 3
    env = uavtrack_env.torchrl_env(B, name, seed=seed, horizon=horizon)
    rng = np.random.default_rng(2)
    acts = rng.uniform(-1.3, 1.3, (steps, B, N, 2)).astype(np.float32)
    td = env.reset()
    resets, stepped = [td.clone()], []
    for k in range(steps):
        td["uav", "action"] = torch.from_numpy(acts[k])
        out, td = env.step_and_maybe_reset(td)
        stepped.append(out["next"].clone())
        if out["next", "done"].any():
            resets.append(td.clone())
    assert len(resets) == 3
    for b in range(B):
        ref = _replay_parallel(name, seed + b, acts[:, b], horizon, episodes=3)
        ref_resets = [r for r in ref if r[0] == "reset"]
        ref_steps = [r for r in ref if r[0] == "step"][:steps]
        for got, (_, obs, _, state, _, info) in zip(resets, ref_resets):
            np.testing.assert_array_equal(got["uav", "observation"][b].numpy(), obs)
            np.testing.assert_array_equal(got["state"][b].numpy(), state)
            _assert_info(got["info"], b, info, env.world.motion_model.pos_idx)
        for got, (_, obs, rew, state, done, info) in zip(stepped, ref_steps):
            np.testing.assert_array_equal(got["uav", "observation"][b].numpy(), obs)
            np.testing.assert_array_equal(got["uav", "reward"][b].numpy(), np.full((N, 1), np.float32(rew)))
            np.testing.assert_array_equal(got["state"][b].numpy(), state)
            assert got["done"][b].item() is done and got["truncated"][b].item() is done
            assert got["uav", "done"][b].all().item() is done and not got["terminated"][b].item()
            _assert_info(got["info"], b, info, env.world.motion_model.pos_idx)


def test_partial_reset_and_set_seed():
    """A '_reset' mask restarts only its envs (the others keep their episode); set_seed(s) seeds
    env b's next reset with s + b, like the constructor's seed; set_seed(None) drops them."""
    B, name = 3, "random-3uav"
    env = uavtrack_env.torchrl_env(B, name, horizon=20)
    env.set_seed(9)
    env.reset()
    zero = TensorDict({"uav": {"action": torch.zeros(B, 3, 2)}}, batch_size=(B,))
    for _ in range(4):
        env.step(zero.clone())
    before = env.world.uav_pos.copy()
    td = env.reset(TensorDict({"_reset": torch.tensor([[False], [True], [False]])}, batch_size=(B,)))
    ref = uavtrack_env.parallel_env(name, horizon=20)
    ref.reset(seed=10)
    obs, _ = ref.reset()  # env 1's second episode of its stream
    np.testing.assert_array_equal(td["uav", "observation"][1].numpy(), _stack(obs, ref.possible_agents))
    np.testing.assert_array_equal(env.world.uav_pos[[0, 2]], before[[0, 2]])
    assert env.world.t.tolist() == [4, 0, 4]
    # a set_seed applies to the envs a reset restarts, the others keep theirs for later
    env.set_seed(100)
    env.reset(TensorDict({"_reset": torch.tensor([[True], [False], [False]])}, batch_size=(B,)))
    td = env.reset()
    for b in range(B):
        ref = uavtrack_env.parallel_env(name, horizon=20)
        obs, _ = ref.reset(seed=100 + b)
        if b == 0:
            obs, _ = ref.reset()  # env 0 used its seed in the partial reset
        np.testing.assert_array_equal(td["uav", "observation"][b].numpy(), _stack(obs, ref.possible_agents))
    late = uavtrack_env.torchrl_env(B, name, horizon=20)
    late.set_seed(100)
    assert torch.equal(uavtrack_env.torchrl_env(B, name, seed=100, horizon=20).reset()["state"], late.reset()["state"])
    env.set_seed(5)
    env.set_seed(None)
    first = env.reset()["state"].clone()
    env.set_seed(5)
    assert not torch.equal(env.reset()["state"], first)


def test_batched_env_bad_input():
    for bad in (0, -2, 1.5, True):
        with pytest.raises(ValueError, match=f"n_envs must be a positive integer, got {bad!r}"):
            uavtrack_env.torchrl_env(bad)
    for bad in ("yes", 1, None):
        with pytest.raises(ValueError, match=re.escape(f"infos must be one of (True, 'scalars', False), got {bad!r}")):
            uavtrack_env.torchrl_env(2, infos=bad)
    for bad in (-1, 2.5, "3", True):
        with pytest.raises(ValueError, match=f"seed must be a non-negative integer or None, got {bad!r}"):
            uavtrack_env.torchrl_env(2, seed=bad)
    env = uavtrack_env.torchrl_env(2, "paper-2uav", seed=0, horizon=2)
    with pytest.raises(ValueError, match="seed must be a non-negative integer or None, got -3"):
        env.set_seed(-3)
    with pytest.raises(RuntimeError, match="never reset"):
        env.rand_step(env.full_action_spec.rand())
    td = env.reset()
    act = torch.zeros(2, 2, 2)
    act[1, 0, 1] = float("nan")
    td["uav", "action"] = act
    before = env.world.x.copy()
    with pytest.raises(ValueError, match=r"env 1, uav_0 must be finite"):
        env.step(td)
    np.testing.assert_array_equal(env.world.x, before)
    td["uav", "action"] = torch.zeros(2, 2, 2)
    for _ in range(2):
        td = env.step(td)["next"]
        td["uav", "action"] = torch.zeros(2, 2, 2)
    assert td["done"].all()
    with pytest.raises(RuntimeError, match="step\\(\\) on env 0, whose episode ended"):
        env.step(td)


def test_torchrl_env_is_lazy_and_stays_a_function():
    """The core package imports no torchrl; calling torchrl_env (which imports the face module)
    leaves uavtrack_env.torchrl_env the function, not a module of that name."""
    code = "import sys, uavtrack_env; assert 'torchrl' not in sys.modules and 'tensordict' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)
    for _ in range(2):
        assert callable(uavtrack_env.torchrl_env)
        assert uavtrack_env.torchrl_env(1, "paper-2uav").batch_size == (1,)
