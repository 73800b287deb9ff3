"""Benchmark tasks: what the leaderboard ranks, and on which seeds.

A task is a scenario + a rule + a headline metric over a time window + a seed split::

    python -m baselines.leaderboard --task approach-2      # one task
    python -m baselines.leaderboard --suite                # every task, one summary table

**The keep-out rule.** Every task has a keep-out radius ``standoff`` around the *true* target: a policy
with a UAV inside it at any step of an episode violates the rule in that episode. The scripted
laws hand over to (feedback) or fly (LGVF) an orbit of R0 = 20 km about the *estimated* target;
the feedback hand-over overshoots that orbit while it turns in, to about 17.6 km at the closest
(the minimum over 100 seeds of every preset scenario; LGVF keeps beyond 20.0 km). A 20 km
radius would therefore flag the paper's own law; ``STANDOFF`` = 15 km = 0.75 R0 keeps 2.5 km of
margin below the closest approach those laws really fly, and still separates them from a policy
that closes in over the target. RHO, like feedback guidance, hands over to the orbit inside R0
(before it did not, and broke the rule on most ``approach-6`` episodes); every policy is scored
alike.

**The arrival rule.** The paper's problem is the *approaching* stage, so a task is also broken by
not approaching: UAV ``i``, which started ``r_i(0)`` from the true target, must stay inside the
closing corridor ``c_i(t) = max(R_a, (1 + s) r_i(0) - kappa v (t - t_g)^+)`` (``uavtrack_env.rules``,
docs/model.md §4.4) at every step. Its numbers come from what the paper's laws fly, measured on
128 seeds (1000-1127, training range) of every task with ``benchmarks/arrival_margins.py``:

- ``s`` = ``ARRIVAL_SLACK`` = 0.35: feedback guidance's triangulating stage opens a UAV's range
  to at most 1.24 r_i(0) (random-3, ~500 s; 1.10 on approach-3, 1.14 on maneuver-3); LGVF never
  opens it. 0.11 r_i(0) (12 km from the paper's starts) of margin.
- ``t_g`` = ``ARRIVAL_GRACE`` = 400 s and ``kappa`` = ``ARRIVAL_CLOSING`` = 0.5: with that grace the
  fastest closing the laws' worst episode admits is 0.66 v (feedback guidance, random-3), so the
  corridor closes at 0.5 v: 24 % slower than the slowest law's envelope. From the paper's starts
  (113 km) it stands at 131 km at 800 s and 92 km at 1500 s.
- ``R_a`` = ``ARRIVAL_RADIUS`` = 35 km: the floor of the corridor and the radius of the
  ``arrival_time`` metric; LGVF's orbit about the manoeuvring target ends 30.0 km out at the
  farthest, feedback guidance's hand-over orbit at most 25 km.

A single rule for every task rather than one per task: the corridor bounds how far behind the
slowest of the paper's laws anyone may fall, not how a team should approach. It does not demand
arrival inside the horizon from 113 km (its deadline there is ~2500 s); it forbids retreating and
loitering: a team that flies away, or holds its range through the window, leaves it.

**The seed split.** Seeds are disjoint by range, so no evaluation episode was ever seen in
training or used to pick a model (``training.train_ppo`` seeds its envs ``seed + b`` from
``TRAIN_SEEDS`` and selects its best model on ``VALIDATION_SEEDS``, its ``eval_seed``):

=============  =================  =============================================
range          name               used by
=============  =================  =============================================
0 … 99 999     TRAIN_SEEDS        training envs (``--seed``, ``num_envs``)
100 000 …      VALIDATION_SEEDS   model selection during training (``eval_seed``)
200 000 …      EVAL_SEEDS         the leaderboard's tasks (held out)
=============  =================  =============================================

A learned model's card (the training config JSON beside its zip) lists what it used; the
leaderboard refuses to score it on any of those seeds (:func:`check_seeds`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

TRAIN_SEEDS = range(0, 100_000)
VALIDATION_SEEDS = range(100_000, 200_000)
EVAL_SEEDS = range(200_000, 300_000)
#: First seed of every task's evaluation episodes.
EVAL_SEED0 = EVAL_SEEDS.start
#: The keep-out radius [m] of every task (0.75 R0; see the module docstring for the margin).
STANDOFF = 15_000.0
#: The arrival rule (see the module docstring): floor/arrival radius [m], slack (fraction of the
#: start range), grace [s] and closing speed (fraction of the cruise speed) of the corridor.
ARRIVAL_RADIUS = 35_000.0
ARRIVAL_SLACK = 0.35
ARRIVAL_GRACE = 400.0
ARRIVAL_CLOSING = 0.5
#: Both rules as scenario fields: what every task adds to its scenario, and what the trainers score by
RULE_OVERRIDES = {
    "standoff": STANDOFF,
    "arrival_radius": ARRIVAL_RADIUS,
    "arrival_slack": ARRIVAL_SLACK,
    "arrival_grace": ARRIVAL_GRACE,
    "arrival_closing": ARRIVAL_CLOSING,
}
#: The headline every task ranks by: the mean position error over the window. Chosen by the
#: criterion of ``baselines.headline_study`` (written before the runs; docs/headline_study.json):
#: the median over tasks of the median standardised paired effect between the paper's laws was
#: 4.62 for the mean error, 4.12 for the RMS (the earlier headline, which squares the ~35 m of
#: filter start-up every policy shares), 4.76 for the RMS after a 100 s start-up cut, and the
#: simpler candidate within 10 % of the best wins. The RMS stays in every table as a column.
HEADLINE = "pos_mean"
#: How each headline reads in a table header
HEADLINE_LABELS = {
    "pos_rms": "pos RMS error [m]",
    "pos_mean": "mean pos error [m]",
    "pos_log": "geometric-mean pos error [m]",
    "pos_rms_after": "pos RMS error after 100 s [m]",
    "pos_mean_after": "mean pos error after 100 s [m]",
    "pos_log_after": "geometric-mean pos error after 100 s [m]",
    "t_acc": "time to 10 m [s]",
}
#: End of the approach window [s]: from about 113 km at 110 m/s no UAV reaches R0 before ~850 s.
APPROACH_WINDOW = (0.0, 800.0)
WHOLE_EPISODE = (0.0, None)


@dataclass(frozen=True)
class Task:
    """One benchmark task: a scenario with overrides, the rule, the headline metric and its window.

    ``metric`` is the per-episode value the task ranks by (lower is better), one of
    ``metrics.HEADLINES`` over ``window`` [s] (``(t0, None)``: to the horizon): ``pos_mean``, the
    mean position error of the estimate, chosen by ``baselines.headline_study`` (see
    :data:`HEADLINE`); the earlier ``pos_rms`` stays beside it in every table.
    """

    name: str
    scenario: str
    description: str
    window: tuple = APPROACH_WINDOW
    standoff: float = STANDOFF
    overrides: dict = field(default_factory=dict)
    metric: str = HEADLINE

    def scenario_overrides(self, extra: dict | None = None) -> dict:
        """The overrides that build this task's scenario (both rules included), plus ``extra``."""
        return {**self.overrides, **RULE_OVERRIDES, "standoff": self.standoff, **(extra or {})}

    def seeds(self, episodes: int, first: int = EVAL_SEED0) -> list[int]:
        """``episodes`` held-out evaluation seeds from ``first`` (refuses seeds outside EVAL_SEEDS)."""
        return eval_seeds(episodes, first)

    def as_dict(self) -> dict:
        """JSON-friendly copy."""
        d = asdict(self)
        d["window"] = list(self.window)
        return d


