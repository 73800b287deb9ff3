"""uavtrack_env/plugins.py: a plugin package written outside the tree (a reward, a true motion and a
policy) runs from the command line (``--plugin``, or an installed entry point) through
``train_ppo``, the leaderboard on the serial and process backends and ``parallel_env``, with no
file of ours edited; a plugin that fails in a worker shows its traceback; a stale numba cache of a
user's module is dropped."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from tiny import PPO_FLAGS, skip_without_training_stack

from uavtrack_env import plugins

ROOT = Path(__file__).resolve().parents[1]
PKG = "uavplug_demo"

# The plugin: its own pyproject.toml (the entry point a user declares), a reward, a coordinated-turn
# truth and a policy, in a package the tests put on PYTHONPATH.
PYPROJECT = f"""
[project]
name = "uavplug-demo"
version = "0.1"
dependencies = ["uavtrack"]

[project.entry-points."uavtrack.plugins"]
demo = "{PKG}"
"""
INIT = '''
"""A uavtrack plugin: importing it registers its variants; its policies run as module:Class."""
from . import policies, variants  # noqa: F401
'''
VARIANTS = """
import numpy as np
from uavtrack_env.models.targets import TRUTH_TABLE
from uavtrack_env.rewards import REWARD_TABLE

OMEGA = 0.01  # rad/s


@REWARD_TABLE.register("demo_target_x_km", doc="the true target's x in km (a plugin's reward)")
def target_x_km(x, P, pi, pj, info_logdet, prev_info_logdet, uav, truth, detected, a, inv_st2):
    return truth[0] / 1000.0


def turn_build(dt, *, q, alpha, sigma2, schedule):
    return np.zeros((2, 2)), np.zeros((2, 2)), np.array([[OMEGA, 0.0, 0.0, 0.0]])


@TRUTH_TABLE.register("demo_turn", doc="coordinated turn at 0.01 rad/s (a plugin's truth)", build=turn_build)
def turn_step(F, L, schedule, dt, truth, t, key, counter, out, z):
    # on the circle about the centre p + (-vy, vx) / w, the heading advanced by w dt
    w = schedule[0, 0]
    cx, cy = truth[0] - truth[4] / w, truth[3] + truth[1] / w
    speed, heading = np.hypot(truth[1], truth[4]), np.arctan2(truth[4], truth[1]) + w * dt
    out[1], out[4] = speed * np.cos(heading), speed * np.sin(heading)
    out[0], out[3] = cx + out[4] / w, cy - out[1] / w
    out[2] = out[5] = 0.0
"""
POLICIES = '''
import numpy as np
from baselines.policy import Policy


class HardLeft(Policy):
    """Every UAV turns left at the full rate and cruises (action [1, 0])."""

    def decide(self, team, obs):
        out = np.zeros((team.estimate.shape[0], self.n, 2))
        out[..., 0] = 1.0
        return out
'''
# a plugin that imports in the parent and fails in every spawned worker
FAILING = """
import multiprocessing

if multiprocessing.parent_process() is not None:
    raise RuntimeError("uavplug_fail: refused in a worker process")
"""


def _write_package(root: Path) -> Path:
    pkg = root / PKG
    pkg.mkdir(parents=True)
    (root / "pyproject.toml").write_text(PYPROJECT)
    (pkg / "__init__.py").write_text(INIT)
    (pkg / "variants.py").write_text(VARIANTS)
    (pkg / "policies.py").write_text(POLICIES)
    (root / "uavplug_fail.py").write_text(FAILING)
    return root


@pytest.fixture(scope="module")
def plugin_root(tmp_path_factory) -> Path:
    """The plugin's source folder (the one to put on PYTHONPATH), outside the tree."""
    return _write_package(tmp_path_factory.mktemp("plugin"))


def _env(*paths: Path, **extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k != plugins.DISABLE_AUTOLOAD_ENV}
    env["PYTHONPATH"] = os.pathsep.join([*map(str, paths), str(ROOT)])
    env["OMP_NUM_THREADS"] = "1"
    return {**env, **extra}


def _run(args: list[str], env: dict, timeout: int = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)


