"""Train any BenchMARL algorithm on any of our tasks, in one command (needs the ``[benchmarl]`` extra,
its own venv: see ``make test-marl``).

    python -m training.benchmarl_train --algorithm mappo --task approach-3 --seed 0 --out runs/benchmarl
    python -m training.benchmarl_train --algorithm masac --task maneuver-3 --set max_n_frames=240_000
    python -m training.benchmarl_train --algorithm ippo --task approach-3 --task-set horizon=200   # a short episode

The task is ``training.benchmarl_tasks.UavTrackTask`` (the leaderboard's scenario and rules), the
experiment settings are BenchMARL's ``base_experiment.yaml`` with ours on top
(``training/configs/benchmarl/experiment.yaml``: the budget, CSV logs, a checkpoint at the end),
then ``--set``; the algorithm and the MLP actor and critic are BenchMARL's own YAML defaults.
MAPPO's and MASAC's critics read the global state the task provides.

Outputs: BenchMARL's experiment folder under ``--out`` (``checkpoints/checkpoint_<frames>.pt``,
``config.pkl``, the CSV logs) and, beside them, ``policy.pt`` (the trained collection policy,
what ``training.benchmarl_policy.BenchMARLPolicy`` flies on the leaderboard) and
``uavtrack_card.json``: algorithm, task, seed, the settings, the budget spent (frames, agent
steps, wall time) and the seeds the run used.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import asdict, fields
from pathlib import Path

from baselines import tasks as _tasks
from baselines.atomic import save_with, write_json
from uavtrack_env import scenarios as _scenarios

from .benchmarl_policy import CARD, POLICY, card_fields

try:
    import yaml

    from .benchmarl_tasks import CONFIG_DIR, UavTrackTask
except ModuleNotFoundError as e:  # the [benchmarl] extra is not in this interpreter
    if __name__ == "__main__":  # a command line says so in one line; an import raises as usual
        raise SystemExit(
            f"python -m training.benchmarl_train needs the [benchmarl] extra (no module {e.name!r} here): "
            "`make test-marl` builds .venv/benchmarl with it"
        ) from None
    raise


def parse_sets(pairs: list[str] | None, what: str) -> dict:
    """``["key=value", ...]`` as a dict, each value read as YAML (``3``, ``1e-4``, ``[csv]``, ``true``)."""
    out = {}
    for pair in pairs or []:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise ValueError(f"{what} takes key=value, got {pair!r}")
        parsed = yaml.safe_load(value)
        if isinstance(parsed, str):
            # YAML 1.1 reads 1e-4 (no dot) as a string
            try:
                parsed = float(parsed)
            except ValueError:
                pass
        out[key.strip()] = parsed
    return out


def experiment_config(sets: dict | None = None, save_folder: str | Path | None = None):
    """BenchMARL's base experiment config, then ``configs/benchmarl/experiment.yaml``, then ``sets``."""
    from benchmarl.experiment import ExperimentConfig

    cfg = ExperimentConfig.get_from_yaml()
    with open(CONFIG_DIR / "experiment.yaml") as f:
        ours = yaml.safe_load(f) or {}
    names = {f.name for f in fields(cfg)}
    for source, values in (("configs/benchmarl/experiment.yaml", ours), ("--set", sets or {})):
        unknown = sorted(set(values) - names)
        if unknown:
            raise ValueError(f"{source}: unknown BenchMARL experiment field(s) {unknown}")
        for k, v in values.items():
            setattr(cfg, k, v)
    if save_folder is not None:
        cfg.save_folder = str(Path(save_folder).resolve())
    return cfg


def used_seeds(seed: int, cfg, on_policy: bool) -> list[list[int]]:
    """``[[first, last]]``: the envs' seeds (training envs and BenchMARL's evaluation env both
    start from ``seed + b``; later episodes continue those streams)."""
    n_envs = cfg.n_envs_per_worker(on_policy)
    width = max(n_envs, cfg.evaluation_episodes if cfg.evaluation else 0)
    return [[seed, seed + width - 1]]


