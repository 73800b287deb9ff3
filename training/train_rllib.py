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

**One network for any team size** (the SB3 trainer's general-model options, same names):

    python -m training.train_rllib --scenario-mix random-2uav,random-3uav,random-4uav \
        --max-partners 5 --features-extractor partner_set --num-envs-per-env-runner 24 \
        --train-batch-size 10800 --minibatch-size 1800 --normalize-reward --vf-clip-param 0 \
        --kl-coeff 0 --iterations 93 --eval-every 23 --out runs/rllib_general

``--scenario-mix`` hands RLlib the batched core instead of B = 1 envs: the UAV slots of a
``mixed_vector_env`` as one gymnasium vector env (``training.rllib_env``; single-agent, each
slot an "env" of the one module ``default_policy``), so a batch step samples every slot at once
and one agent step is one RLlib env step. ``--features-extractor partner_set`` trains
``training.rllib_module.PartnerSetModule``, SB3's ``MlpPolicy`` with the partner-set extractor
layer for layer. ``--normalize-reward``, ``--vf-clip-param 0`` and ``--kl-coeff 0`` bring the
update to SB3's recipe (reward scaled by the return's running deviation, no clip of the value
error, no KL term); the defaults keep RLlib's own. What still differs: RLlib standardises the
advantages over the whole batch (SB3: per minibatch) and its Adam has eps 1e-8 (SB3: 1e-5).

