"""Every command line's --help runs, says each default once (issue 26 item 9) and loads no heavy module (item 6)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CLIS = [
    "baselines.leaderboard",
    "baselines.reproduce",
    "baselines.consistency",
    "training.curves",
    "uavtrack_env.settings",
    "baselines.headline_study",
    "baselines.rule_study",
    "baselines.passive_geometry",
    "training.train_ppo",
    "training.train_rllib",
]


@pytest.mark.parametrize("module", CLIS)
def test_help_says_each_default_once(module):
    r = subprocess.run([sys.executable, "-m", module, "--help"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    text = " ".join(r.stdout.split())
    assert not re.search(r"\(default[^()]*\) \(default", text), text


#: What a --help must not load (issue 26 item 6: --help under a second): the compiled kernels
#: (numba), plotting, the learners and the cluster layer. A proxy for the wall time, which a
#: test does not measure: with none of these loaded a --help takes 0.1-0.3 s here (the package
#: init's names load on first use, uavtrack_env/__init__.py)
HEAVY = ("numba", "matplotlib", "torch", "stable_baselines3", "ray", "tensorboard", "scipy", "pettingzoo")
#: Every command line of the package (the two console scripts among them)
LIGHT_HELP = CLIS


def _help_imports(module: str) -> list[str]:
    """The HEAVY modules loaded once ``python -m module --help`` has printed its help."""
    code = (
        "import runpy, sys\n"
        f"sys.argv = [{module!r}, '--help']\n"
        "try:\n"
        f"    runpy.run_module({module!r}, run_name='__main__', alter_sys=True)\n"
        "except SystemExit as e:\n"
        "    assert e.code in (0, None), e.code\n"
        f"print('LOADED', *sorted(m for m in {HEAVY!r} if m in sys.modules))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "usage:" in r.stdout  # the help was printed, not skipped
    return r.stdout.strip().splitlines()[-1].split()[1:]


@pytest.mark.parametrize("module", LIGHT_HELP)
def test_help_loads_no_heavy_module(module):
    assert _help_imports(module) == []


def test_lazy_package_names_resolve():
    """The package's names load on first use and are the submodules' own objects."""
    code = (
        "import sys, uavtrack_env\n"
        "assert 'numba' not in sys.modules\n"
        "from uavtrack_env.world import World\n"
        "from uavtrack_env.scenarios import Scenario\n"
        "assert uavtrack_env.World is World and uavtrack_env.Scenario is Scenario\n"
        "assert uavtrack_env.scenarios.get('paper-2uav').n_uavs == 2\n"
        "assert callable(uavtrack_env.fim.position_fim)\n"
        "try:\n"
        "    uavtrack_env.no_such_name\n"
        "except AttributeError as e:\n"
        "    assert 'no_such_name' in str(e)\n"
        "else:\n"
        "    raise SystemExit('no AttributeError')\n"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr


def test_benchmarl_trainer_without_its_extra_says_what_to_install():
    """Where BenchMARL is not installed (the main venv), its trainer's --help is one clear line."""
    import importlib.util

    if importlib.util.find_spec("benchmarl") is not None:
        pytest.skip("BenchMARL is installed here: its --help runs (tests/test_benchmarl.py)")
    r = subprocess.run(
        [sys.executable, "-m", "training.benchmarl_train", "--help"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 1
    assert "needs the [benchmarl] extra" in r.stderr and "Traceback" not in r.stderr, r.stderr
