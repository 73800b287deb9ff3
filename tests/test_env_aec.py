"""The AEC face: PettingZoo's api test, and each action checked on its own agent's turn."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import api_test

import uavtrack_env


def test_pettingzoo_api():
    api_test(uavtrack_env.env("paper-3uav", horizon=30.0), num_cycles=40)


@pytest.mark.parametrize("bad", [np.array([np.nan, 0.0]), "0.5", [1 + 1j, 0.0], np.zeros(3)])
def test_bad_action_refused_on_its_own_turn_and_not_buffered(bad):
    env = uavtrack_env.env("paper-2uav")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="uav_0"):
        env.step(bad)
    assert env.agent_selection == "uav_0"  # the turn did not move on
    env.step(np.zeros(2))  # a good action now: nothing bad was buffered
    assert env.agent_selection == "uav_1"
    env.step(np.zeros(2))
    assert env.agent_selection == "uav_0"
    assert np.isfinite(env.observe("uav_0")).all()


def test_aec_matches_parallel():
    aec, par = uavtrack_env.env("paper-2uav"), uavtrack_env.parallel_env("paper-2uav")
    aec.reset(seed=3)
    par.reset(seed=3)
    acts = {"uav_0": np.array([0.3, -0.2], np.float32), "uav_1": np.array([-1.0, 1.0], np.float32)}
    for _ in range(5):
        for a in ("uav_0", "uav_1"):
            aec.step(acts[a])
        obs, *_ = par.step(acts)
    np.testing.assert_array_equal(aec.observe("uav_1"), obs["uav_1"])


def test_max_cycles_alias():
    env = uavtrack_env.env("paper-2uav", max_cycles=4)
    env.reset(seed=0)
    steps = 0
    while env.agents:
        env.step(None if env.truncations[env.agent_selection] else np.zeros(2))
        steps += 1
    assert steps == 4 * 2 + 2  # 4 cycles of 2 agents, then each dead agent's step