Outputs in ``--out``: ``checkpoint/`` (the last iteration), ``checkpoints/iter_NNNN/``,
``progress.jsonl`` (one line per iteration), ``evals.jsonl`` (``--eval-every``), ``config.json``;
every checkpoint directory also holds ``uavtrack_config.json``, which
``baselines.learned_rllib.RLlibPolicy`` reads for the decision interval (``action_repeat``) and
the padded layout (``max_partners``), and, with ``--normalize-reward``, ``reward_scale.json``
(the normaliser's statistics, which ``--resume`` restores). Ray's session files go to a short temporary
directory and its trial logs under ``--out``, never into ``$HOME``; Ray is shut down on
errors and on Ctrl-C.
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path

from baselines.atomic import write_json
from uavtrack_env import plugins

from .config import RunConfig, TrainConfig, opt

ENV_NAME = "uavtrack_v0"
MODULE_ID = "shared"
CONFIG_NAME = "uavtrack_config.json"
SCALE_NAME = "reward_scale.json"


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
        "eval_every",
    )

    iterations: int = opt(100, "RLlib training iterations (each: sample, then SGD)")
    train_batch_size: int = opt(
        3000, "env steps per iteration (x n_uavs agent steps; with --scenario-mix: agent steps, one per UAV slot)"
    )
    minibatch_size: int = opt(500, "agent steps per SGD minibatch")
    num_epochs: int = opt(10, "SGD passes over each iteration's batch")
    lr: float = opt(3e-4, "Adam learning rate")
    lambda_: float = opt(0.95, "GAE lambda, in [0, 1]")
    clip_param: float = opt(0.2, "PPO clipping range (> 0)")
    entropy_coeff: float = opt(0.0, "entropy bonus coefficient (>= 0)")
    vf_loss_coeff: float = opt(0.5, "value-loss coefficient (>= 0)")
    grad_clip: float = opt(0.5, "gradient-norm clip (> 0)")
    num_env_runners: int = opt(0, "sampling actors (0: sample in the driver, fastest on 2 cores)")
    num_envs_per_env_runner: int = opt(
        4, "envs per sampling actor (with --scenario-mix: batched envs, split by weight; RLlib sees their UAV slots)"
    )
    num_learners: int = opt(0, "0: learn in the driver; > 0: learner actors (e.g. one per GPU)")
    checkpoint_every: int = opt(10, "iterations between checkpoints (the last one is always saved)")
    eval_episodes: int = opt(10, "episodes of eval_scenario for the final checkpoint (0: skip)")
    out: str = opt("runs/rllib", "output directory: checkpoint/, checkpoints/, progress.jsonl, config.json")
    resume: bool = opt(False, "continue from --out/checkpoint")
    address: str = opt("", "Ray cluster ('auto', 'ray://host:10001'); empty: start a local Ray")
    num_cpus: int = opt(0, "CPUs of a local Ray (0: all cores)")
    scenario_mix: str = opt(
        "",
        "train on several scenarios side by side, 'name[:weight],...' (e.g. random-2uav,random-3uav,random-4uav): "
        "the batched core as one RLlib vector env of UAV slots (training.rllib_env); replaces --scenario",
    )
    max_partners: int = opt(
        0,
        "padded observation with this many partner slots: one model for any N <= max_partners + 1 "
        "(0: the unpadded layout; a mix defaults to its largest N - 1)",
    )
    features_extractor: str = opt(
        "",
        "'' (RLlib's default MLP) or 'partner_set' (training.rllib_module: SB3's MlpPolicy with the "
        "partner-set extractor; needs max_partners)",
    )
    features_extractor_kwargs: dict = opt(
        {}, "extractor options as JSON, e.g. '{\"hidden\": 64}' (max_partners is filled in)"
    )
    log_std_init: float = opt(-0.5, "initial log std of the Gaussian policy (partner_set module only)")
    normalize_reward: bool = opt(
        False, "scale rewards by the running std of the discounted return (SB3's VecNormalize; --scenario-mix only)"
    )
    vf_clip_param: float = opt(10.0, "clip of the squared value error (RLlib's vf_clip_param; 0: none, as SB3)")
    kl_coeff: float = opt(0.2, "initial coefficient of RLlib's KL penalty (0: no KL term, as SB3)")
    sb3_update: bool = opt(
        False, "SB3's last two update habits: advantages standardised per minibatch, Adam eps 1e-5 (partner_set only)"
    )
    eval_every: int = opt(0, "iterations between held-out evaluations into evals.jsonl (0: only the final one)")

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
            nonneg_int=("num_env_runners", "num_learners", "eval_episodes", "num_cpus", "eval_every"),
            positive=("lr", "clip_param", "grad_clip"),
            nonneg=("entropy_coeff", "vf_loss_coeff", "vf_clip_param", "kl_coeff"),
            finite=("log_std_init",),
        )
        if not (isinstance(self.lambda_, (int, float)) and 0 <= self.lambda_ <= 1):
            raise ValueError(f"lambda_ must be in [0, 1], got {self.lambda_!r}")
        self._check_run()
        # the SB3 trainer's checks of the mix, the padded layout and the extractor, and its defaults
        # (max_partners of a mix, the extractor's kwargs), through a TrainConfig of the same fields
        sb3 = self.as_train_config()
        self.max_partners, self.features_extractor_kwargs = sb3.max_partners, sb3.features_extractor_kwargs
        if self.sb3_update and not self.features_extractor:
            raise ValueError("sb3_update needs features_extractor='partner_set' (the SB3-style module)")
        if self.normalize_reward and not self.scenario_mix:
            raise ValueError("normalize_reward needs a scenario_mix (the batched vector env normalises the rewards)")
        if self.scenario_mix:
            slots = self.n_slots()
            if self.train_batch_size % slots:
                raise ValueError(
                    f"train_batch_size={self.train_batch_size} must be a multiple of the mix's {slots} UAV "
                    f"slots per env runner (each iteration samples whole steps of every slot), e.g. "
                    f"{max(1, round(self.train_batch_size / slots)) * slots}"
                )

    def as_train_config(self) -> TrainConfig:
        """The SB3 ``TrainConfig`` with this run's task, network and mix fields (the rest its
        defaults), ``num_envs`` one env runner's: it checks them as the SB3 trainer does."""
        shared = {f.name for f in fields(RunConfig)} | {
            "scenario_mix",
            "max_partners",
            "features_extractor",
            "features_extractor_kwargs",
            "log_std_init",
        }
        return TrainConfig(**{k: getattr(self, k) for k in shared}, num_envs=self.num_envs_per_env_runner)

    def mix(self) -> dict:
        """``{scenario: n_envs}`` of ``scenario_mix`` for one env runner."""
        return self.as_train_config().mix()

    def n_slots(self) -> int:
        """UAV slots of one env runner's mix: RLlib's envs per env runner."""
        return self.as_train_config().n_slots()

    def model_config(self) -> dict:
        """``model_config`` of ``training.rllib_module.PartnerSetModule``."""
        return {
            "max_partners": self.max_partners,
            "hidden": int(self.features_extractor_kwargs.get("hidden", 32)),
            "net_arch": list(self.net_arch),
            "log_std_init": float(self.log_std_init),
            "features_extractor": self.features_extractor,
        }

    def env_config(self) -> dict:
        """RLlib's ``env_config``: the scenario (or mix) and its overrides for every env runner."""
        if self.scenario_mix:
            return {
                "mix": self.mix(),
                "max_partners": self.max_partners,
                "normalize_reward": self.normalize_reward,
                "gamma": self.gamma,
                "seed": self.seed,
                "overrides": self.scenario_overrides(),
            }
        padded = {"max_partners": self.max_partners} if self.max_partners else {}
        return {"scenario": self.scenario, "overrides": {**self.scenario_overrides(), **padded}}


