"""Monte Carlo leaderboard: policies ranked on benchmark tasks, with confidence intervals.

    python -m baselines.leaderboard --quick                        # make demo: task approach-2, 10 episodes
    python -m baselines.leaderboard --task approach-3 --episodes 100
    python -m baselines.leaderboard --suite                        # every task, one summary table
    python -m baselines.leaderboard --scenarios paper-2uav paper-3uav --episodes 200
    python -m baselines.leaderboard --policies feedback "feedback[k=[2.0,2.0]]" ppo:baselines/models/ppo_paper-2uav.zip

Every policy runs the same held-out seeds, so policies are compared *paired* (per-seed
differences). Each reported mean has a 95 % bootstrap interval over seeds; policies whose
paired interval against the one ranked above includes 0 share its rank; a policy with a UAV
inside the task's keep-out radius (scored from the true target) is marked and left out of the
ranking unless ``--allow-violations``. Writes ``leaderboard.md``, ``leaderboard.csv``,
``leaderboard.json`` (schema: ``docs/leaderboard.schema.json``) and figures into ``--out``,
each atomically; ``--replay`` adds animated GIFs.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from uavtrack_env import plugins

from . import backends, tasks
from . import names as policy_names
from .specs import (
    DEFAULT_REFERENCE,
    check_policy,
    forget_loaded,
    kinds_text,
    shipped_models,
    split_params,
    unique_labels,
)

# Only light modules above, so that --help answers at once: the evaluation, the tables and the
# files (numba kernels, scipy, matplotlib) are imported inside the functions that use them.
if TYPE_CHECKING:
    from .evaluation import Evaluation
    from .ranking import Unit

__all__ = [
    "DEFAULT_SCENARIOS",
    "build_parser",
    "check_memory",
    "cli",
    "evaluate",
    "main",
    "memory_budget",
    "plan",
    "run_units",
]


def __getattr__(name: str):
    # read_outputs stays reachable here, where the docs name it, without importing the outputs
    # module (matplotlib, the tables) for every import of the command line
    if name == "read_outputs":
        from .outputs import read_outputs

        return read_outputs
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


DEFAULT_SCENARIOS = ["paper-2uav", "paper-3uav", "paper-4uav", "maneuver-2uav", "maneuver-3uav", "maneuver-4uav"]


def _progress(total: int, show: bool) -> tuple[Callable[[int], object] | None, Callable[[], None]]:
    """A progress callback and its closer (tqdm on stderr, or nothing)."""
    if not show:
        return None, lambda: None
    from tqdm import tqdm

    bar = tqdm(total=total, desc="episode batches", unit="batch", file=sys.stderr)
    return bar.update, bar.close


def run_units(
    units: list[Unit],
    seeds: list[int],
    backend: str,
    workers: int | None,
    show_progress: bool = True,
    address: str | None = None,
    keep_partial: bool = False,
) -> Evaluation:
    """Run every unit's policies on ``seeds``; the results are ``{unit key: {label: merged}}``.

    With ``keep_partial``, Ctrl-C returns what finished (``partial=True``; a policy keeps the
    seed chunks it finished) instead of raising.
    """
    from .evaluation import EpisodeSpec, Evaluation, merge

    jobs, keys = [], []
    for u in units:
        for label, spec in u.policies.items():
            name, params = split_params(spec)
            es = EpisodeSpec(name, u.scenario, policy_params=params, overrides=dict(u.overrides))
            for k, chunk in enumerate(backends.chunks(seeds, backends.chunk_size(name))):
                jobs.append((es, chunk, k == 0))
                keys.append((u.key, label))
    update, close = _progress(len(jobs), show_progress)
    t0 = time.perf_counter()
    partial, why = False, ""
    try:
        raw = backends.run_tasks(jobs, backend=backend, workers=workers, progress=update, address=address)
    except backends.Interrupted as e:
        if not keep_partial:
            raise
        raw, partial, why = e.results, True, str(e) if isinstance(e, backends.WorkerLost) else "Ctrl-C"
    finally:
        close()
    grouped: dict = {u.key: {} for u in units}
    for (key, label), res in zip(keys, raw):
        if res is not None:
            grouped[key].setdefault(label, []).append(res)
    out = {key: {label: merge(rs) for label, rs in pols.items()} for key, pols in grouped.items()}
    return Evaluation(out, time.perf_counter() - t0, partial, why)


def evaluate(
    policies,
    scenario_names,
    *,
    episodes: int,
    seed: int,
    overrides: dict,
    backend: str,
    workers: int | None,
    show_progress: bool = True,
    address: str | None = None,
) -> Evaluation:
    """Run every policy on every scenario; ``result[scenario][label]`` is a merged result, ``result.wall_s`` the time."""
    from .ranking import Unit

    labels = unique_labels(list(dict.fromkeys(policies)))
    units = [
        Unit(sc, sc, dict(overrides), tasks.WHOLE_EPISODE, policies={v: k for k, v in labels.items()})
        for sc in scenario_names
    ]
    return run_units(units, list(range(seed, seed + episodes)), backend, workers, show_progress, address)


# -- command line --------------------------------------------------------------------------
def int_at_least(lo: int, what: str):
    """An argparse type: an integer >= ``lo``, or a usage error naming ``what`` and the value."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} must be an integer >= {lo}, got {text!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"{what} must be an integer >= {lo}, got {v}")
        return v

    return parse


