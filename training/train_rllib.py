"""Train one PPO module shared by every UAV with RLlib (``pip install .[rllib]``), on one
machine or a Ray cluster.

    python -m training.train_rllib --iterations 200 --out runs/rllib
    python -m training.train_rllib --out runs/rllib --resume            # continue the same run
    python -m training.train_rllib --address auto --num-env-runners 32  # on a running cluster
    python -m baselines.leaderboard --policies feedback rllib:runs/rllib/checkpoint

The env is ``uavtrack_env.parallel_env`` through RLlib's ``ParallelPettingZooEnv`` wrapper,
on RLlib's new API stack: every agent ``uav_i`` maps to the one RLModule ``shared``
(parameter sharing, decentralised execution, as in ``training.train_ppo``). One iteration
samples ``train_batch_size`` env steps (``n_uavs`` agent steps each) and runs
``num_epochs`` passes of minibatch SGD over them.

Outputs in ``--out``: ``checkpoint/`` (the last iteration), ``checkpoints/iter_NNNN/``,
``progress.jsonl`` (one line per iteration), ``config.json``; every checkpoint directory
also holds ``uavtrack_config.json``, which ``baselines.learned_rllib.RLlibPolicy`` reads for
the decision interval (``action_repeat``). Ray's session files go to a short temporary
directory and its trial logs under ``--out``, never into ``$HOME``; Ray is shut down on
errors and on Ctrl-C.
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from baselines.atomic import write_json

from .config import RunConfig, opt

ENV_NAME = "uavtrack_v0"
MODULE_ID = "shared"
CONFIG_NAME = "uavtrack_config.json"


@dataclass
class RLlibConfig(RunConfig):
    """Everything an RLlib run depends on. ``--help`` lists the fields as options."""

    PROG = "python -m training.train_rllib"
    DESCRIPTION = "Train a shared-parameter PPO module on uavtrack_env.parallel_env with RLlib."
    RESUME_FREE = (
        *RunConfig.RESUME_FREE,
        "iterations",
        "torch_threads",
        "num_env_runners",
        "num_envs_per_env_runner",
        "num_learners",
        "checkpoint_every",
        "eval_episodes",
        "address",
        "num_cpus",
    )

    iterations: int = opt(100, "RLlib training iterations (each: sample, then SGD)")
    train_batch_size: int = opt(3000, "env steps per iteration (x n_uavs agent steps)")
    minibatch_size: int = opt(500, "agent steps per SGD minibatch")
    num_epochs: int = opt(10, "SGD passes over each iteration's batch")
    lr: float = opt(3e-4, "Adam learning rate")
    lambda_: float = opt(0.95, "GAE lambda, in [0, 1]")
    clip_param: float = opt(0.2, "PPO clipping range (> 0)")
    entropy_coeff: float = opt(0.0, "entropy bonus coefficient (>= 0)")
    vf_loss_coeff: float = opt(0.5, "value-loss coefficient (>= 0)")
    grad_clip: float = opt(0.5, "gradient-norm clip (> 0)")
    num_env_runners: int = opt(0, "sampling actors (0: sample in the driver, fastest on 2 cores)")
    num_envs_per_env_runner: int = opt(4, "envs per sampling actor")
    num_learners: int = opt(0, "0: learn in the driver; > 0: learner actors (e.g. one per GPU)")
    checkpoint_every: int = opt(10, "iterations between checkpoints (the last one is always saved)")
    eval_episodes: int = opt(10, "episodes of eval_scenario for the final checkpoint (0: skip)")
    out: str = opt("runs/rllib", "output directory: checkpoint/, checkpoints/, progress.jsonl, config.json")
    resume: bool = opt(False, "continue from --out/checkpoint")
    address: str = opt("", "Ray cluster ('auto', 'ray://host:10001'); empty: start a local Ray")
    num_cpus: int = opt(0, "CPUs of a local Ray (0: all cores)")

    def __post_init__(self):
        self._check(
            positive_int=(
                "iterations",
                "train_batch_size",
                "minibatch_size",
                "num_epochs",
                "num_envs_per_env_runner",
                "checkpoint_every",
            ),
            nonneg_int=("num_env_runners", "num_learners", "eval_episodes", "num_cpus"),
            positive=("lr", "clip_param", "grad_clip"),
            nonneg=("entropy_coeff", "vf_loss_coeff"),
        )
        if not (isinstance(self.lambda_, (int, float)) and 0 <= self.lambda_ <= 1):
            raise ValueError(f"lambda_ must be in [0, 1], got {self.lambda_!r}")
        self._check_run()

    def env_config(self) -> dict:
        """RLlib's ``env_config``: the scenario and its overrides for every env runner."""
        return {"scenario": self.scenario, "overrides": self.scenario_overrides()}


