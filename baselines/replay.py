"""Animated replays of one seeded episode: what a policy flew and what the filter believed.

    python -m baselines.leaderboard --quick --replay feedback lgvf     # out/leaderboard/replays/*.gif

Left: the scene [km]: UAV tracks (``uav_0``, ... as the env names them) and their lines of
sight to the target, the true target and its track, the estimate, and the task's keep-out
circle about the true target (red while a UAV is inside it). Right: the estimate's error seen from the true target [m], with the filter's
3-σ position ellipse, zoomed to the current error (the ellipse shrinks from kilometres to
metres over an episode). Time and error in the corner; one legend below both panels.

The figure is drawn once; each frame restores that background and redraws only the moving
artists (blitting on the Agg canvas), and the episode is subsampled to ``frames`` frames, so a
replay takes about a second. The right panel zooms by scaling its data, not its axes, so the
background never changes. Frames go to a GIF through pillow (a matplotlib dependency), written
to a temporary file and renamed into place when complete.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .atomic import save_with

#: Frames per replay and their rate: 60 frames at 12 fps is a 5 s loop.
FRAMES = 60
FPS = 12
_CIRCLE = np.stack([np.cos(np.linspace(0, 2 * np.pi, 73)), np.sin(np.linspace(0, 2 * np.pi, 73))], axis=-1)


def frame_indices(n_points: int, frames: int = FRAMES) -> np.ndarray:
    """Evenly spaced step indices ``0 … n_points - 1`` (the first and last included), at most ``frames``."""
    if frames < 2:
        raise ValueError(f"a replay needs at least 2 frames, got frames={frames!r}")
    return np.unique(np.linspace(0, n_points - 1, min(frames, n_points)).round().astype(int))


def ellipse_points(cov: np.ndarray, n_sigma: float = 3.0) -> np.ndarray:
    """``(73, 2)`` points of the ``n_sigma`` ellipse of a 2×2 covariance, about the origin."""
    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    return (_CIRCLE * (n_sigma * np.sqrt(np.maximum(vals, 0.0)))) @ vecs.T


def write_gif(
    tracks: dict,
    path: str | Path,
    *,
    title: str = "",
    dt: float = 1.0,
    standoff: float = 0.0,
    frames: int = FRAMES,
    fps: int = FPS,
    dpi: int = 72,
) -> Path:
    """Write an animated GIF of one episode's ``tracks`` (as ``evaluation.run_episodes`` records them).

    ``tracks``: ``uav (T+1, N, 2)``, ``truth (T+1, 2)``, ``estimate (T+1, 2)`` and ``cov (T+1, 2, 2)``
    (the estimate's position covariance) at times ``0, dt, …``. ``standoff``: keep-out radius [m]
    to draw (0: none). Returns the path.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    uav, truth, est = (np.asarray(tracks[k], dtype=float) for k in ("uav", "truth", "estimate"))
    cov = np.asarray(tracks["cov"], dtype=float) if "cov" in tracks else None
    idx = frame_indices(len(truth), frames)
    n = uav.shape[1]
    km = 1e-3
    fig, (ax, ax_err) = plt.subplots(1, 2, figsize=(8.4, 4.7), dpi=dpi, gridspec_kw={"width_ratios": [1.35, 1]})
    fig.subplots_adjust(bottom=0.24)  # room for the one legend, below the panels and off the data
    fig.suptitle(title, fontsize=10)
    pts = np.concatenate([uav.reshape(-1, 2), truth])
    lo, hi = pts.min(axis=0) - standoff - 3e3, pts.max(axis=0) + standoff + 3e3
    ax.set_xlim(lo[0] * km, hi[0] * km)
    ax.set_ylim(lo[1] * km, hi[1] * km)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [km]")
    ax.set_ylabel("y [km]")
    ax.grid(alpha=0.3)
    colors = [f"C{i % 10}" for i in range(n)]
    trails = [ax.plot([], [], lw=1.0, color=c, label=f"uav_{i}")[0] for i, c in enumerate(colors)]  # the env's names
    heads = [ax.plot([], [], "o", ms=4, color=c)[0] for c in colors]
    los = [ax.plot([], [], ":", lw=0.7, color=c)[0] for c in colors]
    (target_trail,) = ax.plot([], [], "k-", lw=1.2)
    (target,) = ax.plot([], [], "k*", ms=9, label="target")
    (estimate,) = ax.plot([], [], "rx", ms=6, label="estimate")
    (keepout,) = ax.plot([], [], "--", lw=0.9, color="0.5", label=f"keep-out {standoff / 1e3:.0f} km")
    clock = ax.text(0.02, 0.97, "", transform=ax.transAxes, va="top", fontsize=8, family="monospace")
    ax_err.set_title("estimate error seen from the true target", fontsize=8)
    ax_err.set_aspect("equal", adjustable="box")
    ax_err.set_xlim(-1, 1)
    ax_err.set_ylim(-1, 1)
    ax_err.set_xticks([-1, -0.5, 0, 0.5, 1])
    ax_err.set_yticks([-1, -0.5, 0, 0.5, 1])
    ax_err.set_xticklabels([])
    ax_err.set_yticklabels([])
    ax_err.grid(alpha=0.3)
    ax_err.plot([0], [0], "k*", ms=9)
    scale = ax_err.text(0.03, 0.97, "", transform=ax_err.transAxes, va="top", fontsize=8, family="monospace")
    (err_dot,) = ax_err.plot([], [], "rx", ms=7)
    (ell,) = ax_err.plot([], [], "r-", lw=1.0, label="3-σ ellipse")
    handles = [*trails, target, estimate, *([keepout] if standoff > 0 else []), ell]
    fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 5), fontsize=7, frameon=False)

    def draw(k):
        upto = slice(0, k + 1)
        for i in range(n):
            trails[i].set_data(uav[upto, i, 0] * km, uav[upto, i, 1] * km)
            heads[i].set_data([uav[k, i, 0] * km], [uav[k, i, 1] * km])
            los[i].set_data([uav[k, i, 0] * km, truth[k, 0] * km], [uav[k, i, 1] * km, truth[k, 1] * km])
        target_trail.set_data(truth[upto, 0] * km, truth[upto, 1] * km)
        target.set_data([truth[k, 0] * km], [truth[k, 1] * km])
        estimate.set_data([est[k, 0] * km], [est[k, 1] * km])
        rng = np.sqrt(((uav[k] - truth[k]) ** 2).sum(axis=-1)).min()
        if standoff > 0:
            c = truth[k] + standoff * _CIRCLE
            keepout.set_data(c[:, 0] * km, c[:, 1] * km)
            keepout.set_color("red" if rng < standoff else "0.5")
        e = est[k] - truth[k]
        half = 1.3 * max(float(np.hypot(*e)), 5.0)
        pe = None
        if cov is not None:
            pe = ellipse_points(cov[k]) + e
            half = max(half, 1.1 * float(np.abs(pe).max()))
        err_dot.set_data([e[0] / half], [e[1] / half])
        if pe is not None:
            ell.set_data(pe[:, 0] / half, pe[:, 1] / half)
        scale.set_text(f"grid: {half / 2:.3g} m")
        clock.set_text(f"t = {k * dt:6.0f} s\nerror {np.hypot(*e):8.1f} m\nclosest UAV {rng / 1e3:5.1f} km")

    moving = [*trails, *heads, *los, target_trail, target, estimate, keepout, err_dot, ell, clock, scale]
    images = []
    try:
        for a in moving:
            a.set_animated(True)  # left out of the background
        fig.canvas.draw()
        background = fig.canvas.copy_from_bbox(fig.bbox)
        for k in idx:
            fig.canvas.restore_region(background)
            draw(int(k))
            for a in moving:
                a.axes.draw_artist(a)
            images.append(Image.fromarray(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()))
    finally:
        plt.close(fig)
    # one palette (from the last, fullest frame) for all: pillow then stores only what changed
    palette = images[-1].quantize(colors=48, method=Image.Quantize.MEDIANCUT)
    frames_p = [im.quantize(palette=palette, dither=Image.Dither.NONE) for im in images]
    save_with(
        path,
        lambda tmp: frames_p[0].save(
            tmp, format="GIF", save_all=True, append_images=frames_p[1:], duration=int(round(1000 / fps)), loop=0
        ),
    )
    return Path(path)