def _leaderboard(plugin_root, out, backend, *extra):
    return _run(
        [
            "-m",
            "baselines.leaderboard",
            "--plugin",
            PKG,
            "--scenarios",
            "paper-2uav",
            "--policies",
            f"{PKG}.policies:HardLeft",
            "pursuit",
            "--episodes",
            "2",
            "--set",
            "horizon=60",
            "target_truth=demo_turn",
            "reward=demo_target_x_km",
            "--backend",
            backend,
            "--workers",
            "2",
            "--no-progress",
            "--no-figures",
            "--out",
            str(out),
            *extra,
        ],
        _env(plugin_root),
    )


@pytest.mark.parametrize("backend", ["serial", "process"])
def test_the_leaderboard_runs_a_plugin_policy_truth_and_reward(plugin_root, tmp_path, backend):
    r = _leaderboard(plugin_root, tmp_path, backend)
    assert r.returncode == 0, r.stderr
    board = json.loads((tmp_path / "leaderboard.json").read_text())
    assert board["config"]["overrides"] == {"horizon": 60, "target_truth": "demo_turn", "reward": "demo_target_x_km"}
    text = (tmp_path / "leaderboard.md").read_text()
    assert "HardLeft" in text and "pursuit" in text


def test_a_plugin_that_fails_in_a_worker_shows_the_workers_traceback(plugin_root, tmp_path):
    r = _leaderboard(plugin_root, tmp_path, "process", "--plugin", "uavplug_fail")
    assert r.returncode != 0
    assert "PluginError" in r.stderr and "in worker process" in r.stderr
    # the worker's own traceback: the plugin's file, the line that raised and the message
    assert "uavplug_fail.py" in r.stderr and 'raise RuntimeError("uavplug_fail' in r.stderr
    assert "refused in a worker process" in r.stderr
    assert "a worker process died" not in r.stderr  # a failed import, not a lost worker


def test_train_ppo_trains_on_a_plugin_reward_and_truth(plugin_root, tmp_path):
    skip_without_training_stack()
    out = tmp_path / "run"
    r = _run(
        ["-m", "training.train_ppo", "--plugin", PKG, "--reward", "demo_target_x_km", *PPO_FLAGS]
        + ["--total-timesteps", "256", "--eval-every", "0", "--checkpoint-every", "0", "--out", str(out)]
        + ["--set", "target_truth=demo_turn", "horizon=200"],
        _env(plugin_root),
    )
    assert r.returncode == 0, r.stderr
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["reward"] == "demo_target_x_km" and cfg["overrides"]["target_truth"] == "demo_turn"
    assert (out / "final_model.zip").stat().st_size > 0
    # the same command without --plugin is refused as a usage error, naming the value
    bad = _run(["-m", "training.train_ppo", "--reward", "demo_target_x_km", "--out", str(tmp_path / "x")], _env())
    assert bad.returncode == 2 and "demo_target_x_km" in bad.stderr


# parallel_env in a user's script, the plugin found through an installed entry point: a dist-info
# folder on sys.path, as pip would leave it, and no --plugin anywhere
PARALLEL = """
import json, sys
import numpy as np
import uavtrack_env, baselines
from uavtrack_env import plugins

print(json.dumps({"loaded": plugins.load_plugins(), "dt": uavtrack_env.scenarios.get("paper-2uav").dt}))
env = uavtrack_env.parallel_env(
    "paper-2uav", target_truth="demo_turn", reward="demo_target_x_km", reward_scale=1.0, action_repeat=1
)
obs, infos = env.reset(seed=3)
policy = baselines.make_policy("uavplug_demo.policies:HardLeft", env)
policy.reset(seed=3)
rows = []
for _ in range(40):
    actions = policy.act(obs, infos)
    obs, rewards, term, trunc, infos = env.step(actions)
    truth = infos["uav_0"]["truth"]["target"]  # [x, vx, y, vy]: the CV filter's order
    rows.append([rewards["uav_0"], *map(float, truth), *map(float, actions["uav_0"])])
print(json.dumps(rows))
"""


