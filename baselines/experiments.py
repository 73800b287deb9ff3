"""The paper's experiments: the runs of the reproduction page, their numbers and the page itself.

``python -m baselines.reproduce`` (its command line) runs :func:`plan` through :func:`execute`,
then :func:`page`: every number first (:func:`results`, a dict by section, what
``results.json`` holds), then the Markdown rendered from that dict alone (:func:`render`).
Kept apart from the command line so that ``--help`` imports none of this.
"""

from __future__ import annotations

import math
import os
import platform
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import stats as _st

import uavtrack_env
from uavtrack_env import scenarios
from uavtrack_env.fim import bearings_from_target

from . import backends, figures, metrics, stats
from .evaluation import EpisodeSpec, merge
from .ranking import APPROACH_S, summary_row
from .tables import markdown_table

PAPER = ["paper-2uav", "paper-3uav", "paper-4uav"]
MANEUVER = ["maneuver-2uav", "maneuver-3uav", "maneuver-4uav"]
#: Standoff radius R0 [m] of the scripted laws' orbit.
R0 = 20_000.0
#: "Reached R0": LGVF meets its circle from outside (asymptotically) and never crosses it, so
#: a UAV counts as arrived within 10 % of R0.
ARRIVE_R = 1.1 * R0
#: σ²_a [m²/s⁴] values of the Singer filter for the manoeuvring-target sensitivity (0.66: the paper's).
SIGMA2_VALUES = (0.66, 0.1, 0.01)
#: The wider-start variant of paper-3uav [m]: the same line across the line of sight, 40 km
#: each side instead of 3 km (δ13 starts at ~53° instead of ~4°).
WIDE_STARTS_3 = ((-40_000.0, 40_000.0), (0.0, 0.0), (40_000.0, -40_000.0))
#: Horizon [s] of the long-horizon variant of paper-3uav.
LONG_HORIZON_S = 2500.0


@dataclass(frozen=True)
class Run:
    """One policy (with parameters) on one scenario (with overrides), under a label."""

    key: str
    scenario: str
    policy: str
    params: dict = field(default_factory=dict)
    overrides: dict = field(default_factory=dict)


#: What changed in the claims since the previous committed run, and why (kept with the page)
CHANGES = (
    "**What changed since the previous run (commit 0b22c77).** RHO's planning objective and its gradient are "
    "now one compiled call per evaluation (`baselines/rho_objective.py`): the same maths, equal to the earlier "
    "numpy code to about 1e-12, so only the last bits of its rounding moved. On the constant-velocity presets "
    "below its rows agree to the digits shown, but for one: the median time to the 3-UAV geometry is 1074 s "
    "(was 1071 s; one interval bound of the entropy gap moved by 0.001 nats). RHO now decides in about 0.5 ms "
    "a team decision (was 1.0-1.7 ms). Feedback guidance and LGVF did not change: their numbers are the same to "
    "the last digit (only their latencies, which depend on the machine's load, moved). The figures have the "
    "new layout (shared scales, the legend outside the panels). The run before that (commit f1bde3b) reworked "
    "the planner (docs/model.md §3.3): its range-opening penalty became a closing cone (headings within 60° of "
    "the line of sight cost nothing, `closing_cos = 0.5`) and it hands over to the LGVF orbit inside "
    "R0 = 20 km, because the approach is part of every benchmark task (docs/model.md §4.4); its formation "
    "medians then went from 743, 1252 and 840 s to 721, 1071 and 824 s (N = 2, 3, 4).\n"
)


def plan() -> list[Run]:
    """Every run of the page, in order."""
    runs = [Run(f"{sc}/{p}", sc, p) for sc in PAPER for p in ("feedback", "rho", "lgvf")]
    runs += [Run(f"{sc}/lgvf-always", sc, "lgvf", {"gate": None}) for sc in PAPER]
    runs += [
        Run(
            "paper-3uav/feedback-1deg-unpaced",
            "paper-3uav",
            "feedback",
            {"stage_tol": float(np.deg2rad(1.0)), "pace_gain": None},
        ),
        Run("paper-3uav/feedback-wide", "paper-3uav", "feedback", overrides={"uav_starts": WIDE_STARTS_3}),
        Run("paper-3uav/feedback-long", "paper-3uav", "feedback", overrides={"horizon": LONG_HORIZON_S}),
    ]
    runs += [Run(f"{sc}/{p}", sc, p) for sc in MANEUVER for p in ("feedback", "lgvf")]
    runs += [
        Run(f"maneuver-2uav/feedback-s2={s2}", "maneuver-2uav", "feedback", overrides={"singer_sigma2": s2})
        for s2 in SIGMA2_VALUES[1:]
    ]
    return runs


def execute(runs: list[Run], seeds: list[int], backend: str, workers: int | None, show_progress: bool) -> dict:
    """Run every run on the seeds (one task list, so the pool stays busy); ``{key: merged result}``."""
    tasks, keys = [], []
    for run in runs:
        spec = EpisodeSpec(run.policy, run.scenario, policy_params=dict(run.params), overrides=dict(run.overrides))
        for k, chunk in enumerate(backends.chunks(seeds)):
            tasks.append((spec, chunk, k == 0))
            keys.append(run.key)
    bar = None
    if show_progress:
        from tqdm import tqdm

        bar = tqdm(total=len(tasks), desc="episode batches", unit="batch", file=sys.stderr)
    raw = backends.run_tasks(tasks, backend=backend, workers=workers, progress=bar.update if bar else None)
    if bar:
        bar.close()
    grouped: dict = {}
    for key, res in zip(keys, raw):
        grouped.setdefault(key, []).append(res)
    return {k: merge(v) for k, v in grouped.items()}


