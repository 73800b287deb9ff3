"""uavtrack_env/plugins.py: a plugin package written outside the tree (a reward, a true motion and a
policy) runs from the command line (``--plugin``, or an installed entry point) through
``train_ppo``, the leaderboard on the serial and process backends and ``parallel_env``, with no
file of ours edited; a plugin that fails in a worker shows its traceback; a stale numba cache of a
user's module is dropped."""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from tiny import PPO_FLAGS, skip_without_training_stack

from uavtrack_env import plugins

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "contributing.md"
PKG = "uavplug_demo"
REWARD, TRUTH, SENSOR, POLICY = "demo_neg_range_km", "demo_turn", "demo_sharp_bearing", f"{PKG}.policies:Circle"


def _doc_files() -> dict[str, str]:
    """The worked plugin of docs/contributing.md: ``{path: text}`` of its fenced blocks that start
    with a ``# <path>`` line (the test runs the docs' files, so the docs cannot drift)."""
    section = DOC.read_text().split("### A worked example, outside the tree", 1)[1]
    files = {}
    for body in re.findall(r"```(?:python|toml)\n(.*?)```", section, re.S):
        first, _, rest = body.partition("\n")
        if re.fullmatch(r"# [\w./-]+\.(py|toml)", first):
            files[first[2:]] = rest
    return files


# a plugin that imports in the parent and fails in every spawned worker
FAILING = """
import multiprocessing

if multiprocessing.parent_process() is not None:
    raise RuntimeError("uavplug_fail: refused in a worker process")
"""


def _write_package(root: Path) -> Path:
    for path, text in _doc_files().items():
        (root / path).parent.mkdir(parents=True, exist_ok=True)
        (root / path).write_text(text)
    (root / "uavplug_fail.py").write_text(FAILING)
    return root


def test_the_docs_hold_the_whole_plugin():
    assert set(_doc_files()) == {"pyproject.toml", f"{PKG}/__init__.py", f"{PKG}/variants.py", f"{PKG}/policies.py"}
    entry = tomllib.loads(_doc_files()["pyproject.toml"])["project"]["entry-points"][plugins.ENTRY_POINT_GROUP]
    assert entry == {"demo": PKG}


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
            POLICY,
            "pursuit",
            "rho",
            "--episodes",
            "2",
            "--set",
            "horizon=60",
            f"target_truth={TRUTH}",
            "target_truth.omega=0.02",
            f"reward={REWARD}",
            "reward.weight=2",
            f"sensor={SENSOR}",
            "sensor.factor=0.5",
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
    assert board["config"]["overrides"] == {
        "horizon": 60,
        "target_truth": TRUTH,
        "target_truth.omega": 0.02,
        "reward": REWARD,
        "reward.weight": 2,
        "sensor": SENSOR,
        "sensor.factor": 0.5,
    }
    text = (tmp_path / "leaderboard.md").read_text()
    assert POLICY in text and "pursuit" in text and "rho" in text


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
        ["-m", "training.train_ppo", "--plugin", PKG, "--reward", REWARD, *PPO_FLAGS]
        + ["--total-timesteps", "256", "--eval-every", "0", "--checkpoint-every", "0", "--out", str(out)]
        + ["--set", f"target_truth={TRUTH}", "target_truth.omega=0.02", "reward.weight=2", "horizon=200"],
        _env(plugin_root),
    )
    assert r.returncode == 0, r.stderr
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["reward"] == REWARD and cfg["overrides"]["target_truth"] == TRUTH
    # the reward's own parameter reaches the held-out evaluation's scenarios too (they once
    # kept the default reward and refused it)
    assert cfg["overrides"]["target_truth.omega"] == 0.02 and cfg["overrides"]["reward.weight"] == 2
    assert (out / "final_model.zip").stat().st_size > 0


def test_without_the_plugin_its_names_are_a_usage_error(capsys):
    from training.config import TrainConfig

    with pytest.raises(SystemExit) as e:
        TrainConfig.from_args(["--reward", REWARD])
    assert e.value.code == 2 and f"reward={REWARD!r} must be one of" in capsys.readouterr().err


