"""The typed training configuration, parsed from the command line and saved beside the model.

Each field carries its own ``--help`` text (``opt(default, "help")``), so the dataclass is the
one place that says what an option means, CleanRL-style. Every value is checked when the
config is built (also from the command line), before any env or learner exists.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import uavtrack_env
from uavtrack_env import plugins

# uavtrack_env.scenarios (the compiled variant tables) loads on first use through the package's
# lazy names, so that a command line's --help answers in well under a second

#: Transitions in one rollout at most (n_steps x SB3 slots), checked before the env is built
MAX_ROLLOUT = 10_000_000


def opt(default, help: str):
    """A config field with its command-line help text."""
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda d=default: copy.deepcopy(d), metadata={"help": help})
    return field(default=default, metadata={"help": help})


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_real(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


class CommandLineConfig:
    """Mixin for the config dataclasses: JSON saving, ``--field value`` parsing and checks."""

    PROG = ""
    DESCRIPTION = ""
    #: Fields a ``--resume`` may change: how long and how it runs, not what it trains.
    RESUME_FREE: tuple = ("resume", "out", "progress")

    def check_resume(self, saved_path: Path) -> None:
        """``ValueError`` naming every field that differs from the run saved at ``saved_path``.

        A resumed run must train what it started training: a different scenario, reward or
        network would either fail deep inside the learner (a shape mismatch) or, worse, quietly
        continue another experiment under the old name. Only :attr:`RESUME_FREE` may change.
        A missing file (nothing saved yet) passes.
        """
        saved_path = Path(saved_path)
        if not saved_path.exists():
            return
        saved = json.loads(saved_path.read_text())
        mine = asdict(self)
        differ = [
            k for k in mine if k not in self.RESUME_FREE and k in saved and _jsonable(mine[k]) != _jsonable(saved[k])
        ]
        if differ:
            args = " ".join(_as_option(k, saved[k]) for k in differ)
            raise ValueError(
                f"--resume of {saved_path.parent}: the run was started with different "
                f"{', '.join(differ)} ({'; '.join(f'{k}: saved {saved[k]!r}, given {mine[k]!r}' for k in differ)}). "
                f"Resume it with the options it was started with, e.g. add: {args}"
            )

    def save(self, path: Path) -> None:
        """Write the config as JSON (atomically: a crash never leaves half a config)."""
        from baselines.atomic import write_json

        write_json(path, asdict(self))

    @classmethod
    def from_args(cls, argv=None):
        """Parse ``--field value`` options (``--set key=value`` for scenario overrides)."""
        return config_from_args(cls, argv, cls.PROG, cls.DESCRIPTION)

    def scenario_overrides(self) -> dict:
        """Scenario overrides of the training env: ``overrides`` plus the decision interval and reward."""
        return {**self.overrides, "action_repeat": self.action_repeat, "reward": self.reward}

    def eval_overrides(self) -> dict:
        """Scenario overrides of the held-out evaluation: ``overrides`` with the training reward, so
        that a ``reward.NAME=V`` parameter is set on the reward it belongs to (the evaluation
        scores position error; the reward is only what the episode's return reports)."""
        return {**self.overrides, "reward": self.reward}

    def _check_scenarios(self) -> None:
        if not isinstance(self.overrides, dict):
            raise ValueError(f"overrides must be a dict of scenario fields, got {self.overrides!r}")
        uavtrack_env.scenarios.check_overrides(self.overrides)
        uavtrack_env.scenarios.get(self.scenario, **self.scenario_overrides())
        uavtrack_env.scenarios.get(self.eval_scenario, **self.eval_overrides())

    def _check(self, positive_int=(), nonneg_int=(), positive=(), nonneg=(), finite=()) -> None:
        """``ValueError`` naming the first field outside its range (types included)."""
        for names, ok, what in (
            (positive_int, lambda v: _is_int(v) and v >= 1, "a positive integer"),
            (nonneg_int, lambda v: _is_int(v) and v >= 0, "an integer >= 0"),
            (positive, lambda v: _is_real(v) and v > 0, "a finite number > 0"),
            (nonneg, lambda v: _is_real(v) and v >= 0, "a finite number >= 0"),
            (finite, _is_real, "a finite number"),
        ):
            for name in names:
                v = getattr(self, name)
                if not ok(v):
                    raise ValueError(f"{name} must be {what}, got {v!r}")


@dataclass
class RunConfig(CommandLineConfig):
    """The fields every trainer shares: the task, the decision interval, the seed and the output."""

    scenario: str = opt("random-2uav", "training scenario (random starts generalise better)")
    eval_scenario: str = opt("paper-2uav", "held-out evaluation scenario")
    overrides: dict = opt({}, "scenario field overrides for training and evaluation (--set key=value)")
    action_repeat: int = opt(10, "simulation steps per decision (the decision interval in s at dt = 1)")
    reward: str = opt("info_gain", "team reward: a registered reward (`python -m uavtrack_env.settings` lists them)")
    seed: int = opt(0, "seed of the learner and of training env b (seeded seed + b)")
    gamma: float = opt(0.99, "discount factor, in (0, 1]")
    net_arch: list = opt([64, 64], "hidden layer sizes of the policy and value networks")
    torch_threads: int = opt(1, "PyTorch threads (the env and the learner share 2 cores: 1 is faster here)")

    def _check_run(self) -> None:
        self._check(positive_int=("action_repeat", "torch_threads"), nonneg_int=("seed",))
        if not (_is_real(self.gamma) and 0 < self.gamma <= 1):
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma!r}")
        from baselines.learned import MAX_LAYER_WIDTH, MAX_LAYERS  # the bounds a saved model is loaded under

        if not (
            isinstance(self.net_arch, list)
            and 1 <= len(self.net_arch) <= MAX_LAYERS
            and all(_is_int(k) and 1 <= k <= MAX_LAYER_WIDTH for k in self.net_arch)
        ):
            raise ValueError(
                f"net_arch must be a list of 1..{MAX_LAYERS} layer sizes in 1..{MAX_LAYER_WIDTH} (the bounds a "
                f"saved model is loaded under), got {self.net_arch!r}"
            )
        self._check_scenarios()