def make_env(env_config: dict):
    """The env factory registered with Ray Tune: a uavtrack ParallelEnv in RLlib's wrapper, or
    (``mix`` in the config) the batched slots as a ``training.rllib_env.SlotVectorEnv``, which
    RLlib calls with ``num_envs``, the slot count it expects. An env runner imports the driver's
    plugins (``env_config["plugins"]``) first, so their variants can be named."""
    plugins.load_plugins(env_config.get("plugins", ()), autoload=False)
    if "mix" in env_config:
        from .rllib_env import SlotVectorEnv

        env = SlotVectorEnv(
            env_config["mix"],
            max_partners=env_config["max_partners"],
            normalize_reward=env_config["normalize_reward"],
            gamma=env_config["gamma"],
            rllib_seed=env_config["seed"],
            **env_config["overrides"],
        )
        if env_config.get("num_envs", env.num_envs) != env.num_envs:
            raise ValueError(f"RLlib asked for {env_config['num_envs']} envs; the mix has {env.num_envs} UAV slots")
        return env
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    import uavtrack_env

    return ParallelPettingZooEnv(uavtrack_env.parallel_env(env_config["scenario"], **env_config["overrides"]))


def module_spec(cfg: RLlibConfig):
    """The RLModuleSpec: ``training.rllib_module.PartnerSetModule`` for ``partner_set``, else RLlib's MLP."""
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    if cfg.features_extractor:
        from .rllib_module import PartnerSetModule

        return RLModuleSpec(module_class=PartnerSetModule, model_config=cfg.model_config())
    return RLModuleSpec(
        model_config=DefaultModelConfig(
            fcnet_hiddens=list(cfg.net_arch), fcnet_activation="tanh", vf_share_layers=False
        )
    )


