"""Every command and snippet of the README and its user guides (docs/guide/) runs, at a small
size, so none can break unnoticed.

Python blocks run as written (only the training budget is shrunk). Shell blocks and inline
``python -m ...`` commands run in order in one scratch directory, each through a shrink rule
for its module (fewer episodes, a short horizon, a tiny training run); a README command with no
rule fails the test, so a new command must come with its small-size form here.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

from tiny import PPO_FLAGS, skip_without_training_stack

ROOT = Path(__file__).resolve().parents[1]
#: The README and the user guides it points to, in the order a reader runs them (training before
#: the commands that fly its model)
GUIDES = [
    "training",
    "policies-and-leaderboard",
    "environment",
    "reproduce",
    "trust",
    "speed-and-scale",
    "layout",
    "install",
]
README = "\n".join(
    [(ROOT / "README.md").read_text()] + [(ROOT / "docs" / "guide" / f"{g}.md").read_text() for g in GUIDES]
)
SHORT = "horizon=60"  # every scenario's horizon in the shrunk commands [s]
# a checkpoint and an evaluation inside the tiny run: the README resumes from one and plots the other
TINY_TRAIN = [*PPO_FLAGS, "--eval-every", "128", "--checkpoint-every", "128"]


def _blocks(lang: str) -> list[str]:
    return [body for tag, body in re.findall(r"```(\w*)\n(.*?)```", README, re.S) if tag == lang]


def _shell_commands() -> list[str]:
    """The README's shell commands in order: fenced bash lines (continuations joined), then inline ones."""
    cmds = []
    for body in _blocks("bash"):
        body = body.replace("\\\n", " ")
        for line in body.splitlines():
            line = line.split("  #")[0].split(" # ")[0].strip()
            if line:
                cmds.append(line)
    for inline in re.findall(r"`((?:python -m|pip install|tensorboard) [^`]+)`", README):
        cmds.append(inline)
    return cmds


def _set(args: list[str], key: str, value: str) -> list[str]:
    """``args`` with ``key value`` (replacing an existing value)."""
    if key in args:
        i = args.index(key)
        return args[: i + 1] + [value] + args[i + 2 :]
    return args + [key, value]


def _short_horizon(args: list[str]) -> list[str]:
    if "--set" in args:
        i = args.index("--set")
        return args[: i + 1] + [SHORT] + args[i + 1 :]
    return args + ["--set", SHORT]


def shrink(cmd: str, scratch: Path) -> list[str] | None:
    """The small-size form of a README command, or None where it is run elsewhere (with why)."""
    args = shlex.split(cmd)
    if args[0] == "make" or args[0] == "pip" or (args[0] == "tensorboard"):
        return None  # make: CI runs it; pip: installs; tensorboard: an outside tool (its logdir is checked)
    if args[0] == ".venv/benchmarl/bin/python":
        return None  # the MARL extras' venv: tests/test_benchmarl.py runs these (make test-marl-ci)
    assert args[:2] == ["python", "-m"], f"README command without a shrink rule: {cmd}"
    module, rest = args[2], args[3:]
    if "ray" in rest or "--address" in rest or module == "training.train_rllib":
        return None  # the scale-out extras: tests/test_ray_backend.py and tests/test_rllib.py (make test-ray)
    if module == "baselines.leaderboard":
        rest = [a for a in rest if a != "--quick"] if "--quick" in rest else rest
        rest = _set(rest, "--episodes", "2")
        rest = _set(rest, "--out", str(scratch / "out" / f"lb{len(list(scratch.glob('out/lb*')))}"))
        rest = _short_horizon(rest) + ["--backend", "serial", "--no-progress"]
        if not {"--scenarios", "--task", "--suite"} & set(rest):  # every default scenario is too slow here: one
            rest += ["--scenarios", "paper-2uav"]
    elif module == "baselines.reproduce":
        return None  # tests/test_reproduce.py::test_readme_command_end_to_end runs it at 2 episodes
    elif module == "training.train_ppo":
        rest = _set(rest, "--total-timesteps", "256" if "--resume" not in rest else "384")
        rest = _short_horizon(rest + TINY_TRAIN)
        if "--scenario-mix" in rest:  # one env per scenario of the mix at least (the last value wins)
            rest += ["--num-envs", str(len(rest[rest.index("--scenario-mix") + 1].split(",")))]
    elif module == "training.curves":
        rest = _set(rest, "--out", str(scratch / "curve.png"))
    elif module == "uavtrack_env.settings":
        pass  # a listing: runs as written
    elif module == "baselines.rule_study":
        rest = _set(_set(rest, "--episodes", "2"), "--out", str(scratch / "rule_study.json"))
    elif module == "baselines.headline_study":
        rest = _set(
            _set(_set(rest, "--episodes", "3"), "--out", str(scratch / "headline.json")), "--task", "approach-2"
        )
    else:
        raise AssertionError(f"README command without a shrink rule: {cmd}")
    return [sys.executable, "-m", module, *rest]