def build_parser() -> argparse.ArgumentParser:
    """The command-line options, each with its default."""
    p = argparse.ArgumentParser(
        prog="uavtrack-leaderboard",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Tasks: " + ", ".join(tasks.names()) + ". See docs/guide/policies-and-leaderboard.md and docs/tasks.md.",
    )
    what = p.add_argument_group("what to run (default: --scenarios' default list)")
    what.add_argument(
        "--task",
        nargs="+",
        metavar="NAME",
        default=None,
        help=f"benchmark tasks to run (choices: {', '.join(tasks.names())}); default: none",
    )
    what.add_argument(
        "--suite", action="store_true", help="run every task and write a policies x tasks summary (default: off)"
    )
    what.add_argument(
        "--scenarios",
        nargs="+",
        default=None,
        help=f"bare scenarios instead of tasks (default: {' '.join(DEFAULT_SCENARIOS)}); "
        f"both rules apply (the {tasks.STANDOFF / 1e3:.0f} km keep-out radius unless --set standoff=0, the "
        "arrival corridor unless --set arrival_radius=0)",
    )
    what.add_argument(
        "--quick",
        action="store_true",
        help="the demo: task approach-2 with 10 episodes, unless --task/--scenarios/--episodes say "
        "otherwise (default: off)",
    )
    p.add_argument(
        "--policies",
        nargs="+",
        default=None,
        metavar="SPEC",
        help=f"registry names, {kinds_text()}, module:Class, each optionally with "
        "parameters as name[key=value,...] (JSON values), e.g. 'feedback[k=[2.0,2.0]]' "
        "(default: every registered policy + the shipped models; ones that cannot run a task "
        "are skipped with a note, named ones are refused)",
    )
    p.add_argument(
        "--episodes",
        type=int_at_least(1, "--episodes"),
        default=None,
        help=f"episodes per policy and task (default: {tasks.DEFAULT_EPISODES} for tasks, "
        "200 for --scenarios, 10 with --quick)",
    )
    p.add_argument(
        "--seed",
        type=int_at_least(0, "--seed"),
        default=tasks.EVAL_SEED0,
        help="first seed; episodes use seed, seed+1, ... (default: %(default)s, the held-out range; "
        "tasks accept only seeds in it)",
    )
    p.add_argument(
        "--reference",
        default=DEFAULT_REFERENCE,
        help="policy label the paired differences are taken against (default: %(default)s)",
    )
    p.add_argument(
        "--allow-violations",
        action="store_true",
        help="rank policies that break a rule (keep-out or arrival) too (default: they are marked and unranked)",
    )
    p.add_argument(
        "--replay",
        nargs="*",
        metavar="LABEL",
        default=None,
        help="write an animated GIF of each named policy's first episode per task "
        "(no label: every policy; default: no replays)",
    )
    p.add_argument(
        "--workers", type=int_at_least(1, "--workers"), default=None, help="worker processes (default: all cores)"
    )
    p.add_argument(
        "--backend",
        default="process",
        choices=list(backends.BACKENDS),
        help="serial (one process), process (a local pool) or ray (pip install .[ray]) (default: %(default)s)",
    )
    p.add_argument(
        "--address",
        default=None,
        help="ray backend: a running cluster, 'auto' or 'ray://host:10001' "
        "(default: start a local Ray with --workers CPUs)",
    )
    p.add_argument("--out", default="out/leaderboard", help="output folder (default: %(default)s)")
    p.add_argument(
        "--set",
        nargs="*",
        action="extend",  # a repeated --set adds to the earlier ones, never replaces them
        metavar="KEY=VALUE",
        help="scenario field overrides for every task, e.g. horizon=300 (default: none)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar (default: a bar on stderr)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures (default: write them)")
    plugins.add_plugin_argument(p)
    return p