def build_config(cfg: RLlibConfig):
    """The PPOConfig, new API stack. PettingZoo path: every UAV on the one RLModule ``shared``
    (multi-agent). ``scenario_mix``: single-agent on the vector env of UAV slots, whose one
    module (RLlib's ``default_policy``) every slot shares."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.tune.registry import register_env

    register_env(ENV_NAME, make_env)
    config = (
        PPOConfig()
        .api_stack(enable_rl_module_and_learner=True, enable_env_runner_and_connector_v2=True)
        .environment(ENV_NAME, env_config={**cfg.env_config(), "plugins": plugins.loaded()})
        .learners(num_learners=cfg.num_learners)
    )
    if cfg.sb3_update:
        from .rllib_module import sb3_style_learner

        config = config.training(learner_class=sb3_style_learner())
    if cfg.scenario_mix:
        config = config.env_runners(
            num_env_runners=cfg.num_env_runners,
            num_envs_per_env_runner=cfg.n_slots(),
            gym_env_vectorize_mode="vector_entry_point",
            num_cpus_per_env_runner=1,
            rollout_fragment_length="auto",
        ).rl_module(rl_module_spec=module_spec(cfg))
    else:
        config = (
            config.env_runners(
                num_env_runners=cfg.num_env_runners,
                num_envs_per_env_runner=cfg.num_envs_per_env_runner,
                num_cpus_per_env_runner=1,
                rollout_fragment_length="auto",
            )
            .multi_agent(policies={MODULE_ID}, policy_mapping_fn=lambda agent_id, episode, **kw: MODULE_ID)
            .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={MODULE_ID: module_spec(cfg)}))
        )
    return (
        config.training(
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
            vf_clip_param=cfg.vf_clip_param or float("inf"),
            use_kl_loss=cfg.kl_coeff > 0,
            kl_coeff=cfg.kl_coeff,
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


def module_id(cfg: RLlibConfig) -> str:
    """The id of the trained module: ``shared`` (PettingZoo path) or RLlib's single-agent ``default_policy``."""
    return "default_policy" if cfg.scenario_mix else MODULE_ID


def _env_scales(env_runner):
    env = getattr(getattr(env_runner, "env", None), "unwrapped", None)
    return getattr(env, "reward_scale", None)


def reward_scale_state(algo) -> dict | None:
    """The reward normaliser's statistics of the first env runner that has one (None: none)."""
    states = algo.env_runner_group.foreach_env_runner(lambda r: s.state() if (s := _env_scales(r)) else None)
    return next((st for st in states if st is not None), None)


def load_reward_scale(algo, state: dict) -> None:
    """Give every env runner's normaliser ``state`` (a resumed run continues its scale)."""
    algo.env_runner_group.foreach_env_runner(lambda r: s.load(state) if (s := _env_scales(r)) else None)


def save_checkpoint(algo, cfg: RLlibConfig, path: Path, iteration: int) -> Path:
    """``algo.save_to_path`` plus the uavtrack config (with the iteration) and the reward
    normaliser's statistics (``reward_scale.json``, if any) beside it."""
    if path.exists():
        shutil.rmtree(path)
    algo.save_to_path(str(path.resolve()))
    write_json(path / CONFIG_NAME, {**asdict(cfg), "iteration": iteration, "module_id": module_id(cfg)})
    scale = reward_scale_state(algo) if cfg.normalize_reward else None
    if scale is not None:
        write_json(path / SCALE_NAME, scale)
    return path