def test_every_guide_is_run_here():
    assert sorted(GUIDES) == sorted(p.stem for p in (ROOT / "docs" / "guide").glob("*.md"))


def test_readme_lists_the_commands_we_expect():
    cmds = _shell_commands()
    assert any("baselines.leaderboard --quick" in c for c in cmds)
    assert any("baselines.reproduce" in c for c in cmds)
    assert any("training.train_ppo" in c for c in cmds)


def test_readme_shell_commands_run(tmp_path):
    skip_without_training_stack()  # the README trains, and flies ppo: models
    (tmp_path / "mypkg").mkdir()
    (tmp_path / "mypkg" / "__init__.py").write_text("")
    # the README's own policy block, as a user would save it
    (tmp_path / "mypkg" / "mod.py").write_text(next(b for b in _blocks("python") if b.startswith("# mypkg/mod.py")))
    (tmp_path / "baselines").symlink_to(ROOT / "baselines")  # README paths are relative to the checkout
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(tmp_path)}
    ran = 0
    for cmd in _shell_commands():
        full = shrink(cmd, tmp_path)
        if cmd.startswith("tensorboard"):
            logdir = shlex.split(cmd)[shlex.split(cmd).index("--logdir") + 1]
            assert list((tmp_path / logdir).rglob("events.out.tfevents.*")), cmd
        if full is None:
            continue
        r = subprocess.run(full, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, f"{cmd}\n-> {' '.join(full)}\n{r.stdout[-2000:]}\n{r.stderr[-4000:]}"
        ran += 1
    assert ran >= 5


def test_readme_python_snippets_run(tmp_path, monkeypatch):
    skip_without_training_stack()
    monkeypatch.chdir(tmp_path)
    import matplotlib

    matplotlib.use("Agg")
    from uavtrack_env.models.targets import FILTER_TABLE, TRUTH_TABLE
    from uavtrack_env.rewards import REWARD_TABLE

    tables = (REWARD_TABLE, TRUTH_TABLE, FILTER_TABLE)
    before = [t.names for t in tables]
    snippets = _blocks("python")
    assert len(snippets) >= 5
    try:
        for code in snippets:
            code = code.replace("total_timesteps=300_000", "total_timesteps=2_000")
            exec(compile(code, "README.md", "exec"), {"__name__": "__readme__"})
        assert REWARD_TABLE.names[-1] == "detections"  # the README's variant registered and ran
    finally:  # the tables are process-wide: leave them as the other tests expect
        for t, names in zip(tables, before):
            for name in set(t.names) - set(names):
                t.unregister(name)
    assert (tmp_path / "ppo_plain.zip").exists() and (tmp_path / "feedback_paper-3uav.png").exists()
    # the README's plain-SB3 model then runs as ppo:<zip>, with its decision interval
    import uavtrack_env
    from baselines import make_policy

    env = uavtrack_env.parallel_env("paper-2uav")
    pol = make_policy(f"ppo:{tmp_path / 'ppo_plain.zip'}", env)
    assert pol.interval == 10
