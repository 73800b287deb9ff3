"""The leaderboard end to end: files, tables, seeds, backends."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from baselines import backends, leaderboard
from baselines.evaluation import EpisodeSpec

ROOT = Path(__file__).resolve().parents[1]
POLICIES = ["feedback", "lgvf", "pursuit", "random", "rho", "ppo:ppo_paper-2uav"]  # + the shipped model


def _run(out, *extra):
    cmd = [sys.executable, "-m", "baselines.leaderboard", "--quick", "--episodes", "3", "--set", "horizon=120",
           "--out", str(out), "--no-progress", *extra]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("lb")
    r = _run(out, "--workers", "2")
    assert r.returncode == 0, r.stderr
    return out, r


def test_quick_leaderboard_writes_everything(quick):
    out, r = quick
    md = (out / "leaderboard.md").read_text()
    for p in POLICIES:
        assert f"| {p} |" in md, p
        assert f"| {p} |" in r.stdout, p
    assert "**" in md  # best values in bold
    rows = list(csv.DictReader(open(out / "leaderboard.csv")))
    assert {row["policy"] for row in rows} == set(POLICIES)
    rec = json.loads((out / "leaderboard.json").read_text())
    assert rec["version"] and rec["config"]["episodes"] == 3
    assert rec["scenarios"]["paper-2uav"]["horizon"] == 120
    eps = rec["episodes"]["paper-2uav"]["feedback"]
    assert [e["seed"] for e in eps] == [0, 1, 2]
    for f in ("trajectories", "separations", "errors"):
        assert (out / "figures" / f"paper-2uav_{f}.png").stat().st_size > 10_000


def _numbers(rec):
    keep = {}
    for sc, rows in rec["summary"].items():
        for p, row in rows.items():
            keep[(sc, p)] = {k: v for k, v in row.items() if k != "latency_us"}
    return keep, rec["episodes"]


def test_same_command_same_numbers(quick, tmp_path):
    out, _ = quick
    r = _run(tmp_path, "--workers", "1", "--backend", "serial")
    assert r.returncode == 0, r.stderr
    a = json.loads((out / "leaderboard.json").read_text())
    b = json.loads((tmp_path / "leaderboard.json").read_text())
    assert _numbers(a) == _numbers(b)


def test_chunks_do_not_depend_on_workers():
    spec = EpisodeSpec("random", "paper-2uav", overrides={"horizon": 20})
    seeds = list(range(30))
    tasks = [(spec, c, False) for c in backends.chunks(seeds, 7)]
    serial = backends.run_tasks(tasks, backend="serial")
    pooled = backends.run_tasks(tasks, backend="process", workers=2)
    for s, p in zip(serial, pooled):
        assert s["seeds"] == p["seeds"]
        for k in s["series"]:
            np.testing.assert_array_equal(s["series"][k], p["series"][k])


def test_bad_arguments_fail_clearly(tmp_path):
    with pytest.raises(ValueError, match="unknown scenario"):
        leaderboard.main(["--scenarios", "paper-9uav", "--out", str(tmp_path)])
    with pytest.raises(ValueError, match="did you mean.*sigma_r"):
        leaderboard.main(["--set", "sigma_rr=3", "--out", str(tmp_path)])
    with pytest.raises(ValueError, match="unknown policy"):
        leaderboard.main(["--policies", "nosuch", "--episodes", "1", "--set", "horizon=5", "--out", str(tmp_path),
                          "--workers", "1", "--no-progress"])
