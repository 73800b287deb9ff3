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

**The network and passive tasks** (issue 25) keep the paper's starts, target and both rules, and
change one thing each. ``comms-N`` flies the team over lossy links (docs/model.md §8): each
directed message of a step is delivered with probability ``COMMS_P_LINK`` = 0.7, only across
``COMMS_RANGE`` = 100 km, and ``COMMS_DELAY`` = 1 step late; every UAV decides from its own filter
(``baselines.make_policy`` wraps the policy per UAV), and the headline's ``pos_sq`` is the mean
over the UAVs of each one's own squared error (``baselines.evaluation``), which on a perfect
network is the fused error, so it ranks what the agents know. The numbers were measured with
feedback guidance and LGVF on training seeds 1000-1031 (``baselines.rule_study.flown_ranges``;
``python -m baselines.degradation_study`` maps the ladders on held-out seeds): LGVF keeps its
team within 12 km during the approach and 30 km on the orbit, so only ``p_link`` drops its links
(70 % delivered); feedback guidance spreads its UAVs to 100-118 km apart (N = 2, 3; 60-77 km for
N = 4), so the range cuts its links for much of the approach (43 % of its messages delivered up
to 800 s for N = 2, 60 % for N = 3, 70 % for N = 4). 100 km keeps a margin to a cliff: with a
shorter range the 3-UAV feedback law, steering from stale partner states, keeps spreading its
outer UAVs and leaves the arrival corridor (11 of 16 episodes at 70 km, 6 of 6 at 60 km; none
of 16 at 80 km without the delay). At 100 km no episode of either law breaks a rule (ranges open
to 1.16 r_i(0) at most, the fastest closing the worst episode admits is 0.89 v, the corridor's
closest margin 21.9 km, the closest approach 17.7 km), though feedback guidance's 3-UAV team
gets every UAV inside 35 km in only 38 % of the episodes (LGVF: all). A one-step delay costs up
to a third more wall time (the exact re-run: 2.4 s against 1.8 s for 32 episodes of feedback
guidance, 4 UAVs) and about 0.5 m of headline. ``passive-N`` gives every UAV the bearing-only
sensor (``sensor="bearing_only"``; the filter initiates by crossing the team's bearings): both
laws keep both rules on training seeds 1000-1031 (closest 17.6 km, ranges open to 1.14 r_i(0) at
most, closing admitted to 0.97 v, the corridor's closest margin 23.9 km), the error starts at
1.5-3.5 km and settles to 11-16 m by the horizon (16 seeds); the laws fly the ranges they fly
with range and bearing.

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
#: The lossy links of the ``comms-N`` tasks (module docstring: measured so that they really cut
#: links during the approach yet both paper laws keep the rules): delivery probability of one
#: directed message per step, the longest link [m] and the delay [steps]
COMMS_P_LINK = 0.7
COMMS_RANGE = 100_000.0
COMMS_DELAY = 1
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


def _per_n(task, scenario, description, window=APPROACH_WINDOW, sizes=(2, 3, 4), **overrides):
    # one task per team size: ``{n}`` in the three strings is the number of UAVs
    return [_t(task.format(n=n), scenario.format(n=n), description.format(n=n), window, **overrides) for n in sizes]


TASKS = {
    t.name: t
    for t in [
        *_per_n(
            "approach-{n}",
            "paper-{n}uav",
            "the paper's {n}-UAV starts, constant-velocity target; position error over the approach stage",
        ),
        _t(
            "approach-6",
            "paper-2uav",
            "6 UAVs on the paper's start line (3 km apart), constant-velocity target; "
            "position error over the approach stage",
            n_uavs=6,
        ),
        *_per_n(
            "maneuver-{n}",
            "maneuver-{n}uav",
            "{n} UAVs, the paper's manoeuvring target, Singer filter; position error over the whole episode",
            WHOLE_EPISODE,
        ),
        *_per_n(
            "random-{n}",
            "random-{n}uav",
            "{n} UAVs, randomised starts (2 km, 30°) and target (15 km): "
            "generalisation; position error over the whole episode",
            WHOLE_EPISODE,
        ),
        *_per_n(
            "comms-{n}",
            "paper-{n}uav",
            f"the paper's {{n}}-UAV starts over lossy links (each message delivered with p = {COMMS_P_LINK}, "
            f"within {COMMS_RANGE / 1e3:.0f} km, {COMMS_DELAY} step late): decentralised fusion; "
            "mean position error of the UAVs' own filters over the approach stage",
            p_link=COMMS_P_LINK,
            comm_range=COMMS_RANGE,
            comm_delay=COMMS_DELAY,
        ),
        *_per_n(
            "passive-{n}",
            "paper-{n}uav",
            "the paper's {n}-UAV starts with bearing-only sensors: passive tracking; "
            "position error over the approach stage",
            sensor="bearing_only",
        ),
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
