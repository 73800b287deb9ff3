"""Figure 5: wall time of the whole paper reproduction, ``python -m baselines.reproduce``.

Runs the reproduction as a subprocess with its defaults (200 Monte Carlo trials per policy
and scenario, a process pool over the cores) into a scratch folder, so the committed
docs/ is not touched, and times it end to end (interpreter start to exit). There is no peer
for this figure; the target is absolute (<= 10 minutes on 2 cores). Where it is missed,
one batch of episodes of every (policy, scenario) of the reproduction is timed in process
to show which part dominates, and the most expensive one is profiled.

Reports 'not available' cleanly where ``baselines.reproduce`` does not exist (yet).

    python benchmarks/bench_reproduce.py [--quick] [--episodes N] [--timeout S]
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402

NAME = "reproduce"
GOAL_S = 600.0
FULL_EPISODES = 200  # the reproduction's default


def available() -> bool:
    try:
        return importlib.util.find_spec("baselines.reproduce") is not None
    except (ImportError, ValueError):
        return False


def reproduction_tasks() -> list[tuple[str, str]]:
    """(policy, scenario) pairs the reproduction runs (read from its module where it can be)."""
    import baselines.reproduce as rp

    paper = list(getattr(rp, "PAPER", ["paper-2uav", "paper-3uav", "paper-4uav"]))
    maneuver = list(getattr(rp, "MANEUVER", ["maneuver-2uav", "maneuver-3uav", "maneuver-4uav"]))
    tasks = [(p, sc) for sc in paper for p in ("feedback", "rho", "lgvf")]
    try:
        from baselines.leaderboard import shipped_models

        tasks += [(m, "paper-2uav") for m in shipped_models("paper-2uav")]
    except Exception:  # noqa: BLE001 - the breakdown is informative only
        pass
    tasks += [(p, sc) for sc in maneuver for p in ("feedback", "lgvf")]
    return tasks


def breakdown(episodes_per_batch: int, full_episodes: int, workers: int) -> dict:
    """Time one batch of every (policy, scenario) in process; scale to the full run."""
    from baselines.evaluation import EpisodeSpec, run_episodes

    try:
        from baselines.backends import CHUNK
    except ImportError:
        CHUNK = 25
    rows = []
    for pol, sc in reproduction_tasks():
        spec = EpisodeSpec(pol, sc)
        t0 = time.perf_counter()
        run_episodes(spec, list(range(episodes_per_batch)), record_tracks=False)
        dt = time.perf_counter() - t0
        rows.append({"policy": pol, "scenario": sc, "batch_episodes": episodes_per_batch, "batch_s": dt})
    total = sum(r["batch_s"] for r in rows)
    for r in rows:
        r["share"] = r["batch_s"] / total
    rows.sort(key=lambda r: -r["batch_s"])
    return {
        "rows": rows,
        "note": (
            f"one batch of {episodes_per_batch} episodes per (policy, scenario), serial, in "
            f"process; the reproduction runs {full_episodes} episodes in batches of {CHUNK} "
            f"over {workers} workers"
        ),
    }


def main(argv=None) -> dict:
    p = common.parser(__doc__.splitlines()[0])
    p.add_argument(
        "--episodes",
        type=int,
        default=None,
        help=f"trials per policy and scenario (default: the reproduction's own, {FULL_EPISODES}; 2 with --quick)",
    )
    p.add_argument("--timeout", type=float, default=1800.0, help="kill the run after this many seconds")
    args = p.parse_args(argv)
    info = common.machine_info()
    out = {"name": NAME, "machine": info, "command": None, "targets": {}}
    if not available():
        out["status"] = "not available"
        out["note"] = "baselines.reproduce does not exist in this checkout"
        print("Figure 5: paper reproduction wall time: not available (no baselines.reproduce)")
        print(f"wrote {common.write_json(NAME, out, args)}")
        return out
    episodes = args.episodes if args.episodes else (2 if args.quick else None)
    full = episodes is None or episodes == FULL_EPISODES
    with tempfile.TemporaryDirectory(prefix="uavtrack_reproduce_") as tmp:
        cmd = [sys.executable, "-m", "baselines.reproduce", "--out", tmp, "--no-progress"]
        if episodes is not None:
            cmd += ["--episodes", str(episodes)]
        shown = "python -m baselines.reproduce" + (f" --episodes {episodes}" if episodes is not None else "")
        out["command"] = shown
        out["episodes"] = episodes or FULL_EPISODES
        print(f"running `{shown}` (timeout {args.timeout:.0f} s) ...", flush=True)
        t0 = time.perf_counter()
        try:
            proc = subprocess.run(cmd, cwd=common.ROOT, capture_output=True, text=True, timeout=args.timeout)
            wall, rc, timed_out = time.perf_counter() - t0, proc.returncode, False
            tail = (proc.stdout + proc.stderr)[-2000:]
        except subprocess.TimeoutExpired as e:
            wall, rc, timed_out = time.perf_counter() - t0, None, True
            tail = ((e.stdout or b"").decode(errors="replace") if isinstance(e.stdout, bytes) else (e.stdout or ""))[
                -2000:
            ]
        inner = None
        rj = Path(tmp) / "results.json"
        if rj.exists():
            import json

            try:
                inner = json.loads(rj.read_text()).get("wall_s")
            except ValueError:
                pass
    out.update(
        {
            "wall_s": wall,
            "returncode": rc,
            "timed_out": timed_out,
            "reported_wall_s": inner,
            "output_tail": tail,
            "loadavg_after_run": common.loadavg(),
        }
    )
    if timed_out:
        out["status"] = f"killed after {args.timeout:.0f} s"
    elif rc != 0:
        out["status"] = f"failed (exit {rc})"
    else:
        out["status"] = "ok"
    if full and out["status"] == "ok":
        out["targets"]["wall"] = common.target(wall, GOAL_S, higher_is_better=False, unit="s")
    elif full and timed_out:
        out["targets"]["wall"] = common.target(wall, GOAL_S, higher_is_better=False, unit="s")
        out["targets"]["wall"]["note"] = "lower bound: the run was killed"
    else:
        out["target_note"] = (
            (f"not assessed: only a run with the default {FULL_EPISODES} trials counts (this one: {episodes})")
            if out["status"] == "ok"
            else "not assessed: the run failed"
        )
    print(f"\nFigure 5: `{shown}` wall time: {wall:.1f} s ({wall / 60:.1f} min) -- {out['status']}")
    if inner is not None:
        print(f"  (the reproduction's own clock, experiments only: {inner:.1f} s)")
    if "wall" in out["targets"]:
        t = out["targets"]["wall"]
        print(f"  target <= {GOAL_S:.0f} s: {'met' if t['met'] else 'MISSED'}")
    elif out["status"] != "ok":
        print("  " + tail[-800:])
    else:
        print("  " + out["target_note"])
    missed = "wall" in out["targets"] and not out["targets"]["wall"]["met"]
    if missed and not args.no_profile:
        import os

        bd = breakdown(5, out["episodes"], os.cpu_count() or 1)
        out["breakdown"] = bd
        print("\nwhere the reproduction's time goes (" + bd["note"] + "):")
        for r in bd["rows"][:8]:
            print(f"  {100 * r['share']:5.1f}%  {r['policy']} on {r['scenario']} ({r['batch_s']:.1f} s)")
        top = bd["rows"][0]
        from baselines.evaluation import EpisodeSpec, run_episodes

        spec = EpisodeSpec(top["policy"], top["scenario"])
        prof = common.profile(
            lambda: run_episodes(spec, list(range(5)), record_tracks=False),
            interval=0.001,
            text_path=common.results_dir(args) / f"{NAME}_profile.txt",
        )
        prof["what"] = f"{top['policy']} on {top['scenario']}, 5 episodes"
        out["profile"] = prof
        common.print_profile(prof, prof["what"])
    print(f"wrote {common.write_json(NAME, out, args)}")
    return out


if __name__ == "__main__":
    main()
