"""Our tasks as a BenchMARL task family (``training.benchmarl_tasks``) and the one-command trainer
(``training.benchmarl_train``): the configs cover every task, a task's env is the leaderboard's
scenario (replayed against the ParallelEnv), MAPPO's critic reads the global state, and a tiny
MAPPO run writes a checkpoint and its card.

Skipped where BenchMARL is not installed (it pins torchrl<0.12, so it has a venv of its own,
``.venv/benchmarl``); ``make test-marl`` sets ``UAVTRACK_REQUIRE_MARL=1`` there, which turns the
skip into a failure.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

if os.environ.get("UAVTRACK_REQUIRE_MARL"):
    import benchmarl
else:
    benchmarl = pytest.importorskip(
        "benchmarl",
        reason="BenchMARL is not installed (pip install -e '.[benchmarl]' in a venv of its own; "
        "make test-marl runs these tests in .venv/benchmarl)",
    )

import torch  # noqa: E402

import uavtrack_env  # noqa: E402
from baselines import tasks  # noqa: E402
from training import benchmarl_train  # noqa: E402
from training.benchmarl_tasks import CONFIG_DIR, UavTrackTask, task_config  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning", "ignore::UserWarning")

#: a run of two 80-frame iterations: 4 envs of 20-decision episodes, two 40-frame minibatches
TINY = {
    "max_n_frames": 160,
    "on_policy_collected_frames_per_batch": 80,
    "on_policy_n_envs_per_worker": 4,
    "on_policy_minibatch_size": 40,
    "on_policy_n_minibatch_iters": 2,
    "evaluation_interval": 80,
    "evaluation_episodes": 2,
}


def test_every_task_has_a_member_and_a_config():
    assert UavTrackTask.task_names() == tasks.names()
    assert sorted(p.stem for p in (CONFIG_DIR / "task").glob("*.yaml")) == sorted(
        n.replace("-", "_") for n in tasks.names()
    )
    for name in tasks.names():
        assert UavTrackTask.from_name(name).get_from_yaml().config == {"task": name, "overrides": {}}
    with pytest.raises(ValueError, match="unknown task 'approach-9'"):
        UavTrackTask.from_name("approach-9")
    with pytest.raises(ValueError, match=r"unknown uavtrack task config key\(s\) \['horizon'\]"):
        UavTrackTask.APPROACH_3.get_task({"task": "approach-3", "horizon": 20})
    with pytest.raises(ValueError, match="task overrides must be a mapping"):
        task_config("approach-3", [1])


@pytest.mark.parametrize("name", ["approach-3", "maneuver-2"])
def test_task_env_is_the_leaderboards_scenario(name):
    """The env BenchMARL builds for a task is the leaderboard's scenario with both rules: env b
    seeded s starts as parallel_env(task.scenario, **task.scenario_overrides()).reset(seed=s + b)."""
    task = UavTrackTask.from_name(name).get_from_yaml()
    env = task.get_env_fun(num_envs=2, continuous_actions=True, seed=7, device="cpu")()
    td = env.reset()
    spec = tasks.get(name)
    for b in range(2):
        ref = uavtrack_env.parallel_env(spec.scenario, **spec.scenario_overrides())
        obs, _ = ref.reset(seed=7 + b)
        np.testing.assert_array_equal(td["uav", "observation"][b].numpy(), np.stack(list(obs.values())))
        np.testing.assert_array_equal(td["state"][b].numpy(), ref.state())
    N = env.n_agents
    assert task.group_map(env) == {"uav": [f"uav_{i}" for i in range(N)]}
    assert task.observation_spec(env)["uav", "observation"].shape == (N, 3 * (N - 1) + 8)
    assert task.state_spec(env)["state"].shape == (5 * N + 5,)
    assert task.action_spec(env)["uav", "action"].shape == (N, 2)
    assert task.max_steps(env) == 1500 and task.info_spec(env) is None
    with pytest.raises(ValueError, match="continuous actions only"):
        task.get_env_fun(num_envs=1, continuous_actions=False, seed=0, device="cpu")


def test_mappo_critic_reads_the_global_state_ippo_the_observations(tmp_path):
    sets = {**TINY, "evaluation": False}
    mappo, _ = benchmarl_train.build("mappo", "approach-3", 0, sets, {"horizon": 20}, tmp_path)
    assert mappo.losses["uav"].critic_network.in_keys == ["state"]
    assert mappo.losses["uav"].actor_network.in_keys == [("uav", "observation")]
    ippo, _ = benchmarl_train.build("ippo", "approach-3", 0, sets, {"horizon": 20}, tmp_path)
    assert ippo.losses["uav"].critic_network.in_keys == [("uav", "observation")]


def test_tiny_mappo_run_writes_checkpoint_and_card(tmp_path):
    sets = {**TINY, "on_policy_n_envs_per_worker": 4}
    card_path = benchmarl_train.train("mappo", "approach-3", 5, sets, {"horizon": 20}, tmp_path)
    card = json.loads(Path(card_path).read_text())
    assert (card["algorithm"], card["task"], card["seed"]) == ("mappo", "approach-3", 5)
    assert card["task_config"] == {"task": "approach-3", "overrides": {"horizon": 20}}
    assert card["frames"] == 160 and card["agent_steps"] == 160 * 3 and card["wall_s"] > 0
    assert card["used_seeds"] == [[5, 8]]  # 4 training envs; the 2 evaluation envs start inside them
    ckpt = Path(card["checkpoint"])
    assert ckpt.name == "checkpoint_160.pt" and ckpt.parent.parent == Path(card["folder"])
    state = torch.load(ckpt, map_location="cpu", weights_only=False)
    assert state["state"]["total_frames"] == 160 and "loss_uav" in state
    # BenchMARL's CSV logs hold the per-env infos the task hands it
    scalars = next(Path(card["folder"]).glob("*/scalars"))
    assert (scalars / "collection_info_position_error.csv").exists()
    _flies_on_the_leaderboards_route(card)
    _ranked_by_its_spec_and_refused_on_its_training_seeds(card, tmp_path)


def test_readme_commands_train_mappo_and_rank_it(tmp_path):
    """The README's two MARL commands, at a tiny size: the trainer's ``--out`` folder is what the
    leaderboard's ``benchmarl:`` spec names, and the run is ranked beside the laws."""
    import shlex
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    readme = (root / "README.md").read_text().splitlines()
    prefix = ".venv/benchmarl/bin/python -m "
    cmds = [shlex.split(line.split("  #")[0]) for line in readme if line.startswith(prefix)]
    assert [c[2] for c in cmds] == ["training.benchmarl_train", "baselines.leaderboard"]
    env = {**os.environ, "PYTHONPATH": str(root)}
    tiny = [x for k, v in TINY.items() for x in ("--set", f"{k}={v}")]
    train = [sys.executable, *cmds[0][1:], *tiny, "--task-set", "horizon=20"]
    r = subprocess.run(train, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    small = ["--episodes", "2", "--set", "horizon=20", "--backend", "serial", "--no-progress", "--no-figures"]
    rank = [sys.executable, *cmds[1][1:], *small, "--out", str(tmp_path / "lb")]
    r = subprocess.run(rank, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    episodes = json.loads((tmp_path / "lb" / "leaderboard.json").read_text())["episodes"]["approach-3"]
    learned = [label for label in episodes if label.startswith("benchmarl:")]
    assert {"feedback", "rho"} <= set(episodes) and len(learned) == 1
    assert [e["seed"] for e in episodes[learned[0]]] == tasks.eval_seeds(2)


def _ranked_by_its_spec_and_refused_on_its_training_seeds(card, tmp_path):
    """``benchmarl:<run>`` on the leaderboard: scored beside feedback on the held-out seeds, its
    row the episodes the run's policy flies; refused before any work on the seeds it trained on."""
    from baselines import leaderboard

    run = f"benchmarl:{card['folder']}"
    argv = ["--episodes", "2", "--set", "horizon=20", "--backend", "serial", "--no-progress", "--no-figures"]
    rows = leaderboard.main(
        ["--task", "approach-3", "--policies", "feedback", run, "--out", str(tmp_path / "lb"), *argv]
    )
    label = f"benchmarl:{Path(card['folder']).stem}"
    assert set(rows["approach-3"]) == {"feedback", label}
    row = rows["approach-3"][label]
    assert row["headline_n"] == 2 and row["reference"] == "feedback" and np.isfinite(row["headline_mean"])
    record = json.loads((tmp_path / "lb" / "leaderboard.json").read_text())
    assert [e["seed"] for e in record["episodes"]["approach-3"][label]] == tasks.eval_seeds(2)
    with pytest.raises(ValueError, match=r"used seeds 5…8 in training or model selection .* seeds 5…6"):
        leaderboard.main(
            ["--scenarios", "paper-3uav", "--seed", "5", "--policies", run, "--out", str(tmp_path / "x"), *argv]
        )
    assert not (tmp_path / "x").exists()


def _flies_on_the_leaderboards_route(card):
    """The run's policy.pt, flown by the leaderboard's evaluation as a module:Class policy, gives
    the episodes that the same module gives stepping torchrl_env by hand (the oracle: another
    face, and the policy called directly): UAV tracks bit for bit, rewards to float32."""
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from baselines.evaluation import EpisodeSpec, run_episodes
    from baselines.learned_benchmarl import run_folder
    from training.benchmarl_policy import BenchMARLPolicy

    spec = tasks.get("approach-3")
    overrides = spec.scenario_overrides({"horizon": 20})
    seeds = [tasks.EVAL_SEED0, tasks.EVAL_SEED0 + 1]
    ep = EpisodeSpec("training.benchmarl_policy:BenchMARLPolicy", spec.scenario, {"path": card["folder"]}, overrides)
    res = run_episodes(ep, seeds)
    module = torch.load(card["policy"], weights_only=False)
    env = uavtrack_env.torchrl_env(2, spec.scenario, seed=seeds[0], **overrides)
    td = env.reset()
    uav, rewards = [env.world.uav_pos[0].copy()], []
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(20):
            act = module(TensorDict({"uav": {"observation": td["uav", "observation"]}}, batch_size=(2,)))
            td["uav", "action"] = act["uav", "action"]
            td = env.step(td)["next"]
            uav.append(env.world.uav_pos[0].copy())
            rewards.append(td["uav", "reward"][:, 0, 0].numpy())
    np.testing.assert_array_equal(res["tracks"]["uav"], np.stack(uav))
    np.testing.assert_array_equal(res["series"]["reward"].astype(np.float32), np.stack(rewards, axis=1))
    # the policy refuses the seeds its run trained on, and a team of another size
    pol = BenchMARLPolicy.from_env(uavtrack_env.parallel_env(spec.scenario, **overrides), path=card["checkpoint"])
    with pytest.raises(ValueError, match=r"trained on seeds 5…8; refusing to score it on seed 6"):
        pol.reset(6)
    pol.reset(tasks.EVAL_SEED0)
    with pytest.raises(ValueError, match="flies teams of 3 UAVs, but scenario 'paper-2uav' has 2"):
        BenchMARLPolicy.from_env(uavtrack_env.parallel_env("paper-2uav"), path=card["folder"])
    # the trainer's --out folder names its one run; a folder without one is refused
    assert run_folder(Path(card["folder"]).parent) == Path(card["folder"])
    empty = Path(card["folder"]).parent / "empty" / "deeper"
    empty.mkdir(parents=True)
    with pytest.raises(ValueError, match="no BenchMARL run of training.benchmarl_train at"):
        BenchMARLPolicy.from_env(uavtrack_env.parallel_env("paper-3uav"), path=empty)


def test_bad_input_is_refused_before_any_work(tmp_path):
    with pytest.raises(ValueError, match="unknown algorithm 'mapo'"):
        benchmarl_train.build("mapo", "approach-3", out=tmp_path)
    with pytest.raises(ValueError, match="qmix has discrete actions only"):
        benchmarl_train.build("qmix", "approach-3", out=tmp_path)
    for bad in (-1, 100_000, 1.5, True):
        with pytest.raises(ValueError, match=f"seed must be an integer in the training range .*, got {bad!r}"):
            benchmarl_train.build("mappo", "approach-3", bad, out=tmp_path)
    with pytest.raises(ValueError, match=r"seeds 99999…100014 leave the training range"):
        benchmarl_train.build("mappo", "approach-3", 99_999, out=tmp_path)
    with pytest.raises(ValueError, match=r"--set: unknown BenchMARL experiment field\(s\) \['max_frames'\]"):
        benchmarl_train.build("mappo", "approach-3", sets={"max_frames": 3}, out=tmp_path)
    with pytest.raises(ValueError, match="unknown scenario field 'horizn'; did you mean horizon"):
        benchmarl_train.build("mappo", "approach-3", task_sets={"horizn": 3}, out=tmp_path)
    with pytest.raises(ValueError, match="--set takes key=value, got 'lr'"):
        benchmarl_train.parse_sets(["lr"], "--set")
    assert benchmarl_train.parse_sets(["lr=1e-4", "loggers=[csv]", "render=false"], "--set") == {
        "lr": 1e-4,
        "loggers": ["csv"],
        "render": False,
    }
    assert not list(tmp_path.iterdir())  # nothing was written


def test_marl_page_is_rendered_from_the_committed_records():
    """docs/marl.md's study section is what training.marl_study renders from docs/marl/ (the
    results page comes from committed run records), and every run spent the one budget."""
    from training import marl_study

    page = marl_study.PAGE.read_text()
    section = page.split("<!-- study:begin -->\n")[1].split("\n<!-- study:end -->")[0]
    assert section == marl_study.render_tables()
    data = marl_study._load_runs()
    grid = {(t, a, s) for t in marl_study.TASKS for a in marl_study.LEARNERS for s in marl_study.SEEDS}
    assert {(r["task"], r["learner"], r["seed"]) for r in data["runs"]} == grid
    assert len(data["runs"]) == len(grid)
    for r in data["runs"]:
        assert r["frames"] == marl_study.FRAMES == data["budget"]["frames"]
        assert r["agent_steps"] == data["budget"]["agent_steps"][r["task"]] == r["curve"]["agent_steps"][-1]