def make_env(env_config: dict):
    """The env factory registered with Ray Tune: a uavtrack ParallelEnv in RLlib's wrapper."""
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    import uavtrack_env

    return ParallelPettingZooEnv(uavtrack_env.parallel_env(env_config["scenario"], **env_config["overrides"]))


def build_config(cfg: RLlibConfig):
    """The PPOConfig: new API stack, every UAV on the one RLModule ``shared``."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec
    from ray.tune.registry import register_env

    register_env(ENV_NAME, make_env)
    return (
        PPOConfig()
        .api_stack(enable_rl_module_and_learner=True, enable_env_runner_and_connector_v2=True)
        .environment(ENV_NAME, env_config=cfg.env_config())
        .env_runners(
            num_env_runners=cfg.num_env_runners,
            num_envs_per_env_runner=cfg.num_envs_per_env_runner,
            num_cpus_per_env_runner=1,
            rollout_fragment_length="auto",
        )
        .learners(num_learners=cfg.num_learners)
        .multi_agent(policies={MODULE_ID}, policy_mapping_fn=lambda agent_id, episode, **kw: MODULE_ID)
        .rl_module(
            rl_module_spec=MultiRLModuleSpec(
                rl_module_specs={
                    MODULE_ID: RLModuleSpec(
                        model_config=DefaultModelConfig(
                            fcnet_hiddens=list(cfg.net_arch), fcnet_activation="tanh", vf_share_layers=False
                        )
                    )
                }
            )
        )
        .training(
            train_batch_size_per_learner=cfg.train_batch_size,
            minibatch_size=cfg.minibatch_size,
            num_epochs=cfg.num_epochs,
            lr=cfg.lr,
            gamma=cfg.gamma,
            lambda_=cfg.lambda_,
            clip_param=cfg.clip_param,
            entropy_coeff=cfg.entropy_coeff,
            vf_loss_coeff=cfg.vf_loss_coeff,
            grad_clip=cfg.grad_clip,
        )
        .debugging(seed=cfg.seed, log_level="ERROR")
        .reporting(metrics_num_episodes_for_smoothing=20)
    )


def _keep_results_under(path: Path) -> None:
    """Point RLlib's default trial-log directory (``~/ray_results``) at ``path``."""
    try:
        from ray.tune.trainable import trainable

        path.mkdir(parents=True, exist_ok=True)
        trainable.DEFAULT_STORAGE_PATH = str(path)
    except (ImportError, AttributeError):  # another Ray layout: its default stays
        pass


def _metric(result: dict, *keys, default=float("nan")):
    for k in keys:
        if not isinstance(result, dict) or k not in result:
            return default
        result = result[k]
    return result


def save_checkpoint(algo, cfg: RLlibConfig, path: Path, iteration: int) -> Path:
    """``algo.save_to_path`` plus the uavtrack config (with the iteration) beside it."""
    if path.exists():
        shutil.rmtree(path)
    algo.save_to_path(str(path.resolve()))
    write_json(path / CONFIG_NAME, {**asdict(cfg), "iteration": iteration})
    return path