# -- per-seed values -------------------------------------------------------------------------
def _steps(dt: float, t0: float, t1: float | None, T: int) -> slice:
    a = int(round(t0 / dt))
    b = T if t1 is None else min(T, int(round(t1 / dt)))
    return slice(a, b)


def window_rms(res: dict, key: str, t0: float = 0.0, t1: float | None = None) -> np.ndarray:
    """Per-seed RMS error ``(M,)`` over ``[t0, t1)`` s: ``sqrt(mean_t key[m, t])`` (key ``pos_sq``/``vel_sq``)."""
    sq = res["series"][key]
    return np.sqrt(sq[:, _steps(res["dt"], t0, t1, sq.shape[1])].mean(axis=1))


def until_rms(res: dict, key: str, t_end: np.ndarray) -> np.ndarray:
    """Per-seed RMS error ``(M,)`` from 0 to a per-seed end time ``t_end`` ``(M,)`` [s]."""
    sq = res["series"][key]
    k = np.clip(np.round(np.asarray(t_end) / res["dt"]).astype(int), 1, sq.shape[1])
    return np.array([math.sqrt(sq[m, : k[m]].mean()) for m in range(len(sq))])


def arrival_times(run: Run, seeds: list[int], radius: float = ARRIVE_R) -> np.ndarray:
    """Per seed, the first time [s] a UAV is within ``radius`` of the true target (horizon if never).

    Replays the run's episodes in one batched World (the same seeds give the same episodes);
    the evaluation records keep no ranges.
    """
    from . import make_policy

    sc = scenarios.get(run.scenario, **run.overrides)
    world = uavtrack_env.World(sc, num_envs=len(seeds))
    world.reset(seeds=list(seeds))
    pol = make_policy(run.policy, world, **run.params)
    pol.reset(seed=seeds[0])
    t_hit = np.full(len(seeds), np.nan)

    def check(w):
        r = np.linalg.norm(w.uav_pos - w.target_xy[:, None], axis=-1).min(axis=1)
        new = np.isnan(t_hit) & (r <= radius)
        t_hit[new] = w.t[new] * sc.dt

    while not world.truncated.all():
        world.act(pol.act_batch(world.team(), None), on_substep=check)
    return np.where(np.isnan(t_hit), sc.horizon, t_hit)


def cut(policy_vals, reference_vals, level: float = 0.95) -> stats.Estimate:
    """``1 - mean(policy)/mean(reference)`` [%] with a paired bootstrap CI over seeds."""
    a, b = np.asarray(policy_vals, float), np.asarray(reference_vals, float)
    m = 100.0 * (1.0 - a.mean() / b.mean())
    if len(a) < 2 or np.ptp(a / b) == 0.0:
        return stats.Estimate(m, m, m, len(a), level)
    res = _st.bootstrap(
        (a, b),
        lambda x, y, axis: 100.0 * (1.0 - x.mean(axis) / y.mean(axis)),
        paired=True,
        vectorized=True,
        confidence_level=level,
        n_resamples=stats.N_RESAMPLES,
        method="percentile",
        random_state=np.random.default_rng(stats.BOOT_SEED),
    )
    return stats.Estimate(
        m, min(float(res.confidence_interval.low), m), max(float(res.confidence_interval.high), m), len(a), level
    )


def ttf(res: dict) -> np.ndarray:
    """Per-seed time to formation [s] (NaN: never within 5°)."""
    return metrics.time_to_formation(res["series"]["form_err"], res["dt"])


def formation_rate(res: dict) -> stats.Estimate:
    """Fraction of seeds [%] that reach the optimal geometry within 5°, with its CI."""
    hit = np.isfinite(ttf(res)).astype(float) * 100.0
    return stats.mean_ci(hit)


def _pct_fmt(e: stats.Estimate, spec: str = "{:.1f}") -> str:
    return e.fmt(spec) + " %"


def _t(v) -> str:
    return "never" if v is None or not np.isfinite(v) else f"{v:.0f} s"


# -- the analyses ----------------------------------------------------------------------------
#: The four windows of the feedback-vs-LGVF table [s] (``None``: until a UAV reaches R0, per seed).
WINDOWS = {
    "0-800 s": (0.0, APPROACH_S),
    "100-800 s": (100.0, APPROACH_S),
    "until a UAV reaches R0": None,
    "whole episode": (0.0, None),
}


