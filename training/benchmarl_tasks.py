"""Our benchmark tasks (``baselines.tasks``) as a BenchMARL task family, over the batched TorchRL
env (``uavtrack_env.torchrl_env``). Needs BenchMARL (``pip install -e '.[benchmarl]'``, its own
venv: BenchMARL 1.5.2 pins torchrl<0.12, see ``make test-marl``).

    from training.benchmarl_tasks import UavTrackTask
    task = UavTrackTask.APPROACH_3.get_from_yaml()     # training/configs/benchmarl/task/approach_3.yaml

Every task's scenario is the leaderboard's (its overrides and both rules, ``Task.scenario_overrides``),
so a policy trained here is scored under the rules it learnt. The UAVs are one group ``"uav"``;
the task hands BenchMARL the global state (``"state"``, ``observations.global_state``), which
MAPPO's and MASAC's critics then read instead of the agents' observations. Continuous actions
only. Training envs are seeded ``seed + b`` (BenchMARL's experiment seed, from
``baselines.tasks.TRAIN_SEEDS``); BenchMARL's own evaluation env is seeded the same way, so both
count as seen in training (``used_seeds``).
"""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import yaml
from benchmarl.environments.common import Task, TaskClass
from torchrl.data import Composite
from torchrl.envs import EnvBase

from baselines import tasks as _tasks
from uavtrack_env.torchrl_face import GROUP, UavTrackTorchRLEnv

#: where the task and experiment configs live (BenchMARL's layout: ``task/<name>.yaml``)
CONFIG_DIR = Path(__file__).resolve().parent / "configs" / "benchmarl"
#: the keys a task config may hold
TASK_KEYS = ("task", "overrides")


def task_config(name: str, overrides: dict | None = None) -> dict:
    """The config of task ``name`` (a ``baselines.tasks`` name) with scenario ``overrides``; checked."""
    _tasks.get(name)  # ValueError naming the choices
    if overrides is not None and not isinstance(overrides, dict):
        raise ValueError(f"task overrides must be a mapping of scenario fields, got {overrides!r}")
    return {"task": name, "overrides": dict(overrides or {})}


def _check_config(config: dict) -> dict:
    if not isinstance(config, dict) or "task" not in config:
        raise ValueError(f"a uavtrack task config needs a 'task' entry (a baselines.tasks name), got {config!r}")
    unknown = sorted(set(config) - set(TASK_KEYS))
    if unknown:
        raise ValueError(f"unknown uavtrack task config key(s) {unknown}; they are {', '.join(TASK_KEYS)}")
    return task_config(config["task"], config.get("overrides"))


class UavTrackClass(TaskClass):
    """How BenchMARL builds one of our tasks: ``config = {"task": name, "overrides": {...}}``."""

    def __init__(self, name: str, config: dict[str, Any]):
        super().__init__(name, _check_config(config))

    def scenario_overrides(self) -> dict:
        """The overrides of the task's scenario: the leaderboard's, then the config's own."""
        return _tasks.get(self.config["task"]).scenario_overrides(self.config["overrides"])

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None, device):
        """A factory of ``UavTrackTorchRLEnv(num_envs, ...)``, env ``b`` seeded ``seed + b``."""
        if not continuous_actions:
            raise ValueError("uavtrack tasks have continuous actions only; pick an algorithm that supports them")
        scenario, overrides = _tasks.get(self.config["task"]).scenario, copy.deepcopy(self.scenario_overrides())
        # the per-env numbers as flat infos: BenchMARL logs the mean of every "info" entry
        return lambda: UavTrackTorchRLEnv(num_envs, scenario, seed=seed, device=device, infos="scalars", **overrides)

    def supports_continuous_actions(self) -> bool:
        """True: ``[turn, speed]`` in [-1, 1]."""
        return True

    def supports_discrete_actions(self) -> bool:
        """False."""
        return False

    def max_steps(self, env: EnvBase) -> int:
        """Decisions per episode (the horizon's steps over ``action_repeat``, the last one short)."""
        sc = env.scenario
        return math.ceil(sc.n_steps / sc.action_repeat)

    def has_render(self, env: EnvBase) -> bool:
        """False: the TorchRL face draws nothing (``baselines.replay`` animates episodes)."""
        return False

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        """Every UAV in the one group ``"uav"``."""
        return {GROUP: list(env.possible_agents)}

    def observation_spec(self, env: EnvBase) -> Composite:
        """The agents' observations, unbatched."""
        spec = env.full_observation_spec_unbatched
        return Composite({GROUP: spec[GROUP].clone()})

    def info_spec(self, env: EnvBase) -> Composite | None:
        """None: the infos are per env, not per agent (BenchMARL logs them as ``collection/info/*``)."""
        return None

    def state_spec(self, env: EnvBase) -> Composite:
        """The global state: what a centralised critic reads."""
        return Composite({"state": env.full_observation_spec_unbatched["state"].clone()})

    def action_spec(self, env: EnvBase) -> Composite:
        """The group's actions, unbatched."""
        return env.full_action_spec_unbatched.clone()

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        """None: every action is always allowed."""
        return None

    @staticmethod
    def env_name() -> str:
        """``uavtrack``."""
        return "uavtrack"


def _member(name: str) -> str:
    return name.upper().replace("-", "_")


class UavTrackTask(Task):
    """Our benchmark tasks, one member per ``baselines.tasks`` name (``approach-3`` -> ``APPROACH_3``)."""

    APPROACH_2 = None
    APPROACH_3 = None
    APPROACH_4 = None
    APPROACH_6 = None
    MANEUVER_2 = None
    MANEUVER_3 = None
    MANEUVER_4 = None
    RANDOM_2 = None
    RANDOM_3 = None
    RANDOM_4 = None
    COMMS_2 = None
    COMMS_3 = None
    COMMS_4 = None
    PASSIVE_2 = None
    PASSIVE_3 = None
    PASSIVE_4 = None

    @staticmethod
    def associated_class():
        """:class:`UavTrackClass`."""
        return UavTrackClass

    @classmethod
    def from_name(cls, name: str) -> UavTrackTask:
        """The member of task ``name`` (``"approach-3"``); ``ValueError`` naming the tasks otherwise."""
        _tasks.get(name)
        if _member(name) not in cls.__members__:
            raise ValueError(f"task {name!r} has no BenchMARL member; they are {', '.join(cls.task_names())}")
        return cls[_member(name)]

    @classmethod
    def task_names(cls) -> list[str]:
        """The ``baselines.tasks`` names of the members."""
        return [m.lower().replace("_", "-") for m in cls.__members__]

    def get_task(self, config: dict | None = None) -> UavTrackClass:
        """The task with ``config`` (default: its YAML in ``CONFIG_DIR/task``)."""
        if config is None:
            return self.get_from_yaml()
        return UavTrackClass(name=self.name, config=config)

    def get_from_yaml(self, path: str | Path | None = None) -> UavTrackClass:
        """The task with the config in ``path`` (default ``CONFIG_DIR/task/<name>.yaml``)."""
        path = Path(path) if path is not None else CONFIG_DIR / "task" / f"{self.name.lower()}.yaml"
        with open(path) as f:
            config = yaml.safe_load(f) or {}
        return self.get_task(config=config)


__all__ = ["UavTrackTask", "UavTrackClass", "task_config", "CONFIG_DIR"]
