"""PPO training: a subprocess smoke run, --resume, seeding, and the model on the leaderboard."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from tiny import PPO_FLAGS, skip_without_training_stack

ROOT = Path(__file__).resolve().parents[1]
TINY = [*PPO_FLAGS, "--set", "horizon=200"]


def _train(out, steps, *extra):
    skip_without_training_stack()
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [
        sys.executable,
        "-m",
        "training.train_ppo",
        "--out",
        str(out),
        "--total-timesteps",
        str(steps),
        *TINY,
        *extra,
    ]
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("ppo")
    r = _train(out, 256, "--checkpoint-every", "128", "--eval-every", "128", "--eval-also", "maneuver-2uav")
    assert r.returncode == 0, r.stderr
    return out, r


def test_smoke_run_writes_model_checkpoints_logs(trained):
    out, r = trained
    assert (out / "final_model.zip").exists() and (out / "best_model.zip").exists()
    assert json.loads((out / "final_model.json").read_text())["action_repeat"] == 10
    ckpts = sorted(p.name for p in (out / "checkpoints").glob("ppo_*_steps.zip"))
    assert "ppo_128_steps.zip" in ckpts and "ppo_256_steps.zip" in ckpts
    assert list((out / "tb").rglob("events.out.tfevents.*"))
    best = json.loads((out / "best.json").read_text())
    assert best["trials"] == 2 and np.isfinite(best["pos_rmse_mean"])
    assert "timesteps/s" in r.stdout
    # the CSV log: one row per rollout (2 envs x 2 UAVs x 32 steps = 128 timesteps), the held-out
    # evaluation at 128 in the row after it was taken, the same value best.json holds
    with open(out / "progress.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [int(float(row["time/total_timesteps"])) for row in rows] == [128, 256]
    assert all(np.isfinite(float(row["train/value_loss"])) for row in rows if row["train/value_loss"])
    evals = [float(row["eval/pos_rmse_mean"]) for row in rows if row.get("eval/pos_rmse_mean")]
    assert evals and best["pos_rmse_mean"] in [pytest.approx(e) for e in evals]


def test_resume_continues_step_count(trained, tmp_path):
    out, _ = trained
    import shutil

    run = tmp_path / "run"
    shutil.copytree(out, run)
    r = _train(run, 384, "--resume", "--checkpoint-every", "128", "--eval-every", "0")
    assert r.returncode == 0, r.stderr
    assert "resuming from" in r.stderr and "at 256 timesteps" in r.stderr
    from stable_baselines3 import PPO

    assert PPO.load(run / "final_model.zip", device="cpu").num_timesteps == 384
    assert (run / "checkpoints" / "ppo_384_steps.zip").exists()


def test_same_seed_same_first_update(tmp_path):
    from stable_baselines3 import PPO

    params = []
    for name in ("a", "b", "c"):
        seed = "1" if name != "c" else "2"
        r = _train(tmp_path / name, 64, "--seed", seed, "--eval-every", "0", "--checkpoint-every", "1000")
        assert r.returncode == 0, r.stderr
        m = PPO.load(tmp_path / name / "final_model.zip", device="cpu")
        params.append(np.concatenate([p.detach().numpy().ravel() for p in m.policy.parameters()]))
    np.testing.assert_array_equal(params[0], params[1])
    assert not np.allclose(params[0], params[2])


def test_model_ranks_on_leaderboard(trained, tmp_path):
    out, _ = trained
    from baselines import leaderboard

    summary = leaderboard.main(
        [
            "--policies",
            f"ppo:{out / 'final_model.zip'}",
            "pursuit",
            "--episodes",
            "2",
            "--set",
            "horizon=60",
            "--scenarios",
            "paper-2uav",
            "--out",
            str(tmp_path),
            "--workers",
            "1",
            "--no-progress",
        ]
    )
    rows = summary["paper-2uav"]
    assert set(rows) == {"ppo:final_model", "pursuit"}
    assert np.isfinite(rows["ppo:final_model"]["pos_rmse_mean"])
    assert "ppo:final_model" in (tmp_path / "leaderboard.md").read_text()


def test_bad_config_raises():
    from training.config import TrainConfig

    with pytest.raises(ValueError, match="did you mean.*sigma_r"):
        TrainConfig(overrides={"sigma_rr": 1.0})
    with pytest.raises(ValueError, match="num_envs"):
        TrainConfig(num_envs=0)
    # sizes and values that failed late (a multi-GB buffer, a NaN crash) are refused up front
    with pytest.raises(ValueError, match=r"n_steps=1000000000 x 32 slots .* more than 10000000"):
        TrainConfig(n_steps=1_000_000_000)
    with pytest.raises(ValueError, match=r"log_std_init must lie in \[-10, 5\]"):
        TrainConfig(log_std_init=1e300)
    # layer widths: a 4e8-wide layer would ask for tens of GB when the model is built
    with pytest.raises(ValueError, match=r"net_arch must be a list of 1..16 layer sizes in 1..4096 .* \[400000000\]"):
        TrainConfig(net_arch=[400_000_000])
    bad_hidden = {"features_extractor": "partner_set", "max_partners": 3}
    for hidden in ("x", 0, 10**6, 2.5):
        with pytest.raises(ValueError, match=r"'hidden' must be an integer in 1..4096"):
            TrainConfig(**bad_hidden, features_extractor_kwargs={"hidden": hidden})


# -- hardening: bad options, resume edge cases, crash-safe checkpoints ----------------------
@pytest.mark.parametrize(
    "flag,value,match",
    [
        ("--checkpoint-every", "-1", "checkpoint_every"),
        ("--eval-every", "-5", "eval_every"),
        ("--total-timesteps", "0", "total_timesteps"),
        ("--learning-rate", "nan", "learning_rate"),
        ("--batch-size", "1", "batch_size"),
        ("--net-arch", "0", "net_arch"),
        ("--net-arch", "400000000", "net_arch"),
        ("--gamma", "1.5", "gamma"),
    ],
)
def test_cli_refuses_bad_numbers_before_any_work(tmp_path, flag, value, match):
    r = _train(tmp_path / "run", 64, flag, value)
    assert r.returncode == 2 and match in r.stderr
    assert not (tmp_path / "run").exists()  # refused before any output


def test_cli_refuses_a_bad_extractor_width_before_the_env_is_built(tmp_path):
    args = ("--features-extractor", "partner_set", "--max-partners", "3", "--features-extractor-kwargs")
    r = _train(tmp_path / "run", 64, *args, '{"hidden":"x"}')
    assert r.returncode == 2 and "'hidden' must be an integer in 1..4096, got 'x'" in r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "run").exists()


def test_config_types_and_seed_overlap():
    from training.config import TrainConfig

    with pytest.raises(ValueError, match="num_envs must be a positive integer"):
        TrainConfig(num_envs=2.5)
    with pytest.raises(ValueError, match="eval_every"):
        TrainConfig(eval_every=True)
    with pytest.raises(ValueError, match="overlap"):
        TrainConfig(seed=0, num_envs=16, eval_seed=10)
    with pytest.raises(ValueError, match="overrides"):
        TrainConfig(overrides="p_detect=0.5")


def test_help_describes_every_option():
    from dataclasses import fields

    from training.config import TrainConfig

    skip_without_training_stack()
    r = subprocess.run(
        [sys.executable, "-m", "training.train_ppo", "--help"], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0
    assert all(f.metadata.get("help") for f in fields(TrainConfig))
    assert "timesteps between held-out evaluations (0: never)" in " ".join(r.stdout.split())
    assert "(default: 100000)" in r.stdout


def test_checkpoints_only_between_rollouts(tmp_path):
    # rollouts hold 2 envs x 2 UAVs x 32 steps = 128 timesteps; a checkpoint asked for at 100
    # waits for the update, so its step count is what its weights learned from
    r = _train(tmp_path / "run", 256, "--checkpoint-every", "100", "--eval-every", "0")
    assert r.returncode == 0, r.stderr
    steps = sorted(int(p.stem.split("_")[1]) for p in (tmp_path / "run" / "checkpoints").glob("ppo_*_steps.zip"))
    assert steps == [128, 256]
    assert not list((tmp_path / "run").rglob("*.tmp*")) and not list((tmp_path / "run").rglob(".*.zip"))


def test_resume_with_other_options_is_refused_naming_them(trained, tmp_path):
    import shutil

    out, _ = trained
    run = tmp_path / "run"
    shutil.copytree(out, run)
    before = sorted(p.name for p in run.rglob("*"))
    r = _train(run, 384, "--resume", "--reward", "fim_logdet", "--gamma", "0.95", "--eval-every", "0")
    assert r.returncode != 0
    assert "reward, gamma" in r.stderr and "--reward info_gain --gamma 0.99" in r.stderr
    assert "Traceback" not in r.stderr
    assert sorted(p.name for p in run.rglob("*")) == before  # refused before any work


def test_resume_reads_the_runs_own_config(trained, tmp_path):
    """`--out RUN --resume` alone continues the run as saved (issue 26 item 5): none of the tiny
    run's options repeated, its evaluation interval and extra evaluation kept; a changed
    interval given on the command line holds."""
    import shutil

    from training.config import TrainConfig

    out, _ = trained
    run = tmp_path / "run"
    shutil.copytree(out, run)
    saved = json.loads((run / "config.json").read_text())
    cmd = [sys.executable, "-m", "training.train_ppo", "--out", str(run), "--resume", "--no-progress"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    r = subprocess.run([*cmd, "--total-timesteps", "384"], cwd=ROOT, env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "resuming from" in r.stderr and "trained to 384 timesteps" in r.stdout
    now = json.loads((run / "config.json").read_text())
    free = ("total_timesteps", "progress", "out", "resume")
    assert {k: v for k, v in now.items() if k not in free} == {k: v for k, v in saved.items() if k not in free}
    assert now["eval_every"] == 128 and now["eval_also"] == saved["eval_also"] and now["n_steps"] == 32
    with open(run / "progress.csv", newline="") as f:  # the log goes on where the checkpoint was
        assert [int(float(row["time/total_timesteps"])) for row in csv.DictReader(f)] == [128, 256, 384]
    # an interval given explicitly wins and is what the run keeps
    cfg = TrainConfig.from_args(["--out", str(run), "--resume", "--eval-every", "256"])
    assert cfg.eval_every == 256 and cfg.num_envs == saved["num_envs"] and cfg.overrides == saved["overrides"]
    # an option that may not change is still refused, naming it
    with pytest.raises(ValueError, match=r"different gamma \(gamma: saved 0.99, given 0.5\)"):
        TrainConfig.from_args(["--out", str(run), "--resume", "--gamma", "0.5"]).check_resume(run / "config.json")


def test_resume_may_change_length_and_intervals(trained, tmp_path):
    from training.config import TrainConfig

    out, _ = trained
    cfg = json.loads((out / "config.json").read_text())
    cfg.update(total_timesteps=10**6, eval_every=0, checkpoint_every=7, torch_threads=2, out="elsewhere")
    TrainConfig(**cfg).check_resume(out / "config.json")  # no error
    cfg["overrides"] = {"p_detect": 0.5}
    with pytest.raises(ValueError, match=r"overrides.*add: --set horizon=200"):
        TrainConfig(**cfg).check_resume(out / "config.json")


def test_resume_skips_a_checkpoint_cut_short(trained, tmp_path):
    import shutil

    out, _ = trained
    run = tmp_path / "run"
    shutil.copytree(out, run)
    (run / "checkpoints" / "ppo_9999_steps.zip").write_bytes(b"")  # kill -9 during a save, before atomic writes
    (run / "checkpoints" / "ppo_5000_steps.zip").write_bytes(b"PK\x03\x04 truncated")
    r = _train(run, 384, "--resume", "--checkpoint-every", "128", "--eval-every", "0")
    assert r.returncode == 0, r.stderr
    assert "skipping ppo_9999_steps.zip" in r.stderr and "skipping ppo_5000_steps.zip" in r.stderr
    assert "at 256 timesteps" in r.stderr


@pytest.mark.parametrize("key, value", [("n_epochs", 10_000_000), ("gamma", 5.0), ("learning_rate", float("nan"))])
def test_resume_skips_a_checkpoint_whose_hyperparameters_are_not_the_runs(trained, tmp_path, key, value):
    """A checkpoint carrying other hyperparameters than config.json (n_epochs = 1e7 hung the
    resume; gamma = 5 was trained with) is skipped, naming the value, for the next older one."""
    import shutil
    import zipfile

    out, _ = trained
    run = tmp_path / "run"
    shutil.copytree(out, run)
    good = run / "checkpoints" / "ppo_256_steps.zip"
    bad = run / "checkpoints" / "ppo_512_steps.zip"
    src = zipfile.ZipFile(good)
    data = json.loads(src.read("data"))
    data[key] = value
    with zipfile.ZipFile(bad, "w") as z:
        for name in src.namelist():
            z.writestr(name, json.dumps(data) if name == "data" else src.read(name))
    r = _train(run, 384, "--resume", "--checkpoint-every", "128", "--eval-every", "0")
    assert r.returncode == 0, r.stderr
    assert "skipping ppo_512_steps.zip" in r.stderr and f"its {key}=" in r.stderr
    assert "at 256 timesteps" in r.stderr


def test_resume_below_steps_done_is_not_an_error(trained, tmp_path):
    import shutil

    out, _ = trained
    run = tmp_path / "run"
    shutil.copytree(out, run)
    r = _train(run, 100, "--resume", "--eval-every", "0")
    assert r.returncode == 0, r.stderr
    assert "nothing to train" in r.stderr
    assert (run / "final_model.zip").exists()


def test_learning_curve_from_the_run_logs(trained, tmp_path):
    from training.curves import eval_curve, plot

    out, _ = trained
    steps, rmse = eval_curve(out)
    assert list(steps) == [128, 256]
    best = json.loads((out / "best.json").read_text())
    assert np.isclose(rmse.min(), best["pos_rmse_mean"], rtol=1e-6)  # TensorBoard stores float32
    fig = plot([out], tmp_path / "curve.png", level_values={"feedback": 10.0})
    assert fig.stat().st_size > 5_000
    with pytest.raises(ValueError, match="no eval"):
        eval_curve(tmp_path)


def test_eval_also_logs_a_curve_per_scenario_and_selects_on_eval_scenario(trained):
    from training.config import TrainConfig
    from training.curves import eval_curve

    out, r = trained
    steps, rmse = eval_curve(out, "maneuver-2uav")
    assert list(steps) == [128, 256] and np.isfinite(rmse).all()
    assert not np.allclose(rmse, eval_curve(out)[1])  # another scenario, not a copy of the main curve
    assert "maneuver-2uav" in r.stdout
    best = json.loads((out / "best.json").read_text())
    assert np.isclose(eval_curve(out)[1].min(), best["pos_rmse_mean"], rtol=1e-6)
    with pytest.raises(ValueError, match="no eval_maneuver-3uav"):
        eval_curve(out, "maneuver-3uav")  # a scenario the run never evaluated
    with pytest.raises(ValueError, match="no_such_scenario"):
        TrainConfig(eval_also="paper-3uav,no_such_scenario")
    with pytest.raises(ValueError, match=r"paper-4uav.*max_partners=1"):  # 1 partner slot cannot fly 4 UAVs
        TrainConfig(max_partners=1, eval_also="paper-4uav")
