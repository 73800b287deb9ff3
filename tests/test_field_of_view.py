"""The sensor's field of view (``Scenario.fov``, docs/model.md §1.3): a target outside a UAV's
sector about its heading gives no scan, tested against the geometry computed by hand."""

from __future__ import annotations

import numpy as np
import pytest

import uavtrack_env
from uavtrack_env import scenarios
from uavtrack_env.models import sensors
from uavtrack_env.world import World


def test_the_sector_is_the_true_line_of_sight_within_half_the_angle_of_the_heading():
    # a UAV at the origin heading east; targets at bearings 0, 40, 50, -179 degrees
    uav, heading = np.zeros((1, 2)), np.zeros(1)
    fov = np.deg2rad(90.0)
    for bearing, seen in [(0.0, True), (40.0, True), (-44.9, True), (50.0, False), (-179.0, False)]:
        det = np.ones(1, dtype=bool)
        b = np.deg2rad(bearing)
        sensors.field_of_view_one(uav, heading, 1e4 * np.cos(b), 1e4 * np.sin(b), fov, det)
        assert det[0] == seen, bearing
    # the heading wraps: a UAV heading 179 deg sees a target at -179 deg with a 10 deg sector
    det = np.ones(1, dtype=bool)
    b = np.deg2rad(-179.0)
    sensors.field_of_view_one(uav, np.array([np.deg2rad(179.0)]), np.cos(b), np.sin(b), np.deg2rad(10.0), det)
    assert det[0]
    # a miss stays a miss: the sector only clears detections
    det = np.zeros(1, dtype=bool)
    sensors.field_of_view_one(uav, heading, 1e4, 0.0, fov, det)
    assert not det[0]


def test_a_world_detects_only_inside_each_uavs_sector():
    sc = scenarios.get("paper-3uav", fov=np.deg2rad(60.0))
    w = World(sc, num_envs=4)
    w.reset(seeds=[1, 2, 3, 4])
    rng = np.random.default_rng(0)
    seen = []
    for k in range(200):
        turn = np.where(rng.uniform(size=(4, 3)) < 0.9, 1.0, -1.0)  # circling: the target leaves and re-enters
        w.step(turn, np.full((4, 3), 0.8))
        off = np.arctan2(w.truth[:, None, 3] - w.uav_pos[..., 1], w.truth[:, None, 0] - w.uav_pos[..., 0])
        off = np.angle(np.exp(1j * (off - w.uav_heading)))
        np.testing.assert_array_equal(w.detected, np.abs(off) <= np.deg2rad(30.0))
        seen.append(w.detected.mean())
    assert 0.0 < np.mean(seen) < 1.0  # both cases happened


def test_an_all_round_field_of_view_changes_nothing():
    a = World(scenarios.get("paper-2uav"), num_envs=2)
    b = World(scenarios.get("paper-2uav", fov=2 * np.pi), num_envs=2)
    for w in (a, b):
        w.reset(seeds=[9, 10])
        for _ in range(30):
            w.step(np.full((2, 2), 0.5), np.ones((2, 2)))
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.detected, b.detected)


@pytest.mark.parametrize("value", [0.0, -1.0, float("nan")])
def test_a_bad_field_of_view_is_refused_naming_it(value):
    with pytest.raises(ValueError, match="fov="):
        scenarios.get("paper-2uav", fov=value)
    with pytest.raises(ValueError, match="fov="):
        uavtrack_env.parallel_env("paper-2uav", fov=value)