def windows_numbers(res: dict, seeds: list[int], arrivals: dict) -> dict:
    """Feedback vs LGVF over the :data:`WINDOWS`, per paper scenario."""
    out = {}
    for sc in PAPER:
        fb, lg = res[f"{sc}/feedback"], res[f"{sc}/lgvf"]
        t_end = np.minimum(arrivals[f"{sc}/feedback"], arrivals[f"{sc}/lgvf"])
        head = {k: stats.mean_ci(window_rms(r, "pos_sq", 0.0, 100.0)) for k, r in (("feedback", fb), ("lgvf", lg))}
        out[sc] = {"arrival_median_s": float(np.median(t_end)), "pos_0_100": {k: e.as_dict() for k, e in head.items()}}
        for name, w in WINDOWS.items():
            if w is None:
                vals = {
                    k: (until_rms(r, "pos_sq", t_end), until_rms(r, "vel_sq", t_end))
                    for k, r in (("fb", fb), ("lg", lg))
                }
            else:
                vals = {
                    k: (window_rms(r, "pos_sq", *w), window_rms(r, "vel_sq", *w)) for k, r in (("fb", fb), ("lg", lg))
                }
            (pf, vf), (pl, vl) = vals["fb"], vals["lg"]
            d = stats.paired(pf, pl, seeds=fb["seeds"], reference_seeds=lg["seeds"])
            cp, cv = cut(pf, pl), cut(vf, vl)
            out[sc][name] = {
                "pos_feedback": stats.mean_ci(pf).as_dict(),
                "pos_lgvf": stats.mean_ci(pl).as_dict(),
                "pos_diff": d.as_dict(),
                "pos_cut_pct": cp.as_dict(),
                "vel_feedback": stats.mean_ci(vf).as_dict(),
                "vel_lgvf": stats.mean_ci(vl).as_dict(),
                "vel_cut_pct": cv.as_dict(),
            }
    return out


def _e(d: dict) -> stats.Estimate:
    # an Estimate back from its as_dict() form
    return stats.Estimate(**d)


