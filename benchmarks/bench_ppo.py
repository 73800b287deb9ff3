"""Figure 3: SB3 PPO training throughput on vector_env vs on MPE2 simple_spread through SuperSuit.

Ours: the reference model's set-up (``training.config.TrainConfig`` defaults: scenario
random-2uav, 16 envs x 2 UAV slots, action_repeat 10, n_steps 150, batch 1200, 10 epochs,
net [64, 64], log_std_init -0.5, VecMonitor + reward-only VecNormalize, the TrackingMetrics
callback; no evaluation, no checkpoints, no TensorBoard). Peer: MPE2 simple_spread_v3
(3 agents, continuous actions, 25-cycle episodes) as ``pettingzoo_env_to_vec_env_v1`` +
``concat_vec_envs_v1(16, num_cpus=0)``, i.e. 48 slots, with the same PPO hyperparameters.

One round = one ``learn()`` of one rollout (n_steps x slots timesteps) and its 10 epochs
of updates; the rounds alternate between the learners after one warm-up round each. A third
learner, ours with the env's step on 2 threads (``env_threads=2``), shows what threads buy.
A timing VecEnvWrapper directly around each raw VecEnv splits the wall time into
``step_wait`` (the env) and the rest (policy inference, buffer, PPO updates, wrappers).
``torch.set_num_threads(1)`` as in training.

    python benchmarks/bench_ppo.py [--quick]
"""

from __future__ import annotations

import sys
import time
import warnings
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402

NAME = "ppo"
GOAL_RATIO = 1.5  # x SB3 PPO on MPE2 simple_spread in the same run
GOAL_ENV_SHARE = 0.10  # env.step_wait < 10 % of the training wall time


def _timing_wrapper():
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class TimedVecEnv(VecEnvWrapper):
        """Accumulates the wall time of the wrapped VecEnv's step_wait and reset."""

        def __init__(self, venv):
            super().__init__(venv)
            self.step_s = 0.0
            self.reset_s = 0.0
            self.steps = 0

        def reset(self):
            t0 = time.perf_counter()
            obs = self.venv.reset()
            self.reset_s += time.perf_counter() - t0
            return obs

        def step_async(self, actions):
            self.venv.step_async(actions)

        def step_wait(self):
            t0 = time.perf_counter()
            out = self.venv.step_wait()
            self.step_s += time.perf_counter() - t0
            self.steps += 1
            return out

    return TimedVecEnv


def _phase_callback():
    from stable_baselines3.common.callbacks import BaseCallback

    class Phases(BaseCallback):
        """Wall time of the rollout phase (the rest of a learn() call is the PPO update)."""

        def __init__(self):
            super().__init__()
            self.rollout_s = 0.0
            self._t = None

        def _on_rollout_start(self):
            self._t = time.perf_counter()

        def _on_rollout_end(self):
            self.rollout_s += time.perf_counter() - self._t

        def _on_step(self):
            return True

    return Phases


class Learner:
    """A PPO learner advanced one rollout + update per call, with its time split."""

    def __init__(self, label, raw_venv, cfg, extra_callbacks=(), seed=True):
        from stable_baselines3.common.callbacks import CallbackList
        from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

        from training.train_ppo import make_model

        self.label = label
        self.timed = _timing_wrapper()(raw_venv)
        env = VecMonitor(self.timed)
        if cfg.normalize_reward:
            env = VecNormalize(env, norm_obs=False, norm_reward=True, gamma=cfg.gamma)
        self.model = make_model(cfg, env, None, seed=seed)  # the trainer's own learner
        self.phases = _phase_callback()()
        self.callback = CallbackList([self.phases, *extra_callbacks])
        self.slots = raw_venv.num_envs
        self.rollout_size = cfg.n_steps * self.slots
        self.rounds: list[dict] = []
        self._first = True

    def round(self):
        """One learn() of one rollout; returns (timesteps, seconds)."""
        env0, roll0, n0 = self.timed.step_s + self.timed.reset_s, self.phases.rollout_s, self.model.num_timesteps
        t0 = time.perf_counter()
        self.model.learn(
            total_timesteps=self.rollout_size,
            callback=self.callback,
            reset_num_timesteps=self._first,
            progress_bar=False,
        )
        wall = time.perf_counter() - t0
        self._first = False
        ts = self.model.num_timesteps - n0
        env_s = self.timed.step_s + self.timed.reset_s - env0
        roll_s = self.phases.rollout_s - roll0
        self.rounds.append(
            {
                "timesteps": ts,
                "wall_s": wall,
                "env_s": env_s,
                "rollout_s": roll_s,
                "rollout_other_s": roll_s - env_s,
                "update_s": wall - roll_s,
            }
        )
        return ts, wall

    def split(self, skip: int = 1) -> dict:
        """Medians over the timed rounds (the first ``skip`` are warm-up)."""
        import statistics

        rs = self.rounds[skip:]
        med = {k: statistics.median(r[k] for r in rs) for k in ("wall_s", "env_s", "rollout_other_s", "update_s")}
        shares = [r["env_s"] / r["wall_s"] for r in rs]
        med["env_share"] = statistics.median(shares)
        med["env_share_samples"] = shares
        return med


def make_ours(cfg):
    from training.callbacks import TrackingMetrics
    from training.train_ppo import make_env

    base, _ = make_env(cfg)  # the trainer's own env (its wrappers are rebuilt around the timer)
    return Learner("uavtrack", base, cfg, extra_callbacks=[TrackingMetrics(base)])


