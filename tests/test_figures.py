"""The figures (baselines.figures) read at a normal size: a grid no wider than a page, every
trajectory panel on one scale, log axes with readable ticks, the headline window shaded, the
legends off the data and the agents named as the env names them. Drawn from small synthetic
results (no episode is run), so each fact is checked against numbers set here."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from baselines import figures


def _results(n_policies=7, n_uavs=3, T=1000, seed=0):
    """Policies whose tracks differ in extent (policy k flies k * 10 km farther out)."""
    rng = np.random.default_rng(seed)
    t = np.arange(T + 1, dtype=float)
    out = {}
    for k in range(n_policies):
        truth = np.stack([80e3 + 5.0 * t, 80e3 + 3.0 * t], axis=1)
        uav = np.stack(
            [
                np.stack([i * 2e3 + (60e3 + k * 10e3) * np.sin(t / T * np.pi), 100.0 * t - i * 3e3], axis=1)
                for i in range(n_uavs)
            ],
            axis=1,
        )
        series = {
            "pos_sq": (2.0 + 60.0 * np.exp(-t[1:] / 200.0)) ** 2 * rng.uniform(0.8, 1.2, (5, T)),
            "vel_sq": (0.3 + 9.0 * np.exp(-t[1:] / 100.0)) ** 2 * rng.uniform(0.8, 1.2, (5, T)),
            "entropy": np.broadcast_to(16.0 - 8.0 * (1 - np.exp(-t[1:] / 100.0)), (5, T)).copy(),
        }
        out[f"policy_{k}"] = {
            "tracks": {"uav": uav, "truth": truth, "estimate": truth + 50.0},
            "series": series,
            "seeds": [200_000],
        }
    return out


@pytest.fixture
def drawn(monkeypatch):
    """The figures each call draws (kept after saving, to inspect)."""
    figs = []
    finish = figures._finish

    def keep(plt, fig, path, title):
        figs.append(fig)
        return finish(plt, fig, path, title)

    monkeypatch.setattr(figures, "_finish", keep)
    return figs


def _data_axes(fig):
    return [ax for ax in fig.axes if ax.axison]


def _draw(fig):
    """Lay the (closed, saved) figure out again on an Agg canvas: its tick labels and extents."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    canvas.draw()
    return canvas.get_renderer()


def _px(fig, artist):
    return artist.get_window_extent(_draw(fig))


def _overlaps(a, b) -> bool:
    return a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1


def _spans(ax):
    """Data-x extent of each shaded headline window on ``ax``."""
    out = []
    for p in ax.patches:
        if str(p.get_label()).startswith("headline window"):
            bb = p.get_window_extent().transformed(ax.transData.inverted())
            out.append((round(bb.x0, 6), round(bb.x1, 6)))
    return out


def test_separations_strip_is_a_grid_no_wider_than_a_page(tmp_path, drawn):
    res = _results(7)
    path = figures.separations(res, tmp_path / "sep.png", "seven policies", window=(0.0, 800.0))
    w, h = Image.open(path).size
    assert w <= 1400 and h < 1100, (w, h)  # was 7 x 3.6 in = 2772 px wide in one row
    fig = drawn[0]
    axes = _data_axes(fig)
    assert len(axes) == 7
    columns = {round(ax.get_position().x0, 3) for ax in axes}
    rows = {round(ax.get_position().y0, 3) for ax in axes}
    assert len(columns) == 4 and len(rows) == 2
    # every panel shades the window; the pair is named as the env names its agents
    assert all(_spans(ax) == [(0.0, 800.0)] for ax in axes)
    labels = [line.get_label() for line in axes[0].get_lines()]
    assert labels == ["δ between uav_0, uav_1", "δ between uav_0, uav_2", "δ between uav_1, uav_2"]
    # the one legend sits outside every panel
    assert not any(ax.get_legend() for ax in axes) and len(fig.legends) == 1
    leg = _px(fig, fig.legends[0])
    assert not any(_overlaps(leg, _px(fig, ax)) for ax in axes)
    # each column's lowest panel carries the time axis, the last row's missing panel too
    bottom = {round(ax.get_position().x0, 3): ax for ax in sorted(axes, key=lambda a: -a.get_position().y0)}
    assert all(ax.get_xlabel() == "t [s]" for ax in bottom.values())


def test_trajectory_panels_share_one_scale_holding_every_track(tmp_path, drawn):
    res = _results(5)
    path = figures.trajectories(res, tmp_path / "traj.png", "five policies")
    assert Image.open(path).size[0] <= 1400
    axes = _data_axes(drawn[0])
    assert len(axes) == 5
    assert len({ax.get_xlim() for ax in axes}) == 1 and len({ax.get_ylim() for ax in axes}) == 1
    assert all(ax.get_aspect() == 1.0 for ax in axes)
    (x0, x1), (y0, y1) = axes[0].get_xlim(), axes[0].get_ylim()
    assert x1 - x0 == pytest.approx(y1 - y0)  # square: equal aspect fills the panel
    # the widest-flying policy (the last) fits; so does every true target position
    pts = np.concatenate(
        [np.concatenate([r["tracks"]["uav"].reshape(-1, 2), r["tracks"]["truth"]]) for r in res.values()]
    )
    assert x0 < pts[:, 0].min() / 1e3 and pts[:, 0].max() / 1e3 < x1
    assert y0 < pts[:, 1].min() / 1e3 and pts[:, 1].max() / 1e3 < y1
    # panel 0 alone would have been drawn narrower: the shared scale is really the union
    own = res["policy_0"]["tracks"]["uav"][..., 0].max() / 1e3
    assert own < pts[:, 0].max() / 1e3 - 30
    labels = [line.get_label() for line in axes[0].get_lines() if not line.get_label().startswith("_")]
    assert labels == ["uav_0", "uav_1", "uav_2", "target", "estimate"]
    leg = _px(drawn[0], drawn[0].legends[0])
    assert not any(_overlaps(leg, _px(drawn[0], ax)) for ax in axes)


