"""The typed training configuration, parsed from the command line and saved beside the model."""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

from uavtrack_env import scenarios


class CommandLineConfig:
    """Mixin for the config dataclasses: JSON saving and ``--field value`` parsing."""

    PROG = ""
    DESCRIPTION = ""

    def save(self, path: Path) -> None:
        """Write the config as JSON."""
        Path(path).write_text(json.dumps(asdict(self), indent=1))

    @classmethod
    def from_args(cls, argv=None):
        """Parse ``--field value`` options (``--set key=value`` for scenario overrides)."""
        return config_from_args(cls, argv, cls.PROG, cls.DESCRIPTION)


@dataclass
class TrainConfig(CommandLineConfig):
    """Everything a PPO run depends on. ``--help`` lists the fields as options."""

    PROG = "uavtrack-train"
    DESCRIPTION = "Train a shared-parameter PPO policy on uavtrack_env.vector_env with Stable-Baselines3."

    scenario: str = "random-2uav"  # training scenario (random starts generalise better)
    eval_scenario: str = "paper-2uav"  # held-out evaluation scenario
    overrides: dict = field(default_factory=dict)  # scenario field overrides (train and eval)
    total_timesteps: int = 1_000_000  # SB3 timesteps = decisions x UAV slots
    num_envs: int = 16  # batched envs; slots = num_envs x n_uavs
    action_repeat: int = 10  # simulation steps per decision (decision interval, s at dt = 1)
    seed: int = 0
    learning_rate: float = 3e-4
    n_steps: int = 150  # rollout length per slot (150 decisions = one 1500 s episode)
    batch_size: int = 1200
    n_epochs: int = 10
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    net_arch: list = field(default_factory=lambda: [64, 64])
    log_std_init: float = -0.5
    reward: str = "info_gain"
    normalize_reward: bool = True  # VecNormalize on rewards only (observations are already scaled)
    eval_every: int = 100_000  # timesteps between evaluations (0: never)
    eval_episodes: int = 20
    eval_seed: int = 100_000  # evaluation seeds start here: disjoint from training seeds
    checkpoint_every: int = 100_000
    out: str = "runs/ppo"
    resume: bool = False  # continue from the latest checkpoint in ``out``
    torch_threads: int = 1  # the env and the learner share 2 cores: 1 thread is faster here
    env_threads: int = 1  # threads of the env's step (same numbers for any value; on 2 cores 1 is fastest)
    progress: bool = True

    def __post_init__(self):
        scenarios.check_overrides(self.overrides)
        scenarios.get(self.scenario, **self.overrides)
        scenarios.get(self.eval_scenario, **self.overrides)
        for name in ("total_timesteps", "num_envs", "action_repeat", "n_steps", "batch_size", "n_epochs",
                     "eval_episodes", "env_threads"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if not 0 < self.gamma <= 1 or not 0 <= self.gae_lambda <= 1:
            raise ValueError(f"gamma must be in (0, 1] and gae_lambda in [0, 1], got {self.gamma}, {self.gae_lambda}")
        if self.learning_rate <= 0:
            raise ValueError(f"learning_rate must be > 0, got {self.learning_rate}")

    def env_overrides(self) -> dict:
        """Scenario overrides for the training env."""
        return {**self.overrides, "action_repeat": self.action_repeat, "reward": self.reward}



def config_from_args(cls, argv, prog: str, description: str):
    """A config dataclass from the command line: one ``--field-name`` option per field
    (booleans as ``--x/--no-x``, lists as several values), ``--set key=value`` for its
    ``overrides`` (scenario fields)."""
    p = argparse.ArgumentParser(prog=prog, description=description)
    for f in fields(cls):
        if f.name == "overrides":
            continue
        default = f.default if not callable(f.default_factory) else f.default_factory()
        opt = "--" + f.name.rstrip("_").replace("_", "-")
        if isinstance(default, bool):
            p.add_argument(opt, dest=f.name, action=argparse.BooleanOptionalAction, default=default)
        elif isinstance(default, list):
            p.add_argument(opt, dest=f.name, type=int, nargs="+", default=default)
        else:
            p.add_argument(opt, dest=f.name, type=type(default), default=default)
    p.add_argument("--set", nargs="*", metavar="KEY=VALUE", default=[], help="scenario overrides")
    a = vars(p.parse_args(argv))
    try:
        overrides = scenarios.parse_overrides(a.pop("set"))
    except ValueError as e:
        p.error(str(e))
    return cls(overrides=overrides, **a)