def bytes_per_step(scenario=None) -> int:
    """Bytes one evaluated episode keeps per step until the outputs are written (its per-step
    series; on a networked ``scenario`` also the network's, two of them per UAV)."""
    from .evaluation import NETWORK_SERIES, SERIES, TRACK_SERIES

    base = 8 * (len(SERIES) + len(TRACK_SERIES) + 1)
    if scenario is None or not scenario.networked:
        return base
    return base + 8 * (len(NETWORK_SERIES) + 2 * (scenario.n_uavs - 1))  # uav_pos_sq, uav_nees: N each


def memory_budget() -> int:
    """Half this machine's physical memory [bytes]: what a leaderboard run may hold in results."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") // 2
    except (ValueError, OSError, AttributeError):
        return 8 * 2**30


def check_memory(episodes: int, n_steps: list[int], n_policies: int, *, step_bytes: list[int] | None = None) -> None:
    """Refuse, before any work, a run whose per-step results would not fit :func:`memory_budget`
    (``step_bytes``: each unit's :func:`bytes_per_step`, the plain one's by default)."""
    step_bytes = step_bytes or [bytes_per_step()] * len(n_steps)
    step = max(step_bytes)
    need = episodes * n_policies * sum(n * b for n, b in zip(n_steps, step_bytes))
    budget = memory_budget()
    if need > budget:
        per = need // episodes
        raise ValueError(
            f"--episodes {episodes}: {n_policies} policies x {sum(n_steps)} steps of tables keep "
            f"up to {step} B a step and episode, {need / 2**30:.1f} GiB in all, more than half this machine's "
            f"memory ({budget / 2**30:.1f} GiB); at most {max(budget // per, 1)} episodes here"
        )


def plan(args) -> tuple[list[Unit], list[int], dict]:
    """Units, seeds and args record from parsed ``args``; every check runs here, before any work."""
    from uavtrack_env import scenarios

    from .ranking import Unit

    forget_loaded()  # a model file may have changed since an earlier run in this process
    overrides = scenarios.parse_overrides(args.set)
    if args.task or args.suite:
        if args.scenarios:
            raise ValueError("give --task/--suite or --scenarios, not both")
        chosen = [tasks.get(t) for t in (tasks.names() if args.suite else args.task)]
        units = [Unit(t.name, t.scenario, t.scenario_overrides(overrides), t.window, task=t) for t in chosen]
        episodes = args.episodes or (10 if args.quick else tasks.DEFAULT_EPISODES)
    elif args.scenarios or not args.quick:
        ov = {**tasks.RULE_OVERRIDES, **overrides}
        units = [Unit(s, s, dict(ov), tasks.WHOLE_EPISODE) for s in (args.scenarios or DEFAULT_SCENARIOS)]
        episodes = args.episodes or (10 if args.quick else 200)
    else:  # --quick alone: the demo task
        t = tasks.get("approach-2")
        units = [Unit(t.name, t.scenario, t.scenario_overrides(overrides), t.window, task=t)]
        episodes = args.episodes or 10
    built = {u.key: u.build() for u in units}  # unknown scenarios, bad --set values: fail now
    explicit = args.policies is not None
    specs = list(dict.fromkeys(args.policies or (policy_names() + shipped_models())))
    scs = list(built.values())
    check_memory(episodes, [sc.n_steps for sc in scs], len(specs), step_bytes=[bytes_per_step(sc) for sc in scs])
    seeds = (
        tasks.eval_seeds(episodes, args.seed)
        if units[0].task is not None
        else list(range(args.seed, args.seed + episodes))
    )
    for s in specs:
        split_params(s)
    labels = unique_labels(specs)
    for u in units:
        for spec in specs:
            try:
                check_policy(spec, built[u.key])
                tasks.check_seeds(split_params(spec)[0], seeds)
            except ValueError as e:
                if explicit:
                    raise
                u.skipped[labels[spec]] = str(e)
                continue
            u.policies[labels[spec]] = spec
    if args.reference not in labels.values() and args.reference != DEFAULT_REFERENCE:
        raise ValueError(f"--reference {args.reference!r} is not among the policies ({', '.join(labels.values())})")
    if args.replay:
        unknown = [r for r in args.replay if r not in labels.values()]
        if unknown:
            raise ValueError(f"--replay {unknown[0]!r} is not among the policies ({', '.join(labels.values())})")
    return units, seeds, {"policies": specs, "labels": labels, "overrides": overrides}


def main(argv=None, exit_on_bad_input: bool = False) -> dict:
    """Command-line entry point (``uavtrack-leaderboard``); returns ``{task: {policy: summary}}``.

    Bad input (an unknown scenario, a policy that cannot run, a seed a model trained on) raises
    ``ValueError`` before any episode runs; ``exit_on_bad_input`` turns that into a usage error
    (exit status 2, the message, no traceback), as the console script does.
    """
    parser = build_parser()
    args = plugins.parse_args(parser, argv)  # before any scenario or policy is built
    from .outputs import out_lock, write_outputs
    from .tables import MIN_EPISODES_FOR_CI, ranked_table, small_sample_note, suite_table

    if args.address is not None and args.backend != "ray":
        raise SystemExit("--address needs --backend ray")
    try:
        units, seeds, info = plan(args)
    except ValueError as e:
        if exit_on_bad_input:
            parser.error(str(e))
        raise
    for u in units:
        for p, why in u.skipped.items():
            print(f"note: skipping {p} on {u.key}: {why}", file=sys.stderr)
    if len(seeds) < MIN_EPISODES_FOR_CI:
        print(small_sample_note(len(seeds)).lstrip("> ").replace("**", ""), file=sys.stderr)
    if not any(u.policies for u in units):
        raise ValueError("no policy can run the chosen tasks")
    command = "python -m baselines.leaderboard " + " ".join(argv if argv is not None else sys.argv[1:])
    args_dict = {
        "tasks": [u.key for u in units],
        "scenarios": [u.scenario for u in units],
        **info,
        "episodes": len(seeds),
        "seed": seeds[0],
        "seeds": seeds,
        "workers": args.workers,
        "backend": args.backend,
        "reference": args.reference,
        "allow_violations": args.allow_violations,
        "quick": args.quick,
        "command": command.strip(),
    }
    if not str(args.out).strip():
        raise SystemExit("--out must name a folder (an empty --out would write into the current directory)")
    if args.backend == "ray":
        try:
            backends._import_ray()  # fails now, before any work, where Ray is not installed
        except ImportError as e:
            raise SystemExit(str(e)) from None
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise SystemExit(f"--out {out}: cannot write there ({e.strerror})") from None
    with out_lock(out):
        results = run_units(
            units,
            seeds,
            args.backend,
            args.workers,
            show_progress=not args.no_progress,
            address=args.address,
            keep_partial=True,
        )
        summaries, figs = write_outputs(
            results,
            out,
            args_dict,
            units=units,
            reference=args.reference,
            allow_violations=args.allow_violations,
            replay=args.replay,
            write_figures=not args.no_figures,
        )
    partial = results.partial
    for u in units:
        if u.key in summaries:
            rows = summaries[u.key]
            order = sorted(rows, key=lambda p: rows[p]["order"])
            print(
                f"\n## {u.key} ({len(seeds)} episodes{', PARTIAL' if partial else ''})\n\n" + ranked_table(rows, order)
            )
    if len(units) > 1 and summaries:
        print("\n## Summary\n\n" + suite_table(summaries, units))
    print(f"\ntables: {out / 'leaderboard.md'}  csv: {out / 'leaderboard.csv'}  json: {out / 'leaderboard.json'}")
    if not args.no_figures:
        print(f"figures: {out / 'figures'}/  page: {out / 'leaderboard.html'} (self-contained, with replay players)")
    if args.replay is not None:
        print(f"replays: {out / 'replays'}/")
    if partial:
        print(f"{results.why}: the files above hold PARTIAL results (only finished episode batches)", file=sys.stderr)
        # 130, Ctrl-C's conventional status; a lost worker is a failure of the run
        raise SystemExit(130 if results.why == "Ctrl-C" else 1)
    return summaries


def cli() -> None:
    """Console-script entry point: like ``main`` but returns nothing, so the exit status is 0,
    and bad input is a usage error (status 2) rather than a traceback."""
    main(exit_on_bad_input=True)


if __name__ == "__main__":
    cli()