def _t(task, scenario, description, window=APPROACH_WINDOW, **overrides):
    return Task(task, scenario, description, window=window, overrides=overrides)


TASKS = {
    t.name: t
    for t in [
        *[
            _t(
                f"approach-{n}",
                f"paper-{n}uav",
                f"the paper's {n}-UAV starts, constant-velocity target; position error over the approach stage",
            )
            for n in (2, 3, 4)
        ],
        _t(
            "approach-6",
            "paper-2uav",
            "6 UAVs on the paper's start line (3 km apart), constant-velocity target; "
            "position error over the approach stage",
            n_uavs=6,
        ),
        *[
            _t(
                f"maneuver-{n}",
                f"maneuver-{n}uav",
                f"{n} UAVs, the paper's manoeuvring target, Singer filter; position error over the whole episode",
                window=WHOLE_EPISODE,
            )
            for n in (2, 3, 4)
        ],
        *[
            _t(
                f"random-{n}",
                f"random-{n}uav",
                f"{n} UAVs, randomised starts (2 km, 30°) and target (15 km): "
                "generalisation; position error over the whole episode",
                window=WHOLE_EPISODE,
            )
            for n in (2, 3, 4)
        ],
    ]
}
#: Default episodes per policy and task: enough to separate feedback guidance from LGVF on
#: every task (paired), at a suite wall time of minutes on 2 cores.
DEFAULT_EPISODES = 50


