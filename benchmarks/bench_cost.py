"""Table 8: the cost of one env-step, per env, beside its arithmetic floor (issue 24 target 4).

For B = 1, 256, 4096 envs and N = 2, 4 UAVs (``paper-2uav``, ``paper-4uav``; one thread):

- **kernel**: ``World.act`` on ``(B, N, 2)`` actions: its action check and the compiled step
  (motion, scans, the EIF predict and fusion, track management, reward), µs per env-step;
- **vector_env**: a full ``vector_env(B, threads=1).step`` (action checks, the kernel, the
  observations, the infos; auto-resets as they come), µs per env-step (``action_repeat`` is
  1 in both presets, so one step is one env-step);
- **floor**: a compiled loop doing only what no implementation of the model can skip per
  env-step: two 4x4 SPD inverses (the filter's predict and fusion, through the kernel's own
  ``filters.spd_inverse_one``), 2N Gaussian draws (range and bearing noise, the kernel's own
  ``rng.normal_into``) and N ``atan2`` (the bearings), µs per env-step.

Every case runs in alternating rounds; medians over the rounds. ``kernel / floor`` says how
far the step is from the floor, ``vector_env / kernel`` what the face adds.

    python benchmarks/bench_cost.py [--quick]
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402
import numpy as np  # noqa: E402

NAME = "cost"
SIZES = (1, 256, 4096)
TEAMS = {2: "paper-2uav", 4: "paper-4uav"}
STATE_DIM = 4  # the floor's matrices: the CV filter's (x, vx, y, vy)
# env-steps per timed round (~1-3 s a round on 2 loaded cores: a lone env's step costs ~10x
# a batched one's)
ENV_STEPS = {1: 20_000, 256: 100_000, 4096: 250_000}
QUICK_ENV_STEPS = {1: 2_000, 256: 5_000, 4096: 8_192}


def _floor_kernel():
    from numba import njit

    from uavtrack_env.models import filters, rng

    @njit(cache=True)
    def floor(A, keys, pos, n_steps, dims, scratch):
        # per env-step: 2 SPD inverses, 2N normals, N atan2; the sum keeps every result live;
        # scratch = (out, L, Linv) 4x4 and draws (2N,)
        out, L, Linv, draws = scratch
        acc = 0.0
        B, N = pos.shape[0], pos.shape[1]
        for s in range(n_steps):
            for b in range(B):
                filters.spd_inverse_one(dims, A[b], out, L, Linv)
                acc += out[0, 0]
                filters.spd_inverse_one(dims, out, A[b], L, Linv)
                acc += A[b, 1, 1]
                rng.normal_into(keys[b], np.uint64(s), draws)
                for i in range(N):
                    acc += np.arctan2(pos[b, i, 1] + draws[2 * i], pos[b, i, 0] + draws[2 * i + 1])
        return acc

    return floor, filters.dims(STATE_DIM)


def make_floor(B: int, N: int, n_steps: int, seed: int = 0):
    """The floor loop on B random SPD 4x4 matrices and N UAV positions per env."""
    floor, dims = _floor_kernel()
    g = np.random.default_rng(seed)
    M = g.normal(size=(B, STATE_DIM, STATE_DIM))
    A = M @ np.swapaxes(M, 1, 2) + STATE_DIM * np.eye(STATE_DIM)  # well conditioned: never repaired
    keys = g.integers(1, 2**63, B, dtype=np.uint64)
    pos = g.normal(scale=1e4, size=(B, N, 2))
    scratch = tuple(np.empty((STATE_DIM, STATE_DIM)) for _ in range(3)) + (np.empty(2 * N),)

    def run():
        floor(A, keys, pos, n_steps, dims, scratch)
        return B * n_steps

    return run


def make_kernel(B: int, N: int, n_steps: int, seed: int = 0):
    """``World.act`` alone, on one thread (a new episode where the horizon is reached)."""
    from uavtrack_env import scenarios
    from uavtrack_env.world import World

    w = World(scenarios.get(TEAMS[N]), B, threads=1)
    w.reset(seeds=list(range(seed, seed + B)))
    acts = [np.random.default_rng(seed + k).uniform(-1, 1, (B, N, 2)) for k in range(8)]

    def run():
        for k in range(n_steps):
            w.act(acts[k % 8])
            if w.t[0] >= w.scenario.n_steps:
                w.reset()
        return B * n_steps

    return run


def make_vector(B: int, N: int, n_steps: int, seed: int = 0):
    """``vector_env(B, threads=1).step``, as a learner calls it."""
    import uavtrack_env

    venv = uavtrack_env.vector_env(B, TEAMS[N], seed=seed, threads=1)
    venv.reset()
    acts = [np.random.default_rng(seed + k).uniform(-1, 1, (B * N, 2)).astype(np.float32) for k in range(8)]

    def run():
        for k in range(n_steps):
            venv.step(acts[k % 8])
        return B * n_steps

    return run


def main(argv=None) -> dict:
    p = common.parser(__doc__.splitlines()[0])
    args = p.parse_args(argv)
    rounds = common.repeats(args, default=5)
    total = QUICK_ENV_STEPS if args.quick else ENV_STEPS
    info = common.machine_info()
    results = {}
    for N in TEAMS:
        for B in SIZES:
            n_steps = max(1, total.get(B, 100_000) // B)
            cases = {
                "floor": make_floor(B, N, n_steps),
                "kernel": make_kernel(B, N, n_steps),
                "vector_env": make_vector(B, N, n_steps),
            }
            res = common.interleaved(cases, rounds, warmup=1)
            row = {k: {"us_per_env_step": 1e6 / r["median"], "env_steps_per_s": r} for k, r in res.items()}
            # per-round ratios of costs = inverse ratios of rates
            row["kernel_over_floor"] = common.ratio(res["floor"], res["kernel"])
            row["vector_over_kernel"] = common.ratio(res["kernel"], res["vector_env"])
            row["steps_per_round"] = n_steps
            results[f"N{N}_B{B}"] = {"n_uavs": N, "n_envs": B, "scenario": TEAMS[N], **row}
            print(
                f"  N {N}, B {B}: "
                + ", ".join(f"{k} {row[k]['us_per_env_step']:.2f} us" for k in cases)
                + f"; kernel/floor {row['kernel_over_floor']['median']:.2f}",
                flush=True,
            )
    out = {"name": NAME, "machine": info, "rounds": rounds, "results": results, "threads": 1, "targets": {}}
    print(f"\nTable 8: µs per env-step, one thread ({rounds} rounds, medians)")
    hdr = ["N", "B", "floor", "kernel", "vector_env", "kernel/floor", "vector/kernel"]
    rows = [
        [
            r["n_uavs"],
            r["n_envs"],
            f"{r['floor']['us_per_env_step']:.2f}",
            f"{r['kernel']['us_per_env_step']:.2f}",
            f"{r['vector_env']['us_per_env_step']:.2f}",
            f"{r['kernel_over_floor']['median']:.2f}",
            f"{r['vector_over_kernel']['median']:.2f}",
        ]
        for r in results.values()
    ]
    print(common.table(hdr, rows))
    path = common.write_json(NAME, out, args)
    print(f"wrote {path}")
    return out


if __name__ == "__main__":
    main()
