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
import contextlib
import csv
import io
import json
import math
import os
import platform
import re
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import uavtrack_env
from uavtrack_env import plugins, scenarios

from . import backends, figures, metrics, report, stats, tasks
from . import names as policy_names
from .atomic import write_json, write_text
from .evaluation import SERIES, TRACK_SERIES, EpisodeSpec, Evaluation, episode_records, merge

MODELS_DIR = Path(__file__).parent / "models"
RMSE_TIMES = (300, 600, 900, 1200, 1500)
#: End of the "approach stage" window [s] for the approach RMSE: from about 113 km at the
#: 110 m/s cruise speed no UAV reaches the 20 km standoff before ~850 s.
APPROACH_S = tasks.APPROACH_WINDOW[1]
DEFAULT_SCENARIOS = ["paper-2uav", "paper-3uav", "paper-4uav", "maneuver-2uav", "maneuver-3uav", "maneuver-4uav"]
DEFAULT_REFERENCE = "feedback"
SCHEMA = "uavtrack-leaderboard/2"
LOCK_NAME = ".lock"
#: The tables of one output set, in the order they are moved into place (the json last).
OUTPUT_TABLES = ("leaderboard.csv", "leaderboard.md", "leaderboard.json")
#: Name prefix of the staging folder a set is written into before it is published.
STAGING_PREFIX = ".staging-"

# column key, header, format, lower-is-better (None: not ranked)
COLUMNS = [
    ("pos_rmse_mean", "pos RMSE [m]", "{:.2f}", True),
    ("vel_rmse_mean", "vel RMSE [m/s]", "{:.3f}", True),
    ("pos_rmse_approach", "pos RMSE ≤800 s", "{:.2f}", True),
    ("entropy_mean", "entropy [nats]", "{:.2f}", True),
    ("formation_time_median", "formation [s]", "{:.0f}", True),
    ("final_formation_err_deg", "final δ err [°]", "{:.1f}", True),
    ("efficiency", "RMSE/PCRLB", "{:.3f}", None),
    ("pcrlb_rms_mean", "PCRLB, window [m]", "{:.2f}", None),
    ("geometry_bound_rms_mean", "best-geometry bound [m]", "{:.2f}", None),
    ("gap_closed", "gap closed vs LGVF", "{:.0%}", None),
    ("anees", "ANEES", "{:.2f}", None),
    ("latency_us", "latency [µs]", "{:.0f}", True),
    ("return_mean", "return", "{:.2f}", False),
]


# -- policies ------------------------------------------------------------------------------
def shipped_models(scenario: str | None = None) -> list[str]:
    """``ppo:<zip>`` specs of the models shipped in ``baselines/models`` (for ``scenario`` if given)."""
    zips = sorted(MODELS_DIR.glob("*.zip")) if MODELS_DIR.exists() else []
    return [f"ppo:{_short_path(z)}" for z in zips if scenario is None or scenario in z.stem]


def _short_path(path: Path) -> str:
    # relative to the working directory when under it: no home paths in the records
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def policy_label(spec: str) -> str:
    """Short display name (``ppo:path/to/x.zip`` -> ``ppo:x``; parameters kept as written)."""
    name, _ = split_params(spec)
    short = name
    if name.startswith(("ppo:", "rllib:")):
        kind, path = name.split(":", 1)
        short = f"{kind}:{Path(path).stem}"
    return short + spec[len(name) :]


