"""UAV kinematics (docs/model.md §1.1) against the equations written out by hand: the angle
wrap, the turn-rate limit, the speed clip, explicit Euler positions, and heading commands that
reach their heading in the fewest steps the limit allows."""

from __future__ import annotations

import numpy as np

from uavtrack_env.models import kinematics


def test_wrap_angle_range_and_congruence():
    g = np.random.default_rng(3)
    a = np.concatenate(
        [
            g.uniform(-1e4, 1e4, 100_000),
            np.arange(-41, 42) * np.pi,  # odd and even multiples of pi
            # one ulp either side of odd multiples of pi
            np.nextafter(np.arange(-41, 42, 2) * np.pi, np.inf),
            np.nextafter(np.arange(-41, 42, 2) * np.pi, -np.inf),
            [0.0, -0.0, 1e-300, -1e-300, np.pi, -np.pi],
        ]
    )
    w = kinematics.wrap_angle(a)
    assert np.all(w > -np.pi) and np.all(w <= np.pi)
    k = (a - w) / (2 * np.pi)
    np.testing.assert_allclose(k, np.round(k), atol=1e-9)
    assert kinematics.wrap_angle(np.pi) == np.pi
    assert kinematics.wrap_angle(-np.pi) == np.pi
    just_above = kinematics.wrap_angle(np.nextafter(np.pi, 4.0))  # was -pi before the fix
    assert -np.pi < just_above <= np.pi and abs(abs(just_above) - np.pi) < 1e-15
    inside = g.uniform(-3.14, 3.14, 1000)
    np.testing.assert_allclose(kinematics.wrap_angle(inside), inside, atol=1e-15)
    np.testing.assert_allclose(kinematics.wrap_angle(w), w, atol=1e-15)


def _params():
    return dict(dt=1.0, omega_max=np.deg2rad(3.0), v_min=70.0, v_max=130.0)


def test_step_turn_rate_limit_speed_clip_and_euler_position():
    p = _params()
    g = np.random.default_rng(4)
    B, N = 500, 3
    pos = g.uniform(-1e5, 1e5, (B, N, 2))
    psi = g.uniform(-np.pi, np.pi, (B, N))
    turn = g.uniform(-5, 5, (B, N))
    speed_cmd = g.uniform(-3, 3, (B, N))
    new_pos, new_psi, v = kinematics.step(pos, psi, turn, speed_cmd, **p)
    dpsi = kinematics.wrap_angle(new_psi - psi)
    assert np.all(np.abs(dpsi) <= p["omega_max"] * p["dt"] + 1e-12)
    np.testing.assert_allclose(dpsi, np.clip(turn, -1, 1) * p["omega_max"] * p["dt"], atol=1e-12)
    assert np.all((v >= p["v_min"]) & (v <= p["v_max"]))
    expected_v = np.where(speed_cmd >= 1, 130.0, np.where(speed_cmd <= -1, 70.0, 100.0 + 30.0 * speed_cmd))
    np.testing.assert_allclose(v, expected_v, rtol=1e-14)
    # explicit Euler along the old heading at the commanded speed
    np.testing.assert_allclose(new_pos[..., 0], pos[..., 0] + v * np.cos(psi), rtol=0, atol=1e-9)
    np.testing.assert_allclose(new_pos[..., 1], pos[..., 1] + v * np.sin(psi), rtol=0, atol=1e-9)
    assert np.all((new_psi > -np.pi) & (new_psi <= np.pi))


def test_speed_fraction_round_trip():
    f = np.linspace(-1, 1, 41)
    v = kinematics.speed_from_fraction(f, 70.0, 130.0)
    assert v[0] == 70.0 and v[-1] == 130.0 and v[20] == 100.0
    np.testing.assert_allclose(kinematics.fraction_from_speed(v, 70.0, 130.0), f, atol=1e-14)
    assert kinematics.fraction_from_speed(500.0, 70.0, 130.0) == 1.0
    assert kinematics.fraction_from_speed(0.0, 70.0, 130.0) == -1.0


