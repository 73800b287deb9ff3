"""Figure 7: the batched TorchRL env, torchrl_env(B, "paper-3uav") vs VMAS's own TorchRL env.

For each batch size B in 1, 64, 1024, 4096: ``uavtrack_env.torchrl_env(B, "paper-3uav")`` (3
UAVs in one group, one EIF fusion per env per step, auto-reset at the horizon; its default
``infos=True``, every info field of a step in the tensordict) against
``torchrl.envs.libs.vmas.VmasEnv("navigation", num_envs=B, n_agents=3, device="cpu",
continuous_actions=True)`` (VMAS's own TorchRL env; its episodes do not end under random
actions), both driven the way a TorchRL collector drives an env: ``env.step_and_maybe_reset(td)``
with the action written into the tensordict. Random actions in [-1, 1] are drawn before the
clock starts (a pool of 8, cycled). Rounds alternate between the two; medians over the rounds.
Env steps/s count one step of one env; agent steps/s multiply by its 3 agents (both sides).
Both run on torch threads 1 (``--torch-threads``) and our World on 1 thread (the torchrl env's
default).

Needs torchrl and vmas: the ``[marl]`` extra, in its own venv (``make test-marl`` builds
``.venv/marl``); ``make bench`` runs this script with ``.venv/marl/bin/python`` when it exists.

    .venv/marl/bin/python benchmarks/bench_torchrl.py [--quick] [--sizes 1 64]
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402

NAME = "torchrl"
SCENARIO = "paper-3uav"
N_AGENTS = 3
VMAS_SCENARIO = "navigation"
SIZES = (1, 64, 1024, 4096)
# steps per timed round (~0.2-2 s a round on 2 loaded cores)
STEPS = {
    "uavtrack": {1: 1000, 64: 400, 1024: 60, 4096: 20},
    "vmas": {1: 300, 64: 100, 1024: 20, 4096: 6},
}
QUICK_STEPS = {
    "uavtrack": {1: 50, 64: 20, 1024: 3, 4096: 2},
    "vmas": {1: 20, 64: 10, 1024: 2, 4096: 1},
}


def _driver(env, action_key, B: int, n_agents: int, steps: int, seed: int):
    """One timed chunk: ``steps`` calls of ``step_and_maybe_reset`` with pre-drawn actions."""
    import torch

    g = torch.Generator().manual_seed(seed)
    pool = [torch.rand(B, n_agents, 2, generator=g) * 2 - 1 for _ in range(min(steps, 8))]
    state = {"td": env.reset()}

    def run():
        td = state["td"]
        for k in range(steps):
            td.set(action_key, pool[k % len(pool)])
            _, td = env.step_and_maybe_reset(td)
        state["td"] = td
        return B * steps

    return run


def make_ours(B: int, steps: int, seed: int = 0):
    """Our batched TorchRL env, as ``uavtrack_env.torchrl_env`` builds it by default."""
    import uavtrack_env

    env = uavtrack_env.torchrl_env(B, SCENARIO, seed=seed)
    return _driver(env, ("uav", "action"), B, env.n_agents, steps, seed)


def make_vmas(B: int, steps: int, seed: int = 0):
    """VMAS's own TorchRL env on ``navigation`` with as many agents as ours."""
    from torchrl.envs.libs.vmas import VmasEnv

    env = VmasEnv(VMAS_SCENARIO, num_envs=B, device="cpu", continuous_actions=True, n_agents=N_AGENTS, seed=seed)
    return _driver(env, ("agents", "action"), B, N_AGENTS, steps, seed)


def main(argv=None) -> dict:
    p = common.parser(__doc__.splitlines()[0])
    p.add_argument(
        "--torch-threads", type=int, default=1, help="torch.set_num_threads for both envs (default 1; 0 = torch's)"
    )
    p.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    args = p.parse_args(argv)
    if any(b < 1 for b in args.sizes):
        p.error(f"--sizes must be positive integers, got {args.sizes}")
    rounds = common.repeats(args, default=5)
    steps = QUICK_STEPS if args.quick else STEPS
    import torch

    if args.torch_threads:
        torch.set_num_threads(args.torch_threads)
    info = common.machine_info()
    for pkg in ("torchrl", "tensordict", "vmas"):
        info["versions"][pkg] = common.version(pkg)
    notes = {}
    have_vmas = common.have_peer(("vmas", "torchrl.envs.libs.vmas"), "vmas", "it is in the [marl] extra", notes)
    sizes, results = [int(b) for b in args.sizes], {}
    for B in sizes:
        cases = {"uavtrack": make_ours(B, steps["uavtrack"].get(B, 10))}
        if have_vmas:
            cases["vmas"] = make_vmas(B, steps["vmas"].get(B, 5))
        res = common.interleaved(cases, rounds, warmup=1)
        row = {
            k: {
                "env_steps_per_s": r,
                "n_agents": N_AGENTS,
                "agent_steps_per_s": r["median"] * N_AGENTS,
                "steps_per_round": steps[k].get(B),
            }
            for k, r in res.items()
        }
        if "vmas" in res:
            row["ratio_vs_vmas"] = common.ratio(res["uavtrack"], res["vmas"])
        results[B] = row
        print(
            f"  B {B}: " + ", ".join(f"{k} {common.fmt(v['median'])} env steps/s" for k, v in res.items()),
            flush=True,
        )
    out = {
        "name": NAME,
        "machine": info,
        "rounds": rounds,
        "sizes": sizes,
        "scenario": SCENARIO,
        "vmas_scenario": VMAS_SCENARIO,
        "n_agents": N_AGENTS,
        "results": results,
        "notes": notes,
        "targets": {},
    }
    print(f"\nFigure 7: TorchRL envs ({rounds} rounds, median; agent steps/s = env steps/s x {N_AGENTS})")
    hdr = ["B", "uavtrack env/s", "agent/s"] + (["vmas env/s", "agent/s", "x vmas [min-max]"] if have_vmas else [])
    rows = []
    for B in sizes:
        r = results[B]
        row = [
            B,
            common.fmt(r["uavtrack"]["env_steps_per_s"]["median"]),
            common.fmt(r["uavtrack"]["agent_steps_per_s"]),
        ]
        if have_vmas:
            q = r["ratio_vs_vmas"]
            row += [
                common.fmt(r["vmas"]["env_steps_per_s"]["median"]),
                common.fmt(r["vmas"]["agent_steps_per_s"]),
                f"{q['median']:.2f} [{q['min']:.2f}-{q['max']:.2f}]",
            ]
        rows.append(row)
    print(common.table(hdr, rows))
    for k, v in notes.items():
        print(f"note: {k}: {v}")
    path = common.write_json(NAME, out, args)
    print(f"wrote {path}")
    return out


if __name__ == "__main__":
    main()
