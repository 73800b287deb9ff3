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
