"""Paper-style figures from evaluation results: trajectories with lines of sight, bearing
separations over time, position/velocity RMSE over time and entropy over time."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from uavtrack_env.models.fim import bearing_separations

from .atomic import save_with
from .metrics import rmse


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _finish(plt, fig, path: Path, title: str) -> Path:
    fig.suptitle(title)
    fig.tight_layout()
    try:  # temp file + rename: Ctrl-C mid-save never leaves a truncated PNG
        save_with(path, lambda tmp: fig.savefig(tmp, dpi=110, format=Path(path).suffix.lstrip(".") or "png"))
    finally:
        plt.close(fig)
    return Path(path)


def trajectories(results: dict, path: Path, title: str, los_every: int = 150) -> Path:
    """One panel per policy: UAV tracks, true/estimated target, lines of sight every ``los_every`` s."""
    plt = _plt()
    names = list(results)
    cols = min(3, len(names))
    rows = int(np.ceil(len(names) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 4.0 * rows), squeeze=False)
    for ax, name in zip(axes.flat, names):
        tr = results[name]["tracks"]
        uav, truth = tr["uav"] / 1e3, tr["truth"] / 1e3
        for i in range(uav.shape[1]):
            (line,) = ax.plot(uav[:, i, 0], uav[:, i, 1], lw=1.1, label=f"UAV {i + 1}")
            for k in range(0, len(uav), los_every):
                ax.plot([uav[k, i, 0], truth[k, 0]], [uav[k, i, 1], truth[k, 1]], ":", lw=0.5, color=line.get_color())
        ax.plot(truth[:, 0], truth[:, 1], "k-", lw=1.5, label="target")
        ax.plot(tr["estimate"][:, 0] / 1e3, tr["estimate"][:, 1] / 1e3, "r--", lw=0.8, label="estimate")
        ax.set_title(name)
        ax.set_xlabel("x [km]")
        ax.set_ylabel("y [km]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(names) :]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    return _finish(plt, fig, path, title)


def separations(results: dict, path: Path, title: str, dt: float = 1.0) -> Path:
    """Bearing separations δ_ij (seen from the true target) of the first episode, per policy."""
    plt = _plt()
    names = list(results)
    fig, axes = plt.subplots(1, len(names), figsize=(3.6 * len(names), 3.2), squeeze=False, sharey=True)
    for ax, name in zip(axes.flat, names):
        tr = results[name]["tracks"]
        d = np.degrees(bearing_separations(tr["uav"], tr["truth"]))
        t = np.arange(len(d)) * dt
        n = d.shape[-1]
        for i in range(n):
            for j in range(i + 1, n):
                ax.plot(t, d[:, i, j], lw=1.0, label=f"δ{i + 1}{j + 1}")
        ax.set_title(name)
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
    axes.flat[0].set_ylabel("δ [deg]")
    axes.flat[0].legend(fontsize=7)
    return _finish(plt, fig, path, title)


def errors(results: dict, path: Path, title: str, dt: float = 1.0) -> Path:
    """Position RMSE, velocity RMSE (log scale) and entropy over time, all policies overlaid."""
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.6))
    for name, res in results.items():
        s = res["series"]
        t = (np.arange(s["pos_sq"].shape[1]) + 1) * dt
        axes[0].semilogy(t, rmse(s["pos_sq"]), lw=1.0, label=name)
        axes[1].semilogy(t, rmse(s["vel_sq"]), lw=1.0, label=name)
        axes[2].plot(t, s["entropy"].mean(axis=0), lw=1.0, label=name)
    for ax, lab in zip(axes, ("position RMSE [m]", "velocity RMSE [m/s]", "entropy [nats]")):
        ax.set_xlabel("t [s]")
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=7)
    return _finish(plt, fig, path, title)


def distribution(
    per_seed: dict, path: Path, title: str, ylabel: str = "position RMS error [m]", marked: set | None = None
) -> Path:
    """Box plot of each policy's per-seed values (every seed a dot); ``marked`` policies in red (rule violations)."""
    plt = _plt()
    names = list(per_seed)
    marked = marked or set()
    fig, ax = plt.subplots(figsize=(max(4.0, 1.1 * len(names) + 1.5), 3.6))
    data = [np.asarray(per_seed[n], dtype=float) for n in names]
    ax.boxplot(data, showfliers=False, widths=0.55)
    jitter = np.random.default_rng(0)  # fixed: the figure regenerates identically
    for i, (n, v) in enumerate(zip(names, data), 1):
        ax.plot(
            i + jitter.uniform(-0.15, 0.15, len(v)),
            v,
            ".",
            ms=3,
            alpha=0.6,
            color="tab:red" if n in marked else "tab:blue",
        )
    ax.set_xticks(range(1, len(names) + 1))
    ax.set_xticklabels([n + (" ✗" if n in marked else "") for n in names], rotation=20, ha="right", fontsize=8)
    ax.set_ylabel(ylabel)
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both", axis="y")
    return _finish(plt, fig, path, title)


def all_figures(results: dict, out: Path, scenario: str, dt: float = 1.0) -> list[Path]:
    """Write the three figures of one scenario into ``out``; returns their paths."""
    out.mkdir(parents=True, exist_ok=True)
    return [
        trajectories(
            results,
            out / f"{scenario}_trajectories.png",
            f"{scenario}: trajectories (seed {results[next(iter(results))]['seeds'][0]})",
        ),
        separations(results, out / f"{scenario}_separations.png", f"{scenario}: bearing separations", dt),
        errors(results, out / f"{scenario}_errors.png", f"{scenario}: Monte Carlo errors", dt),
    ]
