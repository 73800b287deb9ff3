"""The cost of a network (issue 25): agent-steps/s of the batched step at 4096 envs, N = 4.

Four cases of ``World(paper-4uav)`` stepped side by side in alternating rounds, the same
random actions (sampled before the clock): the perfect network (one fused filter, today's
path), a lossy one (``p_link`` 0.5: a filter per UAV, each fusing the scans delivered to it),
a lossy one cut by range (``comm_range`` 40 km) and a lossy one with a 3-step delay (the exact
re-run: d + 1 filter steps per UAV and step, docs/model.md §8.3). The goal: a lossy network
costs at most 2x the perfect step.

    python benchmarks/bench_network.py [--quick] [--envs 4096]
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402
import numpy as np  # noqa: E402

NAME = "network"
SCENARIO = "paper-4uav"
N_AGENTS = 4
CASES = {
    "perfect": {},
    "lossy": {"p_link": 0.5},
    "lossy, 40 km": {"p_link": 0.5, "comm_range": 40e3},
    "lossy, delay 3": {"p_link": 0.5, "comm_delay": 3},
}
GOAL_COST = 2.0  # the lossy step's time over the perfect one's, at most (issue 25)


def make_case(overrides: dict, B: int, steps: int, seed: int = 0):
    """A callable stepping a fresh ``World`` of ``B`` envs ``steps`` steps (resetting before the
    horizon, outside the clock's units) and returning the agent steps it took."""
    from uavtrack_env import scenarios
    from uavtrack_env.world import World

    sc = scenarios.get(SCENARIO, **overrides)
    w = World(sc, num_envs=B, threads=1)
    w.reset(seeds=list(range(seed, seed + B)))
    rng = np.random.default_rng(seed)
    turn, speed = rng.uniform(-1, 1, (steps, B, N_AGENTS)), rng.uniform(0, 1, (steps, B, N_AGENTS))

    def run():
        if w.t[0] + steps >= sc.n_steps:
            w.reset(seeds=list(range(seed, seed + B)))
        for k in range(steps):
            w.step(turn[k], speed[k])
        return steps * B * N_AGENTS

    return run


def parse_args(argv, description: str):
    """``(args, num_envs)``: common's options and ``--envs`` (64 envs with ``--quick``), which the
    network benchmarks share."""
    p = common.parser(description)
    p.add_argument("--envs", type=int, default=4096, help="num_envs of every case (default 4096)")
    args = p.parse_args(argv)
    return args, 64 if args.quick else args.envs


def main(argv=None) -> dict:
    """Run the cases, print the table and write ``results/network.json``."""
    args, B = parse_args(argv, __doc__.splitlines()[0])
    steps = 3 if args.quick else 20
    rates = common.interleaved(
        {name: make_case(ov, B, steps) for name, ov in CASES.items()}, rounds=common.repeats(args, 5)
    )
    perfect = rates["perfect"]
    cost = {n: common.ratio(perfect, r) for n, r in rates.items()}  # time of a step over the perfect one's
    out = {
        "scenario": SCENARIO,
        "num_envs": B,
        "n_agents": N_AGENTS,
        "steps_per_round": steps,
        "cases": {n: {"overrides": CASES[n], "agent_steps_per_s": rates[n], "cost_x_perfect": cost[n]} for n in CASES},
        "targets": {
            n: common.target(cost[n]["median"], GOAL_COST, higher_is_better=False) for n in CASES if n != "perfect"
        },
        "machine": common.machine_info(),
    }
    rows = [[n, common.fmt(r["median"]), f"{cost[n]['median']:.2f}x"] for n, r in rates.items()]
    print(common.table(["case", "agent steps/s", "time x perfect"], rows))
    common.write_json(NAME, out, args)
    return out


if __name__ == "__main__":
    main()
