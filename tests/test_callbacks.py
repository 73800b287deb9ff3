"""One step count for one event (issue 26 item 5): the progress bar, the ``[eval @ N]`` lines,
``progress.csv``, TensorBoard, ``best.json``, the checkpoints and the learning curve all say the
same step, in a fresh run and after ``--resume``."""

from __future__ import annotations

import csv
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from tiny import PPO_FLAGS, skip_without_training_stack

ROOT = Path(__file__).resolve().parents[1]
#: 2 envs x 2 UAVs x 32 steps: a rollout is 128 timesteps
ROLLOUT = 128


def test_final_step_is_the_first_rollout_end_at_or_past_the_total():
    from training.callbacks import final_step

    assert final_step(0, 20_000, 4_800) == 24_000  # the "24,000/20,000"
    assert final_step(9_600, 20_000, 4_800) == 24_000  # resumed: the same end
    assert final_step(256, 500, 128) == 512 and final_step(256, 512, 128) == 512
    assert final_step(512, 300, 128) == 512  # already past: nothing more
    with pytest.raises(ValueError, match="rollout=0"):
        final_step(0, 100, 0)


def test_log_at_step_writes_now_and_keeps_what_sb3_has_pending():
    skip_without_training_stack()
    from stable_baselines3.common.logger import KVWriter, Logger

    from training.callbacks import log_at_step

    seen = []

    class Capture(KVWriter):
        def write(self, key_values, key_excluded, step=0):
            seen.append((step, dict(key_values)))

    log = Logger(folder=None, output_formats=[Capture()])
    log.record("train/loss", 0.5)  # the update's value, for SB3's next dump
    log_at_step(log, {"eval/pos_rmse_mean": 7.0}, 384)
    assert seen == [(384, {"eval/pos_rmse_mean": 7.0, "time/total_timesteps": 384})]
    log.dump(step=512)
    assert seen[1] == (512, {"train/loss": 0.5})


def _train(out, steps, *extra):
    flags = [f for f in PPO_FLAGS if f != "--no-progress"]  # the bar is what is checked
    cmd = [sys.executable, "-m", "training.train_ppo", "--out", str(out), "--total-timesteps", str(steps)]
    cmd += [*flags, "--set", "horizon=200", *extra]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    r = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return r


def _bar(stderr: str) -> list[tuple[int, int]]:
    """Every ``n/total`` tqdm drew."""
    return [(int(a), int(b)) for a, b in re.findall(r"\|\s*(\d+)/(\d+) \[", stderr)]


def test_bar_logs_csv_tensorboard_and_curve_agree_through_a_resume(tmp_path):
    skip_without_training_stack()
    from training.curves import _tensorboard_points, eval_curve

    run = tmp_path / "run"
    # eval_every 100 is no multiple of the 128-step rollout: evaluations fall on rollout ends
    first = _train(run, 256, "--eval-every", "100", "--checkpoint-every", "128")
    bar = _bar(first.stderr)
    assert bar[0] == (0, 256) and bar[-1] == (256, 256)
    # resumed towards 500: PPO stops at the first rollout end past it, 512, and the bar says so
    second = _train(run, 500, "--resume")
    assert "at 256 timesteps" in second.stderr
    assert "training to 512 timesteps" in second.stderr and "trained to 512 timesteps" in second.stdout
    bar = _bar(second.stderr)
    assert bar[0] == (256, 512) and bar[-1] == (512, 512) and {t for _, t in bar} == {512}

    printed = [int(n) for n in re.findall(r"\[eval @ (\d+)\]", first.stdout + second.stdout)]
    assert printed == [128, 256, 384, 512]  # the first rollout end past each 100-step mark
    with open(run / "progress.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    steps = [int(float(r["time/total_timesteps"])) for r in rows]
    assert steps == [128, 256, 384, 512]  # one row per rollout, the evaluation in its row
    csv_evals = {int(float(r["time/total_timesteps"])): float(r["eval/pos_rmse_mean"]) for r in rows}
    assert sorted(csv_evals) == printed
    curve_steps, curve = eval_curve(run)
    assert list(curve_steps) == printed and list(curve) == [csv_evals[s] for s in printed]
    tb = _tensorboard_points(run / "tb", "eval/pos_rmse_mean")
    assert sorted(tb) == printed
    assert all(abs(tb[s] - csv_evals[s]) <= 1e-5 * abs(csv_evals[s]) for s in printed)  # float32 there
    best = json.loads((run / "best.json").read_text())
    assert best["timesteps"] in printed and csv_evals[best["timesteps"]] == pytest.approx(best["pos_rmse_mean"])
    ckpts = {int(p.stem.split("_")[1]) for p in (run / "checkpoints").glob("ppo_*_steps.zip")}
    assert set(printed) <= ckpts  # each evaluated model is also the checkpoint of that step
