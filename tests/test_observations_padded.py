"""The padded observation layout: values against a numpy oracle, the default layout kept,
padding and mask, spaces of both env faces, and bad input."""

from __future__ import annotations

import numpy as np
import pytest

import uavtrack_env
from uavtrack_env import scenarios
from uavtrack_env.observations import OWN_DIM, PARTNER_DIM, obs_dim, observe, pad_observations
from uavtrack_env.world import World


def _oracle(world, K):
    """Every entry recomputed in float64 from the World's attributes (module docstring table)."""
    sc = world.scenario
    B, N = world.n_envs, world.n_uavs
    out = np.zeros((B, N, OWN_DIM + (PARTNER_DIM + 1) * K))
    est, vel = world.estimate_xy, world.estimate_vel
    d = world.uav_pos - est[:, None, :]
    r, phi = np.hypot(d[..., 0], d[..., 1]), np.arctan2(d[..., 1], d[..., 0])
    los = phi + np.pi
    beta = world.uav_heading - los
    out[..., 0] = np.clip(2 * (world.uav_speed - sc.v_min) / (sc.v_max - sc.v_min) - 1, -1, 1)
    out[..., 1], out[..., 2] = np.sin(beta), np.cos(beta)
    out[..., 3] = np.clip(np.log10(np.maximum(r, 1.0) / 1000.0) / 3.0, -1, 1)
    rel = vel[:, None, :] - world.uav_speed[..., None] * np.stack(
        [np.cos(world.uav_heading), np.sin(world.uav_heading)], axis=-1
    )
    out[..., 4] = np.clip((rel[..., 0] * np.cos(los) + rel[..., 1] * np.sin(los)) / (2 * sc.v_max), -1, 1)
    out[..., 5] = np.clip((-rel[..., 0] * np.sin(los) + rel[..., 1] * np.cos(los)) / (2 * sc.v_max), -1, 1)
    i, j = world.motion_model.pos_idx
    sd = np.sqrt(np.sqrt(np.linalg.det(world.P[:, [i, j]][:, :, [i, j]])))
    out[..., 6] = np.clip(np.log10(sd) / 4.0, -1, 1)[:, None]
    out[..., 7] = np.clip(world.t / sc.n_steps, -1, 1)[:, None]
    for a in range(N):
        for k in range(N - 1):
            p = (a + 1 + k) % N
            sep = phi[:, p] - phi[:, a]
            base = OWN_DIM + PARTNER_DIM * k
            out[:, a, base], out[:, a, base + 1] = np.sin(sep), np.cos(sep)
            out[:, a, base + 2] = np.clip(np.log(np.maximum(r[:, p], 1) / np.maximum(r[:, a], 1)) / 5, -1, 1)
            out[:, a, OWN_DIM + PARTNER_DIM * K + k] = 1.0
    return out


def _stepped_world(name, B=3, steps=25, **overrides):
    w = World(scenarios.get(name, horizon=40, **overrides), B)
    w.reset(seeds=[11 + b for b in range(B)])
    rng = np.random.default_rng(2)
    for _ in range(steps):
        w.act(rng.uniform(-1, 1, (B, w.n_uavs, 2)))
    return w


@pytest.mark.parametrize(
    "name,K", [("paper-2uav", 1), ("paper-2uav", 3), ("random-3uav", 5), ("maneuver-4uav", 3), ("maneuver-4uav", 7)]
)
def test_padded_matches_oracle_and_default_prefix(name, K):
    w = _stepped_world(name)
    N = w.n_uavs
    pad = observe(w, max_partners=K)
    assert pad.shape == (3, N, 8 + 4 * K) and pad.dtype == np.float32
    np.testing.assert_allclose(pad, _oracle(w, K), atol=2e-6)
    # the default layout is the padded one's prefix, bit for bit, and unpadded is unchanged
    default = observe(w)
    assert default.shape == (3, N, obs_dim(N)) == (3, N, 8 + 3 * (N - 1))
    np.testing.assert_array_equal(pad[..., : obs_dim(N)], default)
    np.testing.assert_allclose(default, _oracle(w, N - 1)[..., : obs_dim(N)], atol=2e-6)
    # absent slots are exactly zero, the mask is 1 for the N - 1 real partners only
    np.testing.assert_array_equal(pad[..., obs_dim(N) : 8 + 3 * K], 0.0)
    mask = pad[..., 8 + 3 * K :]
    np.testing.assert_array_equal(mask, np.broadcast_to((np.arange(K) < N - 1).astype(np.float32), mask.shape))
    # pad_observations turns the default layout into the same numbers
    np.testing.assert_array_equal(pad_observations(default, K), pad)


def test_scenario_field_drives_both_faces_and_buffers_are_refilled():
    penv = uavtrack_env.parallel_env("paper-3uav", max_partners=4, horizon=20)
    assert penv.observation_space("uav_0").shape == (8 + 16,)
    obs, _ = penv.reset(seed=3)
    for _ in range(5):
        obs, *_ = penv.step({a: np.array([0.3, -0.2]) for a in penv.agents})
    stacked = np.stack([obs[a] for a in penv.possible_agents])
    np.testing.assert_array_equal(stacked, observe(penv.world, 4)[0])
    assert all(penv.observation_space(a).contains(obs[a]) for a in obs)
    venv = uavtrack_env.vector_env(2, "paper-3uav", seed=3, max_partners=4, horizon=20)
    assert venv.observation_space.shape == (24,)
    vobs = venv.reset()
    np.testing.assert_array_equal(
        vobs.reshape(2, 3, -1),
        pad_observations(uavtrack_env.vector_env(2, "paper-3uav", seed=3, horizon=20).reset().reshape(2, 3, -1), 4),
    )
    # out=: the caller's buffer is overwritten everywhere, stale padding included
    w = _stepped_world("paper-2uav", B=2, steps=3)
    buf = np.full((2, 2, 8 + 4 * 3), 7.0, dtype=np.float32)
    assert observe(w, 3, out=buf) is buf
    np.testing.assert_array_equal(buf, observe(w, 3))


def test_single_uav_and_no_partner_slots():
    w = _stepped_world("paper-2uav", n_uavs=1, uav_starts=((0.0, 0.0),))
    np.testing.assert_array_equal(observe(w, 0), observe(w))
    assert observe(w, 2).shape == (3, 1, 16) and not observe(w, 2)[..., 8:].any()


@pytest.mark.parametrize(
    "value,match",
    [
        (0, r"max_partners=0.*\[n_uavs - 1 = 1"),
        (-1, "max_partners"),
        (2.0, "max_partners"),
        (True, "max_partners"),
        ("3", "max_partners"),
    ],
)
def test_bad_max_partners_raise(value, match):
    with pytest.raises(ValueError, match=match):
        scenarios.get("paper-2uav", max_partners=value)
    with pytest.raises(ValueError, match="max_partners"):
        obs_dim(4, value if value != 0 else 2)


def test_bad_pad_and_out_inputs_raise():
    w = _stepped_world("paper-3uav", B=1, steps=1)
    with pytest.raises(ValueError, match="too small for 3 UAVs"):
        observe(w, 1)
    with pytest.raises(ValueError, match="not the unpadded layout"):
        pad_observations(observe(w, 3), 3)
    with pytest.raises(ValueError, match="too small"):
        pad_observations(observe(w), 1)
    with pytest.raises(ValueError, match=r"\(\.\.\., N, obs_dim\)"):
        pad_observations(np.zeros(14), 3)
    with pytest.raises(ValueError, match="out must be a float32 array of shape"):
        observe(w, 3, out=np.zeros((1, 3, 20)))
