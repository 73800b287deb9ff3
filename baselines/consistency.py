"""Filter consistency under sparse sensing: the table of ``docs/robust_tracking.md``.

For one policy on one scenario (with overrides such as ``max_range`` or ``p_detect``) this
flies ``len(seeds)`` episodes in one batched World and reports what a tracking engineer
checks first: the average NEES after a burn-in against its 95 % band, and the final position
error against the filter's own claimed spread (``3 sqrt(tr P_pos)``).

    python -m baselines.consistency                      # the page's table, 32 seeds
    python -m baselines.consistency --seeds 8 --horizon 600 --policies feedback

It reads only the World's public arrays, so it also measures older versions of the filter
(that is how the page's "before" column was made).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from uavtrack_env import plugins  # the compiled kernels after parsing: --help stays quick

#: The sensing conditions of the page's table: label -> scenario overrides.
CONDITIONS = {
    "nominal": {},
    "max_range 50 km": {"max_range": 50_000.0},
    "max_range 20 km": {"max_range": 20_000.0},
    "p_detect 0.1": {"p_detect": 0.1},
}


def run_consistency(
    policy: str, scenario: str = "paper-2uav", seeds=range(32), burn_in: float = 50.0, **overrides
) -> dict:
    """Fly one episode per seed; return NEES and final-error statistics (plain floats and lists).

    Keys: ``nees_mean`` (NEES averaged over seeds and over the steps after ``burn_in`` seconds),
    ``nees_band`` (the 95 % band of a per-step average over the seeds), ``final_err`` (per seed
    [m]), ``claimed_3sigma`` (per seed, ``3 sqrt(tr P_pos)`` at the end [m]), ``err_ratio``
    (their quotient), ``track`` (the World's per-env track counters at the end, where it has
    them) and ``wall_s``.
    """
    from uavtrack_env import scenarios
    from uavtrack_env.observations import observe
    from uavtrack_env.world import World

    from . import make_policy, metrics

    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("seeds must not be empty")
    if not burn_in >= 0:
        raise ValueError(f"burn_in must be >= 0 seconds, got {burn_in!r}")
    sc = scenarios.get(scenario, **overrides)
    world = World(sc, num_envs=len(seeds))
    world.reset(seeds=seeds)
    pol = make_policy(policy, world)
    pol.reset(seed=seeds[0])
    k0 = int(round(burn_in / sc.dt))
    if k0 >= sc.n_steps:
        raise ValueError(f"burn_in={burn_in} s leaves no steps of the {sc.horizon} s horizon")
    sums = np.zeros(len(seeds))
    count = [0]

    def record(w):
        if w.t[0] > k0:
            sums[:] += metrics.nees(w.x - w.truth_state(), w.P)
            count[0] += 1

    t0 = time.perf_counter()
    while not world.truncated.all():
        obs = observe(world) if pol.uses_observations else None
        world.act(pol.act_batch(world.team(), obs), on_substep=record)
    wall = time.perf_counter() - t0
    i, j = world.motion_model.pos_idx
    err = world.x - world.truth_state()
    final = np.hypot(err[:, i], err[:, j])
    claimed = 3.0 * np.sqrt(world.P[:, i, i] + world.P[:, j, j])
    team = world.team()
    track = {k: np.asarray(team[k]).tolist() for k in ("gated_scans", "track_reinits", "iterated_updates") if k in team}
    return {
        "policy": policy,
        "scenario": scenario,
        "overrides": overrides,
        "seeds": seeds,
        "nees_mean": float(sums.sum() / (count[0] * len(seeds))),
        "nees_band": list(metrics.nees_band(len(seeds), world.motion_model.dim)),
        "final_err": final.tolist(),
        "claimed_3sigma": claimed.tolist(),
        "err_ratio": (final / claimed).tolist(),
        "track": track,
        "wall_s": wall,
    }


def table_row(label: str, res: dict) -> str:
    """One markdown row: policy, condition, mean NEES, final error median / worst, worst error ratio."""
    e = np.asarray(res["final_err"])
    return (
        f"| {res['policy']} | {label} | {res['nees_mean']:.3g} | {np.median(e):.3g} m | {e.max():.3g} m "
        f"| {max(res['err_ratio']):.2g} |"
    )


def main(argv=None) -> int:
    """Command line: print the markdown table (and optionally save the raw results as JSON)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policies", nargs="+", default=["feedback", "lgvf", "rho"])
    ap.add_argument("--conditions", nargs="+", default=list(CONDITIONS), choices=list(CONDITIONS))
    ap.add_argument("--scenario", default="paper-2uav")
    ap.add_argument("--seeds", type=int, default=32)
    ap.add_argument("--horizon", type=float, default=None, help="seconds (default: the scenario's)")
    ap.add_argument(
        "--set", nargs="*", action="extend", default=[], metavar="KEY=VALUE", help="extra scenario overrides"
    )
    ap.add_argument("--json", default=None, help="write the raw results here")
    plugins.add_plugin_argument(ap)
    args = plugins.parse_args(ap, argv)
    from uavtrack_env import scenarios

    extra = scenarios.parse_overrides(args.set)
    if args.horizon is not None:
        extra["horizon"] = args.horizon
    print("| policy | condition | mean NEES | final error median | worst | worst error / claimed 3σ |")
    print("|---|---|---|---|---|---|")
    out = []
    for pol in args.policies:
        for label in args.conditions:
            res = run_consistency(pol, args.scenario, range(args.seeds), **CONDITIONS[label], **extra)
            res["condition"] = label
            out.append(res)
            print(table_row(label, res), flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
