"""The leaderboard's tables as Markdown: the ranked table, the full metrics table, the suite summary.

Rendering only: every number comes from the rows :func:`baselines.ranking.unit_summary` computed.
"""

from __future__ import annotations

import math

from . import stats, tasks
from .ranking import RMSE_TIMES, Unit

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
