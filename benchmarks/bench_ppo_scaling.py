"""PPO batch geometry: SB3 timesteps/s, and training wall time until the held-out RMSE reaches feedback's.

Every configuration is the shipped general model's (``baselines/models/ppo_general.json``:
mixed N = 2, 3, 4, padded observation, partner-set extractor, keep-out penalty, evaluation on
paper-3uav) with only its batch geometry changed: ``num_envs`` and ``n_steps`` set the rollout
(``n_steps x slots`` timesteps per update), and ``batch_size`` follows the rollout so that every
configuration takes the reference's number of minibatches per epoch (6: 10,800 / 1,800).

1. **Throughput.** One learner per configuration (the trainer's env, ``make_model`` and
   ``TrackingMetrics``, as ``bench_ppo.py``), one ``learn()`` of one rollout + its update per
   round, rounds interleaved after one warm-up; the wall time split into the raw env's
   ``step_wait``, the rest of the rollout and the update. Timesteps/s: median [min-max].
2. **Time to level.** Each configuration trained from scratch (fixed seed). After every update
   that brings the step count past the next multiple of ``--eval-every``, the held-out evaluation
   of ``training.callbacks.EvalAndCheckpoint.evaluate`` (the card's learning-curve metric: mean
   position RMSE over ``eval_episodes`` seeds of the eval scenario) runs on the weights of that
   update, until the RMSE is at or below feedback guidance's on the same seeds
   (``training.curves.levels``) or the training time passes ``--budget-s`` (a last evaluation is
   then made of the final weights). Evaluation time is measured and reported apart; **time to
   level is training time only (rollouts + updates, evaluation excluded)**. Evaluating after an
   update rather than mid-rollout (``train_ppo``'s schedule) credits each configuration with the
   experience its evaluated weights learned from, so large rollouts are not charged a partial one.

    python benchmarks/bench_ppo_scaling.py                    # full run (up to ~75 min on 2 cores)
    python benchmarks/bench_ppo_scaling.py --quick            # smoke run (< 2 min)
    python benchmarks/bench_ppo_scaling.py --configs ref e256 --seeds 0 100 --budget-s 1200
"""

from __future__ import annotations

import json
import math
import statistics
import sys
import tempfile
import time
import warnings
from dataclasses import asdict, replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402

NAME = "ppo_scaling"
REFERENCE = common.ROOT / "baselines" / "models" / "ppo_general.json"
#: name -> (num_envs, n_steps); "ref" is the shipped general model's geometry
CONFIGS = {
    "ref": (24, 150),
    "e64": (64, 150),
    "e256": (256, 150),
    "e256_n50": (256, 50),
}
BUDGET_S = 900.0  # training seconds per configuration and seed (the reference reached feedback in ~10 min)
EVAL_EVERY = 100_000
QUICK = {"n_steps": 4, "eval_episodes": 2, "eval_every": 1, "budget_s": 3.0}
LEVEL_POLICY = "feedback"


def reference_config(**changes):
    """The shipped general model's TrainConfig, made fresh (no resume, no checkpoints, no progress bar)."""
    from training.config import TrainConfig

    fields = json.loads(REFERENCE.read_text())
    fields.update(resume=False, progress=False, checkpoint_every=0, out="", **changes)
    return TrainConfig(**fields)


def variant(ref, num_envs: int, n_steps: int):
    """``ref`` with another rollout geometry and its minibatches per epoch kept."""
    minibatches = math.ceil(ref.n_steps * ref.n_slots() / ref.batch_size)
    cfg = replace(ref, num_envs=num_envs, n_steps=n_steps)
    return replace(cfg, batch_size=max(2, math.ceil(n_steps * cfg.n_slots() / minibatches)))


def level_watch():
    """``EvalAndCheckpoint`` evaluating after updates, stopping at a level or a time budget."""
    from training.callbacks import EvalAndCheckpoint

    class LevelWatch(EvalAndCheckpoint):
        """Held-out evaluations (the trainer's own ``evaluate``) timed apart from training."""

        def __init__(self, cfg, out: Path, level: float, budget_s: float):
            super().__init__(cfg, out, None)
            self.level, self.budget_s = level, budget_s
            self.evals: list[dict] = []
            self.eval_s = 0.0
            self.reached: dict | None = None
            self.stop = False
            self._t0 = 0.0

        def _on_training_start(self) -> None:
            self._t0 = time.perf_counter()

        def train_s(self) -> float:
            """Seconds of learn() so far, evaluations excluded."""
            return time.perf_counter() - self._t0 - self.eval_s

        def _on_step(self) -> bool:
            return not self.stop  # False ends learn() at the first step of the rollout

        def _on_rollout_start(self) -> None:
            # called after each update: the step count is what these weights learned from
            n, train_s = self.model.num_timesteps, self.train_s()
            over = train_s >= self.budget_s
            if n > 0 and (n >= self._next_eval or over):
                t = time.perf_counter()
                rmse = float(self.evaluate()["pos_rmse_mean"])
                dt = time.perf_counter() - t
                self.eval_s += dt
                while self._next_eval <= n:
                    self._next_eval += self.cfg.eval_every
                self.evals.append({"timesteps": n, "train_s": train_s, "eval_s": dt, "pos_rmse_mean": rmse})
                if rmse <= self.level and self.reached is None:
                    self.reached = self.evals[-1]
                    self.stop = True
            self.stop = self.stop or over

    return LevelWatch


