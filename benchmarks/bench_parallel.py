"""Figure 1: single-env PettingZoo step rate, parallel_env("paper-4uav") vs MPE2 simple_spread_v3.

Both are stepped through the PettingZoo ParallelEnv API with random actions sampled before
the clock starts (one action dict per step, built in advance), no rendering, resetting
when the episode ends (MPE2's default 25-cycle episodes; our 1500-step horizon), the reset
time counted. Every step of ours runs the full simulation: kinematics, target, sensors
and the EIF predict + fuse of all N = 4 UAVs' scans (``action_repeat = 1``).

    python benchmarks/bench_parallel.py [--quick]
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402
import numpy as np  # noqa: E402

NAME = "parallel"
SCENARIO = "paper-4uav"
GOAL_RATE = 5_000.0  # env steps/s
GOAL_RATIO = 5.0  # x MPE2 in the same run (issue 24 target 1)


def make_ours(steps: int, seed: int = 0):
    import uavtrack_env

    env = uavtrack_env.parallel_env(SCENARIO)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    agents = list(env.possible_agents)
    acts = rng.uniform(-1.0, 1.0, (steps, len(agents), 2)).astype(np.float32)
    plan = [{a: acts[k, i] for i, a in enumerate(agents)} for k in range(steps)]

    def run():
        for d in plan:
            _, _, term, trunc, _ = env.step(d)
            if not env.agents:
                env.reset()
        return steps

    return env, run


def make_mpe2(steps: int, seed: int = 0):
    simple_spread_v3 = common.simple_spread()  # v3 or v4, whichever mpe2 provides

    env = simple_spread_v3.parallel_env(N=3, continuous_actions=True)
    env.reset(seed=seed)
    agents = list(env.possible_agents)
    rng = np.random.default_rng(seed)
    space = env.action_space(agents[0])  # Box(0, 1, (5,)) for every agent
    acts = rng.uniform(space.low, space.high, (steps, len(agents), *space.shape)).astype(np.float32)
    plan = [{a: acts[k, i] for i, a in enumerate(agents)} for k in range(steps)]

    def run():
        for d in plan:
            env.step(d)
            if not env.agents:
                env.reset()
        return steps

    return env, run


def main(argv=None) -> dict:
    args = common.parser(__doc__.splitlines()[0]).parse_args(argv)
    rounds = common.repeats(args)
    steps = 300 if args.quick else 2000
    info = common.machine_info()
    ours_env, ours = make_ours(steps)
    cases = {"uavtrack": ours}
    peer_note = None
    try:
        _, mpe = make_mpe2(steps)
        cases["mpe2"] = mpe
    except ImportError as e:
        if common.peers_required():
            raise
        peer_note = f"mpe2 not installed ({e}); `make bench` installs it via the [bench] extra"
    res = common.interleaved(cases, rounds, warmup=1)
    ours_r = res["uavtrack"]
    out = {
        "name": NAME,
        "machine": info,
        "rounds": rounds,
        "steps_per_round": steps,
        "ours": {
            "env": f'uavtrack_env.parallel_env("{SCENARIO}")',
            "n_agents": ours_env.scenario.n_uavs,
            "action_repeat": ours_env.scenario.action_repeat,
            "eif_fusion_every_step": True,
            "env_steps_per_s": ours_r,
        },
        "targets": {"rate": common.target(ours_r["median"], GOAL_RATE, unit="env steps/s")},
    }
    rows = [
        [
            "uavtrack paper-4uav (N=4)",
            common.fmt(ours_r["median"]),
            common.fmt(ours_r["min"]),
            common.fmt(ours_r["max"]),
        ]
    ]
    if "mpe2" in res:
        pr = res["mpe2"]
        rt = common.ratio(ours_r, pr)
        out["peer"] = {
            "env": "mpe2.simple_spread_v3.parallel_env(N=3, continuous_actions=True)",
            "n_agents": 3,
            "env_steps_per_s": pr,
        }
        out["ratio"] = rt
        out["targets"]["ratio"] = common.target(rt["median"], GOAL_RATIO, unit="x MPE2")
        rows.append(
            ["mpe2 simple_spread_v3 (N=3)", common.fmt(pr["median"]), common.fmt(pr["min"]), common.fmt(pr["max"])]
        )
    else:
        out["peer"] = {"skipped": peer_note}
    print(f"Figure 1: single-env PettingZoo step rate ({rounds} rounds x {steps} steps, median)")
    print(common.table(["env", "env steps/s", "min", "max"], rows))
    if "ratio" in out:
        print(f"ratio uavtrack / mpe2: {out['ratio']['median']:.2f}x (target >= {GOAL_RATIO}x)")
    print(f"target >= {GOAL_RATE:,.0f} env steps/s: {'met' if out['targets']['rate']['met'] else 'MISSED'}")
    missed = not all(t["met"] for t in out["targets"].values())
    if missed and not args.no_profile:
        _, prof_run = make_ours(300 if args.quick else 1500, seed=1)
        out["profile"] = common.profile(prof_run, text_path=common.results_dir(args) / f"{NAME}_profile.txt")
        common.print_profile(out["profile"], f"{SCENARIO} parallel_env.step")
    path = common.write_json(NAME, out, args)
    print(f"wrote {path}")
    return out


if __name__ == "__main__":
    main()
