"""How close feedback guidance's geometry is to the bearing-only optimum at the ranges it flies.

The law steers to the equal-range optima of docs/model.md §2 (the paper's 90°, 60/120° and
paired layouts, or the fan). For bearing-only UAVs those are optimal only at equal ranges: at
unequal ones the best ``det J_N`` is :func:`uavtrack_env.fim.bearing_only_max_det`, reached by
other separations. This study flies the law on the passive tasks and measures, at every step
and from the true UAV and target positions:

- the range spread ``max r_i / min r_i``;
- the *target efficiency*: ``det J_N`` the law's target separations would give at this step's
  ranges, over the maximum at those ranges (1: range-weighted targets would gain nothing);
- the *flown efficiency*: ``det J_N`` of the bearings actually flown over that maximum.

    python -m baselines.passive_geometry --tasks passive-3 passive-4 --episodes 3

A mixed team (a sensor per UAV) is measured from the FIM alone, with no World: the fan's det at
equal ranges over the closed-form maximum (:func:`uavtrack_env.fim.team_max_det`), for the best
and the worst assignment of the UAVs to its slots (:func:`fan_efficiency`):

    python -m baselines.passive_geometry --mixed range_bearing,bearing_only,bearing_only --ranges-km 100 50 20

docs/model.md §3.1 quotes both tables.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

import numpy as np

from . import tasks
from .atomic import write_json


def target_bearings(phi: np.ndarray) -> np.ndarray:
    """The bearings ``(N,)`` (up to a rotation) the feedback law steers UAVs at bearings ``phi``
    to: the paper's layouts for N = 2, 3, 4 (UAV order as the paper's laws number them), the fan
    by angular rank for any other N (the general law's slots)."""
    from uavtrack_env.fim import optimal_bearings  # here: --help loads no numba

    N = len(phi)
    if N == 2:
        return np.array([0.0, np.pi / 2])
    if N == 3:
        return np.array([0.0, np.pi / 3, 2 * np.pi / 3])
    if N == 4:
        return np.array([0.0, np.pi / 2, 0.0, np.pi / 2])
    rank = np.argsort(np.argsort(np.angle(np.exp(1j * (phi - np.angle(np.exp(1j * phi).sum())))), kind="stable"))
    return np.sort(optimal_bearings(N, "fan"))[rank]


def bearing_only_det(phi: np.ndarray, r: np.ndarray, sigma_theta: float) -> float:
    """``det J_N = sum_{i<j} b_i b_j sin^2(phi_i - phi_j)`` of bearing-only UAVs (docs/model.md §2)."""
    b = 1.0 / (sigma_theta * r) ** 2
    s2 = np.sin(phi[:, None] - phi[None, :]) ** 2
    return float(0.5 * (b[:, None] * b[None, :] * s2).sum())


def fan_efficiency(sensor, r: float, sigma_r: float = 10.0, sigma_theta: float = np.deg2rad(0.1)) -> tuple:
    """``(worst, best)`` over the assignments of the UAVs carrying ``sensor`` (one closed-form entry
    per UAV) to the fan's slots, of the fan's ``det J_N`` at the common range ``r`` [m] over the
    largest det at that range (docs/model.md §2, :func:`uavtrack_env.fim.team_max_det`)."""
    from itertools import permutations

    from uavtrack_env.fim import optimal_bearings, position_fim, team_max_det

    names = (sensor,) if isinstance(sensor, str) else tuple(sensor)
    if not (np.isfinite(r) and r > 0):
        raise ValueError(f"r={r!r} must be a positive finite range [m]")
    n = len(names)
    ranges = np.full(n, float(r))
    best = float(team_max_det(ranges, sigma_r, sigma_theta, sensor=names))
    fan = optimal_bearings(n)
    slots = np.array(list(permutations(range(n))))  # n! <= 720 for the teams a World flies
    phi = fan[slots]
    uav = np.stack([r * np.cos(phi), r * np.sin(phi)], axis=-1)
    det = np.linalg.det(position_fim(uav, np.zeros((len(slots), 2)), sigma_r, sigma_theta, sensor=names))
    return float(det.min() / best), float(det.max() / best)


def mixed_markdown(teams: Sequence, ranges_km: Sequence[float]) -> str:
    """:func:`fan_efficiency` of each team at each range as a markdown table."""
    head = "| team | " + " | ".join(f"{r:g} km" for r in ranges_km) + " |\n|---|" + "---|" * len(ranges_km) + "\n"
    rows = []
    for team in teams:
        cells = [fan_efficiency(team, 1e3 * r) for r in ranges_km]
        text = " | ".join(f"{lo:.3f}" if abs(hi - lo) < 5e-4 else f"{lo:.3f}-{hi:.3f}" for lo, hi in cells)
        rows.append(f"| {', '.join(team)} | {text} |\n")
    return head + "".join(rows)


def episode(task: str, seed: int, policy: str = "feedback", horizon: int | None = None) -> dict:
    """One episode of ``policy`` on ``task``: the per-step series' summaries (module doc)."""
    from uavtrack_env import scenarios
    from uavtrack_env.fim import bearing_only_max_det
    from uavtrack_env.world import World

    from . import make_policy

    t = tasks.get(task)
    extra = {} if horizon is None else {"horizon": horizon}
    sc = scenarios.get(t.scenario, **t.scenario_overrides(extra))
    if sc.sensor != "bearing_only":
        raise ValueError(f"task {task!r} flies sensor {sc.sensor!r}: this study is for bearing-only teams")
    world = World(sc, 1)
    world.reset(seeds=[seed])
    pol = make_policy(policy, world)
    pol.reset(seed)
    spread, eff_target, eff_flown = [], [], []
    for _ in range(sc.n_steps):
        world.act(np.ascontiguousarray(pol.act_batch(world.team()), dtype=np.float64))
        d = world.uav_pos[0] - world.truth[0, [0, 3]]
        r, phi = np.hypot(d[:, 0], d[:, 1]), np.arctan2(d[:, 1], d[:, 0])
        best = float(bearing_only_max_det(r, sc.sigma_theta))
        spread.append(r.max() / r.min())
        eff_target.append(bearing_only_det(target_bearings(phi), r, sc.sigma_theta) / best)
        eff_flown.append(bearing_only_det(phi, r, sc.sigma_theta) / best)
    half = len(eff_flown) // 2
    return {
        "task": task,
        "seed": seed,
        "steps": len(spread),
        "spread_median": float(np.median(spread)),
        "spread_max": float(np.max(spread)),
        "target_eff_min": float(np.min(eff_target)),
        "target_eff_median": float(np.median(eff_target)),
        "flown_eff_median_2nd_half": float(np.median(eff_flown[half:])),
    }


def study(task_names: Sequence[str], *, episodes: int, policy: str = "feedback", horizon: int | None = None) -> list:
    """:func:`episode` on each task for its first ``episodes`` evaluation seeds."""
    return [episode(name, seed, policy, horizon) for name in task_names for seed in tasks.get(name).seeds(episodes)]


def markdown(rows: list) -> str:
    """The study's rows as a markdown table."""
    head = (
        "| task | seed | range spread, median (max) | target efficiency, min (median) | "
        "flown efficiency, median of the 2nd half |\n|---|---|---|---|---|\n"
    )
    return head + "".join(
        f"| {r['task']} | {r['seed']} | {r['spread_median']:.3f} ({r['spread_max']:.3f}) | "
        f"{r['target_eff_min']:.4f} ({r['target_eff_median']:.4f}) | {r['flown_eff_median_2nd_half']:.4f} |\n"
        for r in rows
    )


def main(argv=None) -> list:
    """The command line (module doc)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", nargs="+", default=["passive-3", "passive-4"], help="bearing-only tasks")
    ap.add_argument("--episodes", type=int, default=3, help="evaluation seeds per task")
    ap.add_argument("--policy", default="feedback", help="policy spec (make_policy)")
    ap.add_argument("--horizon", type=int, default=None, help="override the episode length [steps]")
    ap.add_argument("--json", default=None, help="also write the rows here")
    ap.add_argument(
        "--mixed", nargs="+", default=None, help="mixed teams, each a,b,c (one sensor per UAV): the fan from the FIM"
    )
    ap.add_argument("--ranges-km", nargs="+", type=float, default=[100.0, 50.0, 20.0], help="with --mixed")
    args = ap.parse_args(argv)
    if args.mixed:
        teams = [tuple(t.split(",")) for t in args.mixed]
        table = mixed_markdown(teams, args.ranges_km)  # a bad sensor or range fails here, naming it
        print(table, end="")
        return table
    if args.episodes < 1:
        ap.error(f"--episodes must be >= 1, got {args.episodes}")
    for name in args.tasks:  # an unknown task fails here, naming it, before any episode runs
        try:
            tasks.get(name)
        except ValueError as e:
            ap.error(str(e))
    rows = study(args.tasks, episodes=args.episodes, policy=args.policy, horizon=args.horizon)
    print(markdown(rows), end="")
    if args.json:
        write_json(args.json, rows)
    return rows


if __name__ == "__main__":
    main()