@dataclass
class TrainConfig(RunConfig):
    """Everything a PPO run depends on. ``--help`` lists the fields as options."""

    PROG = "python -m training.train_ppo"
    DESCRIPTION = "Train a shared-parameter PPO policy on uavtrack_env.vector_env with Stable-Baselines3."
    RESUME_FREE = (
        *CommandLineConfig.RESUME_FREE,
        "total_timesteps",
        "torch_threads",
        "env_threads",
        "eval_every",
        "checkpoint_every",
        "eval_also",
    )

    total_timesteps: int = opt(1_000_000, "SB3 timesteps in total (decisions x UAV slots), counting resumed ones")
    num_envs: int = opt(16, "batched envs; SB3 slots = num_envs x n_uavs")
    learning_rate: float = opt(3e-4, "Adam learning rate")
    n_steps: int = opt(150, "rollout length per slot (150 decisions = one 1500 s episode)")
    batch_size: int = opt(1200, "minibatch size of each SGD step (>= 2)")
    n_epochs: int = opt(10, "SGD passes over each rollout")
    gae_lambda: float = opt(0.95, "GAE lambda, in [0, 1]")
    clip_range: float = opt(0.2, "PPO clipping range (> 0)")
    ent_coef: float = opt(0.0, "entropy bonus coefficient (>= 0)")
    vf_coef: float = opt(0.5, "value-loss coefficient (>= 0)")
    max_grad_norm: float = opt(0.5, "gradient-norm clip (> 0)")
    log_std_init: float = opt(-0.5, "initial log standard deviation of the Gaussian policy")
    normalize_reward: bool = opt(True, "VecNormalize on rewards only (observations are already scaled)")
    eval_every: int = opt(100_000, "timesteps between held-out evaluations (0: never)")
    eval_episodes: int = opt(20, "episodes per evaluation")
    eval_seed: int = opt(100_000, "first evaluation seed: disjoint from training seeds")
    checkpoint_every: int = opt(100_000, "timesteps between checkpoints (0: only at the end)")
    out: str = opt("runs/ppo", "output directory: models, checkpoints/, tb/, configs")
    resume: bool = opt(False, "continue from the newest loadable checkpoint in --out")
    env_threads: int = opt(1, "threads of the env's step (same numbers for any value; on 2 cores 1 is fastest)")
    progress: bool = opt(True, "show a progress bar")
    scenario_mix: str = opt(
        "",
        "train on several scenarios side by side, 'name[:weight],...' (e.g. "
        "random-2uav,random-3uav,random-4uav): num_envs split by weight, replaces --scenario",
    )
    max_partners: int = opt(
        0,
        "padded observation with this many partner slots: one model for any "
        "N <= max_partners + 1 (0: the unpadded layout; a mix defaults to its largest N - 1)",
    )
    features_extractor: str = opt(
        "",
        "'' (SB3's MLP on the flat observation) or 'partner_set' "
        "(training.extractor, partner-order invariant; needs max_partners)",
    )
    features_extractor_kwargs: dict = opt(
        {}, "extractor options as JSON, e.g. '{\"hidden\": 64}' (max_partners is filled in)"
    )
    init_from: str = opt(
        "",
        "a model zip (path or shipped name) whose weights a fresh run starts from, for a fine-tune under "
        "changed rewards or rules: same network, observation and action layout; '' starts from random weights",
    )
    eval_also: str = opt(
        "",
        "more held-out scenarios evaluated with eval_scenario, comma-separated (e.g. paper-2uav,paper-4uav): "
        "logged as eval_<name>/pos_rmse_mean on the same seeds; the best model is still chosen on eval_scenario",
    )

    def __post_init__(self):
        self._check(
            positive_int=(
                "total_timesteps",
                "num_envs",
                "n_steps",
                "batch_size",
                "n_epochs",
                "eval_episodes",
                "env_threads",
            ),
            nonneg_int=("eval_every", "eval_seed", "checkpoint_every"),
            positive=("learning_rate", "clip_range", "max_grad_norm"),
            nonneg=("ent_coef", "vf_coef"),
            finite=("log_std_init",),
        )
        if not (_is_real(self.gae_lambda) and 0 <= self.gae_lambda <= 1):
            raise ValueError(f"gae_lambda must be in [0, 1], got {self.gae_lambda!r}")
        if self.batch_size < 2:
            raise ValueError(
                f"batch_size must be >= 2 (advantages are normalised per minibatch), got {self.batch_size}"
            )
        if not -10.0 <= self.log_std_init <= 5.0:
            raise ValueError(
                f"log_std_init must lie in [-10, 5] (an action std of e^-10 to e^5 on actions in [-1, 1]), "
                f"got {self.log_std_init!r}"
            )
        self._check_run()
        self._check_padded()
        if not isinstance(self.init_from, str):
            raise ValueError(f"init_from must be a model zip path or '', got {self.init_from!r}")
        if self.init_from:
            from baselines.learned import resolve_model

            if not resolve_model(self.init_from).is_file():
                raise ValueError(f"init_from: model file not found: {self.init_from!r}")
        rollout = self.n_steps * self.n_slots()
        if rollout > MAX_ROLLOUT:
            raise ValueError(
                f"n_steps={self.n_steps} x {self.n_slots()} slots = {rollout} transitions a rollout, more than "
                f"{MAX_ROLLOUT}: SB3's buffer keeps ~150 B each (observation, action, value, advantage), "
                f"~{MAX_ROLLOUT * 150 / 2**30:.1f} GiB at the bound"
            )
        if self.eval_seed < self.seed + self.num_envs and self.eval_seed + self.eval_episodes > self.seed:
            raise ValueError(
                f"evaluation seeds {self.eval_seed}..{self.eval_seed + self.eval_episodes - 1} overlap "
                f"the training seeds {self.seed}..{self.seed + self.num_envs - 1}"
            )

    def eval_scenarios(self) -> list[str]:
        """``eval_scenario`` and then ``eval_also``'s scenarios, each once."""
        if not isinstance(self.eval_also, str):
            raise ValueError(f"eval_also must be a comma-separated string of scenario names, got {self.eval_also!r}")
        names = [self.eval_scenario]
        for n in (n.strip() for n in self.eval_also.split(",")):
            if n and n not in names:
                names.append(n)
        for n in names[1:]:  # an unknown name or a bad override fails here, before training
            uavtrack_env.scenarios.get(n, **self.eval_overrides())
        return names

    def n_slots(self) -> int:
        """SB3 slots (env x UAV) of the training env: ``num_envs`` split over the mix, or of one scenario."""
        envs = self.mix() if self.scenario_mix else {self.scenario: self.num_envs}
        over = self.scenario_overrides()
        return sum(n * uavtrack_env.scenarios.get(name, **over).n_uavs for name, n in envs.items())

    def mix(self) -> dict:
        """``{scenario: num_envs}`` of ``scenario_mix`` (``num_envs`` split by weight)."""
        from uavtrack_env.mixed import parse_mix, split_envs

        entries = parse_mix(self.scenario_mix)
        return dict(zip([n for n, _ in entries], split_envs([w for _, w in entries], self.num_envs)))

    def _check_padded(self) -> None:
        self._check(nonneg_int=("max_partners",))
        if self.scenario_mix:
            mixed = [uavtrack_env.scenarios.get(name, **self.scenario_overrides()) for name in self.mix()]
            if self.max_partners == 0:
                self.max_partners = max(sc.n_uavs for sc in mixed) - 1
        else:
            mixed = [uavtrack_env.scenarios.get(self.scenario, **self.scenario_overrides())]
        evals = [uavtrack_env.scenarios.get(n, **self.eval_overrides()) for n in self.eval_scenarios()]
        if self.max_partners:
            for sc in [*mixed, *evals]:
                uavtrack_env.scenarios.get(sc, max_partners=self.max_partners)  # names a team too large for the slots
        if self.features_extractor not in ("", "partner_set"):
            raise ValueError(f"features_extractor must be '' or 'partner_set', got {self.features_extractor!r}")
        if not isinstance(self.features_extractor_kwargs, dict):
            raise ValueError(f"features_extractor_kwargs must be a dict, got {self.features_extractor_kwargs!r}")
        if self.features_extractor == "partner_set":
            if not self.max_partners:
                raise ValueError("features_extractor='partner_set' needs max_partners >= 1 (or a scenario_mix)")
            kw = {"max_partners": self.max_partners, "hidden": 32, **self.features_extractor_kwargs}
            unknown = set(kw) - {"max_partners", "hidden"}
            if unknown or kw["max_partners"] != self.max_partners:
                raise ValueError(
                    f"features_extractor_kwargs={self.features_extractor_kwargs!r}: partner_set takes "
                    f"'hidden' (and max_partners = {self.max_partners}), got {sorted(unknown) or kw}"
                )
            from baselines.learned import MAX_LAYER_WIDTH

            if not (_is_int(kw["hidden"]) and 1 <= kw["hidden"] <= MAX_LAYER_WIDTH):
                raise ValueError(
                    f"features_extractor_kwargs={self.features_extractor_kwargs!r}: 'hidden' must be an integer "
                    f"in 1..{MAX_LAYER_WIDTH}, got {kw['hidden']!r}"
                )
            self.features_extractor_kwargs = kw
        elif self.features_extractor_kwargs:
            raise ValueError(
                f"features_extractor_kwargs={self.features_extractor_kwargs!r} without a features_extractor"
            )


