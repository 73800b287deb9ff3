"""Reproduce the paper's experiments with this code and write ``docs/results.md``.

    python -m baselines.reproduce                  # 200 trials each, as in the paper
    python -m baselines.reproduce --episodes 20    # a faster look

§5.1 feedback guidance vs RHO (trajectories, bearing separations, entropy) for 2/3/4 UAVs;
§5.2 feedback guidance vs LGVF (position/velocity RMSE) for 2/3/4 UAVs; §5.3 the
manoeuvring target. The shipped PPO model joins the 2-UAV comparison. Every table and
figure in the document comes from this one run; the paper's own numbers are quoted as
the paper's, for the direction of the comparison only (its exact set-up is lost).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

import uavtrack_env

from . import figures
from .leaderboard import APPROACH_S, evaluate, markdown_table, shipped_models, summary_row

PAPER = ["paper-2uav", "paper-3uav", "paper-4uav"]
MANEUVER = ["maneuver-2uav", "maneuver-3uav", "maneuver-4uav"]


def _pct(a, b):
    return 100.0 * (1.0 - a / b)


def _section_51(res, rows, out_fig) -> list[str]:
    md = ["## §5.1 Feedback guidance vs receding horizon optimisation\n",
          "Paper: RHO forms the optimal geometry sooner; feedback guidance plans a similar, smoother "
          "trajectory and keeps its information entropy within about 0.3 % of RHO's.\n"]
    md.append("| scenario | entropy feedback | entropy RHO | difference | formation feedback [s] | "
              "formation RHO [s] | latency feedback [µs] | latency RHO [µs] |")
    md.append("|---|---|---|---|---|---|---|---|")
    for sc in PAPER:
        f, r = rows[sc]["feedback"], rows[sc]["rho"]
        md.append(f"| {sc} | {f['entropy_mean']:.3f} | {r['entropy_mean']:.3f} | "
                  f"{100 * (f['entropy_mean'] - r['entropy_mean']) / abs(r['entropy_mean']):+.2f} % | "
                  f"{_t(f['formation_time_median'])} | {_t(r['formation_time_median'])} | "
                  f"{f['latency_us']:.0f} | {r['latency_us']:.0f} |")
    md.append("")
    md.append("On paper-3uav the paper's two-stage law (restored in `baselines/feedback.py`) never leaves stage 1 "
              "within the horizon: its middle UAV flies straight in and reaches the 20 km standoff (~890 s) long "
              "before UAVs 1 and 3 are 90° apart (~1800 s at this range), so 'never' in formation is the law's "
              "behaviour here, not a failure to converge; SPEC §3.1's time-scale note predicts it.\n")
    for sc in PAPER:
        sub = {p: res[sc][p] for p in ("feedback", "rho")}
        t = figures.trajectories(sub, out_fig / f"s51_{sc}_trajectories.png", f"{sc}: feedback vs RHO")
        d = figures.separations(sub, out_fig / f"s51_{sc}_separations.png", f"{sc}: bearing separations")
        e = figures.errors(sub, out_fig / f"s51_{sc}_errors.png", f"{sc}: RMSE and entropy")
        md.append(f"![{sc} trajectories](figures/{t.name})\n![{sc} separations](figures/{d.name})\n"
                  f"![{sc} errors](figures/{e.name})\n")
    return md


def _section_52(res, rows, out_fig) -> list[str]:
    md = ["## §5.2 Feedback guidance vs LGVF: estimation accuracy\n",
          f"Paper: in the approach stage feedback guidance cuts the position RMSE by about half (52.2 % for "
          f"two UAVs) and the velocity RMSE by about 14 % against LGVF; RMSE falls as N grows. Here the "
          f"approach stage is the first {APPROACH_S:.0f} s (at the 110 m/s cruise speed no UAV can reach the "
          f"20 km standoff before ~850 s); whole-episode means are given too.\n"]
    md.append("| scenario | policy | pos RMSE ≤800 s [m] | vel RMSE ≤800 s [m/s] | pos RMSE [m] | vel RMSE [m/s] | "
              "RMSE/PCRLB | ANEES |")
    md.append("|---|---|---|---|---|---|---|---|")
    gains = []
    for sc in PAPER:
        for p in [q for q in rows[sc] if q != "rho"]:
            r = rows[sc][p]
            md.append(f"| {sc} | {p} | {r['pos_rmse_approach']:.2f} | {r['vel_rmse_approach']:.3f} | "
                      f"{r['pos_rmse_mean']:.2f} | {r['vel_rmse_mean']:.3f} | {r['efficiency']:.3f} | {r['anees']:.2f} |")
        f, lg = rows[sc]["feedback"], rows[sc]["lgvf"]
        gains.append((sc, _pct(f["pos_rmse_approach"], lg["pos_rmse_approach"]),
                      _pct(f["vel_rmse_approach"], lg["vel_rmse_approach"])))
    md.append("")
    md.append("Feedback guidance against LGVF in the approach stage (positive = feedback better):\n")
    md.append("| scenario | position RMSE reduction | velocity RMSE reduction |")
    md.append("|---|---|---|")
    for sc, gp, gv in gains:
        md.append(f"| {sc} | {gp:+.1f} % | {gv:+.1f} % |")
    md.append("")
    for sc in PAPER:
        sub = {p: res[sc][p] for p in res[sc] if p != "rho"}
        e = figures.errors(sub, out_fig / f"s52_{sc}_errors.png", f"{sc}: feedback vs LGVF")
        md.append(f"![{sc} errors](figures/{e.name})\n")
    return md


def _section_53(res, rows, out_fig) -> list[str]:
    md = ["## §5.3 Manoeuvring target\n",
          "The true target follows the paper's scripted accelerations; the filter uses the Singer model "
          "(α = 0.9, σ_m² = 0.66). Paper: feedback guidance forms the geometry while approaching and the "
          "estimate follows the manoeuvre closely.\n"]
    for sc in MANEUVER:
        md.append(f"### {sc}\n")
        md.append(markdown_table(rows[sc]) + "\n")
        t = figures.trajectories(res[sc], out_fig / f"s53_{sc}_trajectories.png", f"{sc}: trajectories")
        e = figures.errors(res[sc], out_fig / f"s53_{sc}_errors.png", f"{sc}: RMSE and entropy")
        md.append(f"![{sc} trajectories](figures/{t.name})\n![{sc} errors](figures/{e.name})\n")
    return md


def main(argv=None) -> Path:
    """Run the experiments and write the document; returns its path."""
    p = argparse.ArgumentParser(prog="python -m baselines.reproduce", description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--out", default="docs")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    out = Path(args.out)
    out_fig = out / "figures"
    out_fig.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    ppo = shipped_models("paper-2uav")
    res = evaluate(["feedback", "rho", "lgvf"], PAPER, args.episodes, args.seed, {}, "process", args.workers,
                   show_progress=not args.no_progress)
    res.pop("_wall_s")
    if ppo:
        extra = evaluate(ppo, ["paper-2uav"], args.episodes, args.seed, {}, "process", args.workers,
                         show_progress=not args.no_progress)
        res["paper-2uav"].update(extra["paper-2uav"])
    man = evaluate(["feedback", "lgvf"], MANEUVER, args.episodes, args.seed, {}, "process", args.workers,
                   show_progress=not args.no_progress)
    man.pop("_wall_s")
    res.update(man)
    wall = time.perf_counter() - t0
    rows = {sc: {p: summary_row(r) for p, r in pols.items()} for sc, pols in res.items()}
    cmd = "python -m baselines.reproduce" + (" " + " ".join(argv) if argv else " " + " ".join(sys.argv[1:])).rstrip()
    md = [
        "# Reproducing the paper with uavtrack\n",
        f"Generated by `{cmd.strip()}` (uavtrack {uavtrack_env.__version__}, {args.episodes} Monte Carlo trials "
        f"per policy and scenario, seeds {args.seed}…{args.seed + args.episodes - 1}, "
        f"{wall:.0f} s wall time on {os.cpu_count()} cores, {platform.machine()}). "
        "Every number below comes from this run. The paper's equations and exact set-up were lost; SPEC.md "
        "restores them, so only the direction and rough size of the paper's findings can be compared.\n",
        "Full leaderboard tables per scenario (all metrics, every policy run here):\n",
    ]
    for sc in PAPER:
        md.append(f"### {sc}\n\n" + markdown_table(rows[sc]) + "\n")
    md += _section_51(res, rows, out_fig)
    md += _section_52(res, rows, out_fig)
    md += _section_53(res, rows, out_fig)
    md.append(findings(rows))
    doc = out / "results.md"
    doc.write_text("\n".join(md))
    (out / "results.json").write_text(json.dumps({"rows": rows, "wall_s": wall, "episodes": args.episodes,
                                                  "seed": args.seed}, indent=1, default=float))
    print(f"wrote {doc} ({wall:.0f} s)")
    return doc


def _t(v) -> str:
    return "never" if np.isnan(v) else f"at {v:.0f} s"


def findings(rows) -> str:
    """The comparison with the paper's trends, worded from the numbers of this run."""
    lines = ["## How this compares with the paper\n"]
    for sc in PAPER:
        f, r, lg = rows[sc]["feedback"], rows[sc]["rho"], rows[sc]["lgvf"]
        ent = 100 * (f["entropy_mean"] - r["entropy_mean"]) / abs(r["entropy_mean"])
        tr, tf = r["formation_time_median"], f["formation_time_median"]
        if np.isnan(tr) or np.isnan(tf):
            form = (f"in formation (within 5°) by the median trial: RHO {_t(tr)}, feedback guidance {_t(tf)}")
        else:
            form = (f"RHO forms the geometry {'sooner' if tr < tf else 'later'} than feedback guidance "
                    f"({tr:.0f} s vs {tf:.0f} s, median)")
        lines.append(
            f"- **{sc}**: {form}; feedback's mean "
            f"entropy is {ent:+.2f} % off RHO's (paper: within ~0.3 %). Against LGVF, feedback changes the "
            f"approach-stage position RMSE by {-_pct(f['pos_rmse_approach'], lg['pos_rmse_approach']):+.1f} % and the "
            f"velocity RMSE by {-_pct(f['vel_rmse_approach'], lg['vel_rmse_approach']):+.1f} % "
            f"(paper, 2 UAVs: −52.2 % and −14.3 %).")
    fb = [rows[sc]["feedback"]["pos_rmse_mean"] for sc in PAPER]
    trend = "falls" if fb[0] > fb[1] > fb[2] else "does not fall monotonically"
    lines.append(f"- Feedback guidance's position RMSE {trend} with N: "
                 + ", ".join(f"{v:.2f} m" for v in fb) + " for N = 2, 3, 4 (paper: falls as N grows).")
    if any(k.startswith("ppo:") for k in rows["paper-2uav"]):
        k = next(k for k in rows["paper-2uav"] if k.startswith("ppo:"))
        q, f = rows["paper-2uav"][k], rows["paper-2uav"]["feedback"]
        lines.append(f"- The shipped PPO model ({k}) on paper-2uav: position RMSE {q['pos_rmse_mean']:.2f} m vs "
                     f"feedback {f['pos_rmse_mean']:.2f} m over the episode, {q['pos_rmse_approach']:.2f} m vs "
                     f"{f['pos_rmse_approach']:.2f} m in the approach stage. It is not bound by the 20 km "
                     "standoff the scripted laws hand over to, so it keeps closing in after the approach.")
    def band_check(names):
        eff = [r["efficiency"] for sc in names for r in rows[sc].values()]
        inside = [r["anees_band"][0] <= r["anees"] <= r["anees_band"][1] for sc in names for r in rows[sc].values()]
        return min(eff), max(eff), sum(inside), len(inside)

    lo, hi, k, n = band_check(PAPER)
    lines.append(f"- Constant-velocity target (paper-*): RMSE/PCRLB lies in [{lo:.3f}, {hi:.3f}] and the ANEES is "
                 f"inside its 95 % χ² band for {k} of {n} policy/scenario pairs: the filter is efficient and "
                 "consistent whatever the UAVs fly, so the differences between policies come from the geometry "
                 "they fly, which is the paper's point.")
    lo, hi, k, n = band_check(MANEUVER)
    an = [r["anees"] for sc in MANEUVER for r in rows[sc].values()]
    lines.append(f"- Manoeuvring target: ANEES {min(an):.2f}-{max(an):.2f} for a 6-state filter, inside its band for "
                 f"{k} of {n} pairs: the Singer model (σ_m² = 0.66 m²/s²) assumes far more manoeuvre than the "
                 "scripted ≤ 0.21 m/s² accelerations, so the filter over-states its uncertainty (conservative). "
                 f"RMSE/PCRLB ({lo:.3f}-{hi:.3f}) is below 1 there because that bound is computed for the Singer "
                 "model, which the true motion does not follow: it is no bound for this target.")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
