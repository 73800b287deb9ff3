"""Learning curves of training runs, drawn against the scripted policies' levels.

    python -m training.curves runs/a runs/b --out curve.png

Reads each run's held-out evaluations (``eval/pos_rmse_mean`` in its ``progress.csv``, or in
its TensorBoard log for a run older than that file; written by
``training.callbacks.EvalAndCheckpoint``) and draws them against timesteps, with horizontal
lines at the level feedback guidance, RHO and LGVF reach on the *same* evaluation scenario and
seeds (taken from the first run's config), so a curve crossing a line means what it says.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

#: Scripted policies whose levels are drawn, with their line styles.
LEVELS = {"feedback": "-", "rho": "--", "lgvf": ":"}


def eval_tag(scenario: str) -> str:
    """The TensorBoard tag of an ``eval_also`` scenario's evaluation RMSE (``eval_<name>/...``)."""
    return f"eval_{scenario}/pos_rmse_mean"


def _tag(run: str | Path, scenario: str | None) -> str:
    """The TensorBoard tag of ``scenario``'s evaluations in ``run`` (None: its ``eval_scenario``)."""
    if scenario is None:
        return "eval/pos_rmse_mean"
    cfg_path = Path(run, "config.json")
    if not cfg_path.is_file():
        raise ValueError(f"{run}: not a training run directory (no config.json)")
    if scenario == json.loads(cfg_path.read_text())["eval_scenario"]:
        return "eval/pos_rmse_mean"
    return eval_tag(scenario)


def eval_curve(run: str | Path, scenario: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(timesteps, eval RMSE)`` of a run directory, on its ``eval_scenario`` or on one of its
    ``eval_also`` scenarios.

    Read from the run's ``progress.csv``, the log a ``--resume`` cuts back to its checkpoint, so
    the curve has the steps the log and the ``[eval @ N]`` lines have and nothing of a crashed
    stretch the resumed run trained again; a run from before that log is read from its
    TensorBoard files (every log under ``run/tb``, later files winning a repeated step)."""
    tag = _tag(run, scenario)
    points = _csv_points(Path(run, "progress.csv"), tag)
    if points is None:
        points = _tensorboard_points(Path(run, "tb"), tag)
    if not points:
        raise ValueError(f"{run}: no {tag} in its logs (was eval_every 0, or the scenario not evaluated?)")
    steps = np.array(sorted(points))
    return steps, np.array([points[s] for s in steps])


def _csv_points(path: Path, tag: str) -> dict[int, float] | None:
    """``{step: value}`` of ``tag`` in a ``progress.csv``; None where there is no such file."""
    import csv

    if not path.is_file():
        return None
    with open(path, newline="", encoding="utf-8") as f:
        return {
            int(float(r["time/total_timesteps"])): float(r[tag])
            for r in csv.DictReader(f)
            if r.get(tag) not in (None, "") and r.get("time/total_timesteps") not in (None, "")
        }


def _tensorboard_points(tb: Path, tag: str) -> dict[int, float]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    def order(d: Path):  # PPO_2 after PPO_1 and before PPO_10
        head, _, num = d.name.rpartition("_")
        return (head, int(num)) if num.isdigit() else (d.name, -1)

    points: dict[int, float] = {}
    for d in sorted({p.parent for p in tb.rglob("events.out.tfevents.*")}, key=order):
        acc = EventAccumulator(str(d), size_guidance={"scalars": 0})
        acc.Reload()
        if tag in acc.Tags().get("scalars", []):
            points.update({e.step: e.value for e in acc.Scalars(tag)})  # a resume repeats steps
    return points


def levels(cfg: dict, policies=tuple(LEVELS), scenario: str | None = None) -> dict[str, float]:
    """Each scripted policy's eval RMSE on the run's evaluation seeds of ``scenario`` (default:
    its evaluation scenario)."""
    from baselines.evaluation import EpisodeSpec, summarise_episodes

    seeds = range(cfg["eval_seed"], cfg["eval_seed"] + cfg["eval_episodes"])
    over = dict(cfg.get("overrides", {}))
    out = {}
    for pol in policies:
        spec = EpisodeSpec(pol, scenario or cfg["eval_scenario"], overrides=over)
        out[pol] = float(summarise_episodes(spec, seeds)["pos_rmse_mean"])
    return out


def plot(
    runs, out: str | Path, level_values: dict[str, float] | None = None, title: str = "", scenario: str | None = None
) -> Path:
    """Draw the runs' curves (and levels) on ``scenario`` (default: the first run's evaluation
    scenario) into ``out`` (written atomically)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from baselines.atomic import save_with

    cfg = json.loads(Path(runs[0], "config.json").read_text())
    scenario = scenario or cfg["eval_scenario"]
    level_values = levels(cfg, scenario=scenario) if level_values is None else level_values
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=110)
    for run in runs:
        t, y = eval_curve(run, scenario)
        ax.plot(t / 1e6, y, "o-", ms=3, lw=1.2, label=Path(run).name)
    for pol, v in level_values.items():
        ax.axhline(v, color="k", ls=LEVELS.get(pol, "-."), lw=0.9, label=f"{pol} ({v:.2f} m)")
    ax.set_xlabel("timesteps [millions]")
    ax.set_ylabel("eval position RMSE [m]")
    ax.set_title(title or f"{scenario}, seeds {cfg['eval_seed']}…{cfg['eval_seed'] + cfg['eval_episodes'] - 1}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_with(out, fig.savefig)
    plt.close(fig)
    return Path(out)


def main(argv=None) -> None:
    """Command-line entry point."""
    p = argparse.ArgumentParser(
        prog="python -m training.curves",
        description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("runs", nargs="+", help="training output directories (each with config.json and tb/)")
    p.add_argument("--out", default="curve.png", help="the figure to write")
    p.add_argument("--title", default="", help="figure title (empty: the evaluation scenario and seeds)")
    p.add_argument("--scenario", default=None, help="an eval_also scenario of the runs (None: their eval_scenario)")
    a = p.parse_args(argv)
    for run in a.runs:  # before any policy runs for the levels
        if not Path(run, "config.json").is_file():
            p.error(f"{run}: not a training run directory (no config.json)")
    try:
        print(plot(a.runs, a.out, title=a.title, scenario=a.scenario))
    except ValueError as e:
        p.error(str(e))


if __name__ == "__main__":
    main()
