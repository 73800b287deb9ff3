"""benchmarks/bench_network_floor.py patches what it says it patches (no timing here).

The floor it reports (docs/model.md §8.5) is only a floor if the copy's local filters really skip
their update and nothing else changes; a kernel edit that moved the update must fail loudly.
"""

from __future__ import annotations

import difflib
import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def floor():
    """The benchmark script as a module (benchmarks/ is not a package)."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        spec = importlib.util.spec_from_file_location(
            "bench_network_floor", ROOT / "benchmarks" / "bench_network_floor.py"
        )
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        yield mod
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))


def test_the_copy_differs_only_in_the_local_filters_update(floor, tmp_path):
    floor.predict_only_copy(tmp_path)
    ours, theirs = ROOT / "uavtrack_env", tmp_path / "uavtrack_env"
    files = sorted(p.relative_to(ours) for p in ours.rglob("*.py") if "__pycache__" not in p.parts)
    assert files == sorted(p.relative_to(theirs) for p in theirs.rglob("*.py"))
    changed = [f for f in files if (ours / f).read_text() != (theirs / f).read_text()]
    assert changed == [Path("models/decentralised.py")]
    diff = [
        ln
        for ln in difflib.unified_diff(
            (ours / changed[0]).read_text().splitlines(), (theirs / changed[0]).read_text().splitlines(), n=0
        )
        if ln[:1] in "+-" and ln[:3] not in ("+++", "---")
    ]
    removed = [ln[1:] for ln in diff if ln.startswith("-")]
    added = [ln[1:] for ln in diff if ln.startswith("+")]
    assert "\n".join(removed) == floor.UPDATE  # the track-managed update, and only it
    assert "\n".join(added) == floor.PREDICT_ONLY
    assert "track_update_one(" not in "\n".join(added)


def test_a_moved_update_is_refused_not_timed(floor, tmp_path, monkeypatch):
    monkeypatch.setattr(floor, "UPDATE", floor.UPDATE + "  # not in the kernel")
    with pytest.raises(RuntimeError, match="not where this benchmark expects it"):
        floor.predict_only_copy(tmp_path)
