"""The leaderboard's output set (``baselines.outputs``): one lock holder at a time, the set stamped
with one run id and read back only whole, a failed write leaving the old set as it was."""

from __future__ import annotations

import csv
import json
import re
import threading
import time

import pytest

from baselines import leaderboard, outputs


def test_the_output_lock_admits_one_holder_in_every_race(tmp_path):
    """Four contenders start together, 100 times: exactly one holds the lock at a time, and each
    round has one winner (the others are refused, never let in beside it)."""
    for trial in range(100):
        out = tmp_path / f"o{trial % 3}"  # reused folders: a lock file left by the last round
        inside, most, wins = [0], [0], []
        gate = threading.Barrier(4)
        guard = threading.Lock()

        def contend():
            gate.wait()
            try:
                with outputs.out_lock(out):
                    with guard:
                        inside[0] += 1
                        most[0] = max(most[0], inside[0])
                    wins.append(1)
                    time.sleep(0.002)
                    with guard:
                        inside[0] -= 1
            except SystemExit as e:
                assert "another leaderboard run" in str(e)

        threads = [threading.Thread(target=contend) for _ in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert most[0] == 1 and len(wins) >= 1, (trial, most, wins)


def test_a_lock_path_that_is_a_directory_is_a_clear_refusal(tmp_path):
    (tmp_path / ".lock").mkdir()
    with pytest.raises(SystemExit, match="is a directory, not a lock file"):
        with outputs.out_lock(tmp_path):
            pass


def _small_set(horizon=20.0, seeds=(7, 8)):
    ev = leaderboard.evaluate(
        ["pursuit", "feedback"],
        ["paper-2uav"],
        episodes=len(seeds),
        seed=seeds[0],
        overrides={"horizon": horizon},
        backend="serial",
        workers=None,
        show_progress=False,
    )
    args = {"seeds": list(seeds), "command": "test", "workers": None, "backend": "serial", "overrides": {}}
    return ev, args


def test_output_set_is_stamped_and_read_back_as_one_run(tmp_path):
    ev, args = _small_set()
    outputs.write_outputs(ev, tmp_path, args, reference="feedback")
    rec = outputs.read_outputs(tmp_path)
    rid = rec["run_id"]
    assert re.fullmatch(r"\d{8}T\d{6}Z-[0-9a-f]{8}", rid)
    assert f"run id `{rid}`" in (tmp_path / "leaderboard.md").read_text()
    with open(tmp_path / "leaderboard.csv", newline="") as f:
        assert {r["run_id"] for r in csv.DictReader(f)} == {rid}
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(outputs.STAGING_PREFIX)]
    assert (tmp_path / "figures" / "paper-2uav_distribution.png").is_file()
    # a second run writes a new id into every table
    outputs.write_outputs(ev, tmp_path, args, reference="feedback", write_figures=False)
    assert outputs.read_outputs(tmp_path)["run_id"] != rid


def test_a_failure_while_writing_leaves_the_old_set_whole(tmp_path, monkeypatch):
    """The issue's full disk: the json's write fails after the md and csv are written; nothing of
    the folder changes, and no staging folder is left behind."""
    import errno

    ev, args = _small_set()
    outputs.write_outputs(ev, tmp_path, args, reference="feedback", write_figures=False)
    before = {n: (tmp_path / n).read_bytes() for n in outputs.OUTPUT_TABLES}

    def full_disk(path, record):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(outputs, "write_json", full_disk)
    ev2, _ = _small_set(horizon=30.0)
    with pytest.raises(OSError, match="No space"):
        outputs.write_outputs(ev2, tmp_path, args, reference="feedback", write_figures=False)
    assert {n: (tmp_path / n).read_bytes() for n in outputs.OUTPUT_TABLES} == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(outputs.STAGING_PREFIX)]
    outputs.read_outputs(tmp_path)


def test_a_mixed_or_unstamped_set_is_refused_by_name(tmp_path):
    ev, args = _small_set()
    outputs.write_outputs(ev, tmp_path / "a", args, reference="feedback", write_figures=False)
    outputs.write_outputs(ev, tmp_path / "b", args, reference="feedback", write_figures=False)
    # what a crash between two renames would leave: b's csv and md beside a's json
    for name in ("leaderboard.csv", "leaderboard.md"):
        (tmp_path / "a" / name).write_bytes((tmp_path / "b" / name).read_bytes())
    with pytest.raises(ValueError, match=r"mixed or unstamped output set \(leaderboard.md: \d{8}T"):
        outputs.read_outputs(tmp_path / "a")
    rec = json.loads((tmp_path / "b" / "leaderboard.json").read_text())
    del rec["run_id"]
    (tmp_path / "b" / "leaderboard.json").write_text(json.dumps(rec))
    with pytest.raises(ValueError, match="leaderboard.json: no run id"):
        outputs.read_outputs(tmp_path / "b")
    (tmp_path / "b" / "leaderboard.md").unlink()
    with pytest.raises(ValueError, match="leaderboard.md is missing"):
        outputs.read_outputs(tmp_path / "b")