def names() -> list[str]:
    """Task names, in suite order."""
    return list(TASKS)


def get(name: str) -> Task:
    """The task called ``name`` (``ValueError`` naming the choices otherwise)."""
    if name not in TASKS:
        import difflib

        close = difflib.get_close_matches(str(name), names(), n=3, cutoff=0.4)
        hint = f"; did you mean {', '.join(close)}?" if close else ""
        raise ValueError(f"unknown task {name!r}{hint} (tasks: {', '.join(names())})")
    return TASKS[name]


def eval_seeds(episodes: int, first: int = EVAL_SEED0) -> list[int]:
    """``first, first + 1, …`` (``episodes`` of them), all inside ``EVAL_SEEDS``."""
    seeds = range(first, first + episodes)
    if episodes < 1 or seeds.start < EVAL_SEEDS.start or seeds.stop > EVAL_SEEDS.stop:
        raise ValueError(
            f"task seeds {first}…{first + episodes - 1} must lie in the held-out evaluation range "
            f"{EVAL_SEEDS.start}…{EVAL_SEEDS.stop - 1}"
        )
    return list(seeds)


def used_seeds(policy: str) -> list[range]:
    """The seed ranges a learned policy's card says it used (training envs, model selection).

    Each ``<kind>:`` of ``baselines.specs.SPEC_KINDS`` names where its card keeps them: for
    ``ppo:<zip>``, ``seed … seed + num_envs - 1`` (the training envs' seeds; later episodes
    continue those streams) and ``eval_seed … eval_seed + eval_episodes - 1`` (best-model
    selection) from the config JSON beside the zip; for ``benchmarl:<run>``, the ``used_seeds``
    of the run's ``uavtrack_card.json`` (its training and evaluation envs). A model without a
    card is assumed to have seen all of ``TRAIN_SEEDS`` and ``VALIDATION_SEEDS``. Scripted
    policies, and kinds that record no seeds (``rllib:``): none.
    """
    from .specs import spec_kind

    learned = spec_kind(policy)
    if learned is None or learned[0].used_seeds is None:
        return []
    kind, path = learned
    seen = kind.resolve(kind.used_seeds)(Path(path))
    return [TRAIN_SEEDS, VALIDATION_SEEDS] if seen is None else list(seen)


def check_seeds(policy: str, seeds) -> None:
    """Raise ``ValueError`` if ``policy`` trained on (or was selected on) any of ``seeds``."""
    seeds = list(seeds)
    lo, hi = min(seeds), max(seeds)
    for r in used_seeds(policy):
        hit = [s for s in seeds if s in r] if r.start <= hi and lo < r.stop else []
        if hit:
            raise ValueError(
                f"{policy} used seeds {r.start}…{r.stop - 1} in training or model selection "
                f"(its card); refusing to score it on seeds {hit[0]}…{hit[-1]} — use held-out "
                f"seeds from {EVAL_SEED0} (the default)"
            )


def markdown_table() -> str:
    """The task table of the guides (docs/tasks.md, docs/guide/policies-and-leaderboard.md)."""
    lines = ["| task | scenario | headline (lower is better) | rules | what it tests |", "|---|---|---|---|---|"]
    for t in TASKS.values():
        w = f"{t.window[0]:.0f}–{t.window[1]:.0f} s" if t.window[1] is not None else "whole episode"
        sc = t.scenario + "".join(f" + {k}={v}" for k, v in t.overrides.items())
        lines.append(
            f"| `{t.name}` | `{sc}` | {HEADLINE_LABELS[t.metric].split(' [')[0]}, {w} | no UAV within {t.standoff / 1e3:.0f} km "
            f"of the true target; every UAV inside its arrival corridor | {t.description.split(';')[0]} |"
        )
    return "\n".join(lines)
