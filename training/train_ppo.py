"""Train one PPO network shared by every UAV (decentralised execution) with Stable-Baselines3.

    python -m training.train_ppo --total-timesteps 1000000 --out runs/ppo
    python -m training.train_ppo --total-timesteps 2000000 --out runs/ppo --resume  # continue the same run
    tensorboard --logdir runs/ppo/tb

The env is ``uavtrack_env.vector_env``: ``num_envs`` batched envs, one SB3 slot per
(env, UAV), so the rollout holds ``num_envs * n_uavs * n_steps`` transitions per update.
Outputs in ``--out``: ``final_model.zip``, ``best_model.zip`` (best held-out position RMSE),
``checkpoints/``, ``tb/``, ``progress.csv`` (every logged value, one row per rollout: a log to open
without TensorBoard) and each model's config as ``<model>.json``.

Every file is written atomically; ``--resume`` continues from the newest checkpoint that
loads (a checkpoint cut short by a crash is skipped), with every option not given on the
command line read from the run's saved ``config.json`` (so ``--out RUN --resume`` alone
continues it as it was), and refuses, naming the options, one given that differs from it in
anything but its length, threads, evaluation/checkpoint interval or progress bar. Checkpoints are loaded without
unpickling the zip (``baselines.learned.load_ppo``); the ``vecnormalize_*.pkl`` beside them
is a pickle, so resume only from run directories you trust.

**One network for any team size.** ``--scenario-mix random-2uav,random-3uav,random-4uav`` trains
on the three team sizes side by side (``uavtrack_env.mixed``; ``num_envs`` split by weight),
``--max-partners K`` pads the observation to K partner slots (a mix defaults to its largest
N - 1) and ``--features-extractor partner_set`` pools them without regard to their order
(``training.extractor``). ``ppo:<zip>`` then flies the model on any team of N <= K + 1 UAVs.

**Within the rules.** The benchmark's tasks forbid any UAV inside ``baselines.tasks.STANDOFF``
(15 km) of the true target, and any UAV outside its arrival corridor (docs/model.md §4.4). Train
with ``--set keepout_radius=16000`` (the rule plus a margin): a reward penalty of
``keepout_penalty`` per UAV and step inside it; and with ``--set arrival_radius=30000
arrival_slack=0.25 arrival_grace=300 arrival_closing=0.6 arrival_penalty=5`` (a corridor tighter
than the scored one, as the shipped ``ppo_general`` was): ``arrival_penalty`` per UAV and step
outside it. The held-out evaluation that picks ``best_model.zip`` scores both rules as the
leaderboard does and never prefers a model that breaks one. A penalty rather than a hard
constraint because the rule is about the true target, which the team never observes: a shield
projecting the turn command could only act on the estimate and would need a margin for its
error anyway, while the penalty uses the truth only in the training reward, keeps the action
space and the policy unchanged, and lets the policy learn its own margin from what it sees.
Zero violations is therefore a measured property (the leaderboard's rule metrics), not a
guarantee.
"""

from __future__ import annotations

import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

from .config import TrainConfig

# torch, SB3 and the compiled env are imported where they are used, so that `--help` answers
# in well under a second (tests/test_cli_help.py)
if TYPE_CHECKING:
    from stable_baselines3 import PPO


def make_env(cfg: TrainConfig):
    """The training VecEnv (monitored; rewards normalised if configured)."""
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    import uavtrack_env

    if cfg.scenario_mix:
        base = uavtrack_env.mixed_vector_env(
            cfg.mix(), seed=cfg.seed, max_partners=cfg.max_partners, threads=cfg.env_threads, **cfg.scenario_overrides()
        )
    else:
        padded = {"max_partners": cfg.max_partners} if cfg.max_partners else {}
        base = uavtrack_env.vector_env(
            cfg.num_envs, cfg.scenario, seed=cfg.seed, threads=cfg.env_threads, **cfg.scenario_overrides(), **padded
        )
    env = VecMonitor(base)
    if cfg.normalize_reward:
        env = VecNormalize(env, norm_obs=False, norm_reward=True, gamma=cfg.gamma)
    return base, env


def make_model(cfg: TrainConfig, env, out: Path | None, seed: bool = True) -> PPO:
    """A fresh PPO learner with the configured hyperparameters.

    ``out``: TensorBoard logs go to ``out/tb`` (None: no logs); ``seed=False`` leaves the
    learner unseeded (for envs that cannot be seeded, e.g. SuperSuit's).
    """
    from stable_baselines3 import PPO

    from baselines.learned import policy_kwargs_from_config

    return PPO(
        "MlpPolicy",
        env,
        learning_rate=cfg.learning_rate,
        n_steps=cfg.n_steps,
        batch_size=cfg.batch_size,
        n_epochs=cfg.n_epochs,
        gamma=cfg.gamma,
        gae_lambda=cfg.gae_lambda,
        clip_range=cfg.clip_range,
        ent_coef=cfg.ent_coef,
        vf_coef=cfg.vf_coef,
        max_grad_norm=cfg.max_grad_norm,
        seed=cfg.seed if seed else None,
        # the loader's own recipe, so a saved model is rebuilt exactly as it was built
        policy_kwargs=policy_kwargs_from_config(asdict(cfg)),
        tensorboard_log=None if out is None else str(out / "tb"),
        device="cpu",
        verbose=0,
    )


