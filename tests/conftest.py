"""Test-session rules shared by every module.

**Torch-free runs.** ``make test-newest`` runs the suite on the newest supported Python in a
venv without torch and Stable-Baselines3 (no CPU build of torch is to be had there, see
docs/contributing.md). What needs them is skipped there, saying so, in three ways:

- a module that imports them at its top starts with ``pytest.importorskip(...)``;
- a test that needs them in a subprocess (a training CLI) calls
  :func:`tiny.skip_without_training_stack` first;
- a test that imports them on the way (``ppo:`` policies, ``vector_env``) needs nothing: its
  ``ModuleNotFoundError`` for one of them (``tiny.TRAINING_STACK``), *where that module is not installed*,
  is reported as a skip by the hook here.

Where they are installed (``make test``, CI's main run) the hook never acts, so nothing is
ever skipped there for this reason.
"""

from __future__ import annotations

import pytest
from tiny import MISSING


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    if not MISSING or call.excinfo is None:
        return
    report = outcome.get_result()
    path, line, _ = item.location
    where = (path, (line or 0) + 1)
    if call.excinfo.errisinstance(ModuleNotFoundError):
        name = (call.excinfo.value.name or "").split(".")[0]
        if name in MISSING:
            report.outcome = "skipped"
            report.longrepr = (*where, f"Skipped: needs {name} (not installed in this venv)")
    elif report.skipped and isinstance(report.longrepr, tuple) and report.longrepr[0].endswith("tiny.py"):
        report.longrepr = (*where, report.longrepr[2])  # the test that skipped, not the helper's line