def _split_top(text: str) -> list[str]:
    # split on commas outside brackets, braces and quotes, so JSON lists stay whole
    parts, depth, quote, cur = [], 0, None, []
    for ch in text:
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{(":
            depth += 1
        elif ch in "]})":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append("".join(cur))
            cur = []
            continue
        cur.append(ch)
    parts.append("".join(cur))
    return [p.strip() for p in parts if p.strip()]


def split_params(spec: str) -> tuple[str, dict]:
    """``name[key=value,...]`` -> ``(name, {key: value})``; values parse as JSON where they do.

    ``feedback[k=[2.0,2.0],handover=false]`` -> ``("feedback", {"k": [2.0, 2.0], "handover": False})``.
    The square brackets keep parameters apart from ``module:Class`` and ``ppo:<path>``.
    """
    import json

    if not spec.endswith("]") or "[" not in spec:
        if "[" in spec or "]" in spec:
            raise ValueError(f"policy {spec!r}: parameters are written name[key=value,...]")
        return spec, {}
    name, inner = spec[: spec.index("[")], spec[spec.index("[") + 1 : -1]
    if not name:
        raise ValueError(f"policy {spec!r}: a policy name must come before [parameters]")
    params = {}
    for item in _split_top(inner):
        key, eq, val = item.partition("=")
        key = key.strip()
        if not eq or not key.isidentifier():
            raise ValueError(f"policy {spec!r}: parameter {item!r} is not key=value")
        try:
            params[key] = json.loads(val)
        except json.JSONDecodeError:
            params[key] = val.strip()
    return name, params


def unique_labels(specs: list[str]) -> dict[str, str]:
    """A distinct display label per spec: models with the same file name get their folders."""
    labels = {s: policy_label(s) for s in specs}
    for depth in range(2, 6):
        dup = {lab for lab in labels.values() if list(labels.values()).count(lab) > 1}
        if not dup:
            break
        for s in specs:
            name, _ = split_params(s)
            if labels[s] in dup and name.startswith(("ppo:", "rllib:")):
                kind, path = name.split(":", 1)
                p = Path(path)
                tail = "/".join((p.parent.parts[-(depth - 1) :] if depth > 1 else ()) + (p.stem,))
                labels[s] = f"{kind}:{tail}" + s[len(name) :]
    seen: dict[str, int] = {}
    for s in specs:  # still equal (same folders): number them, keep both rows
        seen[labels[s]] = seen.get(labels[s], 0) + 1
        if seen[labels[s]] > 1:
            labels[s] = f"{labels[s]}#{seen[labels[s]]}"
    return labels


_LOADED: dict = {}  # ppo spec -> its SB3 model, loaded once per run for the checks


def check_policy(spec: str, scenario) -> None:
    """Build ``spec`` for ``scenario`` (as the workers will); raises ``ValueError`` saying why not."""
    from uavtrack_env.world import World

    from . import make_policy
    from .policy import Policy

    name, params = split_params(spec)
    if name in _LOADED:  # the same zip for another scenario: reuse the network, check the layout
        params = {**params, "sb3_model": _LOADED[name]}
    try:
        pol = make_policy(name, World(scenario, num_envs=1), **params)
        if name.startswith("ppo:"):
            _LOADED[name] = pol.sb3
    except (ValueError, TypeError, ImportError, AttributeError, FileNotFoundError) as e:
        raise ValueError(f"policy {spec!r} cannot run scenario {scenario.name!r}: {e}") from e
    if not isinstance(pol, Policy):
        raise ValueError(f"policy {spec!r} is a {type(pol).__name__}, not a baselines.Policy subclass")
    if type(pol).decide is Policy.decide:
        raise ValueError(f"policy {spec!r} ({type(pol).__name__}) does not implement decide(team, obs)")


# -- what runs -----------------------------------------------------------------------------
@dataclass
class Unit:
    """One table of the leaderboard: a task (or a bare scenario), its seeds and its policies."""

    key: str
    scenario: str
    overrides: dict
    window: tuple
    task: tasks.Task | None = None
    policies: dict = field(default_factory=dict)  # label -> spec
    skipped: dict = field(default_factory=dict)  # label -> why

    @property
    def metric(self) -> str:
        """The headline metric (``metrics.episode_headlines``): the task's, ``pos_rms`` for a bare scenario."""
        return self.task.metric if self.task is not None else "pos_rms"

    def build(self):
        """The scenario object (validates the overrides)."""
        return scenarios.get(self.scenario, **self.overrides)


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
    episodes: int,
    seed: int,
    overrides: dict,
    backend: str,
    workers: int | None,
    show_progress: bool = True,
    address: str | None = None,
) -> Evaluation:
    """Run every policy on every scenario; ``result[scenario][label]`` is a merged result, ``result.wall_s`` the time."""
    labels = unique_labels(list(dict.fromkeys(policies)))
    units = [
        Unit(sc, sc, dict(overrides), tasks.WHOLE_EPISODE, policies={v: k for k, v in labels.items()})
        for sc in scenario_names
    ]
    return run_units(units, list(range(seed, seed + episodes)), backend, workers, show_progress, address)


# -- statistics ----------------------------------------------------------------------------
def summary_row(res: dict, window: tuple = tasks.WHOLE_EPISODE, metric: str = "pos_rms") -> dict:
    """The scalar metrics of one policy on one scenario (``window``: the headline's, in s).

    Besides the time-mean RMSE columns: ``headline_*`` (mean and 95 % CI over seeds of the
    per-episode ``metric`` over ``window``, ``metrics.episode_headlines``), ``window_rms_*``
    (the same for the position RMS error, the earlier headline) and the rule columns
    (violations, closest UAV-target range, time inside the keep-out radius, closest UAV-UAV
    separation, arrival).
    """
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
    if "min_range" in res["series"]:
        head = stats.mean_ci(headline_values(res, window, metric))
        s.update(headline_mean=head.mean, headline_lo=head.lo, headline_hi=head.hi, headline_n=head.n)
        rms = head if metric == "pos_rms" else stats.mean_ci(headline_values(res, window, "pos_rms"))
        s.update(window_rms_mean=rms.mean, window_rms_lo=rms.lo, window_rms_hi=rms.hi)
        recs = episode_records(res, window)
        inside = stats.mean_ci([r["time_inside_s"] for r in recs])
        seps = [r["min_separation_m"] for r in recs if r["min_separation_m"] is not None]
        s.update(
            standoff_m=res.get("standoff", 0.0),
            violations=int(sum(r["violation"] for r in recs)),
            violation_rate=float(np.mean([r["violation"] for r in recs])),
            standoff_violations=int(sum(r["standoff_violation"] for r in recs)),
            min_range_min_m=float(min(r["min_range_m"] for r in recs)),
            min_range_mean_m=float(np.mean([r["min_range_m"] for r in recs])),
            time_inside_mean_s=inside.mean,
            time_inside_lo=inside.lo,
            time_inside_hi=inside.hi,
            min_separation_min_m=float(min(seps)) if seps else None,
        )
        bounds = {k: [r[k] for r in recs] for k in ("pcrlb_rms", "geometry_bound_rms") if k in recs[0]}
        s.update({f"{k}_mean": float(np.mean(v)) for k, v in bounds.items()})
        if "arrival_violation" in recs[0]:
            arrived = [r["arrival_time_s"] for r in recs if r["arrival_time_s"] is not None]
            s.update(
                arrival_radius_m=res.get("arrival_radius", 0.0),
                arrival_violations=int(sum(r["arrival_violation"] for r in recs)),
                arrival_rate=len(arrived) / len(recs),
                arrival_time_median_s=float(np.median(arrived)) if arrived else None,
                far_range_window_max_m=float(max(r["far_range_window_m"] for r in recs)),
                far_range_end_max_m=float(max(r["far_range_end_m"] for r in recs)),
                time_outside_mean_s=float(np.mean([r["time_outside_s"] for r in recs])),
            )
    return s


def headline_values(res: dict, window: tuple, metric: str = "pos_rms") -> np.ndarray:
    """Per-seed headline values: each episode's ``metric`` over ``window`` (``metrics.episode_headlines``;
    ``pos_rms``, the position RMS error [m], by default)."""
    return metrics.episode_headlines(res["series"]["pos_sq"], res["dt"], tuple(window), (metric,))[metric]


def _common(a_seeds, a_vals, b_seeds, b_vals):
    # the seeds both ran (all of them unless a run was interrupted), in a's order
    ib = {s: i for i, s in enumerate(b_seeds)}
    seeds = [s for s in a_seeds if s in ib]
    ia = {s: i for i, s in enumerate(a_seeds)}
    return seeds, np.asarray([a_vals[ia[s]] for s in seeds]), np.asarray([b_vals[ib[s]] for s in seeds])


def compare(per_seed: dict, a: str, b: str) -> stats.Paired:
    """Paired comparison of policy ``a`` against ``b`` on the seeds both ran."""
    seeds, va, vb = _common(*per_seed[a], *per_seed[b])
    if not seeds:
        raise ValueError(f"{a} and {b} share no seed: nothing to pair")
    return stats.paired(va, vb, seeds=seeds, reference_seeds=seeds)


def rank_policies(per_seed: dict, violations: dict | None = None, allow_violations: bool = False) -> dict:
    """Ranks with ties from per-seed headline values ``{label: (seeds, values)}`` (lower is better).

    Policies are sorted by mean; one whose paired 95 % interval against the policy ranked just
    above includes 0 shares that rank (``tied``). A policy with violations (``{label: count}``)
    gets no rank (``excluded``) unless ``allow_violations``. Returns
    ``{label: {"rank", "tied", "excluded", "order"}}``, ``order`` the display position.
    """
    violations = violations or {}
    means = {p: float(np.nanmean(v)) for p, (_, v) in per_seed.items()}
    excluded = {p for p in per_seed if violations.get(p, 0) > 0 and not allow_violations}
    ranked = sorted((p for p in per_seed if p not in excluded), key=lambda p: means[p])
    out, rank = {}, 0
    for i, p in enumerate(ranked):
        tied = i > 0 and not compare(per_seed, p, ranked[i - 1]).distinguishable
        rank = rank if tied else i + 1
        out[p] = {"rank": rank, "tied": bool(tied), "excluded": False, "order": i}
    for j, p in enumerate(sorted(excluded, key=lambda p: means[p])):
        out[p] = {"rank": None, "tied": False, "excluded": True, "order": len(ranked) + j}
    return out


def unit_summary(unit: Unit, results: dict, reference: str | None, allow_violations: bool) -> tuple[dict, list]:
    """``({label: row}, display order)`` of one unit: metrics, CIs, paired diffs, ranks."""
    rows = {p: summary_row(r, unit.window, unit.metric) for p, r in results.items()}
    per_seed = {p: (r["seeds"], headline_values(r, unit.window, unit.metric)) for p, r in results.items()}
    ranks = rank_policies(per_seed, {p: rows[p]["violations"] for p in rows}, allow_violations)
    ref = reference if reference in results else None
    anchor = rows.get("lgvf")
    for p, row in rows.items():
        row.update(ranks[p])
        row["reference"] = ref
        row["metric"] = unit.metric
        if anchor is not None and "geometry_bound_rms_mean" in row:
            # the share of the gap between LGVF and the best geometry at this policy's ranges it closes
            gap = anchor["window_rms_mean"] - row["geometry_bound_rms_mean"]
            row["gap_closed"] = float((anchor["window_rms_mean"] - row["window_rms_mean"]) / gap) if gap > 0 else None
        if ref is not None and p != ref:
            d = compare(per_seed, p, ref)
            row.update(
                vs_ref_diff=d.diff.mean,
                vs_ref_lo=d.diff.lo,
                vs_ref_hi=d.diff.hi,
                vs_ref_p_improve=d.p_improve,
                vs_ref_distinguishable=d.distinguishable,
            )
    return rows, sorted(rows, key=lambda p: ranks[p]["order"])


# -- tables --------------------------------------------------------------------------------
def _fmt(v, fmt):
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else fmt.format(v)


def _est(row, key, spec="{:.2f}"):
    return stats.Estimate(
        row[f"{key}_mean" if f"{key}_mean" in row else key], row[f"{key}_lo"], row[f"{key}_hi"], 0
    ).fmt(spec)


def rank_text(row: dict) -> str:
    """``1``, ``=2`` (shares rank 2 with the policy above) or ``✗`` (violates the rule)."""
    if row.get("excluded"):
        return "✗"
    if row.get("rank") is None:
        return "–"
    return f"={row['rank']}" if row.get("tied") else str(row["rank"])


def _km(v):
    return None if v is None else v / 1e3


def violation_text(row: dict) -> str:
    """``k/n`` episodes breaking a rule, with which (``2/50 ✗ (keep-out 2, arrival 0)``), bold when any."""
    v, n = row["violations"], row["headline_n"]
    if not v:
        return f"0/{n}"
    return f"**{v}/{n} ✗** (keep-out {row.get('standoff_violations', v)}, arrival {row.get('arrival_violations', 0)})"


def ranked_table(rows: dict, order: list, headline: str | None = None) -> str:
    """The ranked table: headline with CI, paired difference to the reference, the earlier RMS
    headline where the task ranks by another, the rules."""
    ref = next((r.get("reference") for r in rows.values() if r.get("reference")), None)
    metric = next((r.get("metric") for r in rows.values() if r.get("metric")), "pos_rms")
    headline = headline or tasks.HEADLINE_LABELS[metric]
    rms_col = metric != "pos_rms" and all("window_rms_mean" in r for r in rows.values())
    head = ["rank", "policy", f"{headline} (95 % CI)"]
    if ref:
        head += [f"Δ vs {ref} (95 % CI)", f"P(better than {ref})"]
    if rms_col:
        head += ["pos RMS error [m] (95 % CI)"]
    head += [
        "violations (keep-out / arrival)",
        "closest range [km]",
        "farthest at window end / horizon [km]",
        "arrived / time [s]",
        "min UAV sep. [m]",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for p in order:
        r = rows[p]
        cells = [rank_text(r), p, _est(r, "headline")]
        if ref:
            if p == ref:
                cells += ["(reference)", "–"]
            else:
                mark = "" if r.get("vs_ref_distinguishable") else " ~"
                cells += [
                    stats.Estimate(r["vs_ref_diff"], r["vs_ref_lo"], r["vs_ref_hi"], 0).fmt("{:+.2f}") + mark,
                    _fmt(r["vs_ref_p_improve"], "{:.0%}"),
                ]
        if rms_col:
            cells.append(_est(r, "window_rms"))
        cells += [
            violation_text(r),
            _fmt(r["min_range_min_m"] / 1e3, "{:.1f}"),
            f"{_fmt(_km(r.get('far_range_window_max_m')), '{:.1f}')} / {_fmt(_km(r.get('far_range_end_max_m')), '{:.1f}')}",
            f"{_fmt(r.get('arrival_rate'), '{:.0%}')} / {_fmt(r.get('arrival_time_median_s'), '{:.0f}')}",
            _fmt(r["min_separation_min_m"], "{:.0f}"),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def markdown_table(rows: dict, order: list | None = None) -> str:
    """The full metrics table (by position RMSE, or in ``order``), the best value of each ranked column in bold."""
    order = list(order) if order is not None else sorted(rows, key=lambda p: rows[p]["pos_rmse_mean"])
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

        cells = [rank_text(r) if "rank" in r else str(rank), p] + [cell(k, f) for k, _, f, _ in COLUMNS[:2]]
        cells += [_fmt(r.get(f"pos_rmse_t{t}"), "{:.2f}") for t in times]
        cells += [cell(k, f) for k, _, f, _ in COLUMNS[2:]]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def suite_table(summaries: dict, units: list[Unit]) -> str:
    """Policies × tasks: headline mean [95 % CI] (rank), ✗ for rule violations, – where skipped
    (the headline is each task's ``metric``, ``tasks.HEADLINE_LABELS``)."""
    pols = list(dict.fromkeys(p for u in units for p in list(u.policies) + list(u.skipped)))
    lines = ["| policy | " + " | ".join(u.key for u in units) + " |", "|---|" + "---|" * len(units)]
    for p in pols:
        cells = []
        for u in units:
            r = summaries.get(u.key, {}).get(p)
            if r is None:
                cells.append("– (skipped)" if p in u.skipped else "–")
                continue
            txt = f"{_est(r, 'headline')} ({rank_text(r)})"
            if r["violations"]:
                txt += f" {r['violations']}/{r['headline_n']} viol. (k-o {r.get('standoff_violations', r['violations'])}, arr. {r.get('arrival_violations', 0)})"
            cells.append(txt)
        lines.append(f"| {p} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


# -- outputs -------------------------------------------------------------------------------
@contextlib.contextmanager
def out_lock(out: Path):
    """Hold ``out/.lock`` while a run writes into ``out``; refuse a folder another live run holds.

    The lock is ``fcntl.flock`` on a file that is never removed: the kernel gives it to one
    holder at a time and frees it when that process ends, however it ends (a crash or
    ``kill -9`` leaves nothing stale to take over), and no path is unlinked that another run may
    have just opened. The holder's pid is written into the file after it holds the lock, for the
    refusal's message only. (flock is advisory and local: an ``--out`` on a network file system
    may not see another machine's lock.)
    """
    import fcntl

    out.mkdir(parents=True, exist_ok=True)
    lock = out / LOCK_NAME
    try:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    except IsADirectoryError:
        raise SystemExit(f"{lock} is a directory, not a lock file: remove it or use another --out") from None
    except OSError as e:
        raise SystemExit(f"cannot open the lock file {lock}: {e.strerror}") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            raise SystemExit(
                f"another leaderboard run (pid {holder}) is writing into {out}; wait for it or use another --out"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        try:
            yield lock
        finally:
            os.ftruncate(fd, 0)  # released: no pid to name
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


#: CSV column order: identity, the headline with its interval, the rules, then the rest (alphabetical)
CSV_FIRST = (
    ("rank", "tied", "excluded", "reference"),
    ("headline_mean", "headline_lo", "headline_hi", "headline_n", "vs_ref_diff", "vs_ref_lo", "vs_ref_hi"),
    (
        "violations",
        "violation_rate",
        "standoff_violations",
        "arrival_violations",
        "standoff_m",
        "min_range_min_m",
        "arrival_radius_m",
        "arrival_rate",
        "arrival_time_median_s",
        "far_range_window_max_m",
        "far_range_end_max_m",
    ),
)


def _csv(summaries: dict, run_id: str = "") -> str:
    present = {k for rows in summaries.values() for r in rows.values() for k in r if k != "anees_band"}
    first = [k for group in CSV_FIRST for k in group if k in present]
    keys = first + sorted(present - set(first))
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["task", "policy"] + keys + ["run_id"])
    for key, rows in summaries.items():
        for p, r in rows.items():
            w.writerow([key, p] + ["" if r.get(k) is None else r.get(k) for k in keys] + [run_id])
    return buf.getvalue()


def write_outputs(
    results: Evaluation | Mapping[str, dict],
    out: Path,
    args_dict: dict,
    units: list[Unit] | None = None,
    reference: str | None = DEFAULT_REFERENCE,
    allow_violations: bool = False,
    replay: list[str] | None = None,
    wall: float | None = None,
    partial: bool | None = None,
    write_figures: bool = True,
) -> tuple[dict, list[Path]]:
    """Write md/csv/json/figures (and replays) as one set; returns ``(summaries, figure paths)``.

    The whole set is first written into a private staging folder inside ``out`` (so a full
    disk or an error fails before any file of ``out`` changes), then moved into place file by
    file with ``os.replace``, the three tables last. Every table carries the same ``run_id``
    (:func:`new_run_id`); :func:`read_outputs` refuses a folder whose tables disagree (what a
    crash between two renames would leave).

    ``results``: an :class:`Evaluation` (its wall time and partial flag are the defaults of
    ``wall`` and ``partial``) or a plain ``{key: {label: merged result}}`` (wall time unknown).
    """
    out.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=out))
    try:
        summaries, staged = _stage_outputs(
            results, stage, args_dict, units, reference, allow_violations, replay, wall, partial, write_figures
        )
        figs = _publish(stage, out, staged)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return summaries, figs


def new_run_id() -> str:
    """A fresh id for one output set: UTC time to the second and 8 random hex digits."""
    import uuid

    return time.strftime("%Y%m%dT%H%M%SZ", time.gmtime()) + "-" + uuid.uuid4().hex[:8]


def _publish(stage: Path, out: Path, figures_staged: list[Path]) -> list[Path]:
    # figures and replays first, the tables last: until the json lands, readers see the old set
    moved = []
    for src in figures_staged:
        dest = out / src.relative_to(stage)
        dest.parent.mkdir(parents=True, exist_ok=True)
        os.replace(src, dest)
        moved.append(dest)
    for name in OUTPUT_TABLES:
        os.replace(stage / name, out / name)
    return moved


def read_outputs(out: str | os.PathLike) -> dict:
    """Load ``out/leaderboard.json`` after checking that the md, csv and json are one run's set.

    Raises ``ValueError`` naming each table's ``run_id`` where they differ or one is missing (a
    set mixed by a crash while it was being moved into place, or files of an older version).
    """
    out = Path(out)
    for name in OUTPUT_TABLES:
        if not (out / name).is_file():
            raise ValueError(f"{out / name} is missing: {out} does not hold a complete leaderboard output set")
    md = re.search(r"run id `([^`]+)`", (out / "leaderboard.md").read_text(encoding="utf-8", errors="replace"))
    with open(out / "leaderboard.csv", newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    try:
        record = json.loads((out / "leaderboard.json").read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{out / 'leaderboard.json'} is not valid JSON: {e}") from None
    csv_ids = {r.get("run_id") or None for r in rows}
    ids = {
        "leaderboard.md": md.group(1) if md else None,
        "leaderboard.csv": csv_ids.pop() if len(csv_ids) == 1 else None,
        "leaderboard.json": record.get("run_id") if isinstance(record, dict) else None,
    }
    if not rows:  # a run that ranked nothing: the csv is a bare header and cannot disagree
        ids["leaderboard.csv"] = ids["leaderboard.json"]
    if None in ids.values() or len(set(ids.values())) != 1:
        listing = ", ".join(f"{k}: {v or 'no run id'}" for k, v in ids.items())
        raise ValueError(f"{out} holds a mixed or unstamped output set ({listing}); rerun the leaderboard into it")
    return record


def _stage_outputs(results, out, args_dict, units, reference, allow_violations, replay, wall, partial, write_figures):
    # everything write_outputs publishes, written into the staging folder ``out``
    from . import replay as replays

    run_id = new_run_id()
    if wall is None:
        wall = results.wall_s if isinstance(results, Evaluation) else float("nan")
    if partial is None:
        partial = results.partial if isinstance(results, Evaluation) else False
    why = results.why if isinstance(results, Evaluation) else ""
    if units is None:
        units = [
            Unit(k, k, dict(args_dict.get("overrides", {})), tasks.WHOLE_EPISODE, policies={p: p for p in pols})
            for k, pols in results.items()
        ]
    summaries, orders, md, figs = {}, {}, [], []
    replays_html = {}
    seeds = args_dict["seeds"]
    md.append("# uavtrack leaderboard\n")
    if partial:
        md.append(
            f"> **PARTIAL RESULTS: the run was interrupted{' (' + why + ')' if why else ''}.** Only the episode batches that finished "
            "are included; policies may have fewer episodes than asked (see n), and comparisons use "
            "the seeds both policies finished.\n"
        )
    md.append(
        f"{len(seeds)} episodes per policy and task, held-out seeds {seeds[0]}…{seeds[-1]}; "
        f"uavtrack {uavtrack_env.__version__}; run id `{run_id}`. Regenerate: `{args_dict['command']}`\n"
    )
    md.append(READING)
    if len(seeds) < MIN_EPISODES_FOR_CI:
        md.append(small_sample_note(len(seeds)) + "\n")
    for u in units:
        pols = results.get(u.key, {})
        for p, why in u.skipped.items():
            md.append(f"- note: `{p}` skipped on {u.key}: {why}")
        if u.skipped:
            md.append("")
        if not pols:
            continue
        rows, order = unit_summary(u, pols, reference, allow_violations)
        summaries[u.key], orders[u.key] = rows, order
        sc = u.build()
        w = f"{u.window[0]:.0f}–{u.window[1]:.0f} s" if u.window[1] is not None else "the whole episode"
        if u.window[1] is not None and sc.horizon < u.window[1]:
            # a --set horizon shorter than the task's window: say what the numbers cover
            w = f"{u.window[0]:.0f}–{sc.horizon:g} s (the task's {w} window, cut at a {sc.horizon:g} s horizon)"
        rule = rules_text(sc)
        md.append(f"## {u.key}\n")
        label = tasks.HEADLINE_LABELS[u.metric].split(" [")[0]
        md.append(f"Scenario `{sc.name}` ({sc.n_uavs} UAVs); headline: {label} over {w}; rules: {rule}.\n")
        md.append(ranked_table(rows, order) + "\n")
        md.append(ALL_METRICS_NOTE)
        md.append(markdown_table(rows, order) + "\n")
        with_tracks = {p: pols[p] for p in order if "tracks" in pols[p]}
        paths = []
        if write_figures:  # the page is written with the figures: its replays only then
            replays_html[u.key] = {
                p: report.replay_data(with_tracks[p]["tracks"], dt=sc.dt, standoff=sc.standoff) for p in with_tracks
            }
            paths = figures.all_figures(with_tracks, out / "figures", u.key, dt=sc.dt) if with_tracks else []
            per_seed = {p: headline_values(pols[p], u.window, u.metric) for p in order}
            paths.append(
                figures.distribution(
                    per_seed,
                    out / "figures" / f"{u.key}_distribution.png",
                    f"{u.key}: per-seed {label} ({w})",
                    marked={p for p in order if rows[p]["violations"]},
                )
            )
        for p in order if replay == [] else [q for q in (replay or []) if q in with_tracks]:
            if p in with_tracks:
                path = out / "replays" / f"{u.key}_{_file_safe(p)}.gif"
                paths.append(
                    replays.write_gif(
                        with_tracks[p]["tracks"], path, title=f"{p} on {u.key}", dt=sc.dt, standoff=sc.standoff
                    )
                )
        figs += paths
        md.append("\n".join(f"![{p.stem}]({p.relative_to(out).as_posix()})" for p in paths) + "\n")
    if len(units) > 1 and summaries:
        md.insert(3, "## Summary (policies × tasks)\n\n" + suite_table(summaries, units) + "\n")
    md.append(
        f"Wall time: {wall:.1f} s on {platform.processor() or platform.machine()}, "
        f"{args_dict['workers'] or 'all'} workers ({args_dict['backend']} backend).\n"
    )
    write_text(out / "leaderboard.md", "\n".join(md))
    if write_figures:  # the page embeds the figures: without them it would say less than the md
        figs.append(report.write_report(out / "leaderboard.html", "\n".join(md), out, replays_html, run_id))
    write_text(out / "leaderboard.csv", _csv(summaries, run_id))
    record = {
        "schema": SCHEMA,
        "run_id": run_id,
        "version": uavtrack_env.__version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "config": args_dict,
        "partial": partial,
        "partial_why": why,
        "wall_s": wall,
        "seed_split": {
            "train": [tasks.TRAIN_SEEDS.start, tasks.TRAIN_SEEDS.stop - 1],
            "validation": [tasks.VALIDATION_SEEDS.start, tasks.VALIDATION_SEEDS.stop - 1],
            "evaluation": [tasks.EVAL_SEEDS.start, tasks.EVAL_SEEDS.stop - 1],
        },
        "tasks": {
            u.key: {
                "task": u.task.as_dict() if u.task else None,
                "scenario_name": u.scenario,
                "window": list(u.window),
                "metric": u.metric,
                "seeds": seeds,
                "reference": next((r["reference"] for r in summaries.get(u.key, {}).values()), None),
                "ranking": orders.get(u.key, []),
                "policies": u.policies,
                "skipped": u.skipped,
            }
            for u in units
        },
        "scenarios": {u.key: u.build().to_dict() for u in units},
        "summary": summaries,
        "episodes": {
            u.key: {p: _records(r, u.window, u.metric) for p, r in results.get(u.key, {}).items()} for u in units
        },
    }
    write_json(out / "leaderboard.json", record)
    return summaries, figs


def _records(res: dict, window: tuple, metric: str = "pos_rms") -> list[dict]:
    # per-episode records with the headline value the CIs and pairings were computed from
    head = headline_values(res, window, metric)
    return [{**rec, "headline": float(h)} for rec, h in zip(episode_records(res, window), head)]


def _file_safe(label: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in label)


#: Below this many episodes a bootstrap interval over seeds is too rough to trust: the run says so
MIN_EPISODES_FOR_CI = 20


def small_sample_note(n: int) -> str:
    """The warning printed and written when the intervals come from fewer than ``MIN_EPISODES_FOR_CI`` episodes."""
    return (
        f"> **Warning: {n} episodes per policy.** A 95 % bootstrap interval over fewer than "
        f"{MIN_EPISODES_FOR_CI} seeds understates its own uncertainty; read the intervals and ranks "
        "as a smoke test, not a result (`--episodes 50` or more for a result)."
    )


def rules_text(sc) -> str:
    """The rules of a scenario in words (the md header of a table)."""
    parts = []
    if sc.standoff > 0:
        parts.append(f"no UAV within {sc.standoff / 1e3:.0f} km of the true target")
    if sc.arrival_radius > 0:
        parts.append(
            f"every UAV inside its arrival corridor, max({sc.arrival_radius / 1e3:.0f} km, "
            f"{1 + sc.arrival_slack:.2f} r(0) - {sc.arrival_closing:.2f} v (t - {sc.arrival_grace:.0f} s)+)"
        )
    return "; ".join(parts) or "none"


ALL_METRICS_NOTE = """All metrics, the same episodes. They aggregate differently from the headline: *pos/vel RMSE*
is the RMS over seeds at each step, then its mean over the whole episode (the headline is each
seed's value over the task's window, then the mean over seeds); *pos ≤800 s* the same over 0-800 s.
*PCRLB* and *best-geometry bound* are per-seed RMS over the task's window, then the mean, as the
headline: the posterior Cramér-Rao bound of the flown trajectory, and of the same ranges flown in
the optimal fan of docs/model.md §2 (an anchor: what geometry alone could still buy at those
ranges). *gap closed* is the share of the gap between LGVF's error and that anchor the policy closes.
"""

READING = """How to read a table: the headline (*mean pos error*) is each episode's mean position error of
the fused estimate over the task's window, averaged over the seeds, with its 95 % bootstrap
interval over seeds (chosen for separating methods, `baselines/headline_study.py`; the earlier
headline, each episode's RMS error over the window, is the *pos RMS error* column). Every policy
runs the same seeds, so *Δ vs reference* is the mean per-seed difference (negative: better) with its
interval, and *P(better)* the share of seeds on which the policy beat the reference; `~` marks a
difference whose interval includes 0 (not distinguishable at these episodes). *rank* `=k` shares rank
k: its paired interval against the policy above includes 0. *violations* counts episodes that
broke a rule, and which: *keep-out*, some UAV inside the keep-out radius of the true target;
*arrival*, some UAV outside its closing corridor (docs/model.md §4.4: it may open its range by the
slack, must then close at the stated share of the cruise speed, down to the arrival radius). `✗`:
excluded from the ranking unless `--allow-violations`. *closest range* is the closest any UAV
came to the target, *farthest* the farthest UAV's range at the end of the headline window and at
the horizon (the worst episode), *arrived* the share of episodes in which every UAV got inside the
arrival radius and the median time it took, *min UAV sep.* the closest two UAVs came to each
other (reported, not a rule).
"""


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
        help="registry names, ppo:<model.zip>, rllib:<checkpoint>, module:Class, each optionally with "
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
        metavar="KEY=VALUE",
        help="scenario field overrides for every task, e.g. horizon=300 (default: none)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar (default: a bar on stderr)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures (default: write them)")
    plugins.add_plugin_argument(p)
    return p


#: Bytes one evaluated episode keeps per step until the outputs are written (its per-step series)
BYTES_PER_STEP = 8 * (len(SERIES) + len(TRACK_SERIES) + 1)


def memory_budget() -> int:
    """Half this machine's physical memory [bytes]: what a leaderboard run may hold in results."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") // 2
    except (ValueError, OSError, AttributeError):
        return 8 * 2**30


def check_memory(episodes: int, n_steps: list[int], n_policies: int) -> None:
    """Refuse, before any work, a run whose per-step results would not fit :func:`memory_budget`."""
    need = episodes * sum(n_steps) * n_policies * BYTES_PER_STEP
    budget = memory_budget()
    if need > budget:
        per = sum(n_steps) * n_policies * BYTES_PER_STEP
        raise ValueError(
            f"--episodes {episodes}: {n_policies} policies x {sum(n_steps)} steps of tables keep "
            f"{BYTES_PER_STEP} B a step and episode, {need / 2**30:.1f} GiB in all, more than half this machine's "
            f"memory ({budget / 2**30:.1f} GiB); at most {max(budget // per, 1)} episodes here"
        )


def plan(args) -> tuple[list[Unit], list[int], dict]:
    """Units, seeds and args record from parsed ``args``; every check runs here, before any work."""
    _LOADED.clear()  # a model file may have changed since an earlier run in this process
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
    check_memory(episodes, [sc.n_steps for sc in built.values()], len(specs))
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
            units,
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