def make_mpe2(cfg):
    import supersuit as ss

    simple_spread_v3 = common.simple_spread()  # v3 or v4, whichever mpe2 provides

    e = simple_spread_v3.parallel_env(N=3, continuous_actions=True, max_cycles=25)
    e = ss.pettingzoo_env_to_vec_env_v1(e)
    v = ss.concat_vec_envs_v1(e, cfg.num_envs, num_cpus=0, base_class="stable_baselines3")
    import torch

    torch.manual_seed(cfg.seed)  # SuperSuit's SB3 VecEnv has no seed(): SB3 must not seed it
    return Learner("mpe2", v, cfg, seed=False)


def main(argv=None) -> dict:
    p = common.parser(__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, default=1, help="torch.set_num_threads (default 1, as training)")
    args = p.parse_args(argv)
    rounds = common.repeats(args, default=7)  # rounds are short; more of them steady the medians
    warnings.filterwarnings("ignore")
    import torch

    from training.config import TrainConfig

    torch.set_num_threads(args.threads)
    cfg = TrainConfig(progress=False)
    info = common.machine_info()
    ours = make_ours(cfg)
    # the same learner with the env's step on 2 threads (vector_env(threads=2)): what they buy
    ours2 = make_ours(replace(cfg, env_threads=2))
    cases = {"uavtrack": ours.round, "uavtrack_threads2": ours2.round}
    notes = {}
    try:
        peer = make_mpe2(cfg)
        cases["mpe2"] = peer.round
    except ImportError as e:
        if common.peers_required():
            raise
        peer = None
        notes["mpe2"] = f"mpe2/supersuit not installed ({e}); `make bench` installs them via the [bench] extra"
    res = common.interleaved(cases, rounds, warmup=1)
    hp = {
        k: getattr(cfg, k)
        for k in (
            "num_envs",
            "n_steps",
            "batch_size",
            "n_epochs",
            "learning_rate",
            "gamma",
            "gae_lambda",
            "clip_range",
            "ent_coef",
            "vf_coef",
            "max_grad_norm",
            "net_arch",
            "log_std_init",
            "normalize_reward",
        )
    }
    osplit, osplit2 = ours.split(), ours2.split()
    env_desc = f"vector_env({cfg.num_envs}, {cfg.scenario!r}, action_repeat={cfg.action_repeat}, threads={{}})"
    out = {
        "name": NAME,
        "machine": info,
        "rounds": rounds,
        "hyperparameters": hp,
        "notes": notes,
        "ours": {
            "env": env_desc.format(cfg.env_threads),
            "env_threads": cfg.env_threads,
            "action_repeat": cfg.action_repeat,
            "n_uavs": ours.slots // cfg.num_envs,
            "slots": ours.slots,
            "rollout_timesteps": ours.rollout_size,
            "timesteps_per_s": res["uavtrack"],
            "split": osplit,
            "rounds_raw": list(ours.rounds),
        },
        "ours_threads2": {
            "env": env_desc.format(2),
            "env_threads": 2,
            "timesteps_per_s": res["uavtrack_threads2"],
            "split": osplit2,
            "rounds_raw": list(ours2.rounds),
        },
        "targets": {
            "env_share": common.target(osplit["env_share"], GOAL_ENV_SHARE, higher_is_better=False, unit="of wall time")
        },
    }
    rows = [
        [
            f"uavtrack (random-2uav, 16x2 slots, env threads {k})",
            common.fmt(res[key]["median"]),
            f"{100 * sp['env_share']:.1f} %",
            f"{sp['env_s']:.3f}",
            f"{sp['rollout_other_s']:.3f}",
            f"{sp['update_s']:.3f}",
        ]
        for k, key, sp in ((cfg.env_threads, "uavtrack", osplit), (2, "uavtrack_threads2", osplit2))
    ]
    if peer is not None:
        psplit = peer.split()
        rt = common.ratio(res["uavtrack"], res["mpe2"])
        out["peer"] = {
            "env": "mpe2 simple_spread_v3 (N=3, continuous) via SuperSuit concat_vec_envs_v1(16)",
            "slots": peer.slots,
            "rollout_timesteps": peer.rollout_size,
            "timesteps_per_s": res["mpe2"],
            "split": psplit,
            "rounds_raw": list(peer.rounds),
        }
        out["ratio"] = rt
        out["targets"]["ratio"] = common.target(rt["median"], GOAL_RATIO, unit="x MPE2 PPO")
        rows.append(
            [
                "mpe2 simple_spread (16x3 slots)",
                common.fmt(res["mpe2"]["median"]),
                f"{100 * psplit['env_share']:.1f} %",
                f"{psplit['env_s']:.3f}",
                f"{psplit['rollout_other_s']:.3f}",
                f"{psplit['update_s']:.3f}",
            ]
        )
    print(
        f"Figure 3: SB3 PPO training throughput ({rounds} rounds of 1 rollout + {cfg.n_epochs} epochs, "
        f"after 1 warm-up; torch threads {torch.get_num_threads()})"
    )
    print(common.table(["learner", "timesteps/s", "env share", "env s", "rollout other s", "update s"], rows))
    if "ratio" in out:
        print(f"ratio uavtrack / mpe2: {out['ratio']['median']:.2f}x (target >= {GOAL_RATIO}x)")
    print(
        f"env share {100 * osplit['env_share']:.1f} % (target < {100 * GOAL_ENV_SHARE:.0f} %): "
        f"{'met' if out['targets']['env_share']['met'] else 'MISSED'}"
    )
    missed = not all(t["met"] for t in out["targets"].values())
    if missed and not args.no_profile:
        out["profile"] = common.profile(
            ours.round, text_path=common.results_dir(args) / f"{NAME}_profile.txt", interval=0.001
        )
        common.print_profile(out["profile"], "one uavtrack PPO round (rollout + update)")
    path = common.write_json(NAME, out, args)
    print(f"wrote {path}")
    return out


if __name__ == "__main__":
    main()
