"""The closed-form maximum of det J_N for mixed sensor teams (docs/model.md §2):
``fim.team_max_det`` and the bearings that reach it, ``fim.team_max_bearings``."""

from __future__ import annotations

import numpy as np
import pytest

from uavtrack_env import fim
from uavtrack_env.models.sensors import SENSOR_TABLE

SR, ST = 10.0, np.deg2rad(0.1)
RB, BO, RO = "range_bearing", "bearing_only", "range_only"


def _det_at(phi, r, sensor):
    # the oracle: position_fim's sum of each UAV's table information at bearings phi, ranges r
    phi, r = np.asarray(phi, dtype=float), np.asarray(r, dtype=float)
    uav = np.stack([r * np.cos(phi), r * np.sin(phi)], axis=-1)
    return np.linalg.det(fim.position_fim(uav, np.zeros(uav.shape[:-2] + (2,)), SR, ST, sensor=sensor))


@pytest.mark.parametrize(
    "r,sensor",
    [
        ((1e5, 1e5, 1e5), (RB, BO, BO)),  # one active UAV among passive ones, at the presets' range
        ((5e4, 8e4, 1.1e5), (RB, BO, BO)),
        ((1e5, 1e5, 1e5, 1e5), (RB, RB, BO, BO)),  # two active UAVs: their weights close a polygon
        ((3e3, 4e3, 5e3, 6e3), (RB, BO, RO, BO)),  # inside sigma_r / sigma_theta: b > a for the active UAV
        ((2e4, 9e4, 5e4), (RO, BO, BO)),
        ((4e4, 6e4, 9e4, 2e4, 3e4), (BO, RB, BO, RO, RB)),
    ],
)
def test_the_mixed_team_maximum_is_the_numerical_optimum(r, sensor):
    # oracle: optimal_geometry's BFGS over the bearings (no closed form assumed)
    _, logdet = fim.optimal_geometry(r, SR, ST, sensor=sensor, starts=32)
    best = fim.team_max_det(r, SR, ST, sensor=sensor)
    assert np.log(best) == pytest.approx(logdet, abs=1e-8)
    # and the bearings given reach it
    phi = fim.team_max_bearings(r, SR, ST, sensor=sensor)
    assert phi.shape == (len(r),) and (np.abs(phi) <= np.pi).all()
    assert _det_at(phi, r, sensor) == pytest.approx(float(best), rel=1e-10)


def test_the_closed_form_det_is_the_fisher_information():
    # det J_N = ((A + B)^2 - |sum c_i e^{2j phi_i}|^2) / 4 at random bearings, ranges and sensors
    rng = np.random.default_rng(5)
    for _ in range(20):
        n = int(rng.integers(1, 6))
        sensor = tuple(rng.choice([RB, BO, RO], n))
        r, phi = rng.uniform(2e3, 1.2e5, n), rng.uniform(-np.pi, np.pi, n)
        a, b = fim.information_weights(r, SR, ST, sensor=sensor)
        det = ((a + b).sum() ** 2 - abs(((a - b) * np.exp(2j * phi)).sum()) ** 2) / 4
        assert det == pytest.approx(_det_at(phi, r, sensor), rel=1e-9, abs=1e-30)
        assert det <= fim.team_max_det(r, SR, ST, sensor=sensor) * (1 + 1e-12)


def test_it_reduces_to_the_bearing_only_and_range_bearing_forms():
    rng = np.random.default_rng(2)
    r = rng.uniform(1e4, 1.2e5, (6, 4))
    # bearing only: b_max (B - b_max) or B^2 / 4, fim.bearing_only_max_det, vectorised over rows
    np.testing.assert_allclose(fim.team_max_det(r, SR, ST, sensor=BO), fim.bearing_only_max_det(r, ST), rtol=1e-13)
    # range/bearing at equal ranges: the fan's N^2 (a + b)^2 / 4 (docs/model.md §2)
    a = 1 / SR**2
    for n in (2, 3, 4, 5):
        req = np.full(n, 6e4)
        b = 1 / (ST * 6e4) ** 2
        assert fim.team_max_det(req, SR, ST) == pytest.approx(n**2 * (a + b) ** 2 / 4, rel=1e-13)
        fan = fim.optimal_bearings(n)
        assert _det_at(fan, req, RB) == pytest.approx(float(fim.team_max_det(req, SR, ST)), rel=1e-10)
        # range only: the fan is optimal at any ranges, a^2 N^2 / 4
        rr = rng.uniform(1e4, 1e5, n)
        assert fim.team_max_det(rr, SR, ST, sensor=RO) == pytest.approx(n**2 * a**2 / 4, rel=1e-13)
    # one range/bearing UAV: a b; a uniform tuple is the name
    assert fim.team_max_det([5e4], SR, ST) == pytest.approx(a / (ST * 5e4) ** 2, rel=1e-13)
    assert fim.team_max_det(r, SR, ST, sensor=(BO,) * 4) == pytest.approx(fim.team_max_det(r, SR, ST, sensor=BO))


