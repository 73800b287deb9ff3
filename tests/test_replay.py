"""The replay writer: frames, the file, the 3-sigma ellipse."""

from __future__ import annotations

import time

import numpy as np
import pytest
from PIL import Image

from baselines import replay


def _tracks(T=200, n=3):
    t = np.arange(T + 1)[:, None]
    uav = np.stack([np.concatenate([-50e3 + 110.0 * t, 4e3 * i + 0 * t], axis=1) for i in range(n)], axis=1)
    truth = np.concatenate([0 * t, 6.0 * t], axis=1)
    est = truth + np.concatenate([np.cos(t), np.sin(t)], axis=1) * 30.0
    cov = np.broadcast_to(np.diag([400.0, 100.0]), (T + 1, 2, 2)).copy()
    return {"uav": uav, "truth": truth, "estimate": est, "cov": cov}


def test_frame_indices():
    idx = replay.frame_indices(1501, 60)
    assert idx[0] == 0 and idx[-1] == 1500 and len(idx) == 60 and np.all(np.diff(idx) > 0)
    assert list(replay.frame_indices(5, 60)) == [0, 1, 2, 3, 4]
    with pytest.raises(ValueError, match="at least 2 frames"):
        replay.frame_indices(10, 1)


def test_ellipse_points_are_three_sigma_on_the_principal_axes():
    pts = replay.ellipse_points(np.diag([4.0, 1.0]))
    assert np.abs(pts[:, 0]).max() == pytest.approx(6.0) and np.abs(pts[:, 1]).max() == pytest.approx(3.0)
    R = np.array([[np.cos(0.3), -np.sin(0.3)], [np.sin(0.3), np.cos(0.3)]])
    rot = replay.ellipse_points(R @ np.diag([4.0, 1.0]) @ R.T)
    np.testing.assert_allclose(np.linalg.norm(rot, axis=1).max(), 6.0, rtol=1e-3)
    # every point satisfies x^T C^-1 x = 9 (the 3-sigma contour)
    C = R @ np.diag([4.0, 1.0]) @ R.T
    np.testing.assert_allclose(np.einsum("ki,ij,kj->k", rot, np.linalg.inv(C), rot), 9.0, rtol=1e-9)


def test_write_gif_frames_and_file(tmp_path):
    path = tmp_path / "sub" / "r.gif"
    t0 = time.perf_counter()
    out = replay.write_gif(_tracks(), path, title="test", standoff=15_000.0, frames=24)
    wall = time.perf_counter() - t0
    assert out == path and path.stat().st_size > 5_000
    with Image.open(path) as im:
        assert im.format == "GIF" and im.n_frames == 24 and im.is_animated
        im.seek(im.n_frames - 1)
        im.convert("RGB")  # the last frame decodes
    assert [p.name for p in path.parent.iterdir()] == ["r.gif"]  # no temp file left behind
    assert wall < 20.0  # blitting: about a second here; generous for a loaded CI machine


def test_replay_names_the_uavs_and_keeps_its_legend_off_the_panels(tmp_path, monkeypatch):
    import matplotlib.pyplot as plt
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    figs, close = [], plt.close
    monkeypatch.setattr(plt, "close", lambda fig: (figs.append(fig), close(fig)))
    replay.write_gif(_tracks(n=3), tmp_path / "r.gif", standoff=15_000.0, frames=4)
    fig = figs[0]
    (leg,) = fig.legends
    assert [t.get_text() for t in leg.get_texts()] == [
        "uav_0", "uav_1", "uav_2", "target", "estimate", "keep-out 15 km", "3-σ ellipse"
    ]  # fmt: skip
    assert not any(ax.get_legend() for ax in fig.axes)
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    r = canvas.get_renderer()
    box = leg.get_window_extent(r)
    for ax in fig.axes:
        a = ax.get_window_extent(r)
        assert box.y1 <= a.y0 or box.x1 <= a.x0 or a.x1 <= box.x0, (box, a)  # beside or below, never on
