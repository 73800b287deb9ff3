"""baselines.passive_geometry: the law's target layouts are the bearing-only optimum at equal
ranges, and the study runs from its command line at a small size."""

from __future__ import annotations

import json

import numpy as np
import pytest

from baselines import passive_geometry as pg
from uavtrack_env.fim import bearing_only_max_det, position_fim

ST = np.deg2rad(0.1)


@pytest.mark.parametrize("n", [2, 3, 4, 5, 6])
def test_the_laws_target_layouts_reach_the_bearing_only_maximum_at_equal_ranges(n):
    phi = np.random.default_rng(n).uniform(-np.pi, np.pi, n)
    r = np.full(n, 4e4)
    target = pg.target_bearings(phi)
    assert pg.bearing_only_det(target, r, ST) == pytest.approx(float(bearing_only_max_det(r, ST)), rel=1e-12)


def test_the_det_is_the_position_fisher_information_of_bearing_only_scans():
    # the oracle: position_fim's sum of each scan's information from the sensor table
    rng = np.random.default_rng(3)
    phi, r = rng.uniform(-np.pi, np.pi, 4), rng.uniform(1e4, 9e4, 4)
    uav = np.stack([r * np.cos(phi), r * np.sin(phi)], axis=-1)
    J = position_fim(uav, np.zeros(2), sigma_theta=ST, sensor="bearing_only")
    assert pg.bearing_only_det(phi, r, ST) == pytest.approx(np.linalg.det(J), rel=1e-9)


def test_at_unequal_ranges_the_target_layout_is_below_the_maximum():
    r = np.array([1e4, 3e4, 8e4])
    eff = pg.bearing_only_det(pg.target_bearings(np.zeros(3)), r, ST) / float(bearing_only_max_det(r, ST))
    assert 0.5 < eff < 0.99  # why the study measures the ranges the law actually flies


def test_the_study_runs_from_its_command_line(tmp_path, capsys):
    out = tmp_path / "rows.json"
    rows = pg.main(["--tasks", "passive-3", "--episodes", "1", "--horizon", "40", "--json", str(out)])
    assert json.loads(out.read_text()) == rows and len(rows) == 1
    row = rows[0]
    assert row["steps"] == 40 and row["spread_max"] >= row["spread_median"] >= 1.0
    assert 0.0 < row["target_eff_min"] <= row["target_eff_median"] <= 1.0 + 1e-12
    assert 0.0 < row["flown_eff_median_2nd_half"] <= 1.0 + 1e-12
    assert "| passive-3 |" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        pg.main(["--tasks", "passive-9", "--episodes", "1"])
    with pytest.raises(ValueError, match="bearing-only"):
        pg.episode("approach-3", 200000, horizon=5)