def build(algorithm: str, task: str, seed: int = 0, sets=None, task_sets=None, out="runs/benchmarl"):
    """The BenchMARL ``Experiment`` (not yet run) and the card's fields; all input checked first."""
    from benchmarl.algorithms import algorithm_config_registry
    from benchmarl.experiment import Experiment
    from benchmarl.models import MlpConfig

    if algorithm not in algorithm_config_registry:
        raise ValueError(
            f"unknown algorithm {algorithm!r}; BenchMARL's are {', '.join(sorted(algorithm_config_registry))}"
        )
    member = UavTrackTask.from_name(task)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed not in _tasks.TRAIN_SEEDS:
        raise ValueError(f"seed must be an integer in the training range {_tasks.TRAIN_SEEDS}, got {seed!r}")
    algo_cfg = algorithm_config_registry[algorithm].get_from_yaml()
    if not algo_cfg.supports_continuous_actions():
        raise ValueError(f"{algorithm} has discrete actions only; uavtrack tasks are continuous")
    cfg = experiment_config(sets, save_folder=out)
    seeds = used_seeds(seed, cfg, algo_cfg.on_policy())
    if seeds[0][1] not in _tasks.TRAIN_SEEDS:
        raise ValueError(f"seeds {seeds[0][0]}…{seeds[0][1]} leave the training range {_tasks.TRAIN_SEEDS}")
    base = member.get_from_yaml()
    task_cls = member.get_task(config={**base.config, "overrides": {**base.config["overrides"], **(task_sets or {})}})
    # an unknown scenario field raises here, naming the closest valid one
    _scenarios.get(_tasks.get(task).scenario, **task_cls.scenario_overrides())
    Path(cfg.save_folder).mkdir(parents=True, exist_ok=True)
    experiment = Experiment(
        task=task_cls,
        algorithm_config=algo_cfg,
        model_config=MlpConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=seed,
        config=cfg,
    )
    card = {
        "algorithm": algorithm,
        "task": task,
        "task_config": task_cls.config,
        "seed": seed,
        "used_seeds": seeds,
        "experiment_config": asdict(cfg),
        "n_uavs": len(task_cls.group_map(experiment.test_env)[next(iter(experiment.group_map))]),
        **card_fields(experiment),
    }
    return experiment, card


def train(algorithm: str, task: str, seed: int = 0, sets=None, task_sets=None, out="runs/benchmarl") -> Path:
    """Run one experiment to its budget; returns the card's path (the checkpoint is named in it)."""
    experiment, card = build(algorithm, task, seed, sets, task_sets, out)
    start = time.perf_counter()
    experiment.run()
    wall = time.perf_counter() - start
    folder = Path(experiment.folder_name)
    import torch

    # the collection policy as one module, for training.benchmarl_policy (no experiment rebuilt)
    save_with(folder / POLICY, lambda tmp: torch.save(experiment.policy, tmp))
    ckpts = sorted((folder / "checkpoints").glob("checkpoint_*.pt"), key=lambda p: int(p.stem.split("_")[-1]))
    card.update(
        frames=int(experiment.total_frames),
        agent_steps=int(experiment.total_frames) * card["n_uavs"],
        wall_s=round(wall, 3),
        checkpoint=str(ckpts[-1]) if ckpts else None,
        policy=str(folder / POLICY),
        folder=str(folder),
    )
    return write_json(folder / CARD, card)


def main(argv: list[str] | None = None) -> None:
    """The command line (see the module docstring)."""
    p = argparse.ArgumentParser(prog="python -m training.benchmarl_train", description=__doc__.split("\n\n")[0])
    p.add_argument("--algorithm", default="mappo", help="a BenchMARL algorithm: mappo, ippo, masac, maddpg, ...")
    p.add_argument("--task", default="approach-3", help=f"one of {', '.join(UavTrackTask.task_names())}")
    p.add_argument("--seed", type=int, default=0, help="experiment seed; env b is seeded seed + b (training range)")
    p.add_argument("--out", default="runs/benchmarl", help="where BenchMARL's experiment folder goes")
    p.add_argument("--set", dest="sets", action="append", metavar="KEY=VALUE", help="a BenchMARL experiment field")
    p.add_argument("--task-set", dest="task_sets", action="append", metavar="KEY=VALUE", help="a scenario field")
    a = p.parse_args(argv)
    try:
        sets, task_sets = parse_sets(a.sets, "--set"), parse_sets(a.task_sets, "--task-set")
        card = train(a.algorithm, a.task, a.seed, sets, task_sets, a.out)
    except ValueError as e:
        p.error(str(e))
    print(f"card: {card}")


if __name__ == "__main__":
    main()
