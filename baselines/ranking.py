"""Ranking one leaderboard table: per-policy summary rows, paired comparisons and tied ranks.

A :class:`Unit` is one table (a task or a bare scenario with its policies); :func:`unit_summary`
turns its merged results into rows: the metrics (:func:`summary_row`), the headline per seed
(:func:`headline_values`), ranks with ties (:func:`rank_policies`: a policy whose paired 95 %
interval against the one ranked above includes 0 shares its rank) and the paired difference to
the reference policy (:func:`compare`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from uavtrack_env import scenarios

from . import metrics, stats, tasks
from .evaluation import episode_records

RMSE_TIMES = (300, 600, 900, 1200, 1500)
#: End of the "approach stage" window [s] for the approach RMSE: from about 113 km at the
#: 110 m/s cruise speed no UAV reaches the 20 km standoff before ~850 s.
APPROACH_S = tasks.APPROACH_WINDOW[1]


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
