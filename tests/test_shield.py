"""The keep-out shield (``baselines.shield``): its geometry by hand, and, flown on a policy that
dives straight at the estimate, it keeps every UAV outside the standoff of the true target."""

from __future__ import annotations

import numpy as np
import pytest

from baselines.shield import check_radius, keepout_shield, shield_estimate, shield_radius
from uavtrack_env import scenarios
from uavtrack_env.models.kinematics import wrap_angle

SC = scenarios.get("paper-2uav")


def _states(*uavs):
    return np.array([uavs], dtype=float)  # (1, N, 4): x, y, heading, speed


def test_only_a_uav_inside_the_radius_and_closing_is_turned():
    target = np.array([[0.0, 0.0]])
    st = _states(
        (-10_000.0, 0.0, 0.0, 110.0),  # inside, flying at the target
        (-30_000.0, 0.0, 0.0, 110.0),  # outside, flying at it
        (-10_000.0, 0.0, np.pi, 110.0),  # inside, flying away
        (0.0, -10_000.0, np.pi / 2 - 0.3, 110.0),  # inside, closing, 0.3 rad right of the LOS
    )
    act = np.array([[[0.2, 0.7], [0.2, 0.7], [0.2, 0.7], [0.2, 0.7]]])
    out = keepout_shield(act, st, target, np.zeros((1, 2)), 15_000.0, SC)
    assert np.array_equal(out[..., 1], act[..., 1])  # speed commands kept
    assert np.array_equal(out[0, 1], act[0, 1]) and np.array_equal(out[0, 2], act[0, 2])
    # head-on: beta = 0 takes the left tangent, a full left turn (90 degrees is 30 steps away)
    assert out[0, 0, 0] == 1.0
    # 0.3 rad right of the LOS (beta < 0): the right tangent, a full right turn
    assert out[0, 3, 0] == -1.0
    assert np.array_equal(act, np.array([[[0.2, 0.7]] * 4]))  # the input is not modified


def test_the_turn_lasts_while_the_range_closes_against_the_targets_velocity():
    """A still target: closing ends at 90° off the line of sight; a target coming toward the UAV
    at half its speed moves that to 120° (cos = -0.5); one going away, to 60°."""
    still = np.array([[0.0, 0.0]])
    for vel, edge in (((0.0, 0.0), 90.0), ((-55.0, 0.0), 120.0), ((55.0, 0.0), 60.0)):
        for off, expect in ((-0.5, 1.0), (+0.5, 0.3)):  # degrees inside / outside the edge
            st = _states((-10_000.0, 0.0, np.radians(edge + off), 110.0))
            out = keepout_shield(np.full((1, 1, 2), 0.3), st, still, np.array([vel]), 15_000.0, SC)
            assert out[0, 0, 0] == expect, (vel, edge, off)
            mirrored = _states((-10_000.0, 0.0, -np.radians(edge + off), 110.0))
            out = keepout_shield(np.full((1, 1, 2), 0.3), mirrored, still, np.array([vel]), 15_000.0, SC)
            assert out[0, 0, 0] == (-expect if expect == 1.0 else expect)


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf"), "18000", True])
def test_a_bad_radius_is_refused_by_name(bad):
    with pytest.raises(ValueError, match="keepout_shield must be a radius"):
        check_radius(bad)


def test_the_radius_rule():
    assert shield_radius(SC, 15_000.0) == pytest.approx(15_000.0 + SC.v_max / SC.omega_max + 1000.0)


def test_a_diving_policy_shielded_keeps_the_standoff_of_the_truth():
    """A policy that flies straight at the estimate enters any keep-out; shielded at
    :func:`shield_radius`, no UAV comes within 15 km of the true target (and without the
    shield it does), on the paper's starts and the randomised ones."""
    from baselines.policy import Policy
    from uavtrack_env.world import World

    class Dive(Policy):
        def decide(self, team, obs):
            d = self.estimate_xy(team)[:, None, :] - team.uav_states[..., :2]
            return self.command(team, np.arctan2(d[..., 1], d[..., 0]))

    for name in ("paper-3uav", "random-3uav"):
        sc = scenarios.get(name, horizon=1300.0)  # the dive reaches the target by ~1050 s
        closest = {}
        for radius in (0.0, shield_radius(sc, 15_000.0)):
            world = World(sc, num_envs=2)
            world.reset(seeds=[200000, 200001])
            pol = Dive(sc, world.motion_model)
            pol.keepout_shield = radius  # what make_policy(..., keepout_shield=radius) sets
            near = np.inf
            while not world.truncated.all():
                world.act(pol.act_batch(world.team()))
                truth = world.truth_state()[:, list(world.motion_model.pos_idx)]
                gap = world.uav_states()[..., :2] - truth[:, None, :]
                near = min(near, float(np.hypot(gap[..., 0], gap[..., 1]).min()))
            closest[radius] = near
        assert closest[0.0] < 5_000.0, closest  # the dive goes over the target
        assert closest[shield_radius(sc, 15_000.0)] > 15_000.0, closest


