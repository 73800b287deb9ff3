"""Where the rules' numbers come from: the ranges the paper's own laws fly on every task.

    python -m baselines.rule_study --episodes 128 --out docs/rule_study.json

Runs feedback guidance and LGVF (the paper's laws) on every task's scenario, on training-range
seeds (the rules are set without looking at the held-out episodes), records every UAV's range
to the true target at every step, and reports per task and law what the arrival rule of
``baselines.tasks`` must admit: the largest range opening ``max r_i(t) / r_i(0)``, the fastest
corridor closing ``kappa_max`` the worst episode allows with the chosen slack and grace, the
farthest UAV at 800 s and at the horizon, the closest approach (the keep-out rule) and the margin
of every episode to the chosen corridor. ``docs/model.md`` §4.4 quotes the result.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .atomic import write_json

# the compiled World and the policies load inside the study, so that --help answers at once
if TYPE_CHECKING:
    from . import tasks

LAWS = ("feedback", "lgvf")


def flown_ranges(policy: str, task: tasks.Task, seeds) -> tuple[np.ndarray, object]:
    """``(M, T + 1, N)`` ranges [m] of every UAV to the true target (step 0 = the start), and the scenario."""
    from uavtrack_env import rules, scenarios
    from uavtrack_env.world import World

    from . import make_policy

    sc = scenarios.get(task.scenario, **task.scenario_overrides())
    w = World(sc, num_envs=len(seeds))
    w.reset(seeds=list(seeds))
    pol = make_policy(policy, w)
    pol.reset(seed=seeds[0])
    R = np.empty((len(seeds), sc.n_steps + 1, sc.n_uavs))
    R[:, 0] = rules.ranges(w.uav_pos, w.target_xy)

    def record(w):
        R[:, int(w.t[0])] = rules.ranges(w.uav_pos, w.target_xy)

    while not w.truncated.all():
        w.act(pol.act_batch(w.team(), None), on_substep=record)
    return R, sc


def kappa_max(R: np.ndarray, sc) -> float:
    """The fastest closing fraction of ``v_cruise`` a corridor with ``sc``'s radius, slack and grace could
    have and still hold every UAV of every episode of ``R`` (inf: the corridor never binds)."""
    t = np.arange(R.shape[1])[None, :, None] * sc.dt
    room = (1.0 + sc.arrival_slack) * R[:, :1] - R
    late = np.maximum(t - sc.arrival_grace, 0.0) * sc.v_cruise
    active = (R > sc.arrival_radius) & (late > 0)
    if ((late == 0) & (R > sc.arrival_radius) & (room < 0)).any():
        return 0.0
    return float(np.min(np.where(active, room / np.where(late > 0, late, 1.0), np.inf)))


def study(episodes: int, first_seed: int = 1000) -> dict:
    """Per task and law: the statistics the rules' numbers are chosen from (see the module docstring)."""
    from uavtrack_env import rules

    from . import tasks

    seeds = list(range(first_seed, first_seed + episodes))
    if seeds[-1] >= tasks.TRAIN_SEEDS.stop:
        raise ValueError("the study runs on training-range seeds only")
    out = {}
    for name in tasks.names():
        task = tasks.get(name)
        for law in LAWS:
            R, sc = flown_ranges(law, task, seeds)
            t = (np.arange(R.shape[1]) * sc.dt)[None, :, None]
            c = rules.corridor(R[:, :1], t, sc)
            far = R.max(axis=2)
            k800 = min(R.shape[1] - 1, int(round(800.0 / sc.dt)))
            out[f"{name}/{law}"] = {
                "episodes": episodes,
                "start_range_km": [float(R[:, 0].min() / 1e3), float(R[:, 0].max() / 1e3)],
                "max_opening": float((R / R[:, :1]).max()),
                "kappa_max": kappa_max(R, sc),
                "far_800s_km_max": float(far[:, k800].max() / 1e3),
                "far_end_km_max": float(far[:, -1].max() / 1e3),
                "far_end_km_median": float(np.median(far[:, -1]) / 1e3),
                "closest_km": float(R[:, 1:].min() / 1e3),
                "corridor_margin_km_min": float((c - R)[:, 1:].min() / 1e3),
                "arrived_share": float(((far <= sc.arrival_radius).any(axis=1)).mean()),
            }
    return out


def markdown(result: dict) -> str:
    """The study as a markdown table."""
    head = "| task / law | max r(t)/r(0) | κ_max | farthest at 800 s [km] | farthest at end [km] | closest [km] | corridor margin [km] | arrived |"
    lines = [head, "|" + "---|" * 8]
    for k, r in result.items():
        lines.append(
            f"| {k} | {r['max_opening']:.2f} | {r['kappa_max']:.2f} | {r['far_800s_km_max']:.1f} | "
            f"{r['far_end_km_max']:.1f} | {r['closest_km']:.1f} | {r['corridor_margin_km_min']:.1f} | "
            f"{r['arrived_share']:.0%} |"
        )
    return "\n".join(lines)


def main(argv=None) -> dict:
    """Command-line entry point."""
    p = argparse.ArgumentParser(prog="python -m baselines.rule_study", description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=128, help="seeds per task and law (default: %(default)s)")
    p.add_argument("--seed", type=int, default=1000, help="first seed, training range (default: %(default)s)")
    p.add_argument("--out", default=None, help="JSON file to write (default: print only)")
    a = p.parse_args(argv)
    if a.episodes < 1:
        p.error(f"--episodes must be >= 1, got {a.episodes}")
    res = study(a.episodes, a.seed)
    print(markdown(res))
    if a.out:
        args = argv if argv is not None else sys.argv[1:]
        write_json(Path(a.out), {"command": "python -m baselines.rule_study " + " ".join(args), "study": res})
    return res


if __name__ == "__main__":
    main()