def time_to_level(cfg, level: float, budget_s: float) -> dict:
    """Train ``cfg`` from scratch until its eval RMSE <= ``level`` or ``budget_s`` of training."""
    from stable_baselines3.common.callbacks import CallbackList

    from training.callbacks import TrackingMetrics
    from training.train_ppo import make_env, make_model

    load0 = common.loadavg()
    with tempfile.TemporaryDirectory(prefix="bench_ppo_scaling_") as tmp:
        base, env = make_env(cfg)
        model = make_model(cfg, env, None)
        watch = level_watch()(cfg, Path(tmp), level, budget_s)
        t0 = time.perf_counter()
        model.learn(
            total_timesteps=10**12,  # the watch ends it
            callback=CallbackList([TrackingMetrics(base), watch]),
            progress_bar=False,
        )
        wall = time.perf_counter() - t0
    best = min(watch.evals, key=lambda e: e["pos_rmse_mean"]) if watch.evals else None
    return {
        "seed": cfg.seed,
        "reached": watch.reached is not None,
        "time_to_level_s": watch.reached["train_s"] if watch.reached else None,
        "timesteps_to_level": watch.reached["timesteps"] if watch.reached else None,
        "best": best,
        "train_s": wall - watch.eval_s,
        "eval_s": watch.eval_s,
        "evaluations": len(watch.evals),
        "timesteps": model.num_timesteps,
        "budget_s": budget_s,
        "curve": watch.evals,
        "loadavg": [load0, common.loadavg()],
    }


def _mega(n: float) -> str:
    return f"{n / 1e6:.2f} M" if n >= 1e5 else f"{n:,.0f}"


def level_cell(run: dict) -> str:
    """'412 s (3.20 M)' or 'not reached in 900 s'."""
    if run["reached"]:
        return f"{run['time_to_level_s']:.0f} s ({_mega(run['timesteps_to_level'])})"
    return f"not reached in {run['train_s']:.0f} s"


def best_cell(run: dict) -> str:
    """Best eval RMSE seen, and when (training seconds, timesteps)."""
    b = run["best"]
    if b is None:
        return "-"
    return f"{b['pos_rmse_mean']:.2f} m @ {b['train_s']:.0f} s, {_mega(b['timesteps'])}"


def table_rows(out: dict) -> list[list[str]]:
    """One row per configuration: geometry, throughput, time to level (each seed), best RMSE."""
    rows = []
    for name, c in out["configs"].items():
        tp, runs = c.get("throughput"), c.get("runs", [])
        rows.append(
            [
                name,
                str(c["slots"]),
                f"{c['rollout_timesteps']:,}",
                f"{c['config']['batch_size']:,}",
                f"{common.fmt(tp['timesteps_per_s']['median'])} [{common.fmt(tp['timesteps_per_s']['min'])}-"
                f"{common.fmt(tp['timesteps_per_s']['max'])}]"
                if tp
                else "-",
                f"{100 * tp['split']['env_share']:.1f} %" if tp else "-",
                "; ".join(level_cell(r) for r in runs) or "-",
                "; ".join(best_cell(r) for r in runs) or "-",
                "; ".join(f"{r['train_s']:.0f} / {r['eval_s']:.0f}" for r in runs) or "-",
            ]
        )
    return rows


HEADERS = [
    "config",
    "slots",
    "rollout timesteps",
    "batch",
    "timesteps/s",
    "env share",
    "time to level (train s, timesteps)",
    "best eval RMSE",
    "train / eval s",
]


def parse(argv):
    """Command-line options (the common ones plus the budget, the configs, the seeds)."""
    p = common.parser(__doc__.splitlines()[0])
    p.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS), help="which configurations")
    p.add_argument(
        "--budget-s", type=float, default=None, help=f"training seconds per config and seed ({BUDGET_S:.0f})"
    )
    p.add_argument("--seeds", type=int, nargs="+", default=[0], help="training seeds of the time-to-level runs")
    p.add_argument("--eval-every", type=int, default=None, help=f"timesteps between evaluations ({EVAL_EVERY:,})")
    p.add_argument("--level-m", type=float, default=None, help="target eval RMSE in m (default: feedback's)")
    p.add_argument("--torch-threads", type=int, default=1)
    p.add_argument("--env-threads", type=int, default=1)
    p.add_argument("--skip-throughput", action="store_true")
    p.add_argument("--skip-level", action="store_true", help="skip the time-to-level runs")
    a = p.parse_args(argv)
    for name in ("budget_s", "eval_every", "level_m"):
        v = getattr(a, name)
        if v is not None and not (v > 0 and math.isfinite(v)):
            p.error(f"--{name.replace('_', '-')} must be > 0, got {v!r}")
    if a.torch_threads < 1 or a.env_threads < 1:
        p.error(f"--torch-threads/--env-threads must be >= 1, got {a.torch_threads}/{a.env_threads}")
    if any(s < 0 for s in a.seeds):
        p.error(f"--seeds must be >= 0, got {a.seeds}")
    return a


