"""Every command line's --help runs and says each default once (issue 26 item 9)."""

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
]


@pytest.mark.parametrize("module", CLIS)
def test_help_says_each_default_once(module):
    r = subprocess.run([sys.executable, "-m", module, "--help"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    text = " ".join(r.stdout.split())
    assert not re.search(r"\(default[^()]*\) \(default", text), text


#: What a --help must not load (issue 26 item 6: --help under a second): the compiled kernels
#: (numba), plotting, the learners and the cluster layer
HEAVY = ("numba", "matplotlib", "torch", "stable_baselines3", "ray", "tensorboard", "scipy", "pettingzoo")
#: The command lines whose --help loads none of them
LIGHT_HELP = ["training.curves"]
#: Those that still do, and the import that makes them (each a file outside this test's reach):
#: strict, so the day one is fixed its marker must go and it joins LIGHT_HELP
_EAGER_INIT = (
    "uavtrack_env/__init__.py imports the compiled World at import (a lazy PEP 562 package init made "
    "this light, but ppo: episodes in spawned pool workers then failed in numba, 'NRT_adapt_ndarray_to_python: "
    "descr is NULL' from baselines/actor.py's cached kernel: reverted)"
)
HEAVY_HELP = {
    "uavtrack_env.settings": _EAGER_INIT,
    "baselines.consistency": _EAGER_INIT,
    "baselines.leaderboard": _EAGER_INIT,
    "baselines.reproduce": _EAGER_INIT,
    "training.train_ppo": "training/config.py imports uavtrack_env.scenarios at module level (a help string "
    "lists scenarios.REWARDS); train_ppo.py imports torch and SB3 at module level",
    "training.train_rllib": "training/config.py (as above)",
}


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


@pytest.mark.parametrize(
    "module", [pytest.param(m, marks=pytest.mark.xfail(strict=True, reason=why)) for m, why in HEAVY_HELP.items()]
)
def test_help_loads_no_heavy_module_not_yet(module):
    assert _help_imports(module) == []


def test_heavy_modules_load_once_the_command_runs():
    """The check can fail: the same probe sees the kernels once the listing is really built."""
    code = (
        "import sys\nfrom uavtrack_env import settings\nsettings.render('paper-2uav')\n"
        f"print('LOADED', *sorted(m for m in {HEAVY!r} if m in sys.modules))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "numba" in r.stdout.split()
