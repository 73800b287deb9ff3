"""Monte Carlo leaderboard: every policy on every scenario, fixed listed seeds.

    python -m baselines.leaderboard --quick                       # CI / README demo
    python -m baselines.leaderboard --scenarios paper-2uav paper-3uav --episodes 200
    python -m baselines.leaderboard --policies feedback lgvf ppo:baselines/models/ppo_paper-2uav.zip

Writes ``leaderboard.md`` (one ranked table per scenario, best in bold), ``leaderboard.csv``,
``leaderboard.json`` (per-episode records with seeds, config and package version) and the
figures into ``--out``. Ranked by time-mean position RMSE (lower is better).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np

import uavtrack_env
from uavtrack_env import scenarios

from . import backends, figures, metrics, names as policy_names, policy_class
from .evaluation import EpisodeSpec, episode_records, merge

MODELS_DIR = Path(__file__).parent / "models"
RMSE_TIMES = (300, 600, 900, 1200, 1500)
#: End of the "approach stage" window [s] for the approach RMSE: from about 113 km at the
#: 110 m/s cruise speed no UAV reaches the 20 km standoff before ~850 s.
APPROACH_S = 800.0
DEFAULT_SCENARIOS = ["paper-2uav", "paper-3uav", "paper-4uav", "maneuver-2uav", "maneuver-3uav", "maneuver-4uav"]

# column key, header, format, lower-is-better (None: not ranked)
COLUMNS = [
    ("pos_rmse_mean", "pos RMSE [m]", "{:.2f}", True),
    ("vel_rmse_mean", "vel RMSE [m/s]", "{:.3f}", True),
    ("pos_rmse_approach", "pos RMSE ≤800 s", "{:.2f}", True),
    ("entropy_mean", "entropy [nats]", "{:.2f}", True),
    ("formation_time_median", "formation [s]", "{:.0f}", True),
    ("final_formation_err_deg", "final δ err [°]", "{:.1f}", True),
    ("efficiency", "RMSE/PCRLB", "{:.3f}", None),
    ("anees", "ANEES", "{:.2f}", None),
    ("latency_us", "latency [µs]", "{:.0f}", True),
    ("return_mean", "return", "{:.2f}", False),
]


def shipped_models(scenario: str | None = None) -> list[str]:
    """``ppo:<zip>`` specs of the models shipped in ``baselines/models`` (for ``scenario`` if given)."""
    zips = sorted(MODELS_DIR.glob("*.zip")) if MODELS_DIR.exists() else []
    return [f"ppo:{z}" for z in zips if scenario is None or scenario in z.stem]


def policy_label(spec: str) -> str:
    """Short display name (``ppo:path/to/x.zip`` -> ``ppo:x``)."""
    if spec.startswith(("ppo:", "rllib:")):
        kind, path = spec.split(":", 1)
        return f"{kind}:{Path(path).stem}"
    return spec


def evaluate(policies, scenario_names, episodes: int, seed: int, overrides: dict, backend: str,
             workers: int | None, show_progress: bool = True, address: str | None = None) -> dict:
    """Run every policy on every scenario; returns ``{scenario: {label: merged result}}``."""
    seeds = list(range(seed, seed + episodes))
    tasks, keys = [], []
    for sc in scenario_names:
        for pol in policies:
            spec = EpisodeSpec(pol, sc, overrides=dict(overrides))
            for k, chunk in enumerate(backends.chunks(seeds)):
                tasks.append((spec, chunk, k == 0))
                keys.append((sc, pol))
    bar = None
    if show_progress:
        from tqdm import tqdm

        bar = tqdm(total=len(tasks), desc="episode batches", unit="batch", file=sys.stderr)
    t0 = time.perf_counter()
    raw = backends.run_tasks(tasks, backend=backend, workers=workers, progress=bar.update if bar else None,
                             address=address)
    if bar:
        bar.close()
    grouped: dict = {}
    for (sc, pol), res in zip(keys, raw):
        grouped.setdefault(sc, {}).setdefault(pol, []).append(res)
    out = {sc: {policy_label(p): merge(rs) for p, rs in pols.items()} for sc, pols in grouped.items()}
    out["_wall_s"] = time.perf_counter() - t0
    return out


def summary_row(res: dict) -> dict:
    """The scalar metrics of one policy on one scenario."""
    s = metrics.summarise(res["series"], res["dt"], res["n_state"])
    s["latency_us"] = res["latency_us"]
    pos_rmse = metrics.rmse(res["series"]["pos_sq"])
    T = len(pos_rmse)
    ka = min(T, int(round(APPROACH_S / res["dt"])))
    s["pos_rmse_approach"] = float(pos_rmse[:ka].mean())
    s["vel_rmse_approach"] = float(metrics.rmse(res["series"]["vel_sq"])[:ka].mean())
    for t in RMSE_TIMES:
        k = int(round(t / res["dt"])) - 1
        if 0 <= k < T:
            s[f"pos_rmse_t{t}"] = float(pos_rmse[k])
    return s


def _fmt(v, fmt):
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else fmt.format(v)


def markdown_table(rows: dict) -> str:
    """A ranked markdown table (by position RMSE), the best value of each ranked column in bold."""
    order = sorted(rows, key=lambda p: rows[p]["pos_rmse_mean"])
    best = {}
    for key, _, _, lower in COLUMNS:
        vals = [rows[p].get(key) for p in order if rows[p].get(key) is not None and not math.isnan(rows[p].get(key))]
        if lower is not None and vals:
            best[key] = min(vals) if lower else max(vals)
    times = [t for t in RMSE_TIMES if f"pos_rmse_t{t}" in rows[order[0]]]
    head = ["#", "policy"] + [c[1] for c in COLUMNS[:2]] + [f"pos@{t}s" for t in times] + [c[1] for c in COLUMNS[2:]]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for rank, p in enumerate(order, 1):
        r = rows[p]

        def cell(key, fmt):
            txt = _fmt(r.get(key), fmt)
            return f"**{txt}**" if key in best and r.get(key) == best[key] else txt

        cells = [str(rank), p] + [cell(k, f) for k, _, f, _ in COLUMNS[:2]]
        cells += [_fmt(r.get(f"pos_rmse_t{t}"), "{:.2f}") for t in times]
        cells += [cell(k, f) for k, _, f, _ in COLUMNS[2:]]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_outputs(results: dict, out: Path, args_dict: dict) -> dict:
    """Write md/csv/json/figures; returns ``{scenario: {policy: summary}}``."""
    out.mkdir(parents=True, exist_ok=True)
    wall = results.pop("_wall_s", float("nan"))
    summaries, md, figs = {}, [], []
    md.append("# uavtrack leaderboard\n")
    md.append(f"{args_dict['episodes']} episodes per policy and scenario, seeds {args_dict['seed']}…"
              f"{args_dict['seed'] + args_dict['episodes'] - 1}; uavtrack {uavtrack_env.__version__}. "
              f"Ranked by time-mean position RMSE. Regenerate: `{args_dict['command']}`\n")
    md.append("Columns: time-mean RMSE over the episode; pos@t: position RMSE at time t; entropy: mean "
              "filter entropy; formation: median first time all bearing separations are within 5° of the "
              "optimal layout (–: not reached); final δ err: median largest separation error at the end; "
              "RMSE/PCRLB: filter RMSE over the Cramér–Rao bound of the flown trajectory (≥ 1 up to noise); "
              "ANEES: average NEES (its 95 % band in the JSON); latency: median per team decision.\n")
    for sc, pols in results.items():
        rows = {p: summary_row(r) for p, r in pols.items()}
        summaries[sc] = rows
        md.append(f"## {sc}\n")
        md.append(markdown_table(rows) + "\n")
        paths = figures.all_figures(pols, out / "figures", sc, dt=next(iter(pols.values()))["dt"])
        figs += paths
        md.append("\n".join(f"![{p.stem}](figures/{p.name})" for p in paths) + "\n")
    md.append(f"Wall time: {wall:.1f} s on {platform.processor() or platform.machine()}, "
              f"{args_dict['workers'] or 'all'} workers ({args_dict['backend']} backend).\n")
    (out / "leaderboard.md").write_text("\n".join(md))
    with open(out / "leaderboard.csv", "w", newline="") as f:
        keys = sorted({k for rows in summaries.values() for r in rows.values() for k in r if k != "anees_band"})
        w = csv.writer(f)
        w.writerow(["scenario", "policy"] + keys)
        for sc, rows in summaries.items():
            for p, r in rows.items():
                w.writerow([sc, p] + [r.get(k) for k in keys])
    record = {
        "version": uavtrack_env.__version__,
        "config": args_dict,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "wall_s": wall,
        "scenarios": {sc: scenarios.get(sc, **args_dict["overrides"]).to_dict() for sc in results},
        "summary": summaries,
        "episodes": {sc: {p: episode_records(r) for p, r in pols.items()} for sc, pols in results.items()},
    }
    (out / "leaderboard.json").write_text(json.dumps(record, indent=1, default=float))
    return summaries, figs


def main(argv=None) -> dict:
    """Command-line entry point (``uavtrack-leaderboard``)."""
    p = argparse.ArgumentParser(prog="uavtrack-leaderboard", description=__doc__.splitlines()[0])
    p.add_argument("--scenarios", nargs="+", default=None, help=f"default: {' '.join(DEFAULT_SCENARIOS)}")
    p.add_argument("--policies", nargs="+", default=None,
                   help="registry names, ppo:<model.zip>, module:Class (default: all registered + shipped models)")
    p.add_argument("--episodes", type=int, default=None, help="episodes per policy and scenario (default 200; 10 with --quick)")
    p.add_argument("--seed", type=int, default=0, help="first seed; episodes use seed, seed+1, ...")
    p.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    p.add_argument("--backend", default="process", choices=list(backends.BACKENDS),
                   help="serial (one process), process (a local pool, default) or ray (pip install .[ray])")
    p.add_argument("--address", default=None,
                   help="ray backend: a running cluster, 'auto' or 'ray://host:10001' "
                        "(default: start a local Ray with --workers CPUs)")
    p.add_argument("--out", default="out/leaderboard")
    p.add_argument("--set", nargs="*", metavar="KEY=VALUE", help="scenario overrides for every scenario")
    p.add_argument("--quick", action="store_true", help="few episodes on paper-2uav (CI and the README demo)")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    overrides = scenarios.parse_overrides(args.set)
    scen = args.scenarios or (["paper-2uav"] if args.quick else DEFAULT_SCENARIOS)
    for s in scen:
        scenarios.get(s)  # unknown names fail before any work
    episodes = args.episodes or (10 if args.quick else 200)
    if episodes < 1:
        raise SystemExit(f"--episodes must be >= 1, got {episodes}")
    pols = args.policies or (policy_names() + [m for s in scen for m in shipped_models(s)])
    pols = list(dict.fromkeys(pols))
    for pol in pols:  # fail before any work on a policy that cannot be built
        if pol.startswith("ppo:"):
            if not Path(pol[4:]).exists():
                raise ValueError(f"PPO model file not found: {pol[4:]!r}")
        else:
            policy_class(pol)
    command = "python -m baselines.leaderboard " + " ".join(argv if argv is not None else sys.argv[1:])
    args_dict = {"scenarios": scen, "policies": pols, "episodes": episodes, "seed": args.seed,
                 "workers": args.workers, "backend": args.backend, "overrides": overrides,
                 "quick": args.quick, "command": command.strip()}
    if args.address is not None and args.backend != "ray":
        raise SystemExit("--address needs --backend ray")
    results = evaluate(pols, scen, episodes, args.seed, overrides, args.backend, args.workers,
                       show_progress=not args.no_progress, address=args.address)
    out = Path(args.out)
    summaries, figs = write_outputs(results, out, args_dict)
    for sc, rows in summaries.items():
        print(f"\n## {sc} ({episodes} episodes)\n\n" + markdown_table(rows))
    print(f"\ntables: {out / 'leaderboard.md'}  csv: {out / 'leaderboard.csv'}  json: {out / 'leaderboard.json'}")
    print(f"figures: {out / 'figures'}/")
    return summaries


def cli() -> None:
    """Console-script entry point: like ``main`` but returns nothing, so the exit status is 0."""
    main()


if __name__ == "__main__":
    cli()