class InitMismatch(ValueError):
    """``--init-from`` names a model whose network does not fit this run's."""


def init_weights(model: PPO, path: str) -> None:
    """Copy a saved model's policy weights (actor, critic, log std) into ``model``: a fine-tune.

    The optimiser's moments and the reward normaliser start afresh, as in any new run; refused,
    naming the first differing tensor, unless the two networks have the same layout.
    """
    from baselines.learned import load_ppo

    src = load_ppo(path).policy.state_dict()
    dst = model.policy.state_dict()
    if src.keys() != dst.keys():
        raise InitMismatch(f"--init-from {path}: its network has other layers ({sorted(src.keys() ^ dst.keys())[:3]})")
    for k, v in src.items():
        if v.shape != dst[k].shape:
            raise InitMismatch(
                f"--init-from {path}: {k} is {tuple(v.shape)} there, {tuple(dst[k].shape)} here "
                "(a different observation layout, extractor or net_arch)"
            )
    model.policy.load_state_dict(src)
    print(f"starting from the weights of {path}", file=sys.stderr)


def train(cfg: TrainConfig) -> Path:
    """Run (or resume) training; returns the path of the final model."""
    import torch
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.vec_env import VecNormalize

    from baselines.learned import load_ppo

    from .callbacks import (
        CsvProgress,
        EvalAndCheckpoint,
        StepProgressBar,
        TrackingMetrics,
        latest_checkpoint,
        save_model,
    )

    torch.set_num_threads(cfg.torch_threads)
    out = Path(cfg.out)
    if cfg.resume:
        cfg.check_resume(out / "config.json")
    out.mkdir(parents=True, exist_ok=True)
    base, env = make_env(cfg)
    model, ckpt, refused = None, None, set()
    while cfg.resume and model is None:
        ckpt = latest_checkpoint(out, cfg, refused)
        if ckpt is None:
            print(f"--resume: no loadable checkpoint in {out / 'checkpoints'}; starting fresh", file=sys.stderr)
            break
        zip_path, norm_path = ckpt
        venv = env
        if norm_path is not None and isinstance(env, VecNormalize):
            venv = VecNormalize.load(str(norm_path), env.venv)
        elif isinstance(env, VecNormalize):
            print(f"--resume: no reward normaliser saved with {zip_path.name}; its statistics restart", file=sys.stderr)
        try:
            model = load_ppo(zip_path, env=venv, tensorboard_log=str(out / "tb"))
        except ValueError as e:  # passed the checks but does not load: the next older one
            print(f"--resume: skipping {zip_path.name} ({e})", file=sys.stderr)
            refused.add(zip_path)
            continue
        env = venv
        print(f"resuming from {zip_path} at {model.num_timesteps} timesteps", file=sys.stderr)
    if model is None:
        model = make_model(cfg, env, out)
        if cfg.init_from:
            init_weights(model, cfg.init_from)
    cfg.save(out / "config.json")
    evalcb = EvalAndCheckpoint(cfg, out, env if isinstance(env, VecNormalize) else None)
    evalcb.verbose = 1
    remaining = cfg.total_timesteps - model.num_timesteps
    t0 = time.perf_counter()
    if remaining > 0:
        model.learn(
            total_timesteps=remaining,
            callback=CallbackList(
                [TrackingMetrics(base), evalcb, CsvProgress(out / "progress.csv")]
                + ([StepProgressBar()] if cfg.progress else [])  # the model's own step count, not SB3's bar
            ),
            reset_num_timesteps=ckpt is None,
            progress_bar=False,
            tb_log_name="PPO",
        )
        evalcb.checkpoint()
    else:
        print(
            f"the model is already at {model.num_timesteps} timesteps >= --total-timesteps "
            f"{cfg.total_timesteps}: nothing to train",
            file=sys.stderr,
        )
    wall = time.perf_counter() - t0
    final = save_model(model, cfg, out / "final_model.zip")
    if not (out / "best_model.zip").exists():
        save_model(model, cfg, out / "best_model.zip")
    print(
        f"trained to {model.num_timesteps} timesteps in {wall:.0f} s "
        f"({max(remaining, 0) / max(wall, 1e-9):.0f} timesteps/s); model: {final}"
    )
    return final


def main(argv=None) -> None:
    """Command-line entry point (``uavtrack-train``)."""
    cfg = TrainConfig.from_args(argv)
    if cfg.resume:
        try:  # before any env or learner exists, and without a traceback
            cfg.check_resume(Path(cfg.out) / "config.json")
        except ValueError as e:
            raise SystemExit(f"train_ppo: {e}") from None
    try:
        train(cfg)
    except InitMismatch as e:
        raise SystemExit(f"train_ppo: {e}") from None


if __name__ == "__main__":
    main()