def train(cfg: RLlibConfig) -> Path:
    """Run (or resume) training; returns the final checkpoint directory."""
    try:
        import ray.rllib  # noqa: F401
    except ImportError as e:
        raise SystemExit("training.train_rllib needs RLlib: pip install 'uavtrack[rllib]'") from e
    import torch

    from baselines.backends import ray_init, ray_shutdown

    torch.set_num_threads(cfg.torch_threads)
    out = Path(cfg.out)
    if cfg.resume:
        cfg.check_resume(out / "config.json")
    out.mkdir(parents=True, exist_ok=True)
    _keep_results_under(out / "ray_results")
    final = out / "checkpoint"
    session = ray_init(cfg.address or None, num_cpus=cfg.num_cpus or None)
    ok = False
    algo = None
    try:
        t_build = time.perf_counter()
        algo = build_config(cfg).build_algo()
        start = 0
        if cfg.resume:
            if (final / CONFIG_NAME).exists():
                algo.restore_from_path(str(final.resolve()))
                start = int(json.loads((final / CONFIG_NAME).read_text()).get("iteration", 0))
                print(f"resuming from {final} at iteration {start}", file=sys.stderr)
            else:
                print(f"--resume: no checkpoint in {final}; starting fresh", file=sys.stderr)
        cfg.save(out / "config.json")
        print(f"built the algorithm in {time.perf_counter() - t_build:.1f} s", file=sys.stderr)
        log = open(out / "progress.jsonl", "a")
        t0 = time.perf_counter()
        it_times = []
        for it in range(start + 1, cfg.iterations + 1):
            t_it = time.perf_counter()
            result = algo.train()
            it_times.append(time.perf_counter() - t_it)
            row = {
                "iteration": it,
                "time_s": it_times[-1],
                "env_steps": _metric(result, "num_env_steps_sampled_lifetime"),
                "episode_return_mean": _metric(result, "env_runners", "episode_return_mean"),
                "sample_s": _metric(result, "timers", "env_runner_sampling_timer"),  # RLlib's smoothed timers
                "learn_s": _metric(result, "timers", "learner_update_timer"),
                "policy_loss": _metric(result, "learners", MODULE_ID, "policy_loss"),
                "vf_loss": _metric(result, "learners", MODULE_ID, "vf_loss"),
            }
            log.write(json.dumps(row, default=float) + "\n")
            log.flush()
            print(
                f"iter {it:4d}  env steps {int(row['env_steps']):>8}  return {row['episode_return_mean']:8.3f}  "
                f"{row['time_s']:.1f} s",
                flush=True,
            )
            if it % cfg.checkpoint_every == 0 and it < cfg.iterations:
                save_checkpoint(algo, cfg, out / "checkpoints" / f"iter_{it:04d}", it)
        log.close()
        wall = time.perf_counter() - t0
        last = max(cfg.iterations, start)
        save_checkpoint(algo, cfg, final, last)
        if last > start:
            shutil.copytree(final, out / "checkpoints" / f"iter_{last:04d}", dirs_exist_ok=True)
        n_it = len(it_times)
        if n_it:
            print(
                f"trained {n_it} iterations in {wall:.0f} s ({wall / n_it:.2f} s/iteration, "
                f"{n_it * cfg.train_batch_size / max(wall, 1e-9):.0f} env steps/s); checkpoint: {final}"
            )
        ok = True
    except KeyboardInterrupt:
        print("interrupted: shutting Ray down", file=sys.stderr)
        ok = True  # no error: Ray's session logs need not be kept
        raise
    finally:
        if algo is not None:
            try:
                algo.stop()
            except Exception:  # already broken: the shutdown below still runs
                pass
        ray_shutdown(session, keep=not ok)
    if cfg.eval_episodes:
        evaluate(final, cfg)
    return final


def evaluate(checkpoint: Path, cfg: RLlibConfig) -> dict:
    """Position RMSE of the checkpoint on ``eval_scenario`` (eval seeds 100000…), as on the leaderboard."""
    from baselines import metrics
    from baselines.evaluation import EpisodeSpec, run_episodes

    seeds = list(range(100_000, 100_000 + cfg.eval_episodes))
    res = run_episodes(
        EpisodeSpec(f"rllib:{checkpoint}", cfg.eval_scenario, overrides=dict(cfg.overrides)), seeds, record_tracks=False
    )
    pos_rmse = float(metrics.rmse(res["series"]["pos_sq"]).mean())
    row = {
        "scenario": cfg.eval_scenario,
        "episodes": len(seeds),
        "pos_rmse_mean": pos_rmse,
        "return_mean": float(res["series"]["reward"].sum(axis=1).mean()),
    }
    write_json(Path(cfg.out) / "eval.json", row)
    print(f"eval on {cfg.eval_scenario} ({len(seeds)} episodes): pos RMSE {pos_rmse:.2f} m")
    return row


def main(argv=None) -> None:
    """Command-line entry point."""
    train(RLlibConfig.from_args(argv))


if __name__ == "__main__":
    main()
