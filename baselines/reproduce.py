"""Reproduce the paper's experiments with this code and write the reproduction page.

    python -m baselines.reproduce --out docs         # the committed docs/results.md (200 trials each)
    python -m baselines.reproduce --episodes 20      # a faster look, into out/reproduce/

§5.1 feedback guidance vs RHO (geometry, entropy, latency) for 2/3/4 UAVs; §5.2 feedback
guidance vs LGVF (position/velocity RMSE over several approach windows) for 2/3/4 UAVs;
§5.3 the manoeuvring target (the Fig. 22(b) velocity-error rise and a σ²_a sensitivity
against filter consistency). One claims table at the top sets each paper claim beside our
figure with its 95 % confidence interval. Every policy runs the same seeds, so comparisons
are paired per seed. Every number on the page comes from one run of this command; the
paper's own numbers are quoted as the paper's (its exact set-up is lost).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from uavtrack_env import plugins

from .leaderboard import int_at_least

DEFAULT_OUT = "out/reproduce"


# -- command line ----------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    """The command-line parser (every option with its default)."""
    p = argparse.ArgumentParser(
        prog="python -m baselines.reproduce",
        description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument(
        "--episodes",
        type=int_at_least(1, "--episodes"),
        default=200,
        help="Monte Carlo trials per policy and scenario (the paper: 200)",
    )
    p.add_argument(
        "--seed",
        type=int_at_least(0, "--seed"),
        default=0,
        help="first seed; trials use seed, seed+1, ... (the same for every policy)",
    )
    p.add_argument(
        "--workers", type=int_at_least(1, "--workers"), default=None, help="worker processes (None: all cores)"
    )
    p.add_argument(
        "--backend",
        choices=["serial", "process"],
        default="process",
        help="serial (one process) or process (a local pool)",
    )
    p.add_argument(
        "--out",
        default=DEFAULT_OUT,
        help="output folder for results.md, results.json and figures/; `--out docs` regenerates the committed page",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    plugins.add_plugin_argument(p)
    return p


def main(argv=None) -> Path:
    """Run the experiments (``baselines.experiments``) and write the page; returns its path."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = plugins.parse_args(build_parser(), argv)
    # the experiments (numba kernels, scipy, matplotlib) load only now, after the arguments parsed
    from . import experiments as ex
    from .atomic import write_json, write_text

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise SystemExit(f"--out {args.out!r} exists and is not a folder")
    seeds = list(range(args.seed, args.seed + args.episodes))
    runs = ex.plan()
    t0 = time.perf_counter()
    res = ex.execute(runs, seeds, args.backend, args.workers, not args.no_progress)
    by_key = {r.key: r for r in runs}
    arrivals = {
        f"{sc}/{p}": ex.arrival_times(by_key[f"{sc}/{p}"], seeds) for sc in ex.PAPER for p in ("feedback", "lgvf")
    }
    wall = time.perf_counter() - t0
    command = ("python -m baselines.reproduce " + " ".join(argv)).strip()
    md, data = ex.page(res, seeds, arrivals, wall, command, args)
    doc = write_text(out / "results.md", md)
    write_json(out / "results.json", data)
    print(f"wrote {doc} ({wall:.0f} s)")
    return doc


if __name__ == "__main__":
    main()
