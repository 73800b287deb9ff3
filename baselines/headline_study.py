"""Which headline separates methods: the discriminative power of candidate per-episode metrics.

    python -m baselines.headline_study --episodes 30 --out docs/headline_study.json

**The criterion, fixed before the runs.** For a candidate headline ``h`` and a task, take every
pair ``(p, q)`` of the paper's laws (feedback guidance, RHO, LGVF) on the same seeds and the
standardised paired effect ``d = mean(h_p - h_q) / sd(h_p - h_q)`` over the seeds (how many seed
spreads apart the two laws are). The power of ``h`` on the task is the median ``|d|`` over the
three pairs; its score the median power over the tasks. The headline is the candidate with the
highest score; a candidate within 10 % of the best that is simpler (fewer choices: no start-up
cut, no threshold) wins the tie. The runs use training-range seeds, so the choice never looked
at the held-out episodes the leaderboard scores. Offset pursuit runs beside the laws for the
readout (is it separated from feedback guidance?), not for the criterion.

Candidates (``metrics.episode_headlines``), each over the task's window or that window after the
filter's start-up (``metrics.STARTUP_S``): the RMS position error (``pos_rms``, the earlier
headline), the mean of the per-step error (``pos_mean``), its geometric mean (``pos_log``: the
mean log error, exponentiated), and the time the error's 60 s running RMS first falls below
``metrics.ACCURACY_M`` (``t_acc``; the window's end when it never does).
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import numpy as np

from .atomic import write_json

LAWS = ("feedback", "rho", "lgvf")
READOUT = ("offset_pursuit",)


def effect(a: np.ndarray, b: np.ndarray) -> float:
    """Standardised paired effect ``mean(a - b) / sd(a - b)`` (0 when the two never differ)."""
    d = np.asarray(a) - np.asarray(b)
    sd = d.std(ddof=1)
    return float(d.mean() / sd) if sd > 0 else 0.0


def study(episodes: int, first_seed: int = 2000, task_names=None) -> dict:
    """Per task: every candidate's value per policy and the paired effects between the laws."""
    from . import metrics, tasks  # the compiled episodes load here, so that --help answers at once
    from .evaluation import EpisodeSpec, run_episodes

    seeds = list(range(first_seed, first_seed + episodes))
    if seeds[-1] >= tasks.TRAIN_SEEDS.stop:
        raise ValueError("the study runs on training-range seeds only")
    out = {}
    for name in task_names or tasks.names():
        t = tasks.get(name)
        vals = {}
        for pol in LAWS + READOUT:
            res = run_episodes(EpisodeSpec(pol, t.scenario, overrides=t.scenario_overrides()), seeds, False)
            vals[pol] = metrics.episode_headlines(res["series"]["pos_sq"], res["dt"], t.window)
        rows = {}
        for c in vals[LAWS[0]]:
            pairs = {f"{p}-{q}": effect(vals[p][c], vals[q][c]) for p, q in itertools.combinations(LAWS, 2)}
            rows[c] = {
                "mean": {p: float(v[c].mean()) for p, v in vals.items()},
                "effects": pairs,
                "power": float(np.median(np.abs(list(pairs.values())))),
                "offset_pursuit-feedback": effect(vals["offset_pursuit"][c], vals["feedback"][c]),
            }
        out[name] = rows
    return out


def choose(result: dict) -> tuple[str, dict]:
    """The criterion of the module docstring: ``(chosen candidate, {candidate: score})``."""
    from .metrics import HEADLINES as SIMPLER  # the simplicity order of the tie rule (fewest choices first)

    scores = {c: float(np.median([result[t][c]["power"] for t in result])) for c in SIMPLER}
    best = max(scores.values())
    return next(c for c in SIMPLER if scores[c] >= 0.9 * best), scores


def markdown(result: dict) -> str:
    """Power per task and candidate, with the score and the choice."""
    from .metrics import HEADLINES as SIMPLER

    chosen, scores = choose(result)
    head = "| candidate | " + " | ".join(result) + " | score |"
    lines = [head, "|" + "---|" * (len(result) + 2)]
    for c in SIMPLER:
        cells = [f"{result[t][c]['power']:.2f}" for t in result]
        mark = " **(chosen)**" if c == chosen else ""
        lines.append(f"| `{c}`{mark} | " + " | ".join(cells) + f" | {scores[c]:.2f} |")
    return "\n".join(lines)


def main(argv=None) -> dict:
    """Command-line entry point."""
    p = argparse.ArgumentParser(prog="python -m baselines.headline_study", description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=30, help="seeds per task and policy (default: %(default)s)")
    p.add_argument("--seed", type=int, default=2000, help="first seed, training range (default: %(default)s)")
    p.add_argument("--task", nargs="+", default=None, help="tasks (default: every task)")
    p.add_argument("--out", default=None, help="JSON file to write (default: print only)")
    a = p.parse_args(argv)
    if a.episodes < 3:
        p.error(f"--episodes must be >= 3 (a paired spread needs several seeds), got {a.episodes}")
    res = study(a.episodes, a.seed, a.task)
    print(markdown(res))
    chosen, scores = choose(res)
    print(f"\nchosen: {chosen}")
    if a.out:
        args = argv if argv is not None else sys.argv[1:]
        write_json(
            Path(a.out),
            {
                "command": "python -m baselines.headline_study " + " ".join(args),
                "chosen": chosen,
                "scores": scores,
                "study": res,
            },
        )
    return res


if __name__ == "__main__":
    main()