def test_error_plots_shade_the_window_and_label_their_log_axes(tmp_path, drawn):
    res = _results(3, T=1000)
    path = figures.errors(res, tmp_path / "err.png", "errors", window=(0.0, 800.0))
    assert Image.open(path).size[0] <= 1400
    fig = drawn[0]
    axes = _data_axes(fig)
    assert [_spans(ax) for ax in axes] == [[(0.0, 800.0)]] * 3
    # position RMSE runs from ~2 m to ~60 m: 1-2-5 ticks, plain numbers, at least 2, 5, 10, 20, 50
    _draw(fig)
    lo, hi = axes[0].get_ylim()
    shown = {t.get_text() for t in axes[0].get_yticklabels() if lo <= t.get_position()[1] <= hi and t.get_text()}
    assert {"2", "5", "10", "20", "50"} <= shown, shown
    leg = _px(fig, fig.legends[0])
    assert not any(ax.get_legend() for ax in axes)
    assert not any(_overlaps(leg, _px(fig, ax)) for ax in axes)


def test_window_is_cut_at_the_horizon_and_never_widens_the_axis(tmp_path, drawn):
    res = _results(2, T=300)
    figures.errors(res, tmp_path / "err.png", "short", window=(0.0, 800.0))
    ax = _data_axes(drawn[0])[0]
    assert _spans(ax) == [(0.0, 300.0)] and ax.get_xlim()[1] < 330
    figures.errors(res, tmp_path / "whole.png", "whole", window=(0.0, None))  # whole episode: nothing to mark
    assert _spans(_data_axes(drawn[1])[0]) == []


@pytest.mark.parametrize("bad", [(800.0, 100.0), (-1.0, 5.0), "0-800", (None, 5.0)])
def test_bad_window_is_refused_naming_it(tmp_path, bad):
    with pytest.raises(ValueError, match="window must be") as e:
        figures.errors(_results(1, T=50), tmp_path / "e.png", "x", window=bad)
    assert repr(bad) in str(e.value)
    assert not (tmp_path / "e.png").exists()


def test_all_figures_marks_a_registered_tasks_window(tmp_path, drawn):
    from baselines import tasks

    res = _results(2, T=1000)
    figures.all_figures(res, tmp_path, "approach-2")
    want = tasks.get("approach-2").window
    assert _spans(_data_axes(drawn[2])[0]) == [(want[0], want[1])]  # the errors figure
    figures.all_figures(res, tmp_path, "not-a-task")
    assert _spans(_data_axes(drawn[5])[0]) == []


def test_distribution_log_axis_reads_its_values(tmp_path, drawn):
    per_seed = {"a": [6.0, 7.0, 9.0], "b": [15.0, 18.0, 19.0]}
    figures.distribution(per_seed, tmp_path / "d.png", "dist")
    ax = drawn[0].axes[0]
    _draw(drawn[0])
    lo, hi = ax.get_ylim()
    shown = [t.get_text() for t in ax.get_yticklabels() if lo <= t.get_position()[1] <= hi and t.get_text()]
    assert {"7", "8", "9", "10"} <= set(shown), shown  # under one decade: every integer step
    assert all("10^" not in s and "×" not in s for s in shown)


def test_a_long_title_wraps_inside_a_narrow_figure(tmp_path, drawn):
    title = "approach-2: per-seed mean pos error (0–120 s (the task's 0–800 s window, cut at a 120 s horizon))"
    figures.distribution({"a": [6.0, 7.0], "b": [15.0, 18.0]}, tmp_path / "d.png", title)
    fig = drawn[0]
    box = _px(fig, fig._suptitle)
    assert "\n" in fig._suptitle.get_text()
    assert 0 <= box.x0 and box.x1 <= fig.bbox.width and box.y1 <= fig.bbox.height


def test_the_saved_layout_keeps_titles_and_legend_apart(tmp_path, drawn):
    """As saved (the layout of the save itself, not one redone afterwards): the suptitle above
    every panel title, the outside legend below every x label."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    figures.trajectories(_results(3), tmp_path / "t.png", "approach-2: trajectories (seed 200000)")
    fig = drawn[0]
    r = FigureCanvasAgg(fig).get_renderer()  # no draw: the positions the save laid out
    axes = _data_axes(fig)
    top = max(ax.title.get_window_extent(r).y1 for ax in axes)
    low = min(ax.xaxis.label.get_window_extent(r).y0 for ax in axes)
    assert fig._suptitle.get_window_extent(r).y0 >= top - 1
    assert fig.legends[0].get_window_extent(r).y1 <= low + 1
