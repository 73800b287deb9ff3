"""Matplotlib pictures of an episode: UAV tracks, true and estimated target tracks,
the 3-sigma position ellipse of the estimate and each UAV's line of sight."""

from __future__ import annotations

import numpy as np

from .models.filters import position_block


def ellipse_points(center, cov2, n_sigma: float = 3.0, n: int = 64) -> np.ndarray:
    """``(n, 2)`` points on the ``n_sigma`` ellipse of a 2x2 covariance."""
    w, V = np.linalg.eigh(0.5 * (cov2 + cov2.T))
    t = np.linspace(0.0, 2.0 * np.pi, n)
    circle = np.stack([np.cos(t), np.sin(t)], axis=-1)
    return np.asarray(center) + n_sigma * (circle * np.sqrt(np.maximum(w, 0.0))) @ V.T


_warned_headless = False

#: matplotlib backends that never open a window
_HEADLESS = {"agg", "cairo", "pdf", "pgf", "ps", "svg", "template"}


def _warn_if_headless(plt) -> None:
    """Warn (once per process) that ``render_mode="human"`` has no window to draw in."""
    global _warned_headless
    import os
    import sys
    import warnings

    backend = plt.get_backend().lower()
    no_display = sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    )
    if (backend in _HEADLESS or no_display) and not _warned_headless:
        _warned_headless = True
        warnings.warn(
            f"render_mode='human' but no window can open here (matplotlib backend {backend!r}"
            f"{', no DISPLAY' if no_display else ''}): nothing is shown; use render_mode='rgb_array' "
            "to get the pictures as arrays",
            RuntimeWarning,
            stacklevel=3,
        )


class Renderer:
    """Draws one env (index 0 of a World) with its recorded history."""

    def __init__(self, scenario, human: bool = False, size_px: int = 640):
        import matplotlib

        if not human:
            matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        self.plt, self.human, self.scenario = plt, human, scenario
        dpi = 100
        self.fig = plt.figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi)
        self.ax = self.fig.add_subplot(1, 1, 1)
        if human:
            _warn_if_headless(plt)
            plt.ion()
            plt.show(block=False)

    def draw(self, history: dict, world) -> np.ndarray | None:
        """Redraw; returns the RGB array (``rgb_array``) or None (``human``)."""
        ax = self.ax
        ax.clear()
        uav = np.asarray(history["uav"]) if history.get("uav") else world.uav_pos[:1]
        truth = np.asarray(history["truth"]) if history.get("truth") else world.target_xy[:1]
        est = np.asarray(history["estimate"]) if history.get("estimate") else world.estimate_xy[:1]
        if uav.ndim == 2:
            uav = uav[None]
        km = 1e-3
        est_now = world.estimate_xy[0]
        for i in range(uav.shape[1]):
            (line,) = ax.plot(uav[:, i, 0] * km, uav[:, i, 1] * km, lw=1.2, label=f"uav_{i}")
            p = world.uav_pos[0, i]
            ax.plot(p[0] * km, p[1] * km, "o", color=line.get_color(), ms=4)
            ax.plot([p[0] * km, est_now[0] * km], [p[1] * km, est_now[1] * km], ":", color=line.get_color(), lw=0.8)
        ax.plot(truth[:, 0] * km, truth[:, 1] * km, "k-", lw=1.5, label="target (true)")
        ax.plot(est[:, 0] * km, est[:, 1] * km, "r--", lw=1.0, label="target (estimate)")
        ell = ellipse_points(est_now, position_block(world.P[0], world.motion_model))
        ax.plot(ell[:, 0] * km, ell[:, 1] * km, "r-", lw=1.0, label="3-sigma")
        ax.set_xlabel("x [km]")
        ax.set_ylabel("y [km]")
        ax.set_title(f"{self.scenario.name}  t = {world.t[0] * self.scenario.dt:.0f} s")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", fontsize=7)
        self.fig.canvas.draw()
        if self.human:
            self.plt.pause(1e-3)
            return None
        buf = np.asarray(self.fig.canvas.buffer_rgba())
        return buf[..., :3].copy()

    def close(self) -> None:
        """Release the figure."""
        self.plt.close(self.fig)
