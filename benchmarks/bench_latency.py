"""Figure 4: policy decision latency per team decision (B = 1), along real episodes.

For each policy, ``baselines.make_policy(name, env)`` on a ParallelEnv; every step the team
picture ``env.world.team()`` (and the observations, for PPO) goes to
``policy.act_batch(team, obs)``, which is timed alone, and the env is stepped with the
returned actions, so the decisions are those of a real closed-loop episode. Calls where a
policy only repeats a held decision (PPO holds each for its 10-step decision interval)
are not decisions and are not counted. PPO decides through its numba forward of the mean
action; the "SB3 predict" rows time the same models through ``model.predict``
(``fast=False``). Figure: the median over the episodes of each episode's median latency
(5 episodes, seeds 0-4; the spread is the per-episode range).

    python benchmarks/bench_latency.py [--quick]
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402
import numpy as np  # noqa: E402

NAME = "latency"
PPO_MODEL = "baselines/models/ppo_paper-2uav.zip"
GENERAL_MODEL = "baselines/models/ppo_general.zip"
# (label, policy name, scenario, params, target in µs or None)
CASES = [
    ("feedback N=4", "feedback", "paper-4uav", {}, 50.0),
    ("feedback N=2", "feedback", "paper-2uav", {}, 50.0),
    ("LGVF N=4", "lgvf", "paper-4uav", {}, None),
    ("LGVF N=2", "lgvf", "paper-2uav", {}, None),
    ("RHO N=2, Np=9", "rho", "paper-2uav", {"horizon_steps": 9}, None),
    ("RHO N=4, Np=9", "rho", "paper-4uav", {"horizon_steps": 9}, 20_000.0),
    ("PPO N=2", f"ppo:{PPO_MODEL}", "paper-2uav", {}, 50.0),
    ("PPO N=2, SB3 predict", f"ppo:{PPO_MODEL}", "paper-2uav", {"fast": False}, None),
    ("PPO general N=2", f"ppo:{GENERAL_MODEL}", "paper-2uav", {}, 50.0),
    ("PPO general N=4", f"ppo:{GENERAL_MODEL}", "paper-4uav", {}, 50.0),
    ("PPO general N=4, SB3 predict", f"ppo:{GENERAL_MODEL}", "paper-4uav", {"fast": False}, None),
]


def episode(name, scenario, params, seed, max_steps=None, record=False):
    """One closed-loop episode; returns (latencies [s], steps, recorded (team, obs) pairs)."""
    import baselines
    import uavtrack_env

    env = uavtrack_env.parallel_env(scenario)
    obs, _ = env.reset(seed=seed)
    policy = baselines.make_policy(name, env, **params)
    policy.reset(seed)
    agents = list(env.possible_agents)
    lat, rec, steps = [], [], 0
    while env.agents and (max_steps is None or steps < max_steps):
        team = env.world.team()
        o = np.stack([obs[a] for a in agents])[None] if policy.uses_observations else None
        t0 = time.perf_counter()
        a = policy.act_batch(team, o)
        dt = time.perf_counter() - t0
        if not policy.held:
            lat.append(dt)
            if record:
                rec.append((team, o))
        a = np.asarray(a[0], dtype=np.float32)
        obs, _, _, _, _ = env.step({ag: a[i] for i, ag in enumerate(agents)})
        steps += 1
    return lat, steps, rec, policy


def main(argv=None) -> dict:
    p = common.parser(__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=None, help="episodes per policy (default 5; 1 with --quick)")
    args = p.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    n_ep = args.episodes or (1 if args.quick else 5)
    max_steps = 200 if args.quick else None
    info = common.machine_info()
    results, rows = {}, []
    for label, name, scenario, params, goal in CASES:
        if name.startswith("ppo:") and not (common.ROOT / name[4:]).exists():
            results[label] = {"skipped": f"{name[4:]} not found"}
            rows.append([label, scenario, "-", "-", "-", "-", "skipped"])
            continue
        episode(name, scenario, params, seed=10_000, max_steps=20)  # warm-up (imports, caches)
        per_ep, all_lat, steps = [], [], 0
        for s in range(n_ep):
            lat, n, _, pol = episode(name, scenario, params, seed=s, max_steps=max_steps)
            per_ep.append(float(np.median(lat)) * 1e6)
            all_lat += lat
            steps += n
        us = np.asarray(all_lat) * 1e6
        r = {
            "policy": name,
            "scenario": scenario,
            "params": params,
            "episodes": n_ep,
            "steps": steps,
            "decisions": len(all_lat),
            "median_us": float(np.median(per_ep)),
            "per_episode_median_us": per_ep,
            "pooled_median_us": float(np.median(us)),
            "p90_us": float(np.percentile(us, 90)),
            "max_us": float(us.max()),
        }
        if goal is not None:
            r["target"] = common.target(r["median_us"], goal, higher_is_better=False, unit="µs")
        results[label] = r
        verdict = "-" if goal is None else ("met" if r["target"]["met"] else "MISSED")
        rows.append(
            [
                label,
                scenario,
                len(all_lat),
                common.fmt(r["median_us"], 1),
                f"{common.fmt(min(per_ep), 1)}-{common.fmt(max(per_ep), 1)}",
                common.fmt(r["p90_us"], 1),
                verdict + ("" if goal is None else f" (<= {goal:,.0f})"),
            ]
        )
        print(f"  {label}: {r['median_us']:.1f} µs median over {len(all_lat)} decisions", flush=True)
    out = {
        "name": NAME,
        "machine": info,
        "episodes": n_ep,
        "max_steps": max_steps,
        "results": results,
        "targets": {k: v["target"] for k, v in results.items() if "target" in v},
    }
    print(f"\nFigure 4: decision latency per team decision, B = 1 ({n_ep} episode(s) each; µs)")
    print(common.table(["policy", "scenario", "decisions", "median", "episode range", "p90", "target"], rows))
    missed = [k for k, t in out["targets"].items() if not t["met"]]
    if missed and not args.no_profile:
        out["profiles"] = {}
        for label in missed:
            r = results[label]
            _, _, rec, pol = episode(
                r["policy"], r["scenario"], r["params"], seed=0, max_steps=200 if args.quick else 1500, record=True
            )
            reps = max(1, int(0.5 / max(1e-6, r["median_us"] * 1e-6 * len(rec))))  # >= ~0.5 s sampled

            def run(rec=rec, pol=pol, reps=reps):
                for _ in range(reps):
                    for team, o in rec:
                        pol.act_batch(team, o)

            slug = label.split()[0].lower() + "_" + r["scenario"]
            prof = common.profile(
                run, interval=0.0002, text_path=common.results_dir(args) / f"{NAME}_{slug}_profile.txt"
            )
            prof["replayed_decisions"] = len(rec) * reps
            out["profiles"][label] = prof
            common.print_profile(prof, f"{label} act_batch (replayed team pictures)")
    path = common.write_json(NAME, out, args)
    print(f"wrote {path}")
    return out


if __name__ == "__main__":
    main()