# parallel_env in a user's script, the plugin found through an installed entry point: a dist-info
# folder on sys.path, as pip would leave it, and no --plugin anywhere
PARALLEL = """
import json
import numpy as np
import uavtrack_env, baselines
from uavtrack_env import plugins

print(json.dumps({"loaded": plugins.load_plugins(), "dt": uavtrack_env.scenarios.get("paper-2uav").dt}))
env = uavtrack_env.parallel_env(
    "paper-2uav", target_truth="demo_turn", reward="demo_neg_range_km", reward_scale=1.0, action_repeat=1,
    sensor="demo_sharp_bearing", **{"reward.weight": 2.0, "target_truth.omega": 0.02, "sensor.factor": 0.5},
)
obs, infos = env.reset(seed=3)
policy = baselines.make_policy("uavplug_demo.policies:Circle", env)
policy.reset(seed=3)
rows, bearing_resid = [], []
for _ in range(40):
    actions = policy.act(obs, infos)
    obs, rewards, term, trunc, infos = env.step(actions)
    truth = infos["uav_0"]["truth"]["target"]  # [x, vx, y, vy]: the CV filter's order
    uav = infos["uav_0"]["team"]["uav_states"][:, :2]
    rows.append([rewards["uav_0"], *map(float, truth), *map(float, actions["uav_0"]), *map(float, uav.ravel())])
    w = env.world  # the plugin's sensor: its bearing residuals, in units of the scenario's sigma_theta
    d = w.target_xy[0] - w.uav_pos[0]
    bearing_resid += list((w.z[0, :, 1] - np.arctan2(d[:, 1], d[:, 0])) / w.scenario.sigma_theta)
print(json.dumps(rows))
print(json.dumps({"sensor": env.world.scenario.sensor, "bearing_resid": bearing_resid}))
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
    head, rows, scans = (json.loads(line) for line in r.stdout.strip().splitlines()[-3:])
    assert head["loaded"] == [PKG]
    rows = np.array(rows)
    reward, x, vx, y, vy = rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3], rows[:, 4]
    action, uav = rows[:, 5:7], rows[:, 7:].reshape(len(rows), -1, 2)
    # the plugin's reward: minus its weight (2, set by name) times the mean UAV-target range in km
    # (no penalties are on in paper-2uav)
    ranges = np.hypot(uav[..., 0] - x[:, None], uav[..., 1] - y[:, None])
    np.testing.assert_allclose(reward, -2.0 * ranges.mean(axis=1) / 1000.0, rtol=1e-12)
    # its truth starts north (its initial-state hook) and turns at the 0.02 rad/s set by name:
    # constant speed, the heading advancing w dt a step, about a fixed centre (p + (-vy, vx) / w)
    w = 0.02
    speed = np.hypot(vx, vy)
    assert abs(speed - speed[0]).max() < 1e-9 * speed[0]
    heading = np.unwrap(np.arctan2(vy, vx))
    assert heading[0] == pytest.approx(np.pi / 2 + w * head["dt"], rel=1e-12)  # one step after north
    np.testing.assert_allclose(np.diff(heading), w * head["dt"], rtol=1e-9)
    cx, cy = x - vy / w, y + vx / w
    assert abs(cx - cx[0]).max() < 1e-6 and abs(cy - cy[0]).max() < 1e-6
    assert (action == [1.0, 0.0]).all()  # the plugin's policy flew
    # the plugin's sensor measured: bearing noise 0.5 sigma_theta (80 scans: the std within ~25 %)
    assert scans["sensor"] == SENSOR and len(scans["bearing_resid"]) == 80
    assert 0.35 < np.std(scans["bearing_resid"]) < 0.65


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


@pytest.mark.parametrize("name", ["uavplug_raises", "uavplug_badpkg.sub"])
def test_a_plugin_that_raises_on_import_is_a_plugin_error_with_its_cause(tmp_path, monkeypatch, name):
    (tmp_path / "uavplug_raises.py").write_text("raise KeyError('inside the plugin')\n")
    (tmp_path / "uavplug_badpkg").mkdir()
    (tmp_path / "uavplug_badpkg" / "__init__.py").write_text("raise KeyError('inside the package')\n")
    (tmp_path / "uavplug_badpkg" / "sub.py").write_text("")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(plugins.PluginError, match=rf"{name}.*KeyError") as e:
        plugins.load_plugins([name], autoload=False)
    assert isinstance(e.value.__cause__, KeyError)
    assert name not in plugins.loaded()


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