def _jsonable(v):
    # compare as saved: tuples and lists, int and float alike after a JSON round trip
    return json.loads(json.dumps(v))


def _option_name(field_name: str) -> str:
    """The command-line option of a config field (``lambda_`` -> ``--lambda``)."""
    return "--" + field_name.rstrip("_").replace("_", "-")


def _as_option(name: str, value) -> str:
    """The command-line option that sets field ``name`` to ``value``."""
    if name == "overrides":
        return "--set " + " ".join(f"{k}={v}" for k, v in value.items()) if value else "(no --set)"
    opt_name = _option_name(name)
    if isinstance(value, bool):
        return opt_name if value else "--no-" + opt_name[2:]
    if isinstance(value, list):
        return f"{opt_name} {' '.join(map(str, value))}"
    if isinstance(value, dict):
        return f"{opt_name} '{json.dumps(value)}'"
    return f"{opt_name} {value}"


def config_from_args(cls, argv, prog: str, description: str):
    """A config dataclass from the command line: one ``--field-name`` option per field
    (booleans as ``--x/--no-x``, lists as several values), ``--set key=value`` for its
    ``overrides`` (scenario fields). A value the config refuses is a usage error."""
    p = argparse.ArgumentParser(
        prog=prog, description=description, formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    for f in fields(cls):
        if f.name == "overrides":
            continue
        default = f.default if not callable(f.default_factory) else f.default_factory()
        opt_name = _option_name(f.name)
        help_text = f.metadata.get("help", "")
        if isinstance(default, bool):
            p.add_argument(
                opt_name, dest=f.name, action=argparse.BooleanOptionalAction, default=default, help=help_text
            )
        elif isinstance(default, list):
            p.add_argument(opt_name, dest=f.name, type=int, nargs="+", default=default, help=help_text)
        elif isinstance(default, dict):
            p.add_argument(opt_name, dest=f.name, type=json.loads, default=default, help=help_text)
        else:
            p.add_argument(opt_name, dest=f.name, type=type(default), default=default, help=help_text)
    p.add_argument(
        "--set",
        nargs="*",
        action="extend",  # a repeated --set adds to the earlier ones, never replaces them
        metavar="KEY=VALUE",
        default=[],
        help="scenario field overrides for training and evaluation, e.g. --set p_detect=0.9",
    )
    plugins.add_plugin_argument(p)
    a = vars(plugins.parse_args(p, argv))  # the plugins' variants exist before the config is checked
    a.pop("plugin")
    try:
        overrides = uavtrack_env.scenarios.parse_overrides(a.pop("set"))
        if a.get("resume"):
            overrides = _resume_defaults(p, argv, a, overrides)
        return cls(overrides=overrides, **a)
    except ValueError as e:
        p.error(str(e))


def _resume_defaults(parser: argparse.ArgumentParser, argv, parsed: dict, overrides: dict) -> dict:
    """Fill ``parsed`` (in place) from the run's ``config.json`` for every option not given.

    ``--out RUN --resume`` then continues the run as it was saved; an option given on the
    command line wins (and ``check_resume`` refuses one that may not change). Returns the
    scenario overrides: the saved ones unless ``--set`` was given.
    """
    saved_path = Path(parsed["out"]) / "config.json"
    if not saved_path.exists():
        return overrides
    try:
        saved = json.loads(saved_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"--resume: cannot read {saved_path} ({e})") from None
    if not isinstance(saved, dict):
        raise ValueError(f"--resume: {saved_path} does not hold a config object")
    # which options the command line names: parse again with every default suppressed
    quiet = copy.deepcopy(parser)
    for action in quiet._actions:
        action.default = argparse.SUPPRESS
    given = set(vars(quiet.parse_known_args(argv)[0]))
    for k, v in saved.items():
        if k in parsed and k not in given and k not in ("resume", "out"):
            parsed[k] = v
    if "set" in given or "overrides" not in saved:
        return overrides
    return dict(saved["overrides"])