def windows_md(win: dict) -> list[str]:
    """The windows table and its note, from :func:`windows_numbers`."""
    md = [
        "| scenario | window | pos RMS feedback [m] | pos RMS LGVF [m] | paired difference [m] | position cut | "
        "vel RMS feedback [m/s] | vel RMS LGVF [m/s] | velocity cut |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for sc in PAPER:
        for name, w in WINDOWS.items():
            r = win[sc][name]
            label = name if w is not None else f"until a UAV reaches R0 (median {win[sc]['arrival_median_s']:.0f} s)"
            md.append(
                f"| {sc} | {label} | {_e(r['pos_feedback']).fmt()} | {_e(r['pos_lgvf']).fmt()} | "
                f"{_e(r['pos_diff']['diff']).fmt()} | {_pct_fmt(_e(r['pos_cut_pct']))} | "
                f"{_e(r['vel_feedback']).fmt('{:.3f}')} | {_e(r['vel_lgvf']).fmt('{:.3f}')} | "
                f"{_pct_fmt(_e(r['vel_cut_pct']))} |"
            )
    md.append("")
    f2, l2 = (stats.Estimate(**win["paper-2uav"]["pos_0_100"][k]) for k in ("feedback", "lgvf"))
    c0, c1 = (stats.Estimate(**win["paper-2uav"][w]["pos_cut_pct"]) for w in ("0-800 s", "100-800 s"))
    md.append(
        f"What the window does: over the first 100 s both policies have large errors "
        f"(paper-2uav: feedback {f2.fmt()} m, LGVF {l2.fmt()} m, several times their later level): the "
        "filter's start-up from the first scan at ~113 km, while the flown geometries have barely begun to "
        "differ. Those squared errors weigh heavily in a "
        f"0-800 s mean and pull the cut to {c0.fmt('{:.1f}')} %; without them (100-800 s) it is "
        f"{c1.fmt('{:.1f}')} %. The paper's window is unknown, so both are in the claims table.\n"
    )
    return md


#: The two LGVF forms of the gate table: label, run key.
GATE_FORMS = (("gated (default, ρ ≤ 1.5 R0)", "lgvf"), ("always on", "lgvf-always"))


def gate_numbers(res: dict) -> dict:
    """The LGVF phase-keeping gate: the 0-800 s cut against gated and always-on LGVF."""
    out = {}
    for sc in PAPER:
        fb = res[f"{sc}/feedback"]
        pf, vf = window_rms(fb, "pos_sq", 0, APPROACH_S), window_rms(fb, "vel_sq", 0, APPROACH_S)
        for _, key in GATE_FORMS:
            lg = res[f"{sc}/{key}"]
            pl, vl = window_rms(lg, "pos_sq", 0, APPROACH_S), window_rms(lg, "vel_sq", 0, APPROACH_S)
            cp, cv = cut(pf, pl), cut(vf, vl)
            k = min(int(APPROACH_S / lg["dt"]), len(lg["tracks"]["uav"]) - 1)
            tr = lg["tracks"]
            phi = bearings_from_target(tr["uav"][k], tr["truth"][k])
            spread = np.degrees(np.abs(np.angle(np.exp(1j * (phi[:, None] - phi[None, :]))))).max()
            out.setdefault(sc, {})[key] = {
                "pos_lgvf": stats.mean_ci(pl).as_dict(),
                "pos_cut_pct": cp.as_dict(),
                "vel_cut_pct": cv.as_dict(),
                "spread_800s_deg": float(spread),
            }
    return out


def gate_md(gate: dict) -> list[str]:
    """The gate table, from :func:`gate_numbers`."""
    md = [
        "| scenario | LGVF form | pos RMS LGVF 0-800 s [m] | position cut | velocity cut | δ between UAVs at 800 s (seed 0) |",
        "|---|---|---|---|---|---|",
    ]
    for sc in PAPER:
        for form, key in GATE_FORMS:
            r = gate[sc][key]
            md.append(
                f"| {sc} | {form} | {_e(r['pos_lgvf']).fmt()} | {_pct_fmt(_e(r['pos_cut_pct']))} | "
                f"{_pct_fmt(_e(r['vel_cut_pct']))} | {r['spread_800s_deg']:.0f}° |"
            )
    return md


def entropy_numbers(res: dict) -> dict:
    """Feedback vs RHO: entropy gap in nats (paired) with the percentage beside, formation, latency."""
    out = {}
    for sc in PAPER:
        fb, rh = res[f"{sc}/feedback"], res[f"{sc}/rho"]
        hf, hr = fb["series"]["entropy"].mean(axis=1), rh["series"]["entropy"].mean(axis=1)
        gap = stats.paired(hf, hr, seeds=fb["seeds"], reference_seeds=rh["seeds"])
        pct = stats.Estimate(
            *(100.0 * np.array([gap.diff.mean, gap.diff.lo, gap.diff.hi]) / abs(hr.mean())), gap.diff.n
        )
        tf, tr = ttf(fb), ttf(rh)
        out[sc] = {
            "entropy_feedback": stats.mean_ci(hf).as_dict(),
            "entropy_rho": stats.mean_ci(hr).as_dict(),
            "gap_nats": gap.as_dict(),
            "gap_pct": pct.as_dict(),
            "formation_rate_feedback": formation_rate(fb).as_dict(),
            "formation_rate_rho": formation_rate(rh).as_dict(),
            "formation_median_feedback_s": _nanmedian(tf),
            "formation_median_rho_s": _nanmedian(tr),
            "latency_feedback_us": fb["latency_us"],
            "latency_rho_us": rh["latency_us"],
        }
    return out


def entropy_md(ent: dict) -> list[str]:
    """The feedback-vs-RHO table, from :func:`entropy_numbers`."""
    md = [
        "| scenario | entropy feedback [nats] | entropy RHO [nats] | gap feedback − RHO [nats] | gap [%] | "
        "formed feedback | formed RHO | median formation feedback | median formation RHO | latency feedback [µs] | "
        "latency RHO [µs] |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for sc in PAPER:
        r = ent[sc]
        md.append(
            f"| {sc} | {_e(r['entropy_feedback']).fmt('{:.3f}')} | {_e(r['entropy_rho']).fmt('{:.3f}')} | "
            f"{_e(r['gap_nats']['diff']).fmt('{:+.3f}')} | {_e(r['gap_pct']).fmt('{:+.2f}')} | "
            f"{_pct_fmt(_e(r['formation_rate_feedback']), '{:.0f}')} | "
            f"{_pct_fmt(_e(r['formation_rate_rho']), '{:.0f}')} | {_t(r['formation_median_feedback_s'])} | "
            f"{_t(r['formation_median_rho_s'])} | {r['latency_feedback_us']:.0f} | {r['latency_rho_us']:.0f} |"
        )
    return md


def _nanmedian(x) -> float:
    x = np.asarray(x, float)
    return float(np.nanmedian(x)) if np.isfinite(x).any() else float("nan")


#: The paper-3uav feedback variants of the formation table: label, run key.
THREE_UAV_VARIANTS = (
    ("default starts, 1500 s (the page's run)", "feedback"),
    ("default starts, the first restoration (1° switch, UAV 2 unpaced)", "feedback-1deg-unpaced"),
    ("wider starts (±40 km across the line of sight), 1500 s", "feedback-wide"),
    (f"default starts, {LONG_HORIZON_S:.0f} s horizon", "feedback-long"),
)


def three_uav_numbers(res: dict, seeds: list[int]) -> dict:
    """paper-3uav feedback: formation by variant, with the bearing-rate bound."""
    sc = scenarios.get("paper-3uav")
    starts = np.asarray(sc.uav_starts if sc.uav_starts is not None else scenarios.default_starts(sc.n_uavs), float)
    tgt = np.asarray(sc.target_xy0, float)
    rel = starts - tgt
    phi0 = bearings_from_target(starts, tgt)
    d13 = abs(math.remainder(phi0[2] - phi0[0], 2 * math.pi))
    r0 = float(np.linalg.norm(rel, axis=1).mean())
    t_bound = (2 * math.pi / 3 - d13) * r0 / (2 * sc.v_cruise)
    out = {"bound_s": t_bound, "delta13_start_deg": math.degrees(d13), "range_start_m": r0}
    for _, key in THREE_UAV_VARIANTS:
        r = res[f"paper-3uav/{key}"]
        rate, t = formation_rate(r), _nanmedian(ttf(r))
        fe = np.degrees(r["series"]["form_err"][:, -1])
        out[key] = {
            "formation_rate_pct": rate.as_dict(),
            "formation_median_s": t,
            "final_formation_err_deg_median": float(np.median(fe)),
            "min_formation_err_deg_median": float(np.median(np.degrees(r["series"]["form_err"].min(axis=1)))),
        }
    return out


def three_uav_md(three: dict) -> list[str]:
    """The 3-UAV formation table, from :func:`three_uav_numbers`."""
    md = [
        "| variant | formed by the horizon (within 5°) | median formation time | formation error at the horizon, median |",
        "|---|---|---|---|",
    ]
    for label, key in THREE_UAV_VARIANTS:
        r = three[key]
        md.append(
            f"| {label} | {_pct_fmt(_e(r['formation_rate_pct']), '{:.0f}')} | {_t(r['formation_median_s'])} | "
            f"{r['final_formation_err_deg_median']:.1f}° |"
        )
    return md


#: Windows [s] of the Fig. 22(b) check: before the 550 s change, the rise after it, the rest of
#: the manoeuvre, and after it ends.
FIG22_WINDOWS = {
    "pre": (500.0, 550.0),
    "after_change": (650.0, 750.0),
    "manoeuvre": (550.0, 1000.0),
    "after_end": (1000.0, None),
}


def fig22_values(r: dict) -> dict:
    """Per-seed RMS velocity errors over :data:`FIG22_WINDOWS` and the two paired differences.

    ``rise``: (650-750 s) − (500-550 s), the error after the 550 s change against just before it;
    ``excess``: (550-1000 s) − (1000-1500 s), the error during the manoeuvre against after it.
    """
    v = {k: window_rms(r, "vel_sq", *w) for k, w in FIG22_WINDOWS.items()}
    v["rise"] = stats.paired(v["after_change"], v["pre"], higher_better=True)
    v["excess"] = stats.paired(v["manoeuvre"], v["after_end"], higher_better=True)
    return v


def _sigma2_key(s2: float) -> str:
    # the run of the σ²_a sensitivity: the default value is the main feedback run
    return "maneuver-2uav/feedback" if s2 == SIGMA2_VALUES[0] else f"maneuver-2uav/feedback-s2={s2}"


def maneuver_numbers(res: dict) -> dict:
    """The Fig. 22(b) velocity-error check and the σ²_a sensitivity against NEES."""
    out = {}
    for sc in MANEUVER:
        for p in ("feedback", "lgvf"):
            v = fig22_values(res[f"{sc}/{p}"])
            out.setdefault(sc, {})[p] = {
                k: (v[k].as_dict() if k in ("rise", "excess") else stats.mean_ci(v[k]).as_dict()) for k in v
            }
    for s2 in SIGMA2_VALUES:
        r = res[_sigma2_key(s2)]
        v = fig22_values(r)
        row = summary_row(r)
        vw, pw = window_rms(r, "vel_sq"), window_rms(r, "pos_sq")
        out.setdefault("sigma2", {})[str(s2)] = {
            "rise": v["rise"].as_dict(),
            "excess": v["excess"].as_dict(),
            "vel_after_end": stats.mean_ci(v["after_end"]).as_dict(),
            "vel_whole": stats.mean_ci(vw).as_dict(),
            "pos_whole": stats.mean_ci(pw).as_dict(),
            "anees": row["anees"],
            "anees_band": row["anees_band"],
            "anees_in_band": row["anees_in_band"],
        }
    return out


def maneuver_md(man: dict) -> list[str]:
    """The Fig. 22(b) table and the σ²_a table, from :func:`maneuver_numbers`."""
    md = [
        "The paper's Fig. 22(b): the velocity error grows over 550-1000 s, when the acceleration "
        "switches from (+0.075, −0.075) to (−0.15, +0.15) m/s². Per seed, the RMS velocity error over "
        "windows around that change; *rise* = (650-750 s) − (500-550 s), the error after the change "
        "against just before it; *excess* = (550-1000 s) − (1000-1500 s), the error during the manoeuvre "
        "against after it (both paired within each seed; positive = the shape of Fig. 22(b)):\n",
        "| scenario | policy | vel RMS 500-550 s [m/s] | 650-750 s | 550-1000 s | 1000-1500 s | rise [m/s] | "
        "excess [m/s] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for sc in MANEUVER:
        for p in ("feedback", "lgvf"):
            v = man[sc][p]
            md.append(
                f"| {sc} | {p} | "
                + " | ".join(_e(v[k]).fmt("{:.3f}") for k in FIG22_WINDOWS)
                + f" | {_e(v['rise']['diff']).fmt('{:+.3f}')} | {_e(v['excess']['diff']).fmt('{:+.3f}')} |"
            )
    md += [
        "",
        "σ²_a sensitivity (maneuver-2uav, feedback guidance; the Singer filter's acceleration variance, "
        "the true target unchanged). A smaller σ²_a trusts the motion model more: the error away from the "
        "manoeuvre falls and the manoeuvre shows more clearly in it, but the filter lags the acceleration "
        "changes. ANEES is the NEES averaged over seeds and time for the 6-state filter; a consistent "
        "filter sits inside the band (below it the filter over-states its uncertainty, above it it is "
        "over-confident):\n",
        "| σ²_a [m²/s⁴] | rise [m/s] | excess [m/s] | vel RMS 1000-1500 s [m/s] | vel RMS whole [m/s] | "
        "pos RMS whole [m] | ANEES | 95 % band | time inside band |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for s2 in SIGMA2_VALUES:
        r = man["sigma2"][str(s2)]
        lo, hi = r["anees_band"]
        md.append(
            f"| {s2} | {_e(r['rise']['diff']).fmt('{:+.3f}')} | {_e(r['excess']['diff']).fmt('{:+.3f}')} | "
            f"{_e(r['vel_after_end']).fmt('{:.3f}')} | {_e(r['vel_whole']).fmt('{:.3f}')} | "
            f"{_e(r['pos_whole']).fmt()} | {r['anees']:.2f} | [{lo:.2f}, {hi:.2f}] | "
            f"{100 * r['anees_in_band']:.0f} % |"
        )
    return md


def claim_rows(res: dict, win: dict, ent: dict, three: dict, man: dict) -> list[dict]:
    """The claims table's rows: each paper claim, the paper's figure, ours with its CI, direction and ratio."""
    rows = []

    def add(claim, paper, paper_val, ours: stats.Estimate | None, ours_txt, same, setup):
        ratio = (ours.mean / paper_val) if (ours is not None and paper_val) else None
        rows.append(
            {
                "claim": claim,
                "paper": paper,
                "paper_value": paper_val,
                "ours": ours.as_dict() if ours else None,
                "ours_text": ours_txt,
                "same_direction": bool(same),
                "ratio": ratio,
                "setup": setup,
            }
        )

    for sc, n, pp, pv in (("paper-2uav", 2, 52.2, 14.3), ("paper-4uav", 4, 55.2, 14.7)):
        w = win[sc]["0-800 s"]
        cp = stats.Estimate(**w["pos_cut_pct"])
        cv = stats.Estimate(**w["vel_cut_pct"])
        setup = f"{sc}, 0-800 s window, LGVF with phase keeping gated at 1.5 R0"
        add(
            f"feedback cuts the approach-stage position RMSE against LGVF ({n} UAVs)",
            f"{pp} % (Table {3 if n == 2 else 5})",
            pp,
            cp,
            _pct_fmt(cp),
            cp.lo > 0,
            setup,
        )
        add(
            f"feedback cuts the approach-stage velocity RMSE against LGVF ({n} UAVs)",
            f"{pv} % (Table {3 if n == 2 else 5})",
            pv,
            cv,
            _pct_fmt(cv),
            cv.lo > 0,
            setup,
        )
        w = win[sc]["100-800 s"]
        cp, cv = stats.Estimate(**w["pos_cut_pct"]), stats.Estimate(**w["vel_cut_pct"])
        setup = setup.replace("0-800 s window", "100-800 s window (without the filter's start-up)")
        add(f"… the same, position ({n} UAVs, 100-800 s)", f"{pp} %", pp, cp, _pct_fmt(cp), cp.lo > 0, setup)
        add(f"… the same, velocity ({n} UAVs, 100-800 s)", f"{pv} %", pv, cv, _pct_fmt(cv), cv.lo > 0, setup)
    c3 = stats.Estimate(**win["paper-3uav"]["0-800 s"]["pos_cut_pct"])
    add(
        "feedback cuts the approach-stage position RMSE against LGVF (3 UAVs)",
        "lower (Table 4, value lost)",
        None,
        c3,
        _pct_fmt(c3),
        c3.lo > 0,
        "paper-3uav, 0-800 s window",
    )
    for sc, pv in (("paper-2uav", 0.339), ("paper-3uav", 0.153)):
        g = stats.Estimate(**ent[sc]["gap_pct"])
        gn = stats.Estimate(**ent[sc]["gap_nats"]["diff"])
        # direction: RHO (the optimiser) ends with the lower entropy; the size is the ratio column
        add(
            f"feedback's entropy stays close to RHO's ({sc[6]} UAVs)",
            f"within {pv} % (Fig. 11)",
            pv,
            g,
            f"{gn.fmt('{:+.3f}')} nats ({g.fmt('{:+.2f}')} %)",
            gn.lo >= 0.0,
            f"{sc}, time-mean entropy of the 4-state filter in SI units (m, m/s)",
        )
    for sc in PAPER:
        e = ent[sc]
        tf, tr = e["formation_median_feedback_s"], e["formation_median_rho_s"]
        same = np.isfinite(tr) and (not np.isfinite(tf) or tr < tf)
        add(
            f"RHO forms the optimal geometry earlier than feedback ({sc[6]} UAVs)",
            "earlier (Figs. 5-10)",
            None,
            None,
            f"median RHO {_t(tr)}, feedback {_t(tf)}",
            same,
            f"{sc}, within 5° of the optimum, true target",
        )
    r3 = stats.Estimate(**three["feedback"]["formation_rate_pct"])
    add(
        "feedback forms δ12 = 60°, δ13 = 120° (3 UAVs)",
        "forms (Fig. 7)",
        None,
        r3,
        f"{_pct_fmt(r3, '{:.0f}')} of trials by 1500 s; "
        f"{stats.Estimate(**three['feedback-wide']['formation_rate_pct']).mean:.0f} % from ±40 km starts, "
        f"{stats.Estimate(**three['feedback-long']['formation_rate_pct']).mean:.0f} % by {LONG_HORIZON_S:.0f} s",
        r3.mean > 50,
        "paper-3uav, 5° switch, UAV 2 paced",
    )
    fb = [stats.mean_ci(window_rms(res[f"{sc}/feedback"], "pos_sq")) for sc in PAPER]
    add(
        "position RMSE falls as N grows (feedback)",
        "falls (Figs. 16-18, 22(a))",
        None,
        None,
        ", ".join(f"{e.fmt()} m" for e in fb) + " for N = 2, 3, 4",
        fb[0].mean > fb[1].mean > fb[2].mean,
        "paper-*, whole episode, per-seed RMS",
    )
    rise = stats.Estimate(**man["maneuver-2uav"]["feedback"]["rise"]["diff"])
    excess = stats.Estimate(**man["maneuver-2uav"]["feedback"]["excess"]["diff"])
    add(
        "velocity error rises during the 550-1000 s manoeuvre",
        "rises (Fig. 22(b))",
        None,
        rise,
        f"rise {rise.fmt('{:+.3f}')} m/s (650-750 s against 500-550 s); excess {excess.fmt('{:+.3f}')} m/s "
        "(550-1000 s against 1000-1500 s)",
        rise.lo > 0 and excess.lo > 0,
        "maneuver-2uav, feedback, σ²_a = 0.66",
    )
    lat = [(ent[sc]["latency_feedback_us"], ent[sc]["latency_rho_us"]) for sc in PAPER]
    add(
        "feedback decides far faster than RHO",
        "much faster (Table 2)",
        None,
        None,
        ", ".join(f"{a:.0f} vs {b:.0f} µs" for a, b in lat) + " (N = 2, 3, 4)",
        all(a < b / 10 for a, b in lat),
        "median latency per team decision, on this (shared) machine",
    )
    return rows


def claims_md(rows: list[dict]) -> list[str]:
    """The claims table, from :func:`claim_rows`."""
    md = ["| claim | paper | ours (95 % CI) | same direction? | ours / paper | set-up |", "|---|---|---|---|---|---|"]
    for r in rows:
        ratio = "–" if r["ratio"] is None else f"{r['ratio']:.2f}"
        md.append(
            f"| {r['claim']} | {r['paper']} | {r['ours_text']} | {'yes' if r['same_direction'] else '**no**'} | "
            f"{ratio} | {r['setup']} |"
        )
    return md


def figures_for(res: dict, out_fig: Path) -> dict[str, list[Path]]:
    """The page's figures, by section."""
    figs: dict[str, list[Path]] = {}
    for sc in PAPER:
        sub = {p: res[f"{sc}/{p}"] for p in ("feedback", "rho", "lgvf")}
        figs[sc] = [
            figures.trajectories(sub, out_fig / f"s51_{sc}_trajectories.png", f"{sc}: feedback, RHO, LGVF"),
            figures.separations(sub, out_fig / f"s51_{sc}_separations.png", f"{sc}: bearing separations"),
            figures.errors(sub, out_fig / f"s52_{sc}_errors.png", f"{sc}: RMSE and entropy"),
        ]
    var = {
        "default": res["paper-3uav/feedback"],
        "1° switch, unpaced": res["paper-3uav/feedback-1deg-unpaced"],
        "±40 km starts": res["paper-3uav/feedback-wide"],
        f"{LONG_HORIZON_S:.0f} s": res["paper-3uav/feedback-long"],
    }
    figs["three"] = [
        figures.separations(
            var,
            out_fig / "s51_paper-3uav_variants_separations.png",
            "paper-3uav feedback: bearing separations by variant",
        ),
        figures.trajectories(
            var, out_fig / "s51_paper-3uav_variants_trajectories.png", "paper-3uav feedback: trajectories by variant"
        ),
    ]
    for sc in MANEUVER:
        sub = {p: res[f"{sc}/{p}"] for p in ("feedback", "lgvf")}
        figs[sc] = [
            figures.trajectories(sub, out_fig / f"s53_{sc}_trajectories.png", f"{sc}: trajectories"),
            figures.errors(sub, out_fig / f"s53_{sc}_errors.png", f"{sc}: RMSE and entropy"),
        ]
    sens = {f"σ²_a = {s2}": res[_sigma2_key(s2)] for s2 in SIGMA2_VALUES}
    figs["sigma2"] = [
        figures.errors(sens, out_fig / "s53_sigma2_errors.png", "maneuver-2uav feedback: σ²_a sensitivity")
    ]
    return figs


def _img(paths) -> str:
    return "\n".join(f"![{p.stem}](figures/{p.name})" for p in paths) + "\n"


def results(res: dict, seeds: list[int], arrivals: dict) -> dict:
    """Every number of the page, by section (what ``results.json`` holds besides the run's facts)."""
    win = windows_numbers(res, seeds, arrivals)
    gate = gate_numbers(res)
    ent = entropy_numbers(res)
    three = three_uav_numbers(res, seeds)
    man = maneuver_numbers(res)
    rows = {sc: {p: summary_row(res[f"{sc}/{p}"]) for p in ("feedback", "rho", "lgvf")} for sc in PAPER}
    rows.update({sc: {p: summary_row(res[f"{sc}/{p}"]) for p in ("feedback", "lgvf")} for sc in MANEUVER})
    return {
        "claims": claim_rows(res, win, ent, three, man),
        "windows": win,
        "gate": gate,
        "entropy": ent,
        "three_uav": three,
        "maneuver": man,
        "rows": rows,
    }


def page(res: dict, seeds: list[int], arrivals: dict, wall: float, command: str, args) -> tuple[str, dict]:
    """The markdown page and its numbers: :func:`results` first, the figures, then :func:`render`."""
    numbers = results(res, seeds, arrivals)
    figs = figures_for(res, Path(args.out) / "figures")
    data = {
        "command": command,
        "episodes": len(seeds),
        "seed": seeds[0],
        "wall_s": wall,
        "version": uavtrack_env.__version__,
        **numbers,
    }
    return render(data, figs, seeds), data


def render(data: dict, figs: dict[str, list[Path]], seeds: list[int]) -> str:
    """The markdown page from the numbers of :func:`page` (``data``) and the figures' paths."""
    command, wall, rows, three = data["command"], data["wall_s"], data["rows"], data["three_uav"]
    g2 = data["gate"]["paper-2uav"]
    md = [
        "# Reproducing the paper with uavtrack\n",
        f"Generated by `{command}` (uavtrack {data['version']}; {len(seeds)} Monte Carlo trials per policy "
        f"and scenario, seeds {seeds[0]}…{seeds[-1]}, the same seeds for every policy; {wall:.0f} s wall time on "
        f"{os.cpu_count()} cores, {platform.machine()}). The committed `docs/results.md` is regenerated with "
        "`python -m baselines.reproduce --out docs`; without `--out` the page goes to `out/reproduce/`. Every number "
        "below comes from that one run. The paper's equations and exact set-up were lost in extraction; "
        "`docs/model.md` states what this code computes and which choices it made, so only the direction and rough "
        "size of the paper's findings can be compared. Intervals are 95 % bootstrap intervals over seeds; "
        "differences and cuts are paired per seed.\n",
        "## Claims\n",
        *claims_md(data["claims"]),
        "",
        "A cut is `1 − mean(feedback)/mean(LGVF)` of the per-seed RMS error over the window (its interval a paired "
        "bootstrap); the entropy gap is the mean per-seed difference of time-mean entropies, in nats, with the "
        "percentage of RHO's entropy beside it (a percentage of a differential entropy depends on the state's units, "
        "so it is shown only next to the gap in nats).\n",
        CHANGES,
        "## §5.2 Feedback guidance vs LGVF, over four windows\n",
        'The paper compares the two in the "approach stage" without defining its window. At 110 m/s from ~113 km '
        "no UAV can reach the 20 km standoff before ~850 s. Per seed, the RMS error `sqrt(mean_t |p̂ − p|²)` over "
        f'each window; "until a UAV reaches R0" ends, per seed, when the first UAV of either policy comes within '
        f"{ARRIVE_R / 1000:.0f} km (LGVF meets its circle from outside and never crosses R0).\n",
        *windows_md(data["windows"]),
        "",
        "### What the LGVF phase-keeping gate does\n",
        "LGVF keeps its UAVs' phases on the orbit by speed. Applied from t = 0 (the always-on form) it sets the two "
        "speeds to 70 and 130 m/s for the whole approach and spreads the bearings, i.e. the baseline triangulates "
        "while approaching; the paper's LGVF runs show the UAVs arriving together. The default gate applies phase "
        "keeping only within 1.5 R0. Same seeds, 0-800 s window, feedback against each form:\n",
        *gate_md(data["gate"]),
        "",
        f"With the gate the 2-UAV position cut is {stats.Estimate(**g2['lgvf']['pos_cut_pct']).fmt('{:.1f}')} % "
        f"(always on: {stats.Estimate(**g2['lgvf-always']['pos_cut_pct']).fmt('{:.1f}')} %): the phase-keeping "
        "spread accounts for that difference. The gate (1.5 R0) was set from the orbit's scale, not tuned to the "
        "paper's figure.\n",
        *[_img(figs[sc][2:]) for sc in PAPER],
        "## §5.1 Feedback guidance vs receding horizon optimisation\n",
        "Paper: RHO forms the optimal geometry sooner; feedback guidance plans a similar trajectory and keeps its "
        "information entropy within 0.339 % (2 UAVs) and 0.153 % (3 UAVs) of RHO's. Entropy "
        "`H = ½ ln((2πe)^n det P)` of the filter's 4-state covariance with the state in m and m/s; formation: "
        "within 5° of the optimal separations (seen from the true target).\n",
        *entropy_md(data["entropy"]),
        "",
        "### The 3-UAV two-stage law and its formation\n",
        f"Stage 1 spreads UAVs 1 and 3 toward δ13 = 90° and switches to stage 2 within 5° of it; UAV 2 is paced in "
        f"stage 1 so that it does not reach the standoff before the others (`docs/model.md` §3.1). From the default "
        f"starts δ13 begins at {three['delta13_start_deg']:.1f}° at {three['range_start_m'] / 1000:.0f} km; a bearing "
        f"moves at most v/r, so the spread δ13 grows at most 2v/r and reaching 120° needs at least "
        f"~{three['bound_s']:.0f} s even flying sideways at constant range. The paper's gains (1.6, 1.58, 1.6) do not "
        "fly sideways: stage 1 first turns UAVs 1 and 3 away from the target (k e > π/2), and stage 2 converges "
        "asymptotically, its error falling with the range ratio flown. So from these starts the formation is "
        "tight against the horizon:\n",
        *three_uav_md(three),
        "",
        _img(figs["three"]),
        *[_img(figs[sc][:2]) for sc in PAPER],
        "## §5.3 Manoeuvring target\n",
        "The true target follows the paper's scripted accelerations (±0.075 m/s² per axis over 200-550 s, ∓0.15 m/s² "
        "over 550-1000 s); the filter uses the Singer model (α = 0.9, σ²_a = 0.66 m²/s⁴ unless stated).\n",
        *maneuver_md(data["maneuver"]),
        "",
        _img(figs["sigma2"]),
        *[f"### {sc}\n\n" + markdown_table(rows[sc]) + "\n\n" + _img(figs[sc]) for sc in MANEUVER],
        "## Full tables (paper-*)\n",
        "All metrics of each policy (time-mean RMSE over trials; `pos RMSE ≤800 s` the 0-800 s window):\n",
        *[f"### {sc}\n\n" + markdown_table(rows[sc]) + "\n" for sc in PAPER],
    ]
    return "\n".join(md)
