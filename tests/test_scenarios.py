"""Scenario presets and validation."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

import uavtrack_env
from uavtrack_env import scenarios


def test_presets_match_spec():
    assert set(scenarios.names()) >= {f"{k}-{n}uav" for k in ("paper", "maneuver") for n in (2, 3, 4)}
    p4 = scenarios.get("paper-4uav")
    np.testing.assert_allclose(p4.starts, [(-4500, 4500), (-1500, 1500), (1500, -1500), (4500, -4500)])
    np.testing.assert_allclose(scenarios.get("paper-2uav").starts, [(-2000, 2000), (2000, -2000)])
    np.testing.assert_allclose(scenarios.get("paper-3uav").starts, [(-3000, 3000), (0, 0), (3000, -3000)])
    assert p4.horizon == 1500 and p4.dt == 1 and p4.target_truth == "cv" and p4.q_cv == 0.01
    assert p4.sigma_r == 10 and p4.sigma_theta == pytest.approx(math.radians(0.1))
    np.testing.assert_allclose(p4.target_velocity0, [0.0, 6.0], atol=1e-12)
    m = scenarios.get("maneuver-3uav")
    assert m.filter_model == "singer" and m.target_truth == "maneuver"
    assert (m.singer_alpha, m.singer_sigma2) == (0.9, 0.66)
    np.testing.assert_allclose(m.target_velocity0, [20.0, 0.0])


def test_a_scenario_is_frozen_and_replace_makes_a_validated_copy():
    import dataclasses

    a = scenarios.get("paper-2uav")
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.sigma_r = 99.0
    b = dataclasses.replace(a, sigma_r=99.0)
    assert b.sigma_r == 99.0 and a.sigma_r == 10.0 and scenarios.get("paper-2uav").sigma_r == 10.0
    with pytest.raises(ValueError, match="sigma_r=-1"):
        dataclasses.replace(a, sigma_r=-1.0)
    # the normalised sequences are tuples: nothing inside can be changed in place either
    assert isinstance(b.target_xy0, tuple) and all(isinstance(row, tuple) for row in b.maneuver_schedule)


def test_unknown_names_suggest_close_matches():
    with pytest.raises(ValueError, match="did you mean.*sigma_r"):
        scenarios.get("paper-2uav", sigma_rr=3.0)
    with pytest.raises(ValueError, match="did you mean.*paper-2uav"):
        scenarios.get("paper-2uavs")
    with pytest.raises(ValueError, match="sigma_thet"):
        uavtrack_env.parallel_env("paper-2uav", sigma_thet=1.0)


@pytest.mark.parametrize(
    "field, value",
    [
        ("n_uavs", 0),
        ("n_uavs", 2.5),
        ("sigma_r", 0.0),
        ("sigma_r", -1.0),
        ("sigma_theta", float("nan")),
        ("dt", 0.0),
        ("horizon", 0.1),
        ("v_min", 120.0),
        ("p_detect", 0.0),
        ("p_detect", 1.5),
        ("action_repeat", 0),
        ("target_truth", "zigzag"),
        ("filter_model", "imm"),
        ("reward", "fun"),
        ("max_range", -5.0),
        ("q_cv", -0.1),
        ("uav_starts", ((0, 0),)),
        ("target_xy0", (1.0, float("inf"))),
    ],
)
def test_impossible_values_raise_naming_field(field, value):
    with pytest.raises(ValueError, match=field):
        scenarios.get("paper-2uav", **{field: value})


def test_replace_validates_too():
    with pytest.raises(ValueError, match="sigma_r"):
        replace(scenarios.get("paper-3uav"), sigma_r=-2.0)


def test_n_uavs_override_uses_default_line_and_env_runs():
    env = uavtrack_env.parallel_env("paper-2uav", n_uavs=6)
    obs, infos = env.reset(seed=0)
    assert len(env.agents) == 6
    assert obs["uav_5"].shape == (8 + 3 * 5,)
    np.testing.assert_allclose(infos["uav_0"]["team"]["uav_states"][:, :2], scenarios.default_starts(6))


def test_single_uav_and_sensor_options():
    env = uavtrack_env.parallel_env("paper-2uav", n_uavs=1, max_range=50_000.0, p_detect=0.5)
    obs, infos = env.reset(seed=0)
    assert obs["uav_0"].shape == (8,)
    # the target is ~113 km away: beyond max range, so the filter starts from the cue
    assert not env.world.detected.any()
    P0 = infos["uav_0"]["team"]["covariance"]
    assert P0[0, 0] == pytest.approx(5000.0**2)
    for _ in range(5):
        env.step({"uav_0": np.zeros(2)})
    assert np.isfinite(env.world.x).all()
    assert not env.world.detected.any()  # still out of range: prediction only
    assert env.world.P[0, 0, 0] > P0[0, 0]


def test_random_detection_rate():
    w = uavtrack_env.World(scenarios.get("paper-4uav", p_detect=0.7), num_envs=500)
    w.reset(seeds=list(range(500)))
    hits = 0
    for _ in range(10):
        w.step(np.zeros((500, 4)), np.zeros((500, 4)))
        hits += w.detected.sum()
    rate = hits / (500 * 4 * 10)
    assert abs(rate - 0.7) < 0.02  # 20 000 Bernoulli draws: sd 0.003


# -- hardening: wrong types, overflowing magnitudes, horizons off the step grid -----------
@pytest.mark.parametrize(
    "field_name,value",
    [
        ("p_detect", "0.5"),
        ("reward_scale", "x"),
        ("sigma_r", None),
        ("n_uavs", True),
        ("action_repeat", 2.0),
        ("target_xy0", "ab"),
        ("target_xy0", 5),
        ("uav_starts", ((0, 0), (1, "a"))),
        ("target_v0", (1.0, True)),
        ("maneuver_schedule", (("a", 1, 2, 3),)),
        ("extra", []),
        ("name", 3),
    ],
)
def test_wrong_types_are_value_errors_naming_the_field(field_name, value):
    with pytest.raises(ValueError, match=f"{field_name}="):
        replace(scenarios.get("paper-2uav"), **{field_name: value})


@pytest.mark.parametrize(
    "field_name,value",
    [
        ("sigma_r", 1e-200),
        ("sigma_theta", 1e-300),
        ("cue_std", math.inf),
        ("cue_std", 1e300),
        ("q_cv", 1e300),
        ("init_vel_std", math.inf),
        ("singer_sigma2", 1e300),
        ("reward_scale", math.inf),
        ("dt", 1e-12),
    ],
)
def test_magnitudes_that_overflow_the_filter_are_refused(field_name, value):
    with pytest.raises(ValueError, match=field_name):
        scenarios.get("paper-2uav", **{field_name: value})


@pytest.mark.parametrize(
    "kw",
    [
        dict(sigma_r=1e-6, sigma_theta=1e-9),
        dict(sigma_r=1e9, sigma_theta=math.pi),
        dict(cue_std=1e9, p_detect=0.01),
        dict(q_cv=1e6),
        dict(init_vel_std=1e6, init_acc_std=1e6, filter_model="singer"),
        dict(singer_alpha=1e3, singer_sigma2=1e6, filter_model="singer"),
        dict(dt=1e3, horizon=1e4, q_cv=1e6),
    ],
)
def test_the_bounds_themselves_reset_and_step_finite(kw):
    # the limits are the promise that nothing inside them overflows
    from uavtrack_env import World

    w = World(scenarios.get("paper-2uav", **kw), 2)
    w.reset(seeds=[0, 1])
    for _ in range(min(w.scenario.n_steps, 30)):
        w.act(np.zeros((2, 2, 2)))
    assert all(np.isfinite(a).all() for a in (w.x, w.P, w.Y, w.info_logdet))


def test_horizon_must_be_whole_steps():
    with pytest.raises(ValueError, match="whole number of steps"):
        scenarios.get("paper-2uav", horizon=1500.5)
    assert scenarios.get("paper-2uav", dt=0.1, horizon=1.0).n_steps == 10


@pytest.mark.parametrize(
    "override, field",
    [
        ({"target_xy0": [1e308, 0.0]}, "target_xy0"),
        ({"uav_starts": [[1e200, 0.0], [0.0, 0.0]]}, "uav_starts"),
        ({"target_v0": [1e300, 0.0]}, "target_v0"),
        ({"maneuver_schedule": [[0.0, 10.0, 1e300, 0.0]]}, "maneuver_schedule"),
        ({"horizon": 1e8, "dt": 0.001}, "horizon"),
        ({"track_nis_window": 100_000_000}, "track_nis_window"),
    ],
)
def test_sizes_and_vector_fields_are_bounded_before_any_work(override, field):
    """Values every step would turn into inf/NaN, and sizes that would allocate gigabytes, are
    refused when the scenario is built, naming the field and its bound."""
    with pytest.raises(ValueError, match=f"{field}=.*(must|gives)"):
        scenarios.get("paper-2uav", **override)


def test_a_sensor_whose_scans_the_filter_cannot_read_is_refused_before_any_work():
    # the filter reads (range, bearing), bearing-only and range-only scans (issue 25); an entry
    # declaring another layout (a Doppler rate here) is refused naming it, whichever face builds it
    from uavtrack_env.models import sensors

    rb = sensors.SENSOR_TABLE["bearing_only"]
    kw = {k: rb.options[k] for k in ("information", "jacobian", "weights")}
    sensors.SENSOR_TABLE.register(
        "doppler_only", rb.kernel, doc="a rate", dim=1, components=("doppler",), initiates=False, **kw
    )
    try:
        why = r"sensor='doppler_only' gives 1-component scans \(doppler\); the filter reads scans"
        with pytest.raises(ValueError, match=why):
            scenarios.get("paper-2uav", sensor="doppler_only")
        with pytest.raises(ValueError, match=why):
            scenarios.get("paper-3uav", **scenarios.parse_overrides(["sensor=doppler_only"]))
        with pytest.raises(ValueError, match=why):
            replace(scenarios.get("paper-2uav"), sensor="doppler_only")
        with pytest.raises(ValueError, match=r"doppler_only is usable for the FIM, geometry and PCRLB helpers"):
            uavtrack_env.parallel_env("paper-2uav", sensor="doppler_only")
        # and a World handed one anyway (validation bypassed) refuses it too, through the filter's lookup
        sc = scenarios.get("paper-2uav")
        object.__setattr__(sc, "sensor", "doppler_only")
        with pytest.raises(ValueError, match=r"sensor 'doppler_only' gives 1-component scans"):
            uavtrack_env.World(sc, 1)
        # the settings listing names the entries a World flies, and this one apart
        assert scenarios.field_bounds("sensor").endswith(
            "(doppler_only: FIM, geometry, RHO-pair and PCRLB helpers only)"
        )
    finally:
        sensors.SENSOR_TABLE.unregister("doppler_only")
    assert scenarios.field_bounds("sensor") == "one of range_bearing, bearing_only, range_only"


@pytest.mark.parametrize("sensor", ["bearing_only", "range_only"])
def test_the_passive_sensors_build_on_every_face(sensor):
    assert scenarios.get("paper-2uav", sensor=sensor).sensor == sensor
    assert scenarios.get("paper-3uav", **scenarios.parse_overrides([f"sensor={sensor}"])).sensor == sensor
    assert uavtrack_env.parallel_env("paper-2uav", sensor=sensor).scenario.sensor == sensor


def test_a_sensor_list_is_one_entry_per_uav_and_its_length_is_checked():
    # a sensor per UAV (tests/test_mixed_sensors.py flies it): a list of the wrong length is
    # refused naming the field, before any work; one name repeated is the one-entry team
    assert scenarios.get("paper-2uav", sensor=("range_bearing", "bearing_only")).sensor == (
        "range_bearing",
        "bearing_only",
    )
    assert scenarios.get("paper-2uav", sensor=["bearing_only", "bearing_only"]).sensor == "bearing_only"
    with pytest.raises(ValueError, match=r"sensor=.*3 entries for 2 UAVs"):
        scenarios.get("paper-2uav", sensor=("range_bearing",) * 2 + ("bearing_only",))
