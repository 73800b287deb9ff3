"""The benchmark suite's wall time (issue 24 targets 2 and 4): ``python -m baselines.leaderboard
--suite --episodes 200`` (every task, the scripted policies and the shipped model), timed.

It takes about 20 minutes on 2 cores, so ``make bench`` does not run it: run it on a quiet
machine with ``make_results.py --only suite`` (or this script), or record a wall time measured
elsewhere with ``--record SECONDS``; RESULTS.md shows whichever ``results/suite.json`` holds.

    python benchmarks/bench_suite.py [--episodes 200] [--workers 2]
    python benchmarks/bench_suite.py --record 1368 --note "lead's run, load ~1"
    python benchmarks/bench_suite.py --quick        # 2 episodes a task: checks the command works
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402

NAME = "suite"
EPISODES = 200
GOAL_S = 15 * 60  # issue 24 target 2: the suite in at most 15 minutes on 2 cores


def command(episodes: int, workers: int, out: str) -> list[str]:
    """The suite's command line (figures off: the timing is of the evaluation, not of matplotlib)."""
    return [
        sys.executable,
        "-m",
        "baselines.leaderboard",
        "--suite",
        "--episodes",
        str(episodes),
        "--workers",
        str(workers),
        "--no-figures",
        "--out",
        out,
    ]


def main(argv=None) -> dict:
    p = common.parser(__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=None, help=f"episodes a task (default {EPISODES}; 2 with --quick)")
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--record", type=float, default=None, help="record this wall time [s] instead of running the suite")
    p.add_argument("--note", default="", help="how the recorded run was made (machine, load)")
    args = p.parse_args(argv)
    episodes = args.episodes or (2 if args.quick else EPISODES)
    if episodes < 1 or args.workers < 1:
        p.error(f"--episodes and --workers must be positive, got {episodes} and {args.workers}")
    if args.record is not None and not args.record > 0:
        p.error(f"--record must be a positive number of seconds, got {args.record}")
    info = common.machine_info()
    with tempfile.TemporaryDirectory() as tmp:
        cmd = command(episodes, args.workers, tmp)
        shown = " ".join(["python", *cmd[1:-2]])
        if args.record is not None:
            wall, rc, how = float(args.record), 0, "recorded"
        else:
            print(f"running: {shown}", flush=True)
            t0 = time.perf_counter()
            rc = subprocess.call(cmd, cwd=common.ROOT)
            wall, how = time.perf_counter() - t0, "timed by bench_suite.py"
    out = {
        "name": NAME,
        "machine": info,
        "command": shown,
        "episodes": episodes,
        "workers": args.workers,
        "wall_s": wall,
        "returncode": rc,
        "how": how,
        "note": args.note,
        "targets": {},
    }
    if episodes == EPISODES and rc == 0:
        out["targets"]["wall"] = common.target(wall, GOAL_S, higher_is_better=False, unit="s")
    print(f"{shown}: {wall:.0f} s ({wall / 60:.1f} min), exit {rc} ({how})")
    path = common.write_json(NAME, out, args)
    print(f"wrote {path}")
    if rc != 0:
        sys.exit(rc)
    return out


if __name__ == "__main__":
    main()