def agent_steps(cfg: RLlibConfig, env_steps: float) -> float:
    """Agent steps (UAV decisions, SB3's timesteps) of ``env_steps`` RLlib env steps."""
    if cfg.scenario_mix:
        return env_steps  # one env per UAV slot
    from uavtrack_env import scenarios

    return env_steps * scenarios.get(cfg.scenario, **cfg.scenario_overrides()).n_uavs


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
                if (final / SCALE_NAME).exists():
                    load_reward_scale(algo, json.loads((final / SCALE_NAME).read_text()))
                print(f"resuming from {final} at iteration {start}", file=sys.stderr)
            else:
                print(f"--resume: no checkpoint in {final}; starting fresh", file=sys.stderr)
        cfg.save(out / "config.json")
        print(f"built the algorithm in {time.perf_counter() - t_build:.1f} s", file=sys.stderr)
        log = open(out / "progress.jsonl", "a")
        t0 = time.perf_counter()
        it_times = []
        mid = module_id(cfg)
        for it in range(start + 1, cfg.iterations + 1):
            t_it = time.perf_counter()
            result = algo.train()
            it_times.append(time.perf_counter() - t_it)
            env_steps = _metric(result, "num_env_steps_sampled_lifetime")
            row = {
                "iteration": it,
                "time_s": it_times[-1],
                "env_steps": env_steps,
                "agent_steps": agent_steps(cfg, env_steps),
                "episode_return_mean": _metric(result, "env_runners", "episode_return_mean"),
                "sample_s": _metric(result, "timers", "env_runner_sampling_timer"),  # RLlib's smoothed timers
                "learn_s": _metric(result, "timers", "learner_update_timer"),
                "policy_loss": _metric(result, "learners", mid, "policy_loss"),
                "vf_loss": _metric(result, "learners", mid, "vf_loss"),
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
            if cfg.eval_every and cfg.eval_episodes and it % cfg.eval_every == 0 and it < cfg.iterations:
                t_ev = time.perf_counter()
                current = save_checkpoint(algo, cfg, out / "eval_current", it)
                ev = evaluate(current, cfg, write=False)
                _log_eval(out, it, row["agent_steps"], ev)
                t0 += time.perf_counter() - t_ev  # the throughput below counts training only
        log.close()
        wall = time.perf_counter() - t0
        last = max(cfg.iterations, start)
        save_checkpoint(algo, cfg, final, last)
        if last > start:
            shutil.copytree(final, out / "checkpoints" / f"iter_{last:04d}", dirs_exist_ok=True)
        n_it = len(it_times)
        if n_it:
            rate = n_it * cfg.train_batch_size / max(wall, 1e-9)
            print(
                f"trained {n_it} iterations in {wall:.0f} s ({wall / n_it:.2f} s/iteration, "
                f"{rate:.0f} env steps/s, {agent_steps(cfg, rate):.0f} agent steps/s); checkpoint: {final}"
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
        ev = evaluate(final, cfg)
        if cfg.eval_every:
            _log_eval(out, last, agent_steps(cfg, last * cfg.train_batch_size), ev)
    return final


def _log_eval(out: Path, iteration: int, steps: float, ev: dict) -> None:
    with open(out / "evals.jsonl", "a") as f:
        f.write(json.dumps({"iteration": iteration, "agent_steps": steps, **ev}, default=float) + "\n")
    print(f"[eval @ {int(steps)} agent steps] pos RMSE {ev['pos_rmse_mean']:.2f} m", flush=True)


def evaluate(checkpoint: Path, cfg: RLlibConfig, write: bool = True) -> dict:
    """Position RMSE of the checkpoint on ``eval_scenario`` (eval seeds 100000…), with the
    metric ``training.callbacks`` logs for SB3 (``metrics.summarise``'s ``pos_rmse_mean``);
    ``write``: also into ``--out/eval.json``."""
    from baselines.evaluation import EpisodeSpec, summarise_episodes

    seeds = list(range(100_000, 100_000 + cfg.eval_episodes))
    s = summarise_episodes(EpisodeSpec(f"rllib:{checkpoint}", cfg.eval_scenario, overrides=cfg.eval_overrides()), seeds)
    pos_rmse = float(s["pos_rmse_mean"])
    row = {
        "scenario": cfg.eval_scenario,
        "episodes": len(seeds),
        "pos_rmse_mean": pos_rmse,
        "return_mean": s["return_mean"],
    }
    if write:
        write_json(Path(cfg.out) / "eval.json", row)
        print(f"eval on {cfg.eval_scenario} ({len(seeds)} episodes): pos RMSE {pos_rmse:.2f} m")
    return row


def eval_curve(run: str | Path):
    """``(agent steps, eval RMSE)`` of a run's ``evals.jsonl`` (``--eval-every``), as
    ``training.curves.eval_curve`` gives them for an SB3 run."""
    import numpy as np

    rows = [json.loads(line) for line in (Path(run) / "evals.jsonl").read_text().splitlines() if line.strip()]
    pts = {int(r["agent_steps"]): float(r["pos_rmse_mean"]) for r in rows}  # a resume repeats steps
    steps = np.array(sorted(pts))
    return steps, np.array([pts[s] for s in steps])


def main(argv=None) -> None:
    """Command-line entry point."""
    train(RLlibConfig.from_args(argv))


if __name__ == "__main__":
    main()
