"""Paper-style figures from evaluation results: trajectories with lines of sight, bearing
separations over time, position/velocity RMSE over time and entropy over time.

Drawn to be read at a normal size: no figure wider than :data:`MAX_WIDTH_IN` (1400 px), the
per-policy panels in a grid, every trajectory panel on one scale (same limits, equal aspect) so
teams compare, log axes labelled in plain numbers, the task's headline window shaded on the
time plots, one legend outside the panels, and the UAVs named as the env names its agents
(``uav_0``, ...).
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np

from uavtrack_env.models.fim import bearing_separations

from . import tasks
from .atomic import save_with
from .metrics import rmse

#: Widest figure [inches] at the save dpi (110): 12.7 in is 1400 px, a page or a laptop screen
MAX_WIDTH_IN = 12.7
#: The shaded headline window on the time plots
WINDOW_STYLE = {"color": "0.88", "zorder": 0}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _finish(plt, fig, path: Path, title: str) -> Path:
    # wrapped to the figure's width (~10 characters an inch at the title's size): a narrow
    # figure (two policies' box plot) would otherwise cut a long title at both edges
    fig.suptitle(textwrap.fill(title, max(24, int(fig.get_figwidth() * 10))))
    if not fig.get_layout_engine():  # the constrained layout places the outside legends itself
        fig.tight_layout()
    else:  # laid out once at the saving dpi first: a single pass at save puts the suptitle and
        fig.set_dpi(110)  # the outside legend over the middle panel's title and x label
        fig.draw_without_rendering()
    try:  # temp file + rename: Ctrl-C mid-save never leaves a truncated PNG
        save_with(path, lambda tmp: fig.savefig(tmp, dpi=110, format=Path(path).suffix.lstrip(".") or "png"))
    finally:
        plt.close(fig)
    return Path(path)


def agent_name(i: int) -> str:
    """UAV ``i`` as the env names its agents (``uav_0``, ``uav_1``, ...)."""
    return f"uav_{i}"


def log_ticks(ax, axis: str = "y") -> None:
    """Label a log axis so its values can be read: every integer step within one decade, 1-2-5
    steps over up to three, each decade beyond; plain numbers (``20``, not ``2×10¹``)."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    lo, hi = ax.get_ylim() if axis == "y" else ax.get_xlim()
    decades = np.log10(hi / lo) if lo > 0 and hi > lo else 1.0
    subs = np.arange(1.0, 10.0) if decades <= 1 else (1.0, 2.0, 5.0) if decades <= 3 else (1.0,)
    a = ax.yaxis if axis == "y" else ax.xaxis
    a.set_major_locator(LogLocator(base=10, subs=subs))
    a.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    a.set_minor_locator(LogLocator(base=10, subs=np.arange(2, 10)))
    a.set_minor_formatter(NullFormatter())


def _shade_window(ax, window, t_end: float) -> None:
    # the headline window, cut at the data's end so the span never widens the axis
    if window is None or window[1] is None:
        return
    t0, t1 = float(window[0]), min(float(window[1]), t_end)
    if t1 > t0:
        ax.axvspan(t0, t1, **WINDOW_STYLE, label=f"headline window {t0:.0f}–{t1:.0f} s")


def _check_window(window) -> None:
    if window is None:
        return
    try:
        t0, t1 = window
        ok = t0 is not None and float(t0) >= 0 and (t1 is None or float(t1) > float(t0))
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"window must be (t0, t1) with 0 <= t0 < t1 [s] (t1 None: to the end), got {window!r}")


def _grid(n: int, max_cols: int) -> tuple[int, int]:
    cols = max(1, min(max_cols, n))
    return int(np.ceil(n / cols)), cols


def shared_limits(results: dict, pad: float = 0.04) -> tuple[tuple[float, float], tuple[float, float]]:
    """One square ``(xlim, ylim)`` [km] holding every policy's UAV and true-target tracks, so
    panels drawn on it compare at one scale (the estimate is left out: its first steps can be
    far off)."""
    pts = np.concatenate(
        [np.concatenate([r["tracks"]["uav"].reshape(-1, 2), r["tracks"]["truth"]]) for r in results.values()]
    )
    lo, hi = pts.min(axis=0) / 1e3, pts.max(axis=0) / 1e3
    half = (hi - lo).max() / 2 * (1 + 2 * pad)
    c = (lo + hi) / 2
    return (c[0] - half, c[0] + half), (c[1] - half, c[1] + half)