def test_any_spec_takes_the_shield_and_a_bad_one_is_refused():
    import baselines
    from uavtrack_env.world import World

    world = World(SC, num_envs=1)
    world.reset(seeds=[200000])
    assert baselines.make_policy("feedback", world).keepout_shield == 0.0
    assert baselines.make_policy("feedback", world, keepout_shield=18500).keepout_shield == 18500.0
    with pytest.raises(ValueError, match="keepout_shield must be a radius.*'far'"):
        baselines.make_policy("feedback", world, keepout_shield="far")


def test_the_shipped_general_model_flies_behind_its_cards_shield_unless_told_not_to():
    import json
    from pathlib import Path

    import baselines
    from uavtrack_env.world import World

    card = Path(__file__).resolve().parents[1] / "baselines" / "models" / "ppo_general.json"
    radius = json.loads(card.read_text())["keepout_shield"]
    assert radius >= shield_radius(scenarios.get("paper-4uav"), 15_000.0)
    world = World(scenarios.get("paper-3uav"), num_envs=1)
    world.reset(seeds=[200000])
    assert baselines.make_policy("ppo:ppo_general", world).keepout_shield == radius
    assert baselines.make_policy("ppo:ppo_general", world, keepout_shield=0).keepout_shield == 0.0
    two = World(scenarios.get("paper-2uav"), num_envs=1)
    assert baselines.make_policy("ppo:ppo_paper-2uav", two).keepout_shield == 0.0  # its card names none


def _shield_by_arrays(actions, st, target_xy, target_vel, radius):
    # the docstring's formulas over whole arrays, as the shield computed them before it was compiled
    out = actions.copy()
    dx, dy = target_xy[:, None, 0] - st[..., 0], target_xy[:, None, 1] - st[..., 1]
    los = np.arctan2(dy, dx)
    beta = wrap_angle(st[..., 2] - los)
    toward = -(target_vel[:, None, 0] * np.cos(los) + target_vel[:, None, 1] * np.sin(los))
    act = (np.hypot(dx, dy) < radius) & (np.maximum(st[..., 3], 1e-9) * np.cos(beta) + toward > 0.0)
    out[..., 0] = np.where(act, np.where(beta >= 0.0, 1.0, -1.0), out[..., 0])
    return out


def test_the_compiled_shield_turns_exactly_the_uavs_the_array_formulas_turn():
    rng = np.random.default_rng(7)
    B, N = 20_000, 4
    st = np.concatenate(
        [rng.uniform(-30e3, 30e3, (B, N, 2)), rng.uniform(-4, 4, (B, N, 1)), rng.uniform(0, 130, (B, N, 1))], axis=-1
    )
    target, vel, act = rng.uniform(-5e3, 5e3, (B, 2)), rng.uniform(-10, 10, (B, 2)), rng.uniform(-1, 1, (B, N, 2))
    want = _shield_by_arrays(act, st, target, vel, 18_500.0)
    assert 0.05 < (want[..., 0] != act[..., 0]).mean() < 0.5  # the draw exercises both branches
    assert np.array_equal(keepout_shield(act, st, target, vel, 18_500.0, SC), want)
    # straight from a filter state laid out (vx, x, vy, y): the same turns
    est = np.stack([vel[:, 0], target[:, 0], vel[:, 1], target[:, 1]], axis=-1)
    assert np.array_equal(shield_estimate(act, st, est, idx=np.array([1, 3, 0, 2]), radius=18_500.0), want)
    assert np.array_equal(shield_estimate(act, st, est, idx=np.array([1, 3, 0, 2]), radius=0.0), act)  # 0: off
