"""Before and after, in the same run: this checkout against an earlier commit, round by round.

The figures of record of two different runs cannot be compared on a shared machine (the
peers themselves drift by 1.5x between runs here). So this script checks the baseline commit
out into a temporary git worktree and times both trees in alternating rounds, each round in a
fresh interpreter with that tree first on ``sys.path`` (numba caches are per tree):

- ``parallel_env("paper-4uav")`` env steps/s (random pre-sampled actions, resets counted),
- ``vector_env(1024, "paper-4uav")`` env steps/s,
- ``vector_env(16, "random-2uav", action_repeat=10)`` env steps/s, the PPO training env,
- feedback and LGVF decision latency at N = 4 (median µs of ``act_batch`` along an episode).

    python benchmarks/bench_before_after.py [--baseline a7ae9d8] [--quick]
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402

NAME = "before_after"
BASELINE = "a7ae9d8"  # the last benchmark run of record before the compiled step kernel

# One round in a fresh interpreter: prints {figure: value}. Only API both trees share.
ROUND = r"""
import json, sys, time
sys.path.insert(0, sys.argv[1])
import numpy as np
import uavtrack_env, baselines
quick = sys.argv[2] == "1"
out = {}
rng = np.random.default_rng(0)

env = uavtrack_env.parallel_env("paper-4uav")
env.reset(seed=0)
n = 300 if quick else 2000
acts = rng.uniform(-1, 1, (n, 4, 2)).astype(np.float32)
for i in range(50):
    env.step({a: acts[i, j] for j, a in enumerate(env.possible_agents)})
t0 = time.perf_counter()
for i in range(n):
    if not env.agents:
        env.reset()
    env.step({a: acts[i, j] for j, a in enumerate(env.possible_agents)})
out["parallel_env paper-4uav, env steps/s"] = n / (time.perf_counter() - t0)

for label, B, kw, steps in (("vector_env(1024) paper-4uav, env steps/s", 1024, {}, 10 if quick else 40),
                            ("vector_env(16) random-2uav x10 (PPO's env), env steps/s", 16,
                             {"scenario": "random-2uav", "action_repeat": 10}, 30 if quick else 150)):
    kw = {"scenario": "paper-4uav", **kw}
    v = uavtrack_env.vector_env(B, seed=0, **kw)
    v.reset()
    a = rng.uniform(-1, 1, (B * v.n_agents, 2)).astype(np.float32)
    v.step(a)
    t0 = time.perf_counter()
    for _ in range(steps):
        v.step(a)
    out[label] = B * steps * kw.get("action_repeat", 1) / (time.perf_counter() - t0)

for name in ("feedback", "lgvf"):
    env = uavtrack_env.parallel_env("paper-4uav")
    env.reset(seed=0)
    pol = baselines.make_policy(name, env)
    pol.reset(0)
    lat = []
    for k in range(150 if quick else 750):
        team = env.world.team()
        t0 = time.perf_counter()
        act = pol.act_batch(team, None)
        lat.append(time.perf_counter() - t0)
        env.step({ag: np.asarray(act[0][i], np.float32) for i, ag in enumerate(env.possible_agents)})
    out[f"{name} N=4 latency, µs"] = 1e6 * float(np.median(lat[10:]))
print("RESULT " + json.dumps(out))
"""


def run_round(tree: Path, quick: bool) -> dict:
    """One round of every figure on ``tree`` in a fresh interpreter."""
    p = subprocess.run(
        [sys.executable, "-c", ROUND, str(tree), "1" if quick else "0"],
        capture_output=True,
        text=True,
        timeout=900,
        cwd=tree,
    )
    line = next((ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")), None)
    if p.returncode or line is None:
        raise RuntimeError(f"round on {tree} failed:\n{p.stderr[-2000:]}")
    return json.loads(line[len("RESULT ") :])


def main(argv=None) -> dict:
    p = common.parser(__doc__.splitlines()[0])
    p.add_argument("--baseline", default=BASELINE, help=f"commit to compare against (default {BASELINE})")
    args = p.parse_args(argv)
    rounds = common.repeats(args)
    info = common.machine_info()
    have = (
        subprocess.run(
            ["git", "cat-file", "-e", f"{args.baseline}^{{commit}}"], cwd=common.ROOT, capture_output=True
        ).returncode
        == 0
    )
    if not have:  # e.g. a shallow clone
        print(f"commit {args.baseline} is not in this clone (shallow?): before/after skipped")
        return {}
    with tempfile.TemporaryDirectory(prefix="uavtrack_before_") as tmp:
        old = Path(tmp) / "tree"
        subprocess.run(
            ["git", "worktree", "add", "--detach", "-q", str(old), args.baseline], cwd=common.ROOT, check=True
        )
        try:
            trees = {"before": old, "after": common.ROOT}
            samples: dict[str, dict[str, list[float]]] = {"before": {}, "after": {}}
            for k in trees:  # warm-up: compiles (and caches) each tree's kernels
                run_round(trees[k], quick=True)
            for r in range(rounds):
                for k in ("before", "after") if r % 2 == 0 else ("after", "before"):
                    for fig, v in run_round(trees[k], args.quick).items():
                        samples[k].setdefault(fig, []).append(v)
                print(f"  round {r + 1}/{rounds} done", flush=True)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(old)], cwd=common.ROOT, check=False)
    figures = {}
    for fig in samples["after"]:
        b, a = common.summary(samples["before"][fig]), common.summary(samples["after"][fig])
        per_round = [y / x for x, y in zip(b["samples"], a["samples"])]
        figures[fig] = {
            "before": b,
            "after": a,
            "change": common.summary(per_round),
            "higher_is_better": not fig.endswith("µs"),
        }
    out = {"name": NAME, "machine": info, "rounds": rounds, "baseline": args.baseline, "figures": figures}
    print(f"\nBefore ({args.baseline}) and after (this checkout), same run, {rounds} alternating rounds (medians)")
    rows = [
        [fig, common.fmt(f["before"]["median"]), common.fmt(f["after"]["median"]), f"{f['change']['median']:.2f}x"]
        for fig, f in figures.items()
    ]
    print(common.table(["figure", "before", "after", "after / before"], rows))
    path = common.write_json(NAME, out, args)
    print(f"wrote {path}")
    return out


if __name__ == "__main__":
    main()