def trajectories(results: dict, path: Path, title: str, los_every: int = 150) -> Path:
    """One panel per policy, all on one scale (same limits, equal aspect): UAV tracks, the
    true and estimated target, lines of sight every ``los_every`` steps; one legend outside."""
    plt = _plt()
    names = list(results)
    rows, cols = _grid(len(names), 3)
    fig, axes = plt.subplots(
        rows, cols, figsize=(min(4.0 * cols, MAX_WIDTH_IN), 3.9 * rows + 0.5), squeeze=False, layout="constrained"
    )
    xlim, ylim = shared_limits(results)
    for ax, name in zip(axes.flat, names):
        tr = results[name]["tracks"]
        uav, truth = tr["uav"] / 1e3, tr["truth"] / 1e3
        for i in range(uav.shape[1]):
            (line,) = ax.plot(uav[:, i, 0], uav[:, i, 1], lw=1.1, label=agent_name(i))
            for k in range(0, len(uav), los_every):
                ax.plot([uav[k, i, 0], truth[k, 0]], [uav[k, i, 1], truth[k, 1]], ":", lw=0.5, color=line.get_color())
        ax.plot(truth[:, 0], truth[:, 1], "k-", lw=1.5, label="target")
        ax.plot(tr["estimate"][:, 0] / 1e3, tr["estimate"][:, 1] / 1e3, "r--", lw=0.8, label="estimate")
        ax.set_title(name)
        ax.set_xlabel("x [km]")
        ax.set_ylabel("y [km]")
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_aspect("equal", adjustable="box")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(names) :]:
        ax.axis("off")
    h, lab = axes.flat[0].get_legend_handles_labels()
    fig.legend(h, lab, loc="outside lower center", ncol=min(len(lab), 6), fontsize=8)
    return _finish(plt, fig, path, title)


def separations(results: dict, path: Path, title: str, dt: float = 1.0, window=None) -> Path:
    """Bearing separations δ_ij (seen from the true target) of the first episode, per policy,
    in a grid of at most four columns; ``window`` ``(t0, t1)`` [s]: the headline window, shaded."""
    _check_window(window)
    plt = _plt()
    names = list(results)
    rows, cols = _grid(len(names), 4)
    fig, axes = plt.subplots(
        rows,
        cols,
        figsize=(min(3.1 * cols, MAX_WIDTH_IN), 2.5 * rows + 0.7),
        squeeze=False,
        sharex=True,
        sharey=True,
        layout="constrained",
    )
    for ax, name in zip(axes.flat, names):
        tr = results[name]["tracks"]
        d = np.degrees(bearing_separations(tr["uav"], tr["truth"]))
        t = np.arange(len(d)) * dt
        _shade_window(ax, window, t[-1])
        n = d.shape[-1]
        for i in range(n):
            for j in range(i + 1, n):
                ax.plot(t, d[:, i, j], lw=1.0, label=f"δ between {agent_name(i)}, {agent_name(j)}")
        ax.set_title(name, fontsize=10)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(names) :]:
        ax.axis("off")
    for ax in axes[:, 0]:
        ax.set_ylabel("δ [deg]")
    for c in range(cols):  # the lowest drawn panel of each column carries the time axis
        col = [axes[r, c] for r in range(rows) if r * cols + c < len(names)]
        if col:
            col[-1].set_xlabel("t [s]")
            col[-1].xaxis.set_tick_params(labelbottom=True)
    h, lab = axes.flat[0].get_legend_handles_labels()
    fig.legend(h, lab, loc="outside lower center", ncol=min(len(lab), 4), fontsize=8)
    return _finish(plt, fig, path, title)


def errors(results: dict, path: Path, title: str, dt: float = 1.0, window=None) -> Path:
    """Position RMSE, velocity RMSE (log scale) and entropy over time, all policies overlaid;
    ``window`` ``(t0, t1)`` [s]: the headline window, shaded; one legend below the panels."""
    _check_window(window)
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(MAX_WIDTH_IN, 4.3), layout="constrained")
    t_end = 0.0
    for name, res in results.items():
        s = res["series"]
        t = (np.arange(s["pos_sq"].shape[1]) + 1) * dt
        t_end = max(t_end, float(t[-1]))
        axes[0].semilogy(t, rmse(s["pos_sq"]), lw=1.0, label=name)
        axes[1].semilogy(t, rmse(s["vel_sq"]), lw=1.0, label=name)
        axes[2].plot(t, s["entropy"].mean(axis=0), lw=1.0, label=name)
    for ax, lab in zip(axes, ("position RMSE [m]", "velocity RMSE [m/s]", "entropy [nats]")):
        _shade_window(ax, window, t_end)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3, which="both")
    for ax in axes[:2]:
        log_ticks(ax)
    h, lab = axes[0].get_legend_handles_labels()
    fig.legend(h, lab, loc="outside lower center", ncol=min(len(lab), 5), fontsize=8)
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
    log_ticks(ax)
    ax.grid(alpha=0.3, which="both", axis="y")
    return _finish(plt, fig, path, title)


def all_figures(results: dict, out: Path, scenario: str, dt: float = 1.0, window=None) -> list[Path]:
    """Write the three figures of one scenario into ``out``; returns their paths.

    ``window`` ``(t0, t1)`` [s]: the headline window shaded on the time plots; None: the
    window of the registered task called ``scenario``, if there is one (none for a task scored
    over the whole episode)."""
    if window is None and scenario in tasks.names():
        window = tasks.get(scenario).window
    _check_window(window)
    out.mkdir(parents=True, exist_ok=True)
    return [
        trajectories(
            results,
            out / f"{scenario}_trajectories.png",
            f"{scenario}: trajectories (seed {results[next(iter(results))]['seeds'][0]})",
        ),
        separations(results, out / f"{scenario}_separations.png", f"{scenario}: bearing separations", dt, window),
        errors(results, out / f"{scenario}_errors.png", f"{scenario}: Monte Carlo errors", dt, window),
    ]