def main(argv=None) -> dict:
    """Measure, print the table, write the JSON."""
    args = parse(argv)
    rounds = common.repeats(args, default=5) if not args.quick else (args.repeats or 1)
    budget = args.budget_s or (QUICK["budget_s"] if args.quick else BUDGET_S)
    warnings.filterwarnings("ignore")
    import bench_ppo
    import torch

    from training.curves import levels

    torch.set_num_threads(args.torch_threads)
    base_changes = {"env_threads": args.env_threads, "torch_threads": args.torch_threads}
    if args.quick:
        base_changes["eval_episodes"] = QUICK["eval_episodes"]
    ref = reference_config(
        **base_changes, eval_every=args.eval_every or (QUICK["eval_every"] if args.quick else EVAL_EVERY)
    )
    cfgs = {n: variant(ref, CONFIGS[n][0], QUICK["n_steps"] if args.quick else CONFIGS[n][1]) for n in args.configs}
    info = common.machine_info()
    t_all = time.perf_counter()
    feedback = levels(asdict(ref), policies=(LEVEL_POLICY,))[LEVEL_POLICY]
    level = args.level_m or feedback
    out = {
        "name": NAME,
        "machine": info,
        "reference": str(REFERENCE.relative_to(common.ROOT)),
        "rounds": rounds,
        "level": {
            "policy": LEVEL_POLICY,
            "feedback_pos_rmse_mean": feedback,
            "target_m": level,
            "eval_scenario": ref.eval_scenario,
            "eval_seeds": [ref.eval_seed, ref.eval_seed + ref.eval_episodes - 1],
            "overrides": ref.overrides,
        },
        "budget_s": budget,
        "eval_every": ref.eval_every,
        "seeds": args.seeds,
        "configs": {
            n: {"config": asdict(c), "slots": c.n_slots(), "rollout_timesteps": c.n_steps * c.n_slots()}
            for n, c in cfgs.items()
        },
    }
    if not args.skip_throughput:
        learners = {n: bench_ppo.make_ours(c) for n, c in cfgs.items()}
        res = common.interleaved({n: lr.round for n, lr in learners.items()}, rounds, warmup=1)
        for n, lr in learners.items():
            assert lr.slots == out["configs"][n]["slots"], (n, lr.slots)
            out["configs"][n]["throughput"] = {
                "timesteps_per_s": res[n],
                "split": lr.split(),
                "rounds_raw": list(lr.rounds),
            }
        del learners
    if not args.skip_level:
        for n, c in cfgs.items():
            out["configs"][n]["runs"] = []
            for s in args.seeds:
                r = time_to_level(replace(c, seed=s), level, budget)
                out["configs"][n]["runs"].append(r)
                print(f"{n} seed {s}: {level_cell(r)}; best {best_cell(r)}; eval {r['eval_s']:.0f} s", flush=True)
    out["wall_s"] = time.perf_counter() - t_all
    reached = {
        n: statistics.median(r["time_to_level_s"] for r in c["runs"])
        for n, c in out["configs"].items()
        if c.get("runs") and all(r["reached"] for r in c["runs"])
    }
    out["fastest_to_level"] = min(reached, key=reached.get) if reached else None
    print(
        f"PPO batch geometry ({rounds} throughput round(s) after 1 warm-up; torch threads "
        f"{torch.get_num_threads()}, env threads {args.env_threads}); level: {LEVEL_POLICY} {feedback:.2f} m"
        + (f" (target {level:.2f} m)" if args.level_m else "")
        + f" on {ref.eval_scenario}, {ref.eval_episodes} seeds; budget {budget:.0f} training s"
    )
    print(common.table(HEADERS, table_rows(out)))
    print(f"fastest to level (median training s over seeds): {out['fastest_to_level'] or 'none reached'}")
    print(f"wrote {write(out, args)} ({out['wall_s']:.0f} s)")
    return out


def write(out: dict, args) -> Path:
    """The JSON, atomically (``common.write_json``'s location and end-of-run load)."""
    from baselines.atomic import write_json

    out.setdefault("machine", {})["loadavg_end"] = common.loadavg()
    out["quick"] = bool(args.quick)
    path = Path(args.out) if args.out else common.results_dir(args) / f"{NAME}.json"
    return write_json(path, out)


if __name__ == "__main__":
    main()
