"""Figure 2: batched throughput, vector_env(B, "paper-4uav") vs VMAS navigation (and JaxMARL).

For each num_envs B in 1, 64, 1024, 4096: our SB3 VecEnv (N = 4 UAVs, one EIF fusion per
env per step, auto-reset at the 1500-step horizon) against VMAS ``navigation`` on the CPU
with the same B and n_agents = 4 (no resets inside the timed loop: its episodes do not end
under random actions), and, where an interpreter with ``jaxmarl`` is found, JaxMARL's MPE
simple_spread_v3 (3 agents, continuous actions) under ``jax.vmap`` + ``lax.scan``
(jit-compiled; auto-resets every 25 steps as JaxMARL does). Random actions are sampled
before the clock starts. Rounds alternate between the engines; medians over the rounds.
Ours is ``vector_env(B)`` as a user gets it: its default ``threads=None`` runs one thread
below 2048 envs and one per 1024 envs above, up to numba's thread count (2 here); where that
is more than one, ``vector_env(B, threads=1)`` is timed too, as an extra column. VMAS runs
on torch threads 1 (see ``--torch-threads``); JaxMARL on XLA's own CPU threads.

JaxMARL pins conflict with this project's (it wants gymnasium < 1.4), so it is looked for,
in order, at ``--jax-python``, ``$JAXMARL_PYTHON``, ``.venv/jax/bin/python`` and this
interpreter; see benchmarks/README.md to set one up.

    python benchmarks/bench_vector.py [--quick] [--jax-python PATH]
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402
import numpy as np  # noqa: E402

NAME = "vector"
SCENARIO = "paper-4uav"
N_AGENTS = 4
SIZES = (1, 64, 1024, 4096)
GOAL_AGENT_STEPS = 1_000_000.0  # agent steps/s at 4096 envs, N = 4
GOAL_JAX_RATIO = 2.0  # x JaxMARL's agent steps/s at 4096 envs, in the same run (issue 24)
# steps per timed round (chosen for ~0.2-2 s per round on 2 cores)
STEPS = {
    "uavtrack": {1: 2000, 64: 800, 1024: 100, 4096: 30},
    "vmas": {1: 200, 64: 50, 1024: 10, 4096: 5},
    "jaxmarl": {1: 10000, 64: 2000, 1024: 100, 4096: 50},
}
QUICK_STEPS = {
    "uavtrack": {1: 100, 64: 20, 1024: 3, 4096: 2},
    "vmas": {1: 20, 64: 5, 1024: 2, 4096: 1},
    "jaxmarl": {1: 100, 64: 50, 1024: 10, 4096: 5},
}


def make_ours(B: int, steps: int, seed: int = 0, threads: int | None = None):
    import uavtrack_env

    venv = uavtrack_env.vector_env(B, SCENARIO, seed=seed, threads=threads)
    venv.reset()
    rng = np.random.default_rng(seed)
    pool = [rng.uniform(-1.0, 1.0, (B * N_AGENTS, 2)).astype(np.float32) for _ in range(min(steps, 8))]

    def run():
        for k in range(steps):
            venv.step(pool[k % len(pool)])
        return B * steps

    return run


def make_vmas(B: int, steps: int, seed: int = 0):
    import torch
    import vmas

    env = vmas.make_env("navigation", num_envs=B, device="cpu", continuous_actions=True, n_agents=N_AGENTS, seed=seed)
    env.reset()
    g = torch.Generator().manual_seed(seed)
    n = len(env.agents)
    pool = [[torch.rand(B, 2, generator=g) * 2 - 1 for _ in range(n)] for _ in range(min(steps, 8))]

    def run():
        with torch.no_grad():
            for k in range(steps):
                env.step(pool[k % len(pool)])
        return B * steps

    return run, n


# -- JaxMARL in its own interpreter ------------------------------------------------------
def find_jax_python(explicit: str | None) -> tuple[str | None, str]:
    """An interpreter with jaxmarl, and how it was found (or why none was)."""
    cands = [
        (explicit, "--jax-python"),
        (os.environ.get("JAXMARL_PYTHON"), "$JAXMARL_PYTHON"),
        (str(common.ROOT / ".venv" / "jax" / "bin" / "python"), ".venv/jax (made by make bench)"),
    ]
    for path, how in cands:
        if path and Path(path).exists():
            return path, how
    if importlib.util.find_spec("jaxmarl") is not None:
        return sys.executable, "this interpreter"
    return None, (
        "no interpreter with jaxmarl: pass --jax-python, set $JAXMARL_PYTHON or create "
        ".venv/jax (`make bench` tries; see benchmarks/README.md)"
    )


class JaxWorker:
    def __init__(self, python: str):
        self.log = open(Path(tempfile.gettempdir()) / "uavtrack_jaxmarl_worker.log", "w")  # its stderr
        env = {**os.environ, "JAX_PLATFORMS": "cpu"}
        self.p = subprocess.Popen(
            [python, str(common.HERE / "jaxmarl_worker.py")],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self.log,
            text=True,
            env=env,
        )

    def call(self, **msg) -> dict:
        self.p.stdin.write(json.dumps(msg) + "\n")
        self.p.stdin.flush()
        while True:  # skip anything a library printed on stdout
            line = self.p.stdout.readline()
            if not line:
                raise RuntimeError(f"jaxmarl worker died (see {self.log.name})")
            if line.startswith("{"):
                return json.loads(line)

    def case(self, B: int, steps: int):
        def run():
            r = self.call(cmd="run", num_envs=B, steps=steps)
            return r["env_steps"], r["seconds"]

        return run

    def close(self):
        try:
            self.p.stdin.write(json.dumps({"cmd": "quit"}) + "\n")
            self.p.stdin.flush()
            self.p.wait(timeout=30)
        except Exception:  # noqa: BLE001
            self.p.kill()
        self.log.close()


def main(argv=None) -> dict:
    p = common.parser(__doc__.splitlines()[0])
    p.add_argument("--jax-python", default=None, help="an interpreter with jaxmarl installed")
    p.add_argument("--no-jax", action="store_true", help="skip JaxMARL")
    p.add_argument(
        "--torch-threads",
        type=int,
        default=1,
        help="torch.set_num_threads for VMAS (default 1: "
        "on 2 shared cores 2 threads run VMAS several times slower; 0 = torch's default)",
    )
    p.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    args = p.parse_args(argv)
    # 7 rounds: on this shared machine a round now and then runs at half speed, and the curve
    # compares medians across sizes
    rounds = common.repeats(args, default=7)
    steps = QUICK_STEPS if args.quick else STEPS
    if args.torch_threads:
        import torch

        torch.set_num_threads(args.torch_threads)
    info = common.machine_info()
    notes = {}
    have_vmas = common.have_peer(("vmas",), "vmas", "`make bench` installs it via the [bench] extra", notes)
    jax = None
    if args.no_jax:
        notes["jaxmarl"] = "skipped (--no-jax)"
    else:
        py, how = find_jax_python(args.jax_python)
        if py is None:
            notes["jaxmarl"] = how
        else:
            try:
                jax = JaxWorker(py)
                jinfo = jax.call(cmd="info")
                info["versions"]["jax"], info["versions"]["jaxmarl"] = jinfo["jax"], jinfo["jaxmarl"]
                shown = Path(py)
                if shown.is_absolute() and shown.is_relative_to(common.ROOT):
                    shown = shown.relative_to(common.ROOT)
                info["jaxmarl_worker"] = {"python": str(shown), "found_by": how, **jinfo}
            except Exception as e:  # noqa: BLE001
                notes["jaxmarl"] = f"jaxmarl worker at {py} failed to start: {e}"
                jax = None
    sizes, results = [int(b) for b in args.sizes], {}
    from uavtrack_env.world import auto_threads

    for B in sizes:
        cases = {"uavtrack": make_ours(B, steps["uavtrack"].get(B, 10))}
        agents = {"uavtrack": N_AGENTS}
        if auto_threads(B) > 1:  # the same env on one thread (an extra column; the comparisons use the default)
            cases["uavtrack_threads1"] = make_ours(B, steps["uavtrack"].get(B, 10), threads=1)
            agents["uavtrack_threads1"] = N_AGENTS
        if have_vmas:
            cases["vmas"], agents["vmas"] = make_vmas(B, steps["vmas"].get(B, 5))
        if jax is not None:
            cases["jaxmarl"], agents["jaxmarl"] = jax.case(B, steps["jaxmarl"].get(B, 50)), 3
        res = common.interleaved(cases, rounds, warmup=1)
        row = {
            k: {
                "env_steps_per_s": r,
                "n_agents": agents[k],
                "agent_steps_per_s": r["median"] * agents[k],
                "steps_per_round": steps.get(k, steps["uavtrack"]).get(B),
            }
            for k, r in res.items()
        }
        row["uavtrack"]["threads"] = auto_threads(B)
        if "uavtrack_threads1" in res:
            row["uavtrack_threads1"]["threads"] = 1
        if "vmas" in res:
            row["ratio_vs_vmas"] = common.ratio(res["uavtrack"], res["vmas"])
        if "jaxmarl" in res:  # agent steps: N = 4 vs 3 agents
            for ours, key in (
                ("uavtrack", "agent_ratio_vs_jaxmarl"),
                ("uavtrack_threads1", "agent_ratio_vs_jaxmarl_1thread"),
            ):
                if ours in res:
                    r = common.ratio(res[ours], res["jaxmarl"])
                    row[key] = {
                        k: (v * N_AGENTS / 3 if k != "samples" else [x * N_AGENTS / 3 for x in v]) for k, v in r.items()
                    }
        results[B] = row
        print(
            f"  num_envs {B}: "
            + ", ".join(
                f"{k} {common.fmt(v['agent_steps_per_s'])} agent steps/s"
                for k, v in row.items()
                if "agent_steps_per_s" in v
            ),
            flush=True,
        )
    if jax is not None:
        jax.close()
    ours_curve = [results[B]["uavtrack"]["env_steps_per_s"]["median"] for B in sizes]
    rising = all(b > a for a, b in zip(ours_curve, ours_curve[1:]))
    out = {
        "name": NAME,
        "machine": info,
        "rounds": rounds,
        "sizes": sizes,
        "results": results,
        "notes": notes,
        "rising_to_largest": rising,
        "targets": {},
    }
    if 4096 in results:
        out["targets"]["agent_steps_4096"] = common.target(
            results[4096]["uavtrack"]["agent_steps_per_s"], GOAL_AGENT_STEPS, unit="agent steps/s"
        )
        if "agent_ratio_vs_jaxmarl" in results[4096]:
            out["targets"]["jaxmarl_ratio_4096"] = common.target(
                results[4096]["agent_ratio_vs_jaxmarl"]["median"], GOAL_JAX_RATIO, unit="x JaxMARL agent steps/s"
            )
    out["targets"]["rising"] = {
        "goal": "rate rises with num_envs up to the largest",
        "value": rising,
        "met": rising,
        "curve_env_steps_per_s": ours_curve,
    }
    print(f"\nFigure 2: batched throughput ({rounds} rounds, median env steps/s; agent steps/s = x agents)")
    hdr = ["num_envs", "threads", "uavtrack env/s", "agent/s", "1 thread env/s"]
    if have_vmas:
        hdr += ["vmas env/s", "agent/s", "x vmas"]
    if jax is not None:
        hdr += ["jaxmarl env/s", "agent/s", "x jax (agent)"]
    rows = []
    for B in sizes:
        r = results[B]
        row = [
            B,
            r["uavtrack"]["threads"],
            common.fmt(r["uavtrack"]["env_steps_per_s"]["median"]),
            common.fmt(r["uavtrack"]["agent_steps_per_s"]),
            common.fmt(r["uavtrack_threads1"]["env_steps_per_s"]["median"]) if "uavtrack_threads1" in r else "-",
        ]
        if have_vmas:
            row += [
                common.fmt(r["vmas"]["env_steps_per_s"]["median"]),
                common.fmt(r["vmas"]["agent_steps_per_s"]),
                f"{r['ratio_vs_vmas']['median']:.2f}",
            ]
        if jax is not None:
            row += [
                common.fmt(r["jaxmarl"]["env_steps_per_s"]["median"]),
                common.fmt(r["jaxmarl"]["agent_steps_per_s"]),
                f"{r['agent_ratio_vs_jaxmarl']['median']:.2f}",
            ]
        rows.append(row)
    print(common.table(hdr, rows))
    for k, v in notes.items():
        print(f"note: {k}: {v}")
    t = out["targets"].get("agent_steps_4096")
    if t:
        print(f"target >= {GOAL_AGENT_STEPS:,.0f} agent steps/s at 4096 envs: {'met' if t['met'] else 'MISSED'}")
    t = out["targets"].get("jaxmarl_ratio_4096")
    if t:
        one = results[4096].get("agent_ratio_vs_jaxmarl_1thread")
        extra = f"; 1 thread: {one['median']:.2f}x" if one else ""
        print(
            f"target >= {GOAL_JAX_RATIO:.1f}x JaxMARL agent steps/s at 4096 envs: {t['value']:.2f}x "
            f"{'met' if t['met'] else 'MISSED'}{extra}"
        )
    print(f"curve rising to {sizes[-1]}: {'yes' if rising else 'NO'}")
    missed = not all(t["met"] for t in out["targets"].values())
    if missed and not args.no_profile:
        B = max(sizes)
        prof_run = make_ours(B, 3 if args.quick else 10, seed=1)
        out["profile"] = common.profile(prof_run, text_path=common.results_dir(args) / f"{NAME}_profile.txt")
        if out["profile"]:  # None where pyinstrument is not installed
            out["profile"]["num_envs"] = B
        common.print_profile(out["profile"], f"vector_env({B}).step")
    path = common.write_json(NAME, out, args)
    print(f"wrote {path}")
    return out


if __name__ == "__main__":
    main()