def test_turn_fraction_reaches_heading_in_minimum_steps():
    p = _params()
    g = np.random.default_rng(5)
    B = 2000
    psi0 = g.uniform(-np.pi, np.pi, B)
    delta = g.uniform(-np.pi + 1e-6, np.pi - 1e-6, B)  # the short way round, unambiguous
    delta[:5] = [0.0, 1e-9, -1e-9, p["omega_max"], -2 * p["omega_max"]]  # exact multiples too
    cmd = kinematics.wrap_angle(psi0 + delta)
    min_steps = np.ceil(np.round(np.abs(delta) / (p["omega_max"] * p["dt"]), 9)).astype(int)
    pos = np.zeros((B, 2))
    psi = psi0.copy()
    reached = np.where(np.abs(delta) < 1e-12, 0, -1)
    err_prev = np.abs(delta)
    for k in range(1, 62):  # 180 deg at 3 deg/s takes 60 steps
        frac = kinematics.turn_fraction_for_heading(cmd, psi, p["dt"], p["omega_max"])
        assert np.all(np.abs(frac) <= 1.0)
        pos, psi, _ = kinematics.step(pos, psi, frac, np.zeros(B), **p)
        err = np.abs(kinematics.wrap_angle(cmd - psi))
        assert np.all(err <= err_prev + 1e-12)  # never overshoots, never turns the long way
        err_prev = err
        reached[(reached < 0) & (err < 1e-9)] = k
    assert np.all(reached >= 0)
    np.testing.assert_array_equal(reached, min_steps)
    # once there, it holds the heading
    frac = kinematics.turn_fraction_for_heading(cmd, psi, p["dt"], p["omega_max"])
    assert np.abs(frac).max() < 1e-6


def test_clip_scalar_is_np_clip():
    g = np.random.default_rng(6)
    vals = np.concatenate([g.uniform(-3, 3, 500), [np.nan, np.inf, -np.inf, -0.0, 0.0, -1.0, 1.0]])
    got = np.array([kinematics.clip_scalar(v, -1.0, 1.0) for v in vals])
    ref = np.clip(vals, -1.0, 1.0)
    np.testing.assert_array_equal(got, ref)  # NaN passes through, as with np.clip
    assert np.signbit(kinematics.clip_scalar(-0.0, -1.0, 1.0))
    np.testing.assert_array_equal(kinematics.clip(vals, -1.0, 1.0), ref)


def test_fraction_from_speed_scalar_and_array_forms_agree_with_the_formula():
    g = np.random.default_rng(7)
    speeds = np.concatenate([g.uniform(0.0, 200.0, 300), [70.0, 130.0, 100.0, 69.999, 130.001, np.inf, -np.inf]])
    arr = kinematics.fraction_from_speed(speeds, 70.0, 130.0)
    for v, a in zip(speeds, arr):
        hand = min(1.0, max(-1.0, 2.0 * (v - 70.0) / 60.0 - 1.0))
        assert kinematics.fraction_from_speed_scalar(v, 70.0, 130.0) == a == hand
    # any batch shape, and a Python scalar in, a scalar out
    np.testing.assert_array_equal(
        kinematics.fraction_from_speed(speeds[:12].reshape(3, 4), 70.0, 130.0), arr[:12].reshape(3, 4)
    )
    assert kinematics.fraction_from_speed(115.0, 70.0, 130.0) == 0.5
    # a fixed speed maps to 0 whatever is flown (NaN included); NaN otherwise passes through
    np.testing.assert_array_equal(kinematics.fraction_from_speed([50.0, 100.0, np.nan], 100.0, 100.0), 0.0)
    assert kinematics.fraction_from_speed_scalar(np.nan, 100.0, 100.0) == 0.0
    with np.errstate(invalid="ignore"):
        assert np.isnan(kinematics.fraction_from_speed(np.nan, 70.0, 130.0))
    assert np.isnan(kinematics.fraction_from_speed_scalar(np.nan, 70.0, 130.0))
