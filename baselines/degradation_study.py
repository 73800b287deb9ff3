"""How a team's estimate degrades with its network: the ``p_link`` and ``comm_range`` ladders.

    python -m baselines.degradation_study                     # writes docs/degradation.md and .json
    python -m baselines.degradation_study --quick --out-dir /tmp/degradation

Each policy flies one base task (default ``approach-2``: the paper's two-UAV starts, the team size
the shipped ``ppo:ppo_paper-2uav`` model flies, with the task's keep-out and arrival rules and its
headline window) with its network changed along two ladders, one field at a time: the delivery
probability ``p_link`` of each directed message (``comm_range`` unlimited) and the longest link
``comm_range`` (``p_link = 1``); no delay. The first rung of both (``p_link = 1``, unlimited range)
is the perfect network, run once. Every cell runs the same held-out evaluation seeds
(``baselines.tasks.EVAL_SEEDS``), so a policy's cells differ only by its network.

On a network every UAV flies its own copy of the policy from its own filter
(``baselines.make_policy``) and the headline ranks the mean over UAVs of each UAV's own squared
error (``baselines.evaluation``): what the agents know. Beside it, per cell: the fused filter's
headline from the same flights (every scan, delivered or not: what a perfect network would have
made of those trajectories), the share of messages delivered and the RMS disagreement between
the UAVs' position estimates (``metrics.disagreement_sq``), both over the headline window, and the
episodes that broke a rule. Intervals: ``baselines.stats.mean_ci`` over the seeds (95 % BCa
bootstrap, 9999 resamples, fixed resampling seed); the change against the perfect network is
``baselines.stats.paired`` on the same seeds.
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from .atomic import write_json, write_text

#: The ladders' rungs: delivery probability, and the longest link [m] (inf: unlimited)
P_LINKS = (1.0, 0.9, 0.7, 0.5, 0.3)
COMM_RANGES = (math.inf, 100e3, 50e3, 20e3, 10e3, 5e3)
#: The policies of the default run: the paper's three laws and the shipped learned model
POLICIES = ("feedback", "lgvf", "rho", "ppo:ppo_paper-2uav")
#: Episodes per policy and cell of the default run (the leaderboard's default), sized by RHO: on
#: a network every UAV plans for the whole team (one RHO per UAV), 5-24 s for a cell of 30
#: episodes where the other three policies take 0.4-1.7 s (a 2-core VM); the default run took
#: 3.0 min at 30 episodes, so about 5 min at 50
EPISODES = 50
BASE_TASK = "approach-2"
#: ``--quick``: a smoke run of seconds (a short horizon, two rungs a ladder, the scripted laws)
QUICK = {
    "episodes": 3,
    "horizon": 100.0,
    "policies": ("feedback", "lgvf"),
    "p_links": (1.0, 0.5),
    "comm_ranges": (math.inf, 5e3),
}
LADDERS = ("p_link", "comm_range")


def _overrides(ladder: str, value: float) -> dict:
    # one field off the perfect network; the perfect rung itself changes nothing
    if ladder == "p_link":
        return {} if value == 1.0 else {"p_link": float(value)}
    return {} if math.isinf(value) else {"comm_range": float(value)}


def cell_values(res: dict, window, metric: str) -> dict:
    """Per-episode values ``(M,)`` of one cell from a ``run_episodes`` result: ``headline`` (the
    task's ``metric`` over ``window``), ``fused_headline`` (the same of the fused filter),
    ``delivery_rate`` and ``disagreement_rms`` over the window, and ``violation`` (either rule),
    ``standoff_violation`` and ``arrival_violation`` (each rule)."""
    from . import metrics
    from .evaluation import episode_records

    s, dt = res["series"], res["dt"]
    M, T = s["pos_sq"].shape
    head = metrics.episode_headlines(s["pos_sq"], dt, tuple(window), (metric,))[metric]
    recs = episode_records(res, tuple(window))
    out = {
        "headline": head,
        "violation": np.array([r["violation"] for r in recs]),
        "standoff_violation": np.array([r["standoff_violation"] for r in recs]),
        "arrival_violation": np.array([r["arrival_violation"] for r in recs]),
    }
    if "fused_pos_sq" not in s:  # a perfect network: every UAV holds the fused estimate
        out.update(fused_headline=head, delivery_rate=np.ones(M), disagreement_rms=np.zeros(M))
        return out
    out["fused_headline"] = metrics.episode_headlines(s["fused_pos_sq"], dt, tuple(window), (metric,))[metric]
    mask = metrics._window_mask(T, dt, window)  # the steps the headline reads
    first, last = np.flatnonzero(mask)[[0, -1]]
    cum = s["messages_delivered"]
    sent = cum[:, last] - (cum[:, first - 1] if first > 0 else 0)
    N = s["uav_pos_sq"].shape[2]
    rate = [metrics.delivery_rate(n, int(mask.sum()), N) for n in sent]
    out["delivery_rate"] = np.array([np.nan if r is None else r for r in rate])
    out["disagreement_rms"] = metrics.episode_rms(s["disagreement_sq"], dt, tuple(window))
    return out


def _summary(values: dict, perfect: dict, seeds: list[int]) -> dict:
    # one policy's cell: the estimates of the page, and the per-seed headline for re-analysis
    from . import stats

    return {
        "headline": stats.mean_ci(values["headline"]).as_dict(),
        "fused_headline": stats.mean_ci(values["fused_headline"]).as_dict(),
        "vs_perfect": stats.paired(values["headline"], perfect["headline"], seeds, seeds).as_dict(),
        "delivery_rate": float(np.nanmean(values["delivery_rate"])),
        "disagreement_rms": stats.mean_ci(values["disagreement_rms"]).as_dict(),
        "violations": int(values["violation"].sum()),
        "standoff_violations": int(values["standoff_violation"].sum()),
        "arrival_violations": int(values["arrival_violation"].sum()),
        "episodes": len(seeds),
        "per_seed_headline": [float(v) for v in values["headline"]],
        "wall_s": float(values["wall_s"]),
    }


def study(
    task_name: str = BASE_TASK,
    *,
    policies=POLICIES,
    episodes: int = EPISODES,
    p_links=P_LINKS,
    comm_ranges=COMM_RANGES,
    horizon: float | None = None,
    first_seed: int | None = None,
    progress=None,
) -> dict:
    """Run every policy on every rung of both ladders (module docstring); returns the JSON's body.

    ``horizon`` [s] shortens the episodes (the quick run); ``first_seed`` (default the first
    evaluation seed) must leave all ``episodes`` seeds in ``tasks.EVAL_SEEDS``; ``progress`` is
    called with one line per cell.
    """
    from . import tasks
    from .evaluation import EpisodeSpec, run_episodes

    task = tasks.get(task_name)
    _check_ladder("p_link", p_links, lambda v: 0.0 <= v <= 1.0)
    _check_ladder("comm_range", comm_ranges, lambda v: v > 0.0)
    seeds = task.seeds(episodes) if first_seed is None else task.seeds(episodes, first_seed)
    for pol in policies:
        tasks.check_seeds(pol, seeds)
    extra = {} if horizon is None else {"horizon": float(horizon)}
    cache: dict[tuple, dict] = {}  # overrides -> {policy: values}: the perfect rung runs once
    t0 = time.perf_counter()
    ladders = {}
    for ladder, rungs in (("p_link", p_links), ("comm_range", comm_ranges)):
        cells = []
        for value in rungs:
            ov = _overrides(ladder, value)
            key = tuple(sorted(ov.items()))
            if key not in cache:
                cache[key] = {}
                for pol in policies:
                    t1 = time.perf_counter()
                    spec = EpisodeSpec(pol, task.scenario, overrides=task.scenario_overrides({**ov, **extra}))
                    res = run_episodes(spec, seeds, record_tracks=False)
                    cache[key][pol] = cell_values(res, task.window, task.metric)
                    cache[key][pol]["wall_s"] = time.perf_counter() - t1
                    if progress is not None:
                        progress(f"{ladder}={value:g} {pol}: {cache[key][pol]['wall_s']:.1f} s")
            cells.append({"value": value, "overrides": ov, "policies": cache[key]})
        ladders[ladder] = cells
    perfect = cache[()]
    return {
        "task": task.as_dict(),
        "seeds": [seeds[0], seeds[-1]],
        "episodes": episodes,
        "horizon": horizon,
        "policies": list(policies),
        "ladders": {
            name: [
                {
                    "value": c["value"],
                    "overrides": c["overrides"],
                    "policies": {p: _summary(v, perfect[p], seeds) for p, v in c["policies"].items()},
                }
                for c in cells
            ]
            for name, cells in ladders.items()
        },
        "wall_s": time.perf_counter() - t0,
    }


def _check_ladder(name: str, rungs, ok) -> None:
    rungs = list(rungs)
    if not rungs:
        raise ValueError(f"the {name} ladder needs at least one rung, got {rungs!r}")
    bad = [v for v in rungs if not ok(float(v))]
    if bad:
        raise ValueError(f"{name} rung {bad[0]!r} is out of range (p_link in [0, 1], comm_range > 0 m)")


def _rung(ladder: str, value) -> str:
    if ladder == "p_link":
        return f"p = {value:g}"
    return "∞" if value is None or math.isinf(value) else f"{value / 1e3:g} km"


def _est(d: dict, spec: str = "{:.1f}") -> str:
    from .stats import Estimate

    return Estimate(**d).fmt(spec)


def _table(result: dict, ladder: str, cell) -> list[str]:
    # one row per policy, one column per rung; cell(summary, rung) renders one entry
    cells = result["ladders"][ladder]
    lines = ["| policy | " + " | ".join(_rung(ladder, c["value"]) for c in cells) + " |", "|---|" + "---|" * len(cells)]
    for pol in result["policies"]:
        lines.append(f"| {pol} | " + " | ".join(cell(c["policies"][pol], c) for c in cells) + " |")
    return lines


def _headline_cell(s: dict, rung: dict) -> str:
    v = s["violations"]
    return _est(s["headline"]) + (f" ✗{v}" if v else "")


def _delta_cell(s: dict, rung: dict) -> str:
    if not rung["overrides"]:
        return "(reference)"
    return _est(s["vs_perfect"]["diff"], "{:+.1f}")


def _net_cell(s: dict, rung: dict) -> str:
    return f"{s['delivery_rate']:.0%} / {s['disagreement_rms']['mean']:.1f}"


def findings(result: dict) -> list[str]:
    """One line per policy: its headline on the perfect network and on each ladder's last rung; and
    how far the fused filter's headline (the flights' share of the loss) moves in any cell."""
    out = []
    for pol in result["policies"]:
        perfect = result["ladders"]["p_link"][0]["policies"][pol]
        parts = [f"{perfect['headline']['mean']:.1f} m on the perfect network"]
        for ladder in LADDERS:
            last = result["ladders"][ladder][-1]
            s = last["policies"][pol]
            d = s["vs_perfect"]["diff"]
            rel = d["mean"] / perfect["headline"]["mean"] if perfect["headline"]["mean"] else math.nan
            broke = (
                f", {s['violations']}/{s['episodes']} episodes break a rule: keep-out "
                f"{s['standoff_violations']}, arrival {s['arrival_violations']}"
                if s["violations"]
                else ""
            )
            parts.append(
                f"{s['headline']['mean']:.1f} m at {_rung(ladder, last['value'])} ({rel:+.0%}, "
                f"{s['delivery_rate']:.0%} of messages delivered{broke})"
            )
        out.append(f"- **{pol}**: " + "; ".join(parts) + ".")
    # how much of the loss is the flights changing rather than the information not arriving
    shift = max(
        abs(
            c["policies"][p]["fused_headline"]["mean"]
            - result["ladders"]["p_link"][0]["policies"][p]["headline"]["mean"]
        )
        for cells in result["ladders"].values()
        for c in cells
        for p in result["policies"]
    )
    floor = min(result["ladders"]["p_link"][0]["policies"][p]["headline"]["mean"] for p in result["policies"])
    why = (
        "what a policy loses is the scans that did not reach each UAV, not a worse flight"
        if shift <= 0.05 * floor
        else "part of what a policy loses is its flights, flown from worse pictures"
    )
    out.append(
        f"- The fused filter's headline on the same flights moves by at most {shift:.1f} m from the perfect "
        f"network's in any cell: {why}."
    )
    return out


def markdown(result: dict, command: str = "", commit: str | None = None) -> str:
    """The page: what ran, how the intervals are made, and three tables per ladder."""
    t = result["task"]
    w = t["window"]
    window = f"{w[0]:.0f}–{w[1]:.0f} s" if w[1] is not None else "the whole episode"
    horizon = "" if result["horizon"] is None else f", horizon shortened to {result['horizon']:g} s"
    lo, hi = result["seeds"]
    ep = result["episodes"]
    lines = [
        "# Degradation over a lossy network",
        "",
        "<!-- generated by baselines/degradation_study.py; regenerate with the command below -->",
        "",
        f"How much each policy's estimate loses as its network degrades: task `{t['name']}` "
        f"(`{t['scenario']}` with the task's keep-out and arrival rules{horizon}), the headline "
        f"({t['metric']}, {window}) over two ladders, one network field changed at a time: the delivery "
        "probability `p_link` of each directed message per step (unlimited range), and the longest "
        "link `comm_range` (every message in range delivered). No delay. The first rung of each is "
        f"the perfect network (run once). Every cell runs the same {ep} held-out evaluation seeds "
        f"({lo}…{hi}).",
        "",
        "On a network each UAV flies its own copy of the policy from its own filter, and the "
        "headline is the mean over the UAVs of each one's own squared position error (what the agents "
        "know; on a perfect network it is the fused error, so the first column is the leaderboard's "
        "number). **Intervals**: 95 % BCa bootstrap over the seeds (`baselines.stats.mean_ci`, 9999 "
        "resamples, fixed resampling seed); the change against the perfect network is the paired "
        "per-seed difference on the same seeds (`baselines.stats.paired`). ✗k: k episodes of the cell "
        "broke a rule (the policy would be listed but not ranked on a task; which rule: the findings "
        "and the json).",
        "",
        "## Findings",
        "",
        *findings(result),
        "",
    ]
    for ladder, title in (("p_link", "Delivery probability `p_link`"), ("comm_range", "Link range `comm_range`")):
        lines += [
            f"## {title}",
            "",
            "Headline [m], mean [95 % CI]:",
            "",
            *_table(result, ladder, _headline_cell),
            "",
            "Change against the perfect network [m], paired mean [95 % CI]:",
            "",
            *_table(result, ladder, _delta_cell),
            "",
            "The fused filter's headline on the same flights [m] (every scan, delivered or not):",
            "",
            *_table(result, ladder, lambda s, rung: _est(s["fused_headline"])),
            "",
            "Messages delivered (share of those sent, over the window) / RMS disagreement between the "
            "UAVs' position estimates [m]:",
            "",
            *_table(result, ladder, _net_cell),
            "",
        ]
    lines += [
        "## Reproduce",
        "",
        f"`{command}` ({result['wall_s'] / 60:.1f} min on a 2-core VM"
        + (f", code version {commit}" if commit else "")
        + "); the numbers, with every seed's headline, are in "
        "[degradation.json](degradation.json).",
        "",
    ]
    return "\n".join(lines)


def _commit() -> str | None:
    # the code version the page quotes; None outside a git checkout
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=Path(__file__).parent
        )
    except OSError:
        return None
    return out.stdout.strip() or None


def _floats(text: str) -> tuple[float, ...]:
    # "1,0.5" or "inf,20000"
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def main(argv=None) -> dict:
    """Command-line entry point."""
    p = argparse.ArgumentParser(
        prog="python -m baselines.degradation_study",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--task", default=BASE_TASK, help="base task (its scenario, rules, window and headline)")
    p.add_argument("--policies", nargs="+", default=list(POLICIES), help="policy specs (e.g. rho, ppo:<zip>)")
    p.add_argument("--episodes", type=int, default=EPISODES, help="seeds per policy and cell (the same in every cell)")
    p.add_argument("--seed", type=int, default=None, help="first seed (None: the first held-out evaluation seed)")
    p.add_argument("--p-links", type=_floats, default=P_LINKS, help="the p_link ladder, comma-separated")
    p.add_argument(
        "--comm-ranges",
        type=_floats,
        default=COMM_RANGES,
        help="the comm_range ladder [m], comma-separated (inf: unlimited)",
    )
    p.add_argument("--horizon", type=float, default=None, help="shorter episodes [s] (None: the task's horizon)")
    p.add_argument(
        "--quick",
        action="store_true",
        help=f"a smoke run of seconds: {QUICK['episodes']} episodes of {QUICK['horizon']:g} s, "
        f"{', '.join(QUICK['policies'])}, two rungs a ladder (overrides the options above)",
    )
    p.add_argument("--out-dir", default="docs", help="where degradation.md and degradation.json go")
    a = p.parse_args(argv)
    if a.quick:
        a.episodes, a.horizon, a.policies = QUICK["episodes"], QUICK["horizon"], list(QUICK["policies"])
        a.p_links, a.comm_ranges = QUICK["p_links"], QUICK["comm_ranges"]
    if a.episodes < 2:
        p.error(f"--episodes must be >= 2 (an interval needs several seeds), got {a.episodes}")
    try:
        res = study(
            a.task,
            policies=a.policies,
            episodes=a.episodes,
            p_links=a.p_links,
            comm_ranges=a.comm_ranges,
            horizon=a.horizon,
            first_seed=a.seed,
            progress=print,
        )
    except ValueError as e:
        p.error(str(e))
    args = argv if argv is not None else sys.argv[1:]
    command = " ".join(["python -m baselines.degradation_study", *args])
    commit = _commit()
    out = Path(a.out_dir)
    page = markdown(res, command, commit)
    write_text(out / "degradation.md", page)
    write_json(out / "degradation.json", {"command": command, "commit": commit, **res})
    print("\n".join(findings(res)))
    print(f"wrote {out / 'degradation.md'} and {out / 'degradation.json'} ({res['wall_s']:.0f} s)")
    return res


if __name__ == "__main__":
    main()