def test_it_is_vectorised_over_leading_axes():
    rng = np.random.default_rng(9)
    sensor = (RB, BO, BO, RO)
    r = rng.uniform(3e3, 1.2e5, (3, 5, 4))
    got, phi = fim.team_max_det(r, SR, ST, sensor=sensor), fim.team_max_bearings(r, SR, ST, sensor=sensor)
    assert got.shape == (3, 5) and phi.shape == (3, 5, 4)
    for idx in np.ndindex(3, 5):
        assert got[idx] == fim.team_max_det(r[idx], SR, ST, sensor=sensor)
        np.testing.assert_array_equal(phi[idx], fim.team_max_bearings(r[idx], SR, ST, sensor=sensor))
    np.testing.assert_allclose(_det_at(phi, r, sensor), got, rtol=1e-10)


def test_one_active_uav_wants_the_passive_ones_on_its_line_of_sight():
    # at the presets' ranges a >> b: the active UAV's weight a - b_1 outweighs the passive b_i, the
    # maximum is a (b_1 + sum of the passive b_i), reached with every passive UAV on the active
    # UAV's line of sight (doubled bearings equal); the fan, for any slot, gives
    # ((A + B)^2 - a^2) / 4, about half of it
    for n in (2, 3, 4, 6):
        sensor = (RB,) + (BO,) * (n - 1)
        r = np.full(n, 1e5)
        a, b = 1 / SR**2, 1 / (ST * 1e5) ** 2
        best = float(fim.team_max_det(r, SR, ST, sensor=sensor))
        assert best == pytest.approx(a * n * b, rel=1e-12)
        phi = fim.team_max_bearings(r, SR, ST, sensor=sensor)
        np.testing.assert_allclose(np.sin(phi[1:] - phi[0]), 0.0, atol=1e-12)
        fan = fim.optimal_bearings(n)
        for shift in range(n):  # every slot for the active UAV
            got = _det_at(np.roll(fan, shift), r, sensor)
            assert got == pytest.approx(((a + n * b) ** 2 - a**2) / 4, rel=1e-9)
            assert 0.5 < got / best < 0.51


def test_bad_input_is_refused_naming_it():
    e = SENSOR_TABLE["range_bearing"]
    kw = {k: e.options[k] for k in ("information", "jacobian", "weights")}
    SENSOR_TABLE.register("user_rb", e.kernel, doc="a user entry (range/bearing's functions)", **kw)
    try:
        for f in (fim.team_max_det, fim.team_max_bearings):
            with pytest.raises(ValueError, match="'user_rb' has no closed form"):
                f([1e4, 2e4], sensor=(RB, "user_rb"))
            with pytest.raises(ValueError, match="'user_rb' has no closed form"):
                f([1e4, 2e4], sensor="user_rb")
            with pytest.raises(ValueError, match="ranges"):
                f([1e4, -1.0], sensor=(RB, BO))
            with pytest.raises(ValueError, match="ranges"):
                f([], sensor=RB)
            with pytest.raises(ValueError, match="sensor: 1 entries for 2 UAVs"):
                f([1e4, 2e4], sensor=(RB,))
    finally:
        SENSOR_TABLE.unregister("user_rb")


def test_the_fan_of_a_mixed_team_measured_from_the_fim(capsys):
    # baselines.passive_geometry's FIM-only measure (docs/model.md §3.1): the fan is the maximum
    # for a uniform team, about half of it for one active UAV among passive ones whatever the slots
    from baselines import passive_geometry as pg

    for team in ((RB,) * 3, (BO,) * 4, (RO,) * 3):
        lo, hi = pg.fan_efficiency(team, 5e4)
        assert lo == pytest.approx(1.0, rel=1e-9) and hi == pytest.approx(1.0, rel=1e-9)
    lo, hi = pg.fan_efficiency((RB, BO, BO), 1e5)
    a, b = 1 / SR**2, 1 / (ST * 1e5) ** 2
    assert lo == pytest.approx(hi, rel=1e-9) and lo == pytest.approx(((a + 3 * b) ** 2 - a**2) / (4 * a * 3 * b))
    lo, hi = pg.fan_efficiency((RB, RB, BO, BO), 1e5)  # the slots matter here: active UAVs 90 deg apart
    assert lo < 0.51 and hi == pytest.approx(1.0, rel=1e-9)
    table = pg.main(["--mixed", "range_bearing,bearing_only,bearing_only", "--ranges-km", "100", "20"])
    assert "| range_bearing, bearing_only, bearing_only | 0.502 | 0.562 |" in table
    assert table in capsys.readouterr().out
    with pytest.raises(ValueError, match="r=-1"):
        pg.fan_efficiency((RB, BO), -1.0)