def _dist_info(site: Path) -> None:
    info = site / "uavplug_demo-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: uavplug-demo\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[{plugins.ENTRY_POINT_GROUP}]\ndemo = {PKG}\n")


def test_an_entry_point_plugin_loads_by_itself_in_parallel_env(plugin_root, tmp_path):
    _dist_info(tmp_path)
    r = _run(["-c", PARALLEL], _env(tmp_path, plugin_root))
    assert r.returncode == 0, r.stderr
    head, rows = (json.loads(line) for line in r.stdout.strip().splitlines()[-2:])
    assert head["loaded"] == [PKG]
    rows = np.array(rows)
    reward, x, vx, y, vy, action = rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3], rows[:, 4], rows[:, 5:]
    # the plugin's reward is the true target's x in km (no penalties are on in paper-2uav)
    assert (reward == x / 1000.0).all()
    # its truth turns at 0.01 rad/s: constant speed, a fixed centre (p + (-vy, vx) / w)
    speed = np.hypot(vx, vy)
    assert abs(speed - speed[0]).max() < 1e-9 * speed[0]
    cx, cy = x - vy / 0.01, y + vx / 0.01
    assert abs(cx - cx[0]).max() < 1e-6 and abs(cy - cy[0]).max() < 1e-6
    np.testing.assert_allclose(np.diff(np.unwrap(np.arctan2(vy, vx))), 0.01 * head["dt"], rtol=1e-9)
    assert (action == [1.0, 0.0]).all()  # the plugin's policy flew


def test_entry_point_discovery_and_its_switch(tmp_path, monkeypatch):
    _dist_info(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delenv(plugins.DISABLE_AUTOLOAD_ENV, raising=False)
    assert PKG in plugins.entry_point_plugins()
    monkeypatch.setenv(plugins.DISABLE_AUTOLOAD_ENV, "1")
    assert plugins.entry_point_plugins() == []
    monkeypatch.setenv(plugins.DISABLE_AUTOLOAD_ENV, "0")
    assert PKG in plugins.entry_point_plugins()


def test_the_plugin_option_parses_repeatedly_and_refuses_bad_names(capsys):
    p = argparse.ArgumentParser(prog="demo")
    plugins.add_plugin_argument(p)
    assert p.parse_args(["--plugin", "a", "--plugin", "b.c"]).plugin == ["a", "b.c"]
    assert p.parse_args([]).plugin == []
    for bad, msg in (("my_plugin.py", "file path"), ("a..b", "not a module name"), ("", "not a module name")):
        with pytest.raises(ValueError, match=msg):
            plugins.load_plugins([bad], autoload=False)
    with pytest.raises(ValueError, match="no_such_plugin_module.*no module of that name"):
        plugins.load_plugins(["no_such_plugin_module"], autoload=False)
    with pytest.raises(SystemExit) as e:
        plugins.parse_args(p, ["--plugin", "no_such_plugin_module"])
    assert e.value.code == 2 and "no_such_plugin_module" in capsys.readouterr().err


def test_a_plugin_that_raises_on_import_is_a_plugin_error_with_its_cause(tmp_path, monkeypatch):
    (tmp_path / "uavplug_raises.py").write_text("raise KeyError('inside the plugin')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(plugins.PluginError, match="uavplug_raises.*KeyError") as e:
        plugins.load_plugins(["uavplug_raises"], autoload=False)
    assert isinstance(e.value.__cause__, KeyError)
    assert "uavplug_raises" not in plugins.loaded()


def test_a_stale_numba_cache_of_a_user_module_is_dropped(tmp_path):
    # the failure: the same file imported first as 'variants' (its folder on the path), then
    # as 'uavplug_demo.variants'; numba's cache records the first name and, loaded under the second,
    # fails with "No module named 'variants'". The guard drops it.
    root = _write_package(tmp_path)
    first = _run(["-c", "import variants"], _env(root / PKG))
    assert first.returncode == 0, first.stderr
    assert list((root / PKG / "__pycache__").glob("variants.*.nbi"))  # a cache was written
    second = _run(["-c", f"import {PKG}.variants; print('ok')"], _env(root))
    assert second.returncode == 0 and second.stdout.strip() == "ok", second.stderr
